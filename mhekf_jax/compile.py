"""`jit`: ``jax.jit`` with the XLA options the filter's computations run fastest under.

XLA's CPU backend has two code generators for elementwise fusions; since 2025 the default is
the MLIR "fusion emitters". On the filter's step (many small fusions over [H, M] and [H, 4]
arrays) the older elemental emitter is faster at every capacity measured here, by 20-35% from
capacity 64 up (``benchmarks/bench_filter.py`` records the ablation), and compiles in half the
time. The option only concerns the CPU; other backends ignore it.

The options are per computation (``jax.jit(..., compiler_options=...)``), so nothing global
changes for the rest of a user's program. ``MHEKF_XLA_DEFAULTS=1`` turns them off. A jaxlib
that no longer knows an option is detected once, by compiling a tiny function, and then gets
none.
"""

from __future__ import annotations

import functools
import os

import jax
import jax.numpy as jnp

CPU_OPTIONS = {"xla_cpu_use_fusion_emitters": False}


@functools.cache
def compiler_options() -> tuple[tuple[str, object], ...]:
    """The options in use, as sorted (name, value) pairs (empty when off or unknown)."""
    if os.environ.get("MHEKF_XLA_DEFAULTS", "").strip() not in ("", "0"):
        return ()
    try:
        jax.jit(jnp.sin, compiler_options=CPU_OPTIONS).lower(1.0).compile()
    except Exception:  # an option this jaxlib does not have: run with XLA's defaults
        return ()
    return tuple(sorted(CPU_OPTIONS.items()))


class _Jitted:
    """``jax.jit`` twice: with the options at top level, without them inside a transformation.

    JAX accepts ``compiler_options`` only on a top-level jit: under ``grad``, ``vmap`` or an
    outer ``jit`` the call is part of a bigger computation, compiled with that one's options.
    Both are made on first use, so that importing the package starts no backend.
    """

    def __init__(self, fun, kwargs):
        self._fun, self._kwargs = fun, kwargs
        self._plain = self._tuned = None
        functools.update_wrapper(self, fun)

    def _get(self, tuned: bool):
        if self._plain is None:
            self._plain = jax.jit(self._fun, **self._kwargs)
            options = compiler_options()
            self._tuned = (
                jax.jit(self._fun, compiler_options=dict(options), **self._kwargs)
                if options else self._plain
            )
        return self._tuned if tuned else self._plain

    def __call__(self, *args, **kwargs):
        # Asking JAX is cheaper than walking the arguments for tracers on every call (that
        # walk took ~50 µs): a nested call is refused at once, and then runs without options.
        try:
            return self._get(True)(*args, **kwargs)
        except ValueError as e:
            if "compiler_options" not in str(e):
                raise
            return self._get(False)(*args, **kwargs)

    def __getattr__(self, name):  # lower, trace, eval_shape, _cache_size, ...
        return getattr(self._get(True), name)


def jit(fun=None, **kwargs):
    """``jax.jit(fun, **kwargs)`` with `compiler_options`; usable as a decorator factory.

    The ``jax.jit`` object is created on the first call (or attribute access, e.g. ``.lower``).
    """
    if fun is None:
        return functools.partial(jit, **kwargs)
    return _Jitted(fun, kwargs)
