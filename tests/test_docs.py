"""The documentation site (mkdocs.yml, docs/) and the docstrings it is generated from.

- Every public name has a docstring of its own: the names of ``mhekf_jax.__all__``, of each
  public module among them and of the subpackages the README's table lists, their classes'
  public methods, and their constants (an attribute docstring in the source). Fast, no tools.
- ``mkdocs build --strict`` (warnings are errors) builds the site offline into a temporary
  folder, and the site holds what it promises: every public name in the API reference, every
  sub-command's ``--help`` as the parser prints it, the README's set-up and quickstart, the
  notebooks with their committed outputs, the anchor the README links to; and it reads offline:
  no page fetches anything from another host, every formula is MathML.

The build needs the ``docs`` extra; without it the build tests skip, except on CI (CI=true),
where that is a failure.
"""

from __future__ import annotations

import ast
import contextlib
import fcntl
import html
import importlib
import importlib.util
import inspect
import io
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

import mhekf_jax

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "mhekf_jax"

# Public modules beyond those in mhekf_jax.__all__ (the README's "What is in the box" table).
SUBMODULES = (
    "mhekf_jax.eval.mot",
    "mhekf_jax.analysis.objects",
    "mhekf_jax.analysis.smooth",
    "mhekf_jax.analysis.fit",
    "mhekf_jax.analysis.sweep",
    "mhekf_jax.cli.main",
)
DOC_TOOLS = (
    "mkdocs",
    "material",
    "mkdocstrings",
    "mkdocstrings_handlers.python",
    "mkdocs_jupyter",
    "pymdownx",
    "latex2mathml",
)
ON_CI = os.environ.get("CI", "").lower() in ("1", "true", "yes")


def public_modules() -> dict[str, object]:
    """Dotted public path -> module: mhekf_jax, its public modules, `SUBMODULES`."""
    mods = {"mhekf_jax": mhekf_jax}
    for name in mhekf_jax.__all__:
        value = getattr(mhekf_jax, name)
        if inspect.ismodule(value):
            mods[f"mhekf_jax.{name}"] = value
    for path in SUBMODULES:
        mods[path] = importlib.import_module(path)
    return mods


def public_names(module) -> list[str]:
    """The module's ``__all__``, else the functions and classes it defines, not private."""
    if hasattr(module, "__all__"):
        return list(module.__all__)
    return [
        n
        for n, v in vars(module).items()
        if not n.startswith("_")
        and (inspect.isfunction(v) or inspect.isclass(v))
        and v.__module__ == module.__name__
    ]


def is_constant(value) -> bool:
    return not (inspect.ismodule(value) or inspect.isclass(value) or callable(value))


def own_doc(obj) -> str:
    """The object's docstring, '' when missing or made up by namedtuple/dataclass."""
    doc = (inspect.getdoc(obj) or "").strip()
    if inspect.isclass(obj) and doc.startswith(f"{obj.__name__}("):
        return ""  # the signature a NamedTuple or dataclass writes when there is none
    return doc


def documented_constants() -> dict[str, set[str]]:
    """Module name -> its module-level names assigned and followed by a docstring literal."""
    out: dict[str, set[str]] = {}
    for path in PACKAGE.rglob("*.py"):
        parts = path.relative_to(ROOT).with_suffix("").parts
        module = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        body = ast.parse(path.read_text(encoding="utf-8")).body
        names = out.setdefault(module, set())
        for stmt, nxt in zip(body, body[1:], strict=False):
            doc = isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant)
            if not (doc and isinstance(nxt.value.value, str) and nxt.value.value.strip()):
                continue
            if isinstance(stmt, ast.Assign):
                names.update(t.id for t in stmt.targets if isinstance(t, ast.Name))
            elif isinstance(stmt, ast.AnnAssign) and isinstance(stmt.target, ast.Name):
                names.add(stmt.target.id)
    return out


