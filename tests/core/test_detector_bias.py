"""`models.detector_bias`: the 3x3 blocks are its dense 12x12 filter, c = 0 is constant
velocity, and the model of a persistent detector error explains such errors better."""

from __future__ import annotations

import dataclasses
import math

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import assert_layouts_agree

import mhekf_jax as mk
from mhekf_jax.core import bias_blocks, models
from mhekf_jax.core.detections import Detections


def _state(rng, n=3):
    """A random (d, v, b) mean [n, 12] and valid blocks [n, 4, 6] (from random 3x3 SPD)."""
    mean = np.concatenate(
        [rng.uniform(50, 300, (n, 2)), rng.uniform(20, 80, (n, 2)), rng.normal(0, 5, (n, 4)),
         rng.normal(0, 2, (n, 4))], 1,
    )  # fmt: skip
    a = rng.normal(size=(n, 4, 3, 3))
    spd = a @ np.swapaxes(a, -1, -2) + 0.5 * np.eye(3)
    bl = np.stack(
        [spd[..., 0, 0], spd[..., 0, 1], spd[..., 1, 1], spd[..., 0, 2], spd[..., 1, 2],
         spd[..., 2, 2]], -1,
    )  # fmt: skip
    return jnp.asarray(mean), jnp.asarray(bl)


def test_model_interface_blocks_equal_dense(x64):
    rng = np.random.default_rng(0)
    p = mk.Params.default((640, 480), jnp.float64, fps=25.0)
    mb, md = models.detector_bias(frac=0.4, time=0.2), models.detector_bias(False, 0.4, 0.2)
    assert (mb.layout, md.layout, mb.state_dim) == ("bias_blocks", "dense", 12)
    y = jnp.asarray(rng.uniform(20, 200, (3, 4)))
    bm, bc = mb.birth(y, p)
    dm, dc = md.birth(y, p)
    chex.assert_trees_all_close(bm, dm, rtol=1e-12)
    chex.assert_trees_all_close(mb.to_dense(bc), dc, rtol=1e-12, atol=1e-14)
    mean, bl = _state(rng)
    scale = jnp.asarray([1 / 9, 1.0, 9.0])  # three regimes' m²: only the motion is scaled
    assert_layouts_agree(mb, md, mean, bl, p, y, scale, rtol=1e-9, atol=1e-9)


def test_layouts_track_alike_with_objects_and_regimes(x64):
    dets, gt = mk.synthetic.make_scenario("distractors", seed=2, num_frames=60)
    p = mk.Params.default(dets.image_size, jnp.float64, fps=30.0)
    kw = dict(init_box=gt[0], capacity=8, context=4, regimes=(0.5, 1.0, 2.0))
    a = mk.track(dets, p, model=models.detector_bias(), **kw)
    b = mk.track(dets, p, model=models.detector_bias(separable=False), **kw)
    np.testing.assert_array_equal(a.tracking, b.tracking)
    for f in ("map_box", "context_box", "log_evidence", "frame_log_evidence"):
        np.testing.assert_allclose(getattr(a, f), getattr(b, f), rtol=1e-9, atol=1e-9)


def test_a_vanishing_persistent_part_is_constant_velocity(x64):
    dets, gt = mk.synthetic.make_scenario("distractors", seed=5, num_frames=50)
    p = mk.Params.default(dets.image_size, jnp.float64, fps=30.0)
    kw = dict(init_box=gt[0], capacity=8, context=4)
    a = mk.track(dets, p, model=models.detector_bias(frac=1e-12), **kw)
    b = mk.track(dets, p, model="cv", **kw)
    np.testing.assert_array_equal(a.tracking, b.tracking)
    for f in ("map_box", "context_box", "log_evidence", "frame_log_evidence"):
        np.testing.assert_allclose(getattr(a, f), getattr(b, f), rtol=1e-8, atol=1e-8)


def test_predict_is_the_motion_written_out(x64):
    """F P Fᵀ + Q with F and Q written here from the model's definition (docs/DESIGN.md,
    "Detector errors that persist"), against the blocks and the dense model's f, Q, Q₀."""
    rng = np.random.default_rng(4)
    frac, tau = 0.3, 0.15
    p = mk.Params.default((640, 480), jnp.float64, fps=20.0)
    dt = float(p.dt)
    phi, k = math.exp(-dt / tau), 1 - math.exp(-dt / tau)
    mean, bl = _state(rng, 1)
    box = np.asarray(mean[0, :4])
    qa = np.asarray(models.accel_var(p, jnp.asarray(box)))
    qb = frac * np.asarray(models.meas_var(p, jnp.asarray(box))) * (1 - phi**2)
    eye, zero = np.eye(4), np.zeros((4, 4))
    f_mat = np.block([[eye, dt * eye, -k * eye], [zero, eye, zero], [zero, zero, phi * eye]])
    q_dd, q_dv, q_vv, q_b = (
        np.diag(x) for x in (qa * dt**4 / 4 + qb, qa * dt**3 / 2, qa * dt**2, qb)
    )
    q_mat = np.block([[q_dd, q_dv, q_b], [q_dv, q_vv, zero], [q_b, zero, q_b]])
    cov = np.asarray(bias_blocks.to_dense(bl))[0]
    want_cov = f_mat @ cov @ f_mat.T + q_mat
    want_mean = f_mat @ np.asarray(mean[0])
    mb, md = models.detector_bias(frac=frac, time=tau), models.detector_bias(False, frac, tau)
    got_mean, got_cov = mb.predict(mean, bl, p)
    np.testing.assert_allclose(np.asarray(got_mean)[0], want_mean, rtol=1e-12)
    np.testing.assert_allclose(
        np.asarray(mb.to_dense(got_cov))[0], want_cov, rtol=1e-10, atol=1e-12
    )
    np.testing.assert_allclose(np.asarray(jax.jacfwd(md.f)(mean[0], dt)), f_mat, atol=1e-15)
    q_dense = md.process_noise(mean[0], p) + md.fixed_noise(mean[0], p)
    np.testing.assert_allclose(np.asarray(q_dense), q_mat, rtol=1e-12, atol=1e-15)


