"""The optional native top-k kernel: a compiled extension built by ``pip install``, if it can be.

`mhekf_jax.core.topk` selects with ``lax.top_k`` everywhere; on the CPU this kernel gives the
same indices (bit-identical, tested) faster. It is a Python extension module,
``mhekf_jax.native._topk``, compiled when the package is installed (``setup.py``); a machine
without a C++ compiler installs without it, and then `available` is False and ``lax.top_k`` is
used. Nothing is compiled at import or on first call: this module only imports the extension
and registers its two XLA FFI targets. The extension records the jaxlib whose FFI headers it was
built against and is used only with that jaxlib (after a jax upgrade, reinstall mhekf-jax;
`topk_backend` says so).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

__all__ = ["available", "unavailable_reason", "topk_backend", "topk_indices"]

_TARGETS = {jnp.dtype(jnp.float32): "mhekf_topk_f32", jnp.dtype(jnp.float64): "mhekf_topk_f64"}


def _jaxlib_version() -> str:
    import jaxlib

    return getattr(jaxlib, "__version__", "") or getattr(jaxlib.version, "__version__", "")


@functools.cache
def _load() -> tuple[bool, str]:
    try:
        from mhekf_jax.native import _topk
    except ImportError as e:
        return False, f"the compiled extension is not installed ({e})"
    running = _jaxlib_version()
    built = getattr(_topk, "JAXLIB_VERSION", "")
    if built != running:
        return False, (
            f"the extension was built against jaxlib {built or '?'} but jaxlib "
            f"{running} is installed; reinstall mhekf-jax to rebuild it"
        )
    capsules = {"mhekf_topk_f32": _topk.topk_f32(), "mhekf_topk_f64": _topk.topk_f64()}
    for name, capsule in capsules.items():
        jax.ffi.register_ffi_target(name, capsule, platform="cpu")
    return True, ""


def available() -> bool:
    """Whether the compiled top-k extension is installed (its FFI targets are then registered)."""
    return _load()[0]


def unavailable_reason() -> str:
    """Why `available` is False ('' when it is True)."""
    return _load()[1]


def topk_backend() -> str:
    """One line for ``mhekf --version``: which top-k the CPU uses by default.

    Example:
        >>> topk_backend().startswith("top-k: ")
        True
    """
    if available():
        return "top-k: native CPU kernel (mhekf_jax.native._topk)"
    return f"top-k: lax.top_k ({unavailable_reason()})"


def topk_indices(x, k: int):
    """Indices [..., k] of the k largest entries of float32/float64 ``x`` along its last axis.

    Exactly `jax.lax.top_k`'s indices (descending, lower index first among ties, the same
    total order of floats). CPU only; the caller (`mhekf_jax.core.topk`) routes other
    platforms to ``lax.top_k``. Rows of a batch (``vmap``) are spread over XLA's CPU threads.
    """
    if not available():
        raise RuntimeError(f"mhekf_jax native top-k: {unavailable_reason()}")
    if x.ndim == 0 or not 0 <= k <= x.shape[-1]:  # as lax.top_k: at trace time, not in the kernel
        raise ValueError(f"top_k needs 0 <= k <= x.shape[-1]; got k={k} with shape={x.shape}")
    out = jax.ShapeDtypeStruct(x.shape[:-1] + (k,), jnp.int32)
    call = jax.ffi.ffi_call(_TARGETS[jnp.dtype(x.dtype)], out, vmap_method="broadcast_all")
    return call(jax.lax.stop_gradient(x))