def test_every_public_name_has_a_docstring():
    constants = documented_constants()
    missing = []
    for path, module in public_modules().items():
        if not (module.__doc__ or "").strip():
            missing.append(path)
        for name in public_names(module):
            value = getattr(module, name)
            if inspect.ismodule(value):
                continue  # a public module itself: checked as one of public_modules()
            if is_constant(value):
                # documented where it is defined: a module holding the same object
                homes = [
                    m
                    for m, names in constants.items()
                    if name in names and getattr(sys.modules.get(m), name, None) is value
                ]
                if not homes:
                    missing.append(f"{path}.{name}")
                continue
            if not own_doc(value):
                missing.append(f"{path}.{name}")
            if inspect.isclass(value):
                for attr, member in vars(value).items():
                    fn = getattr(member, "__func__", member)  # classmethod, staticmethod
                    fn = getattr(fn, "fget", fn)  # property
                    if not attr.startswith("_") and inspect.isfunction(fn):
                        if not (fn.__doc__ or "").strip():
                            missing.append(f"{path}.{name}.{attr}")
    assert not missing, f"public names without a docstring: {', '.join(sorted(set(missing)))}"


def test_api_pages_document_every_public_module():
    text = "\n".join(p.read_text(encoding="utf-8") for p in (ROOT / "docs" / "api").glob("*.md"))
    directives = set(re.findall(r"^::: (\S+)", text, re.M))
    absent = [path for path in public_modules() if path not in directives]
    assert not absent, f"no `::: path` directive in docs/api/ for {absent}"


# -- the built site ------------------------------------------------------------------------------


