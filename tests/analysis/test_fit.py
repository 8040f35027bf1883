"""Gradient tuning (mhekf_jax.fit): finite gradients, decreasing loss, positive parameters."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mhekf_jax as mk
from mhekf_jax.analysis.fit import adam_init, adam_update, fit, tracking_loss

pytestmark = pytest.mark.usefixtures("fresh_caches")  # it counts compiled programs


@pytest.fixture(scope="module")
def scenario():
    dets, gt = mk.synthetic.make_scenario("clutter", seed=0, num_frames=30)
    start = mk.Params.spec_default(dets.image_size).replace(meas_std_pos=30.0, accel_std_pos=0.3)
    return dets, gt, start


def test_evidence_fit_decreases_loss_with_finite_gradients_and_positive_params(scenario):
    dets, gt, start = scenario
    res = fit(dets, start, steps=8, learning_rate=0.1, capacity=8, init_box=gt[0])
    assert np.isfinite(res.grad_norm).all() and (res.grad_norm > 0).all()
    assert res.loss[-1] < res.loss[0]
    np.testing.assert_allclose(res.log_evidence, -res.loss, rtol=1e-6)
    for k, v in res.history.items():
        assert len(v) == 9 and np.isfinite(v).all() and (v > 0).all(), k
        assert float(getattr(res.params, k)) > 0
    assert res.num_evaluations == 9 and res.filter_runs == 9
    assert res.loss[res.best_step] == res.loss.min()
    assert np.isnan(res.tracking_loss).all()


def test_a_fit_without_switching_runs_the_nominal_regime_alone(scenario, monkeypatch):
    """`live_regimes` in `fit`: a switch of 0 (SPEC) is never fitted (fitted fields start
    positive), so the nominal regime alone runs, and its first loss is the evidence of the
    full three-regime filter (run under a jit, where the switch is traced). A switch above 0
    keeps the three."""
    from mhekf_jax.analysis import fit as fit_module

    seen = []
    real = fit_module._value_and_grad

    def spy(*args, **kwargs):
        seen.append(kwargs["regimes"])
        return real(*args, **kwargs)

    monkeypatch.setattr(fit_module, "_value_and_grad", spy)
    dets, gt, start = scenario
    kw = dict(capacity=4, init_box=gt[0], regimes=(0.5, 1.0, 2.0), context=0)
    res = fit(dets, start, steps=1, **kw)
    assert seen[-1] == (1.0,)
    full = jax.jit(lambda q: mk.track(dets, q, **kw))(start)
    want = -float(jnp.sum(full.frame_log_evidence)) / dets.num_frames
    np.testing.assert_allclose(res.loss[0], want, rtol=1e-5)
    fit(dets, start.replace(regime_switch=0.2), steps=1, **kw)
    assert seen[-1] == (0.5, 1.0, 2.0)


def test_ground_truth_fit_on_two_sequences_decreases_tracking_loss(scenario):
    dets, gt, start = scenario
    other, gt2 = mk.synthetic.make_scenario("occlusion", seed=1, num_frames=24)
    res = fit(
        [dets, other],
        start,
        steps=6,
        learning_rate=0.1,
        capacity=8,
        init_box=[gt[0], gt2[0]],
        gt=[gt, gt2],
        fields=["meas_std_pos", "accel_std_pos", "clutter_density"],
        schedule="cosine",
    )
    assert res.tracking_loss[-1] < res.tracking_loss[0]
    np.testing.assert_allclose(res.loss, res.tracking_loss, rtol=1e-6)  # w_ev = 0 with gt
    assert res.filter_runs == 2 * res.num_evaluations
    assert np.isfinite(res.grad_norm).all()


def test_fit_rejects_bad_fields_and_params(scenario):
    dets, gt, start = scenario
    with pytest.raises(ValueError, match="unknown"):
        fit(dets, start, steps=1, fields=["speed"])
    with pytest.raises(ValueError, match="positive"):
        fit(dets, start, steps=1, fields=["gate"])  # inf: no log
    with pytest.raises(ValueError, match="unbatched"):
        fit(dets, start.stack(2), steps=1)
    with pytest.raises(ValueError, match=r"clutter_density \(and clutter_rel\) cannot be fitted"):
        fit(dets, start, steps=1, fields=["clutter_density"])
    with pytest.raises(ValueError, match="schedule"):
        fit(dets, start, steps=1, schedule="linear")


def test_adam_moves_against_the_gradient_and_tracking_loss_is_zero_on_truth():
    x = {"a": jnp.array(1.0), "b": jnp.array(-2.0)}
    d, s = adam_update({"a": jnp.array(3.0), "b": jnp.array(-0.5)}, adam_init(x), 0.01)
    assert float(d["a"]) < 0 < float(d["b"]) and int(s.count) == 1
    gt = np.array([[50.0, 50, 20, 20], [np.nan] * 4, [60, 55, 20, 30]])
    loss, n = tracking_loss(jnp.asarray(gt), jnp.asarray(gt))
    assert float(loss) == pytest.approx(0.0, abs=1e-6) and int(n) == 2
    worse, _ = tracking_loss(jnp.asarray(gt) + 5.0, jnp.asarray(gt))
    assert float(worse) > 0.1


def test_evidence_with_the_calibrated_defaults_is_finite_and_uses_box_relative_clutter():
    # Params.default has clutter_density = 0 and clutter_rel > 0: the evidence's clutter term
    # must be the filter's κ_i = κ + κ_rel / (w_i h_i)², not log 0 = -inf (NaN losses before).
    dets, gt = mk.synthetic.make_scenario("clutter", seed=0, num_frames=6)
    p = mk.Params.default(dets.image_size, fps=dets.fps)
    assert float(p.clutter_density) == 0.0 and float(p.clutter_rel) > 0.0
    res = fit(dets, p, steps=0, capacity=4, init_box=gt[0], progress=False, context=0)
    assert np.isfinite(res.loss).all() and np.isfinite(res.log_evidence).all()
    out = mk.track(
        dets, p, capacity=4, init_box=gt[0], outputs=("tracking", "log_evidence"), context=0
    )
    b, s, v = (np.asarray(a, np.float64) for a in (dets.boxes, dets.scores, dets.valid))
    used = (v > 0) & (s >= float(p.score_threshold))
    wh = np.maximum(b[..., 2:4], 1.0)
    kappa = float(p.clutter_rel) / (wh[..., 0] * wh[..., 1]) ** 2
    gamma = np.clip(s, 1e-6, 1 - 1e-6)
    common = np.where(used, np.log(kappa) + np.log1p(-gamma), 0.0).sum(-1)
    prior = np.concatenate([[False], np.asarray(out.tracking)[:-1]])
    expected = np.mean(np.asarray(out.log_evidence, np.float64) + np.where(prior, common, 0.0))
    np.testing.assert_allclose(res.log_evidence[0], expected, rtol=1e-4)


def test_pad_frames_gives_the_same_losses_and_nearby_shapes_share_the_objective():
    # T = 23 runs as frame_bucket(23) = 24 frames (empty ones, in neither the evidence nor
    # the tracking loss) and M = 13 as bucket_size(13) = 16 slots, so a fit of 24 frames and
    # 14 detection slots then compiles nothing new
    from mhekf_jax.analysis import fit as fit_module

    a, ga = mk.synthetic.make_scenario("distractors", seed=3, num_frames=23, max_detections=13)
    b, gb = mk.synthetic.make_scenario("distractors", seed=4, num_frames=24, max_detections=14)
    kw = dict(steps=2, capacity=4, context=0, fields=["meas_rel_pos", "accel_rel_pos"])
    plain = fit(a, init_box=ga[0], gt=ga, **kw)
    padded = fit(a, init_box=ga[0], gt=ga, pad_frames=True, **kw)
    np.testing.assert_allclose(padded.loss, plain.loss, rtol=1e-5)
    # the evidence is not in the loss with gt=: checked on its own
    np.testing.assert_allclose(padded.log_evidence, plain.log_evidence, rtol=1e-5)
    np.testing.assert_allclose(padded.grad_norm, plain.grad_norm, rtol=1e-4)
    assert plain.loss[0] != plain.loss[-1]  # the fit moved: not a vacuous comparison
    sizes = lambda: (fit_module._value_and_grad._cache_size(), fit_module._value._cache_size())  # noqa: E731
    before = sizes()
    fit(b, init_box=gb[0], gt=gb, pad_frames=True, **kw)
    assert sizes() == before
