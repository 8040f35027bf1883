"""MkDocs hooks of the documentation site (``hooks:`` in mkdocs.yml).

Two kinds of page are made during the build, never written by hand, so that they cannot drift
from what they show:

- ``cli.md``, the command-line reference: the ``--help`` of ``mhekf`` and of each of its
  sub-commands, printed by the real parser (`mhekf_jax.cli.main.build_parser`), one section
  per sub-command in the order of `mhekf_jax.cli.main.COMMANDS`.
- ``notebooks/``: the committed, executed notebooks of the repository's ``notebooks/`` folder
  (rendered by mkdocs-jupyter, which never executes them here) and that folder's README as
  the section's index page. They stay where they are; the build reads them from there.

And the site needs no network to be read (`on_page_content`, `on_post_page`): every formula is
MathML, written while the site is built (latex2mathml, from the LaTeX that
``pymdownx.arithmatex`` leaves in the pages and the ``$...$`` of the notebooks' text), which
browsers draw without a script; the notebook pages lose the loaders nbconvert puts in for a
MathJax and a Mermaid from a CDN (no notebook has a diagram, and none needs MathJax now).
"""

from __future__ import annotations

import contextlib
import html
import importlib
import io
import os
import re
import sys
from pathlib import Path

from latex2mathml.converter import convert as latex_to_mathml
from mkdocs.plugins import event_priority
from mkdocs.structure.files import File

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = ROOT / "notebooks"
HELP_COLUMNS = "100"  # the width `mhekf --help` wraps to on a wide terminal


def _cli_main():
    """`mhekf_jax.cli.main` of this checkout, the code the API reference documents (griffe
    reads ``paths: [.]``), also when ``mkdocs`` runs where another copy is installed."""
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    return importlib.import_module("mhekf_jax.cli.main")


def command_names() -> list[str]:
    """The sub-commands of ``mhekf``, in the order of its ``--help``."""
    cli_main = _cli_main()
    return [module.__name__.rsplit(".", 1)[-1] for module in cli_main.COMMANDS]


def help_text(argv: list[str]) -> str:
    """What ``mhekf ARGV --help`` prints, from a freshly built parser, at a fixed width."""
    cli_main = _cli_main()
    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = HELP_COLUMNS
    out = io.StringIO()
    try:
        with contextlib.redirect_stdout(out), contextlib.suppress(SystemExit):
            cli_main.build_parser().parse_args([*argv, "--help"])
    finally:
        if old is None:
            del os.environ["COLUMNS"]
        else:
            os.environ["COLUMNS"] = old
    text = out.getvalue().rstrip()
    if not text.startswith("usage:"):
        raise RuntimeError(f"`mhekf {' '.join(argv)} --help` printed no usage: {text[:200]!r}")
    return text


def cli_page() -> str:
    """The Markdown of the command-line reference page."""
    names = command_names()
    lines = [
        "# Command-line reference",
        "",
        "The `mhekf` command and its sub-commands, as their `--help` prints them. This page is",
        "generated while the site is built, from the same parsers the command runs",
        "(`mhekf_jax.cli.main.build_parser`), so it always matches the code.",
        "Exit status: 0 done, 1 runtime failure, 2 bad usage or bad input.",
        "",
        "Sub-commands: " + ", ".join(f"[`{n}`](#mhekf-{n})" for n in names) + ".",
        "",
        "## mhekf",
        "",
        "```text",
        help_text([]),
        "```",
    ]
    for name in names:
        lines += ["", f"## mhekf {name}", "", "```text", help_text([name]), "```"]
    return "\n".join(lines) + "\n"


@event_priority(50)  # before mkdocs-jupyter's on_files, which turns .ipynb files into pages
def on_files(files, config):
    """Add the generated CLI page and the notebooks (kept outside ``docs/``) to the site."""
    files.append(File.generated(config, "cli.md", content=cli_page()))
    files.append(
        File.generated(config, "notebooks/index.md", abs_src_path=str(NOTEBOOKS / "README.md"))
    )
    for nb in sorted(NOTEBOOKS.glob("[0-9][0-9]_*.ipynb")):
        # a plain File rooted at the repository (its path there is its path in the site):
        # mkdocs-jupyter's wrapper reads the source through ``src_dir``, which a generated
        # File does not have
        files.append(
            File(
                f"notebooks/{nb.name}",
                src_dir=str(ROOT),
                dest_dir=config.site_dir,
                use_directory_urls=config.use_directory_urls,
            )
        )
    return files