@pytest.fixture(scope="session")
def site(tmp_path_factory) -> Path:
    """The site, built once per test session (once for all pytest-xdist workers too)."""
    missing = [m for m in DOC_TOOLS if tool_missing(m)]
    if missing:
        why = f"the docs build needs {', '.join(missing)}: pip install -e '.[docs]'"
        if ON_CI:
            pytest.fail(why)
        pytest.skip(why)
    shared = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        shared = shared.parent  # the session's folder, above every worker's own
    out = shared / "docs-site"
    with open(shared / "docs-site.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # the first worker builds, the others wait
        if not (out / "index.html").is_file():
            res = subprocess.run(
                [sys.executable, "-m", "mkdocs", "build", "--strict", "-d", str(out)],
                cwd=ROOT,
                env={**os.environ, "NO_MKDOCS_2_WARNING": "1"},
                capture_output=True,
                text=True,
                timeout=600,
            )
            log = (res.stdout + res.stderr)[-6000:]
            assert res.returncode == 0, f"mkdocs build --strict failed:\n{log}"
    return out


def tool_missing(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is None
    except ModuleNotFoundError:  # its parent package is missing
        return True


def page(site: Path, name: str) -> str:
    return (site / name / "index.html").read_text(encoding="utf-8")


def anchors(text: str) -> set[str]:
    return set(re.findall(r'id="([^"]+)"', text))


def test_api_reference_documents_every_public_name(site):
    ids = set().union(*(anchors(p.read_text()) for p in (site / "api").rglob("*.html")))
    top = {id(getattr(mhekf_jax, n)): f"mhekf_jax.{n}" for n in mhekf_jax.__all__}
    missing = [f"mhekf_jax.{n}" for n in mhekf_jax.__all__ if f"mhekf_jax.{n}" not in ids]
    for path, module in public_modules().items():
        for name in public_names(module):
            value = getattr(module, name)
            # documented under its own path, or under its mhekf_jax.* name
            if f"{path}.{name}" not in ids and top.get(id(value)) not in ids:
                missing.append(f"{path}.{name}")
    assert not missing, f"not in the API reference: {', '.join(missing)}"


def help_of(argv: list[str], monkeypatch) -> str:
    """``mhekf ARGV --help`` from the real parser, at the width the reference uses."""
    cli_main = importlib.import_module("mhekf_jax.cli.main")
    monkeypatch.setenv("COLUMNS", "100")
    out = io.StringIO()
    with contextlib.redirect_stdout(out), pytest.raises(SystemExit):
        cli_main.build_parser().parse_args([*argv, "--help"])
    return out.getvalue().rstrip()


def code_blocks(text: str) -> list[str]:
    blocks = re.findall(r"<pre[^>]*>(.*?)</pre>", text, re.S)
    return [html.unescape(re.sub(r"<[^>]+>", "", b)).strip() for b in blocks]


def test_cli_reference_prints_every_subcommands_help(site, monkeypatch):
    text = page(site, "cli")
    blocks = code_blocks(text)
    commands = importlib.import_module("mhekf_jax.cli.main").COMMANDS
    names = [m.__name__.rsplit(".", 1)[-1] for m in commands]
    assert names == ["demo", "detect", "track", "render", "eval", "sweep"]
    assert help_of([], monkeypatch) in blocks
    for name in names:
        assert f'id="mhekf-{name}"' in text, f"no section for mhekf {name}"
        assert help_of([name], monkeypatch) in blocks, f"mhekf {name} --help differs"


def test_getting_started_includes_the_readme_commands(site):
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    setup = re.search(r"## Set-up on a fresh machine\n\n```bash\n(.*?)```", readme, re.S)
    quick = re.search(r"## Quickstart\n\n```python\n(.*?)```", readme, re.S)
    blocks = code_blocks(page(site, "getting-started"))
    assert setup.group(1).strip() in blocks
    assert quick.group(1).strip() in blocks
    assert any('pip install -e ".[cuda]"' in b for b in blocks)


def test_notebook_pages_show_the_committed_outputs(site):
    notebooks = sorted((ROOT / "notebooks").glob("[0-9][0-9]_*.ipynb"))
    assert notebooks
    for nb_path in notebooks:
        nb = json.loads(nb_path.read_text(encoding="utf-8"))
        pngs = [
            out["data"]["image/png"]
            for cell in nb["cells"]
            for out in cell.get("outputs", [])
            if "image/png" in out.get("data", {})
        ]
        assert pngs, f"{nb_path.name} has no figure output"
        png = "".join(pngs[0]).replace("\n", "")[:200]
        assert png in page(site, f"notebooks/{nb_path.stem}"), f"{nb_path.name}: no output"


def test_pages_the_readme_and_the_nav_promise(site):
    assert 'id="layers"' in page(site, "DESIGN")  # README links docs/DESIGN.md#layers
    assert page(site, "cluster")
    filter_page = page(site, "filter")
    assert 'class="arithmatex"' in filter_page and "SPEC §3" in filter_page
    assert (site / "index.html").is_file()


# What a page fetches by itself (not the links a reader may follow): a script, a stylesheet,
# an image, a frame or a module import from another host.
_FETCHES = re.compile(
    r"<(?:script|link|img|iframe|source|video|audio|embed)\b[^>]*?\b(?:src|href)\s*=\s*"
    r"[\"']?\s*(?:https?:)?//"
    r"|\bimport\s*\(\s*[\"'](?:https?:)?//"
    r"|@import\s+(?:url\()?[\"']?(?:https?:)?//"
    r"|url\(\s*[\"']?(?:https?:)?//",
    re.I,
)


def test_the_built_pages_need_nothing_from_the_network(site):
    pages = sorted(site.rglob("*.html")) + sorted((site / "stylesheets").glob("*.css"))
    assert len(pages) > 20
    fetching = {}
    for path in pages:
        found = _FETCHES.findall(path.read_text(encoding="utf-8"))
        if found:
            fetching[str(path.relative_to(site))] = found[:3]
    assert not fetching, fetching


def test_every_formula_is_mathml_and_the_notebook_titles_keep_their_code(site):
    filter_page = page(site, "filter")
    formulas = re.findall(r'class="arithmatex">(.*?)</(?:span|div)>', filter_page, re.S)
    assert len(formulas) > 50
    raw = [f[:60] for f in formulas if not f.startswith("<math")]
    assert not raw, raw  # each is MathML, none the LaTeX a script would have to typeset
    assert "\\[" not in filter_page and "\\(" not in filter_page
    regimes = page(site, "notebooks/07_motion_regimes")
    assert "<math" in regimes and "$\\sum" not in regimes
    nav = html.unescape((site / "index.html").read_text(encoding="utf-8"))
    assert "03 · Parameter sweeps with vmap: thousands of settings" in nav
