"""`models.detector_bias`: the 3x3 blocks are its dense 12x12 filter, c = 0 is constant
velocity, and the model of a persistent detector error explains such errors better."""

from __future__ import annotations

import dataclasses
import math

import chex
import jax.numpy as jnp
import numpy as np
import pytest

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
    a_mean, a_cov = mb.predict(mean, bl, p, scale)
    b_mean, b_cov = md.predict(mean, bias_blocks.to_dense(bl), p, scale)
    chex.assert_trees_all_close(a_mean, b_mean, rtol=1e-12)
    chex.assert_trees_all_close(mb.to_dense(a_cov), b_cov, rtol=1e-10, atol=1e-10)
    ia, ib = mb.innovate(a_mean, a_cov, p), md.innovate(b_mean, b_cov, p)
    chex.assert_trees_all_close(mb.to_dense(ia.cov_post), ib.cov_post, rtol=1e-9, atol=1e-9)
    chex.assert_trees_all_close(mb.log_likelihood(ia, y), md.log_likelihood(ib, y), rtol=1e-10)
    ys = jnp.stack([y[0]] * 3)
    chex.assert_trees_all_close(
        mb.update_mean(a_mean, ia, ys), md.update_mean(b_mean, ib, ys), rtol=1e-10
    )
    chex.assert_trees_all_close(mb.observe(a_mean, a_cov), md.observe(b_mean, b_cov), rtol=1e-12)


def test_layouts_track_alike_with_objects_and_regimes(x64):
    dets, gt = mk.synthetic.make_scenario("distractors", seed=2, num_frames=60)
    p = mk.Params.default(dets.image_size, jnp.float64, fps=30.0)
    kw = dict(init_box=gt[0], capacity=8, context=4, regimes=(0.5, 1.0, 2.0))
    a = mk.track(dets, p, model=models.detector_bias(), **kw)
    b = mk.track(dets, p, model=models.detector_bias(separable=False), **kw)
    np.testing.assert_array_equal(a.tracking, b.tracking)
    for f in ("map_box", "context_box", "log_evidence", "frame_log_evidence"):
        np.testing.assert_allclose(getattr(a, f), getattr(b, f), rtol=1e-9, atol=1e-9)


def test_no_persistent_part_is_constant_velocity(x64):
    dets, gt = mk.synthetic.make_scenario("distractors", seed=5, num_frames=50)
    p = mk.Params.default(dets.image_size, jnp.float64, fps=30.0)
    kw = dict(init_box=gt[0], capacity=8, context=4)
    a = mk.track(dets, p, model=models.detector_bias(frac=0.0), **kw)
    b = mk.track(dets, p, model="cv", **kw)
    np.testing.assert_array_equal(a.tracking, b.tracking)
    for f in ("map_box", "context_box", "log_evidence", "frame_log_evidence"):
        np.testing.assert_allclose(getattr(a, f), getattr(b, f), rtol=1e-10, atol=1e-10)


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


def test_smoother_runs_with_the_model():
    dets, gt = mk.synthetic.make_scenario("easy", seed=1, num_frames=40)
    model = models.detector_bias()
    out = mk.track(dets, init_box=gt[0], capacity=8, model=model)
    sm = mk.smooth(out, dets, model=model, init_box=gt[0])
    tr = np.asarray(out.tracking)
    assert np.isfinite(np.asarray(sm.box)[tr]).all()


@pytest.mark.parametrize("frac, time", [(1.0, 0.1), (-0.1, 0.1), (0.2, 0.0), (0.2, math.inf)])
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
    assert mk.track  # the name is public
    assert models.get_model("detector_bias") == models.detector_bias()
