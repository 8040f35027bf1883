"""A griffe extension for the API reference: two reStructuredText habits, read as meant.

The package's Google-style docstrings are written as Napoleon (Sphinx) reads them, and two
of their habits mean something else to griffe and Markdown:

- Doctests are headed ``Example:`` (singular), which Google's style guide and Napoleon read as
  the examples section but griffe as an admonition of free text, so the ``>>>`` lines would be
  rendered as prose. The heading becomes ``Examples:``, so each doctest is rendered as a Python
  code block with its output.
- A line that is only ``::`` introduces a literal block in reStructuredText; in Markdown the
  indented block after it is a code block already, and the ``::`` would be printed. It is
  dropped.

Only the text griffe parses changes; the source is not touched.
"""

from __future__ import annotations

import re

import griffe

_EXAMPLE_HEADING = re.compile(r"^(\s*)Example:[ \t]*$", re.MULTILINE)
_LITERAL_MARKER = re.compile(r"^[ \t]*::[ \t]*$", re.MULTILINE)


class ExampleSections(griffe.Extension):
    """Rewrite ``Example:`` headings to ``Examples:`` and drop lone ``::`` lines."""

    def on_instance(self, *, obj: griffe.Object, **kwargs) -> None:
        """Rewrite ``obj``'s docstring, if it has one, before griffe parses it."""
        if obj.docstring is not None:
            text = _EXAMPLE_HEADING.sub(r"\1Examples:", obj.docstring.value)
            obj.docstring.value = _LITERAL_MARKER.sub("", text)
