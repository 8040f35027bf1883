"""Execute the notebooks from their jupytext scripts and write the paired ``.ipynb`` files.

Each notebook is kept as ``NN_name.py`` (jupytext percent format: the reviewable source) and
``NN_name.ipynb`` (the same cells with their outputs, so it reads on a code host without
running). This script is the one way the ``.ipynb`` files are made::

    python notebooks/run_notebooks.py                 # every notebook
    python notebooks/run_notebooks.py 01 02           # the ones whose name starts so
    python notebooks/run_notebooks.py --check         # only: is each .ipynb in sync with its .py?

Notebooks run with ``notebooks/`` as the working directory, so their default data path
``../../shared/data`` is the project's shared folder; ``MHEKF_DATA`` overrides it.
`tests/test_notebooks.py` uses `execute` and `in_sync` from here.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent

# Notebooks that the test suite and this script execute, in order. A notebook is left out
# only while the package code it shows does not exist yet (see notebooks/README.md).
NOTEBOOKS = [
    "01_quickstart",
    "02_real_sequence",
    "03_parameter_sweeps",
    "04_hindsight_and_tuning",
    "05_open_vocabulary_detectors",
    "06_every_instance",
    "07_motion_regimes",
]


def data_dir() -> Path:
    """The shared data folder: ``$MHEKF_DATA``, else ``<repo>/../shared/data``."""
    if os.environ.get("MHEKF_DATA"):
        return Path(os.environ["MHEKF_DATA"]).resolve()
    for candidate in (ROOT.parent / "shared" / "data", Path("/work/shared/data")):
        if candidate.exists():
            return candidate
    return ROOT.parent / "shared" / "data"


def available() -> list[str]:
    """The notebooks whose script exists."""
    return [n for n in NOTEBOOKS if (HERE / f"{n}.py").exists()]


def read_script(name: str):
    import jupytext

    return jupytext.read(HERE / f"{name}.py", fmt="py:percent")


def _cells(nb) -> list[tuple[str, str]]:
    return [(c.cell_type, c.source.strip()) for c in nb.cells]


def in_sync(name: str) -> tuple[bool, str]:
    """Whether ``name.ipynb`` has exactly the cells of ``name.py`` (and was executed)."""
    import nbformat

    ipynb = HERE / f"{name}.ipynb"
    if not ipynb.exists():
        return False, f"{ipynb.name} is missing: run python notebooks/run_notebooks.py {name}"
    script, saved = _cells(read_script(name)), _cells(nbformat.read(ipynb, as_version=4))
    if script != saved:
        diff = next(
            (i for i, (a, b) in enumerate(zip(script, saved, strict=False)) if a != b),
            min(len(script), len(saved)),
        )
        return False, (
            f"{ipynb.name} differs from {name}.py at cell {diff} "
            f"({len(script)} cells in the script, {len(saved)} in the notebook): "
            f"run python notebooks/run_notebooks.py {name}"
        )
    nb = nbformat.read(ipynb, as_version=4)
    code = [c for c in nb.cells if c.cell_type == "code"]
    if any(c.get("execution_count") is None for c in code):
        return False, f"{ipynb.name} has unexecuted cells: run python notebooks/run_notebooks.py"
    return True, "in sync"


def execute(name: str, *, timeout: int = 120, env: dict | None = None, inline: bool = True):
    """Run ``name.py`` in a fresh kernel (cwd ``notebooks/``); returns (notebook, seconds).

    ``inline`` keeps figures as PNG outputs; otherwise the kernel gets ``MPLBACKEND=Agg``
    (faster, no images: what the tests use). Raises ``nbclient`` 's CellExecutionError
    naming the failing cell.
    """
    from nbclient import NotebookClient

    nb = read_script(name)
    kernel_env = dict(os.environ)
    kernel_env.setdefault("MHEKF_DATA", str(data_dir()))
    kernel_env.setdefault("PYTHONPATH", str(ROOT))
    if str(ROOT) not in kernel_env["PYTHONPATH"].split(os.pathsep):
        kernel_env["PYTHONPATH"] = str(ROOT) + os.pathsep + kernel_env["PYTHONPATH"]
    if inline:
        kernel_env.pop("MPLBACKEND", None)
    else:
        kernel_env["MPLBACKEND"] = "Agg"
    kernel_env.update(env or {})
    client = NotebookClient(
        nb,
        timeout=timeout,
        kernel_name="python3",
        resources={"metadata": {"path": str(HERE)}},
        allow_errors=False,
    )
    t0 = time.perf_counter()
    client.execute(env=kernel_env)
    return nb, time.perf_counter() - t0


def write(name: str, nb) -> Path:
    """Save an executed notebook as ``name.ipynb`` with stable, small metadata."""
    import nbformat

    nb.metadata.pop("widgets", None)
    nb.metadata["jupytext"] = {"formats": "ipynb,py:percent"}
    nb.metadata["kernelspec"] = {
        "display_name": "Python 3",
        "language": "python",
        "name": "python3",
    }
    nb.metadata["language_info"] = {"name": "python"}
    for cell in nb.cells:
        cell.metadata.pop("execution", None)
    path = HERE / f"{name}.ipynb"
    tmp = path.with_suffix(".ipynb.tmp")
    nbformat.write(nb, tmp)
    os.replace(tmp, path)
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*", help="notebook name prefixes (default: all)")
    ap.add_argument("--check", action="store_true", help="only check .ipynb against .py")
    ap.add_argument("--timeout", type=int, default=300, help="seconds per cell")
    args = ap.parse_args(argv)
    names = [n for n in available() if not args.names or any(n.startswith(p) for p in args.names)]
    if not names:
        print("no notebook matches", args.names, file=sys.stderr)
        return 2
    rc = 0
    for var in ("MHEKF_NB_SMOKE", "MHEKF_NB_MAX_FRAMES"):  # committed outputs: full runs
        os.environ.pop(var, None)
    for name in names:
        if args.check:
            ok, why = in_sync(name)
            print(f"{name}: {why}")
            rc |= not ok
            continue
        nb, seconds = execute(name, timeout=args.timeout)
        path = write(name, nb)
        print(
            f"{name}: executed in {seconds:.1f} s -> {path.relative_to(ROOT)} "
            f"({path.stat().st_size / 1e6:.2f} MB)"
        )
    return rc


if __name__ == "__main__":
    sys.exit(main())
