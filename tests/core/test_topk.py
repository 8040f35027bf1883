"""`mhekf_jax.core.topk.top_k`, both backends, against `lax.top_k`, bit for bit."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import random_dets

import mhekf_jax as mk
from mhekf_jax import native
from mhekf_jax.core import topk as selection

BACKENDS = [
    "xla",
    pytest.param(
        "native",
        marks=pytest.mark.skipif(
            not native.available(), reason="the native top-k extension is not installed"
        ),
    ),
]


def awkward(rng, shape, dtype, nan=False):
    """Random values with many exact ties, ±0, ±inf and (optionally) NaN of both signs."""
    x = rng.normal(size=shape).astype(dtype)
    u = rng.uniform(size=shape)
    x[u < 0.25] = -np.inf
    x[(u >= 0.25) & (u < 0.35)] = 1.5
    x[(u >= 0.35) & (u < 0.40)] = 0.0
    x[(u >= 0.40) & (u < 0.45)] = -0.0
    x[(u >= 0.45) & (u < 0.47)] = np.inf
    if nan:
        x[(u >= 0.47) & (u < 0.49)] = np.nan
        x[(u >= 0.49) & (u < 0.50)] = -np.nan
    return x


# one jitted function each (k and the backend static): the trials of a shape share a program
_LAX_TOP_K = jax.jit(jax.lax.top_k, static_argnums=1)
_TOP_K = jax.jit(selection.top_k, static_argnums=(1, 2))


def assert_same(x, k, backend="xla"):
    want_v, want_i = _LAX_TOP_K(x, k)
    got_v, got_i = _TOP_K(x, k, backend)
    np.testing.assert_array_equal(np.asarray(got_i), np.asarray(want_i))
    itype = np.int32 if x.dtype == np.float32 else np.int64
    np.testing.assert_array_equal(np.asarray(got_v).view(itype), np.asarray(want_v).view(itype))


@pytest.mark.parametrize(
    "n,k",
    [(1, 1), (2, 1), (5, 5), (17, 3), (272, 16), (300, 200), (1104, 64), (4368, 256), (5000, 1)],
)
@pytest.mark.parametrize("backend", BACKENDS)
def test_equals_lax_top_k_float32(n, k, backend):
    rng = np.random.default_rng(n * 7 + k)
    for trial in range(6):
        assert_same(awkward(rng, (3, n), np.float32, nan=trial % 2 == 1), k, backend)


@pytest.mark.parametrize("n,k", [(3, 2), (272, 16), (1104, 64)])
@pytest.mark.parametrize("backend", BACKENDS)
def test_equals_lax_top_k_float64(x64, n, k, backend):
    rng = np.random.default_rng(n)
    for trial in range(4):
        assert_same(awkward(rng, (2, n), np.float64, nan=trial % 2 == 1), k, backend)


@pytest.mark.parametrize("backend", BACKENDS)
def test_pivot_too_high_falls_back_to_the_whole_row(backend):
    """The sampled positions hold the largest values, so a sample's pivot leaves < k keys."""
    n, k = 4096, 1000
    x = np.linspace(-1.0, 0.0, n).astype(np.float32)
    x[(np.arange(128) * n) >> 7] = np.linspace(10, 20, 128)
    assert_same(x, k, backend)


@pytest.mark.parametrize("backend", BACKENDS)
def test_row_of_all_equal_values_keeps_index_order(backend):
    x = np.full((1, 3000), -2.0, np.float32)
    assert_same(x, 64, backend)
    _, idx = selection.top_k(x, 64, backend)
    assert np.asarray(idx)[0].tolist() == list(range(64))


@pytest.mark.parametrize("backend", BACKENDS)
def test_vmap_and_many_rows_in_parallel(backend):
    """64 rows of 1,104, as one vmapped call and as a vmap of a vmap."""
    rng = np.random.default_rng(3)
    x = awkward(rng, (64, 1104), np.float32)
    want = jax.lax.top_k(x, 64)
    got = jax.jit(jax.vmap(lambda v: selection.top_k(v, 64, backend)))(x)
    np.testing.assert_array_equal(np.asarray(got[1]), np.asarray(want[1]))
    twice = jax.vmap(jax.vmap(lambda v: selection.top_k(v, 64, backend)))
    got2 = jax.jit(twice)(x.reshape(8, 8, -1))
    np.testing.assert_array_equal(np.asarray(got2[1]).reshape(64, 64), np.asarray(want[1]))


@pytest.mark.parametrize("backend", BACKENDS)
def test_gradient_flows_through_the_values(backend):
    rng = np.random.default_rng(4)
    x = jnp.asarray(rng.normal(size=50).astype(np.float32))
    w = jnp.arange(5.0)
    g_got = jax.grad(lambda v: jnp.sum(w * selection.top_k(v, 5, backend)[0]))(x)
    g_want = jax.grad(lambda v: jnp.sum(w * jax.lax.top_k(v, 5)[0]))(x)
    np.testing.assert_array_equal(np.asarray(g_got), np.asarray(g_want))
    assert float(jnp.sum(g_got)) == pytest.approx(10.0)


def test_bad_k_is_a_clear_error():
    with pytest.raises(ValueError, match="1 <= k <= 3"):
        selection.top_k(jnp.zeros(3), 4)


def test_unknown_backend_is_a_clear_error():
    with pytest.raises(ValueError, match="backend must be one of"):
        selection.top_k(jnp.zeros(3), 2, "fastest")


@pytest.mark.parametrize("backend", BACKENDS)
def test_filter_with_either_backend_equals_the_xla_backend(backend):
    dets, _ = random_dets(5, num_frames=25, num_det=6)
    p = mk.Params.default(dets.image_size)
    want = mk.track(dets, p, capacity=16, topk="xla")
    got = mk.track(dets, p, capacity=16, topk=backend)
    for name, a, b in zip(got._fields, got, want, strict=True):
        if a is None and b is None:
            continue
        a, b = np.asarray(a), np.asarray(b)
        if np.issubdtype(a.dtype, np.floating):  # two programs: the same selection, and the
            # arithmetic around it equal up to XLA's rounding of each program
            np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-5, equal_nan=True, err_msg=name)
        else:
            np.testing.assert_array_equal(a, b, err_msg=name)


def test_backend_is_static_config_and_resolved(monkeypatch):
    """``topk`` is part of FilterConfig (the jit cache key); "auto" resolves to a concrete one."""
    from mhekf_jax import settings

    monkeypatch.setattr(settings, "TOPK", "auto")  # whatever MHEKF_TOPK this process has
    cfg = mk.make_config(8)
    assert cfg.topk in ("native", "xla")
    assert cfg.topk == ("native" if native.available() else "xla")
    assert mk.make_config(8, topk="xla") != mk.make_config(8, topk="auto") or not (
        native.available()
    )
    if not native.available():
        with pytest.raises(ValueError, match="topk='native' but"):
            mk.make_config(8, topk="native")
    with pytest.raises(ValueError, match="topk must be one of"):
        mk.make_config(8, topk="fastest")
