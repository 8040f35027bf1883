"""The notebooks under notebooks/: each one executes headless from its jupytext script without
a cell error, and its committed .ipynb has exactly the script's cells (with outputs).

Execution: jupytext -> nbclient in a fresh python3 kernel, cwd notebooks/, MPLBACKEND=Agg,
a timeout per cell, offline (HF_HUB_OFFLINE=1), a fresh detection/model cache (as on CI), and
``MHEKF_NB_SMOKE=1``: the notebooks' quick mode (fewer frames, smaller grids, fewer steps),
so that an uncached run fits the CI budget. Needs the
``notebooks`` extra (jupytext, nbclient, nbformat, ipykernel); without it the tests skip,
except on CI (CI=true), where that is a failure.
"""

from __future__ import annotations

import importlib.util
import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = ROOT / "notebooks"
sys.path.insert(0, str(NOTEBOOKS))

import run_notebooks  # noqa: E402

MISSING = [
    m
    for m in ("jupytext", "nbclient", "nbformat", "ipykernel", "matplotlib")
    if importlib.util.find_spec(m) is None
]
if MISSING:
    if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
        raise ImportError(
            f"the notebook tests need {', '.join(MISSING)}: pip install -e '.[notebooks]'"
        )
    pytest.skip(f"notebook tests need {', '.join(MISSING)}", allow_module_level=True)

CELL_TIMEOUT_S = 240
MAX_IPYNB_BYTES = 1_500_000

NAMES = run_notebooks.available()


def test_every_listed_notebook_has_a_script():
    assert NAMES == run_notebooks.NOTEBOOKS, "a notebook listed in run_notebooks.py is missing"


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_notebook_executes_without_error(name, tmp_path):
    env = {
        "MPLBACKEND": "Agg",
        "HF_HUB_OFFLINE": "1",
        "MHEKF_NOTEBOOK_CACHE": str(tmp_path / "cache"),
        "MHEKF_DATA": str(run_notebooks.data_dir()),
        "MHEKF_NB_SMOKE": "1",
    }
    nb, seconds = run_notebooks.execute(name, timeout=CELL_TIMEOUT_S, env=env, inline=False)
    errors = [
        o
        for c in nb.cells
        if c.cell_type == "code"
        for o in c.get("outputs", [])
        if o.get("output_type") == "error"
    ]
    assert not errors, f"{name}: {errors[0]['ename']}: {errors[0]['evalue']}"
    print(f"{name}: {seconds:.1f} s")


@pytest.mark.parametrize("name", NAMES)
def test_ipynb_is_in_sync_with_its_script(name):
    ok, why = run_notebooks.in_sync(name)
    assert ok, why


@pytest.mark.parametrize("name", NAMES)
def test_ipynb_is_small_and_has_outputs(name):
    import nbformat

    path = NOTEBOOKS / f"{name}.ipynb"
    assert path.stat().st_size < MAX_IPYNB_BYTES, f"{path.name} is {path.stat().st_size} bytes"
    nb = nbformat.read(path, as_version=4)
    assert any(c.get("outputs") for c in nb.cells if c.cell_type == "code"), (
        f"{path.name} has no outputs: execute it with python notebooks/run_notebooks.py"
    )