def _walker(error: str, seed: int, num_frames: int = 400, fps: float = 25.0):
    """One box walking at constant speed, detected every frame with an error of total std
    8 % of its size: white, or 80 % of its variance an AR(1) of time constant 0.2 s."""
    rng = np.random.default_rng(seed)
    t = np.arange(num_frames) / fps
    gt = np.stack([100 + 40 * t, 200 + 10 * t, np.full_like(t, 60), np.full_like(t, 120)], 1)
    size = gt[:, [2, 3, 2, 3]]
    sd = 0.08 * size
    if error == "white":
        err = rng.normal(size=gt.shape) * sd
    else:
        phi = math.exp(-1 / fps / 0.2)
        b = np.zeros_like(gt)
        b[0] = rng.normal(size=4) * math.sqrt(0.8)
        for k in range(1, num_frames):
            b[k] = phi * b[k - 1] + rng.normal(size=4) * math.sqrt(0.8 * (1 - phi**2))
        err = (b + rng.normal(size=gt.shape) * math.sqrt(0.2)) * sd
    y = (gt + err)[:, None, :]
    dets = Detections(y, np.ones((num_frames, 1)), np.ones((num_frames, 1), bool), (640, 480), fps)
    return dets, gt


@pytest.mark.parametrize("seed", [0, 1])
def test_each_error_is_best_explained_by_its_own_model(seed, x64):
    """The evidence Σ log Z_t prefers the model whose error is the data's: the persistent
    error model on persistent errors, constant velocity on white ones (same total noise)."""
    bias = models.detector_bias(frac=0.8, time=0.2)
    totals = {}
    for error in ("white", "persistent"):
        dets, gt = _walker(error, seed)
        p = mk.Params.default(dets.image_size, jnp.float64, fps=dets.fps).replace(
            meas_std_pos=0.0, meas_std_size=0.0, meas_rel_pos=0.08, meas_rel_size=0.08
        )
        for name, model in (("cv", "cv"), ("bias", bias)):
            out = mk.track(dets, p, init_box=gt[0], capacity=4, context=0, model=model)
            totals[error, name] = float(np.sum(out.log_evidence[1:]))
    assert totals["persistent", "bias"] > totals["persistent", "cv"] + 20
    assert totals["white", "cv"] > totals["white", "bias"] + 20


@pytest.mark.parametrize("separable", [True, False])
def test_the_smoother_refilters_the_track(separable, x64):
    # its forward pass (the model's f, Q and fixed Q₀ along the chain) is the filter's MAP box
    dets, gt = mk.synthetic.make_scenario("easy", seed=1, num_frames=40)
    p = mk.Params.default(dets.image_size, jnp.float64, fps=30.0)
    model = models.detector_bias(separable)
    out = mk.track(dets, p, init_box=gt[0], capacity=8, model=model)
    sm = mk.smooth(out, dets, p, model=model, init_box=gt[0])
    tr = np.asarray(out.tracking)
    assert tr.all()
    np.testing.assert_allclose(np.asarray(sm.filtered_box), np.asarray(out.map_box), atol=1e-8)
    assert np.isfinite(np.asarray(sm.box)).all()


@pytest.mark.parametrize(
    "frac, time", [(1.0, 0.1), (0.0, 0.1), (-0.1, 0.1), (0.2, 0.0), (0.2, math.inf)]
)
def test_bad_arguments_are_refused(frac, time):
    with pytest.raises(ValueError, match="detector_bias"):
        models.detector_bias(frac=frac, time=time)


def test_blocks_layout_refuses_other_functions():
    m = models.detector_bias()
    with pytest.raises(ValueError, match="bias_blocks"):
        dataclasses.replace(m, h=lambda mu: mu[:4])
    with pytest.raises(ValueError, match="bias_blocks"):
        dataclasses.replace(m, fixed_noise=None)
    with pytest.raises(ValueError, match="bias_blocks"):  # another (c, τ)'s noise
        dataclasses.replace(m, meas_noise=models.detector_bias(frac=0.3).meas_noise)
    with pytest.raises(ValueError, match="blocks"):  # the 2x2 blocks have no fixed noise
        dataclasses.replace(models.constant_velocity(), fixed_noise=m.fixed_noise)
    assert models.get_model("detector_bias") == models.detector_bias()
