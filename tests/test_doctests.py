"""Run the docstring examples of every module under `mhekf_jax` (one test per module)."""

from __future__ import annotations

import doctest
import importlib
import io
import pkgutil

import pytest

import mhekf_jax

SKIP = {
    "mhekf_jax.native._topk": "the compiled kernel: no Python docstrings to run",
    # importing __main__ runs the command line on pytest's own argv (SystemExit)
    "mhekf_jax.__main__": "importing it runs the CLI",
}
# Modules whose examples fail because of a library bug outside what this test may change
# (reported; xfail, not strict, so a fix shows up as XPASS).
KNOWN_BROKEN: dict[str, str] = {}
# Optional dependencies whose absence only skips a module (not a failure).
OPTIONAL = {
    "cv2",
    "torch",
    "transformers",
    "PIL",
    "imageio",
    "matplotlib",
    "av",
    "tqdm",
    "huggingface_hub",
    "onnxruntime",
    "ipywidgets",
    "IPython",
}


def _modules():
    names = [mhekf_jax.__name__]
    for info in pkgutil.walk_packages(mhekf_jax.__path__, prefix="mhekf_jax."):
        names.append(info.name)
    return sorted(names)


def _param(name):
    if name in KNOWN_BROKEN:
        return pytest.param(name, marks=pytest.mark.xfail(reason=KNOWN_BROKEN[name]))
    return name


@pytest.mark.parametrize("name", [_param(n) for n in _modules()])
def test_doctests(name):
    if name in SKIP:
        pytest.skip(f"{name}: {SKIP[name]}")
    try:
        module = importlib.import_module(name)
    except ImportError as err:  # ModuleNotFoundError included
        missing = (getattr(err, "name", None) or "").split(".")[0]
        if missing in OPTIONAL:
            pytest.skip(f"{name}: optional dependency {missing!r} is not installed")
        raise
    out = io.StringIO()
    finder = doctest.DocTestFinder(exclude_empty=True)
    runner = doctest.DocTestRunner(
        optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE, verbose=False
    )
    tests = finder.find(module, name, globs={**vars(module)})
    tests = [t for t in tests if t.examples]
    if not tests:
        pytest.skip(f"{name}: no docstring examples")
    for t in tests:
        runner.run(t, out=out.write)
    result = runner.summarize(verbose=False)
    assert result.failed == 0, (
        f"{result.failed} of {result.attempted} examples failed in {name}:\n{out.getvalue()}"
    )
