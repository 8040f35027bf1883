"""The smoother along a hypothesis with motion regimes, and ``Track.regime`` (issue 22).

docs/DESIGN.md, "Motion regimes": a slot in regime r was predicted into its frame with
m_r² Q, so the smoother's forward pass along the traced hypothesis uses the same noise; with
it, ``lag=0`` is the filter's MAP track again.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import IMAGE, random_dets

import mhekf_jax as mk
from mhekf_jax import reference
from mhekf_jax.analysis.smooth import backtrace, smooth
from mhekf_jax.core.filter import DEFAULT_REGIMES


@pytest.fixture(scope="module")
def switching():
    """The default regimes switching often (1/s) on a clutter scene, tracked in float64."""
    import jax

    with jax.enable_x64(True):
        dets, gt = mk.synthetic.make_scenario("clutter", seed=0, num_frames=40)
        p = mk.Params.default(dets.image_size).replace(regime_switch=1.0)
        out = mk.track(dets, p, capacity=16, init_box=gt[0])
    return dets, gt, p, out


def test_lag_zero_is_the_filters_map_track_with_regimes(x64, switching):
    dets, gt, p, out = switching
    tracking = np.asarray(out.tracking)
    assert tracking.any()
    lag0 = smooth(out, dets, p, init_box=gt[0], lag=0)
    map_box = np.asarray(out.map_box)
    np.testing.assert_allclose(np.asarray(lag0.box)[tracking], map_box[tracking], rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(lag0.tracking), tracking)
    # the MAP slot spends frames outside the nominal regime, so the regimes matter here
    reg = np.asarray(out.regime)
    nominal = DEFAULT_REGIMES.index(1.0)
    assert (reg[tracking, 0] != nominal).any()
    np.testing.assert_array_equal(np.asarray(lag0.regime), np.where(tracking, reg[:, 0], -1))
    # all-nominal (the smoother before regimes) is not the filter's recursion
    nominal_only = smooth(out._replace(regime=None), dets, p, init_box=gt[0], lag=0)
    assert nominal_only.regime is None
    rel = np.abs(np.asarray(nominal_only.box) - map_box)[tracking] / np.abs(map_box[tracking])
    assert rel.max() > 1e-3


def test_full_smoother_traces_regimes_and_long_lag_matches(x64, switching):
    dets, gt, p, out = switching
    full = smooth(out, dets, p, init_box=gt[0])
    bt = backtrace(out.parent, out.det_index, out.tracking, out.regime)
    slot, reg = np.asarray(bt.slot), np.asarray(out.regime)
    t = np.flatnonzero(slot >= 0)
    np.testing.assert_array_equal(np.asarray(bt.regime)[t], reg[t, slot[t]])
    np.testing.assert_array_equal(np.asarray(full.regime), np.asarray(bt.regime))
    assert np.all(np.asarray(bt.regime)[slot < 0] == -1)
    long = smooth(out, dets, p, init_box=gt[0], lag=dets.num_frames)
    for name in ("box", "cov", "filtered_box", "slot", "regime"):
        np.testing.assert_allclose(
            np.asarray(getattr(long, name)),
            np.asarray(getattr(full, name)),
            rtol=1e-9,
            atol=1e-8,
            equal_nan=True,
            err_msg=name,
        )
    # the backward pass uses the same scaled noise: without it the smoothed boxes move
    nominal_only = smooth(out._replace(regime=None), dets, p, init_box=gt[0])
    assert not np.allclose(np.asarray(nominal_only.box), np.asarray(full.box), equal_nan=True)


def test_smooth_checks_the_number_of_regimes(switching):
    dets, gt, p, out = switching
    with pytest.raises(ValueError, match="motion regimes"):
        smooth(out, dets, p, init_box=gt[0], regimes=(1.0, 2.0))


def test_regime_is_consistent_with_regime_prob(switching):
    _, _, _, out = switching
    reg, w = np.asarray(out.regime), np.asarray(out.weights)
    prob = np.asarray(out.regime_prob)
    assert reg.shape == w.shape and reg.dtype == np.int32
    alive = np.arange(reg.shape[1])[None] < np.asarray(out.n_active)[:, None]
    np.testing.assert_array_equal(reg < 0, ~alive)
    assert reg.max() < len(DEFAULT_REGIMES)
    per_regime = np.stack([np.where(reg == r, w, 0.0).sum(1) for r in range(prob.shape[1])], 1)
    np.testing.assert_allclose(per_regime, prob, rtol=1e-12, atol=1e-12)


def test_one_regime_has_no_regime_output():
    dets, _ = random_dets(0, num_frames=8, num_det=3)
    p = mk.Params.spec_default(IMAGE)
    out = mk.track(dets, p, capacity=4, regimes=(1.0,))
    assert out.regime is None and out.regime_prob is None
    assert reference.track(dets, p, capacity=4, regimes=(1.0,)).regime is None
    res = smooth(out, dets, p, regimes=(1.0,))
    assert res.regime is None


@pytest.mark.parametrize("seed", [0, 2])
def test_regime_matches_reference(x64, seed):
    dets, gt = random_dets(40 + seed, num_frames=16, num_det=4)
    p = mk.Params.spec_default(IMAGE).replace(regime_switch=0.4, prune_threshold=0.02)
    kw = dict(capacity=64, init_box=gt[0])
    got = mk.track(dets, p, **kw)
    want = reference.track(dets, p, **kw)
    assert (np.asarray(got.n_active) < kw["capacity"]).all()  # the capacity never cut a tie
    reg, want_reg = np.asarray(got.regime), np.asarray(want.regime)
    assert reg.shape == want_reg.shape
    assert len(np.unique(reg[reg >= 0])) > 1  # more than one regime lived
    # tied weights may permute slots: per frame, the multisets of (regime, det_index)
    det, want_det = np.asarray(got.det_index), np.asarray(want.det_index)
    for t in range(dets.num_frames):
        a = sorted(zip(reg[t].tolist(), det[t].tolist(), strict=True))
        b = sorted(zip(want_reg[t].tolist(), want_det[t].tolist(), strict=True))
        assert a == b, t