_ARITHMATEX = re.compile(r'<(span|div) class="arithmatex">(.*?)</\1>', re.S)
_DELIMITERS = {"\\(": ("\\)", "inline"), "\\[": ("\\]", "block")}
_NOT_TEXT = re.compile(r"(<(pre|code|script|style)\b.*?</\2>)", re.S)  # parts left as they are
# $...$ as Pandoc reads it: no space inside the dollars, no digit right after the closing one
# ("$5 or $10" stays text); $$...$$ is a display formula
_DISPLAY_DOLLARS = re.compile(r"(?<![\\$])\$\$([^$<>]+?)\$\$")
_DOLLARS = re.compile(r"(?<![\\$\w])\$(?=\S)([^$<>\n]+?)(?<=\S)\$(?![\d$])")
_NOTEBOOK_LOADERS = (
    re.compile(r"<!-- Load mathjax -->.*?<!-- End of mathjax configuration -->", re.S),
    re.compile(r'<script type="module">(?:(?!</script>).)*?mermaid.*?</script>', re.S),
)


def mathml(latex: str, display: str, where: str) -> str:
    """MathML of one formula; a formula latex2mathml cannot read fails the build, naming it."""
    try:
        return latex_to_mathml(latex.strip(), display=display)
    except Exception as e:  # any parse failure: stop the build with the formula and the page
        raise RuntimeError(f"{where}: formula {latex.strip()[:80]!r}: {e}") from e


def arithmatex_to_mathml(text: str, where: str) -> str:
    """Replace pymdownx.arithmatex's ``\\(...\\)`` spans and ``\\[...\\]`` blocks by MathML."""

    def one(match):
        tag, body = match.group(1), html.unescape(match.group(2)).strip()
        close, display = _DELIMITERS.get(body[:2], (None, None))
        if close is None or not body.endswith(close):
            raise RuntimeError(f"{where}: unexpected arithmatex content {body[:80]!r}")
        return f'<{tag} class="arithmatex">{mathml(body[2:-2], display, where)}</{tag}>'

    return _ARITHMATEX.sub(one, text)


def dollars_to_mathml(text: str, where: str) -> str:
    """Replace the ``$$...$$`` and ``$...$`` formulas of a notebook's text (not code, outputs
    or scripts)."""
    parts = _NOT_TEXT.split(text)
    out = []
    i = 0
    while i < len(parts):
        text = _DISPLAY_DOLLARS.sub(
            lambda m: mathml(html.unescape(m.group(1)), "block", where), parts[i]
        )
        out.append(_DOLLARS.sub(lambda m: mathml(html.unescape(m.group(1)), "inline", where), text))
        if i + 1 < len(parts):
            out.append(parts[i + 1])  # the whole <pre>/<code>/<script>/<style> element
        i += 3  # split yields text, element, its tag name
    return "".join(out)


def notebook_title(path: Path) -> str | None:
    """The notebook's first ``# `` heading as plain text, inline code kept as its text
    (mkdocs-jupyter's own title drops it: "Parameter sweeps with : ...")."""
    import json

    for cell in json.loads(path.read_text(encoding="utf-8"))["cells"]:
        if cell["cell_type"] != "markdown":
            continue
        for line in "".join(cell["source"]).splitlines():
            if line.startswith("# "):
                return re.sub(r"`([^`]*)`", r"\1", line[2:]).strip()
    return None


def on_page_content(html_text, page, config, files):
    """Every formula of the page as MathML (the module docstring says why); a notebook's
    title (the navigation's and the window's) from its first heading."""
    where = page.file.src_uri
    html_text = arithmatex_to_mathml(html_text, where)
    if where.endswith(".ipynb"):
        html_text = dollars_to_mathml(html_text, where)
        page.title = notebook_title(Path(page.file.abs_src_path)) or page.title
    return html_text


def on_post_page(output, page, config):
    """Drop nbconvert's CDN loaders (MathJax, Mermaid) from a notebook page."""
    if page.file.src_uri.endswith(".ipynb"):
        for loader in _NOTEBOOK_LOADERS:
            output = loader.sub("", output)
    return output
