"""`top_k`: the k largest entries, exactly as `jax.lax.top_k`, by one of two static backends.

The pruning of SPEC §3 step 5 is one top-k over all children of a frame. Two backends give the
same result bit for bit (descending; among equal values the lower index first; the same total
order of floats); which one runs is static configuration (`FilterConfig.topk`), part of the
jit cache key:

- ``"xla"``: ``lax.top_k``, on every platform;
- ``"native"``: on the CPU the compiled kernel of `mhekf_jax.native` (an optional extension
  built at install time); other platforms still get ``lax.top_k``
  (``lax.platform_dependent``). Its gain is measured in ``benchmarks/bench_topk.py``.

``k = 1`` (capacity 1) is one argmax over the floats' order keys on either backend.
Gradients flow through the gather of the values, never through the indices.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mhekf_jax import native

BACKENDS = ("xla", "native")


def _order_keys(x):
    """Unsigned integers in the order `lax.top_k` gives the floats (the kernel's order too)."""
    itype, utype = (jnp.int32, jnp.uint32) if x.dtype == jnp.float32 else (jnp.int64, jnp.uint64)
    u = jax.lax.bitcast_convert_type(x, utype)
    negative = jax.lax.bitcast_convert_type(x, itype) < 0
    top = jnp.array(1, utype) << (jnp.iinfo(utype).bits - 1)
    return jnp.where(negative, ~u, u | top)


def _argmax_index(x):
    """[..., 1] index of the largest entry in `lax.top_k`'s total order (first among ties)."""
    return jnp.argmax(_order_keys(x), axis=-1, keepdims=True).astype(jnp.int32)


def _native_indices(x, k: int):
    return jax.lax.platform_dependent(
        x,
        cpu=lambda v: native.topk_indices(v, k),
        default=lambda v: jax.lax.top_k(v, k)[1],
    )


def top_k(x, k: int, backend: str = "xla"):
    """``(values, indices)`` of the k largest entries along the last axis, as `lax.top_k`.

    Args:
        x: float array [..., n].
        k: static, 1 <= k <= n.
        backend: ``"xla"`` or ``"native"`` (static; see the module docstring). ``"native"``
            needs `mhekf_jax.native.available`; float16/bfloat16 inputs use ``lax.top_k``.

    Example:
        >>> vals, idx = top_k(jnp.array([1.0, 3.0, 3.0, -jnp.inf]), 2)
        >>> idx.tolist(), vals.tolist()
        ([1, 2], [3.0, 3.0])
    """
    x = jnp.asarray(x)
    if not 1 <= k <= x.shape[-1]:
        raise ValueError(f"top_k needs 1 <= k <= {x.shape[-1]}, got k={k}")
    if backend not in BACKENDS:
        raise ValueError(f"top_k backend must be one of {BACKENDS}, got {backend!r}")
    is_float = jnp.dtype(x.dtype) in (jnp.dtype(jnp.float32), jnp.dtype(jnp.float64))
    if k == 1 and is_float:
        idx = _argmax_index(x)
    elif backend == "native" and is_float:
        idx = _native_indices(x, k)  # the kernel's call stops the gradient itself
    else:
        idx = jax.lax.top_k(x, k)[1]
    return jnp.take_along_axis(x, idx, axis=-1), idx
