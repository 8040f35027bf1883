"""The package's layers (docs/DESIGN.md, "Layers"): which subpackage may import which.

Every ``import`` of every module, at top level or inside a function, is read from its source
and checked against the table, so a new import that breaks the layering fails here.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "mhekf_jax"

# layer -> the layers (first component under mhekf_jax) it may import, besides itself
ALLOWED = {
    "core": {"native", "settings"},
    "native": set(),
    "settings": set(),
    "progress": set(),
    "io": {"core", "native", "settings"},
    "data": {"core", "native", "settings"},
    "reference": {"core", "native", "settings"},
    "analysis": {"core", "io", "data", "eval", "native", "settings", "progress"},
    "eval": {"core", "io", "data", "analysis", "native", "settings", "progress"},
    "detect": {"core", "io", "native", "settings", "progress"},
    "viz": {"core", "io", "data", "eval", "analysis", "native", "settings", "progress"},
    "cli": {
        "core",
        "io",
        "data",
        "eval",
        "analysis",
        "viz",
        "detect",
        "reference",
        "native",
        "settings",
        "progress",
        "__init__",
    },
    "__init__": {
        "core",
        "io",
        "data",
        "eval",
        "analysis",
        "viz",
        "detect",
        "reference",
        "native",
        "settings",
        "progress",
        "cli",
    },
    "__main__": {"cli"},
}


def _layer(path: Path) -> str:
    rel = path.relative_to(PACKAGE)
    return rel.parts[0].removesuffix(".py")


def _imported_layers(path: Path):
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in ast.walk(tree):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if node.module == "mhekf_jax":
                names = [f"mhekf_jax.{a.name}" for a in node.names]
            else:
                names = [node.module]
        for name in names:
            parts = name.split(".")
            if parts[0] == "mhekf_jax":
                sub = parts[1] if len(parts) > 1 else "__init__"
                yield node.lineno, "__init__" if sub == "__version__" else sub


MODULES = sorted(p for p in PACKAGE.rglob("*.py"))


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(PACKAGE)))
def test_module_imports_only_what_its_layer_may(path):
    layer = _layer(path)
    assert layer in ALLOWED, f"{path}: layer {layer!r} is not in the table"
    bad = [
        (line, dep)
        for line, dep in _imported_layers(path)
        if dep != layer and dep not in ALLOWED[layer]
    ]
    assert not bad, f"{path.relative_to(PACKAGE)} ({layer}) imports {bad} (line, layer)"


def test_the_core_reads_no_environment_and_touches_no_process_settings():
    for path in (PACKAGE / "core").rglob("*.py"):
        text = path.read_text()
        for forbidden in ("os.environ", "XLA_FLAGS", "PJRT_NPROC", "jax._src", "as_text("):
            assert forbidden not in text, f"{path.name} mentions {forbidden}"


def test_no_private_jax_anywhere_in_the_library():
    for path in MODULES:
        assert "jax._src" not in path.read_text(), path
