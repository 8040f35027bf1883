"""Params is an array-only pytree with defaults, replace, stacking and grids."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mhekf_jax as mk


def test_params_leaves_are_all_float_arrays():
    p = mk.Params.default((640, 480))
    leaves = jax.tree.leaves(p)
    assert len(leaves) == len(mk.Params._fields) == 29
    assert all(isinstance(x, jax.Array) and jnp.issubdtype(x.dtype, jnp.floating) for x in leaves)


def test_spec_default_clutter_density_is_uniform_box_over_image():
    p = mk.Params.spec_default((640, 480))
    np.testing.assert_allclose(float(p.clutter_density), 1 / (640 * 480) ** 2, rtol=1e-6)
    assert float(p.score_threshold) == pytest.approx(0.3)
    assert np.isinf(float(p.gate)) and np.isinf(float(p.max_misses))


def test_spec_default_scales_with_image_diagonal():
    a, b = mk.Params.spec_default((640, 480)), mk.Params.spec_default((1280, 960))
    assert float(b.meas_std_pos) == pytest.approx(2 * float(a.meas_std_pos))


def test_calibrated_default_is_scale_free():
    # box-relative noise and clutter: the same numbers at every image size
    a, b = mk.Params.default((640, 480)), mk.Params.default((1920, 1080))
    for f in ("meas_rel_pos", "accel_rel_pos", "clutter_rel", "meas_std_pos", "detect_prob"):
        assert float(a.__getattribute__(f)) == float(b.__getattribute__(f)), f


def test_replace_casts_and_rejects_unknown_fields():
    p = mk.Params.default().replace(gate=9)
    assert p.gate.dtype == p.dt.dtype and float(p.gate) == 9.0
    with pytest.raises(ValueError, match="unknown Params field"):
        p.replace(gates=9)


def test_default_uses_x64_dtype_when_enabled(x64):
    assert mk.Params.default().dt.dtype == jnp.float64


def test_stack_and_grid_give_leading_axis():
    p = mk.Params.default()
    assert p.stack(3).meas_std_pos.shape == (3,)
    g, settings = mk.grid_params(p, {"meas_std_pos": [1, 2, 3], "max_hypotheses": [4, 8]})
    assert g.max_hypotheses.shape == (6,) and len(settings) == 6
    assert settings[-1] == {"meas_std_pos": 3, "max_hypotheses": 8}
    np.testing.assert_allclose(np.asarray(g.dt), 1 / 30)


def test_grid_rejects_unknown_field():
    with pytest.raises(ValueError, match="unknown Params field"):
        mk.grid_params(mk.Params.default(), {"speed": [1]})


@pytest.mark.parametrize("bad", [dict(capacity=0), dict(assoc="jpda"), dict(model="linear")])
def test_bad_static_config_is_rejected(bad):
    kw = dict(capacity=4, assoc="pda", model=None) | bad
    with pytest.raises(ValueError):
        mk.make_config(**kw)


def test_track_rejects_bad_init_box_and_types():
    dets, _ = mk.synthetic.make_scenario("easy", 0, num_frames=5)
    with pytest.raises(ValueError, match="init_box"):
        mk.track(dets, init_box=[1, 2, 3])
    with pytest.raises(ValueError, match="init_box"):
        mk.track(dets, init_box=[1, 2, np.nan, 4])
    with pytest.raises(TypeError, match="Detections"):
        mk.track(dets.boxes)
    with pytest.raises(TypeError, match="Params"):
        mk.track(dets, {"dt": 1.0})
