"""MkDocs hooks of the documentation site (``hooks:`` in mkdocs.yml).

Two kinds of page are made during the build, never written by hand, so that they cannot drift
from what they show:

- ``cli.md``, the command-line reference: the ``--help`` of ``mhekf`` and of each of its
  sub-commands, printed by the real parser (`mhekf_jax.cli.main.build_parser`), one section
  per sub-command in the order of `mhekf_jax.cli.main.COMMANDS`.
- ``notebooks/``: the committed, executed notebooks of the repository's ``notebooks/`` folder
  (rendered by mkdocs-jupyter, which never executes them here) and that folder's README as
  the section's index page. They stay where they are; the build reads them from there.
"""

from __future__ import annotations

import contextlib
import importlib
import io
import os
import sys
from pathlib import Path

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
