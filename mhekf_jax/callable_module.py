"""Modules that can be called as their main function.

`mhekf_jax.sweep`, `mhekf_jax.smooth` and `mhekf_jax.fit` are both a module and the function the
issues name (``mhekf_jax.sweep(dets, gt, grid, ...)``). Importing a submodule sets the package
attribute to the module, which would shadow a function of the same name, so instead the module
itself is made callable.
"""

from __future__ import annotations

import sys
import types


def make_module_callable(module_name: str, function_name: str) -> None:
    """Calling module ``module_name`` calls its function ``function_name``."""
    module = sys.modules[module_name]

    class _CallableModule(types.ModuleType):
        __doc__ = module.__doc__

        def __call__(self, *args, **kwargs):
            return getattr(self, function_name)(*args, **kwargs)

    module.__class__ = _CallableModule
