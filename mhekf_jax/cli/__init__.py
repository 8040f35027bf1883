"""The ``mhekf`` command: one module per sub-command, `main` the entry point.

`mhekf_jax.cli.main` builds the parser from the sub-command modules (``demo``, ``detect``,
``track``, ``render``, ``eval``, ``sweep``); `mhekf_jax.cli.common` holds what they share and
`mhekf_jax.cli.process` the process-wide settings the command makes before JAX starts.
"""

from mhekf_jax.cli.main import main

__all__ = ["main"]
