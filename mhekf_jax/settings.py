"""Defaults that the environment may supply, read once when the package is imported.

This is the only module of the library that reads environment variables. Each value is only a
default: the static argument it feeds (for example `FilterConfig.topk`) overrides it, and is
part of the jit cache key.

- ``MHEKF_TOPK``: default of `FilterConfig.topk`, one of ``auto`` (the native kernel where it
  is installed, else ``lax.top_k``), ``native`` or ``xla``.
- ``MHEKF_TRACEBACK``: the ``mhekf`` command prints full tracebacks (``1``) instead of
  one-line errors.
"""

from __future__ import annotations

import os

TOPK: str = os.environ.get("MHEKF_TOPK", "auto").strip().lower() or "auto"
TRACEBACK: bool = os.environ.get("MHEKF_TRACEBACK", "").strip() not in ("", "0")
