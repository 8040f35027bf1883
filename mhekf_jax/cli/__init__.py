"""The ``mhekf`` command: one module per sub-command, `main` the entry point."""

from mhekf_jax.cli.main import main

__all__ = ["main"]
