"""Gradients through the filter, the smoother and the fit objective vs central finite differences.

float64 throughout. The sequences are short with few detections and a large capacity, so the
discrete choices (which hypotheses survive, what they were updated with) do not change under
the perturbation; each check asserts that (``parent`` / ``det_index`` equal at ±eps), so a
mismatch is a gradient error, not a jump of the selection. The filter runs with
``context=0, regimes=(1.0,)`` here (SPEC §3's gradients); the context objects' gradients,
against finite differences too, are in ``tests/core/test_context.py``.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mhekf_jax as mk
from mhekf_jax.analysis import fit as fit_mod
from mhekf_jax.core import models

IMAGE = (640, 480)
SMOOTH_FIELDS = (
    "dt",
    "accel_std_pos",
    "accel_std_size",
    "meas_std_pos",
    "meas_std_size",
    "init_vel_std",
    "clutter_density",
)
APPEARANCE_FIELDS = ("appearance_weight", "template_rate")
REL_EPS = 1e-6


def _model(layout):
    return models.constant_velocity(separable=layout == "blocks")


def _sequence(num_frames=5, embeddings=False, seed=0):
    """A target moving right plus one clutter detection per frame (2 slots)."""
    rng = np.random.default_rng(seed)
    t = np.arange(num_frames)
    gt = np.stack([100 + 5.0 * t, 200 + 2.0 * t, 40 + 0.5 * t, 60 - 0.3 * t], -1)
    boxes = np.zeros((num_frames, 2, 4))
    boxes[:, 0] = gt + rng.normal(0, 2.0, gt.shape)
    boxes[:, 1] = gt + np.array([25.0, -18.0, 6.0, -5.0]) + rng.normal(0, 3.0, gt.shape)
    scores = np.stack([rng.uniform(0.6, 0.95, num_frames), rng.uniform(0.35, 0.6, num_frames)], -1)
    emb = None
    if embeddings:
        emb = rng.normal(size=(num_frames, 2, 3))
        emb[:, 0] += np.array([2.0, 0.0, 0.0])  # the target looks alike from frame to frame
    dets = mk.Detections.from_arrays(boxes, scores, image_size=IMAGE, embeddings=emb)
    return dets, gt


def _params(**kw):
    base = dict(
        dt=1.0,
        accel_std_pos=2.0,
        accel_std_size=1.0,
        meas_std_pos=4.0,
        meas_std_size=5.0,
        init_vel_std=6.0,
        clutter_density=1e-9,
        prune_threshold=1e-10,
    )  # many survivors: the evidence sums over a real mixture
    base.update(kw)
    return mk.Params.default(IMAGE).replace(**base)


def _fd_check(value_fn, params, fields, rtol=1e-5):
    """value_fn(params) -> (scalar, discrete outputs); compare jax.grad with central FD."""
    # one compilation: the value, the discrete outputs (aux) and the gradient together
    vg = jax.jit(jax.value_and_grad(value_fn, has_aux=True))

    def value(p):
        return vg(p)[0]

    (f0, disc0), grad = vg(params)
    f0 = float(f0)
    assert math.isfinite(f0)
    for name in fields:
        x = float(getattr(params, name))
        h = REL_EPS * abs(x)
        fp, dp = value(params.replace(**{name: x + h}))
        fm, dm = value(params.replace(**{name: x - h}))
        for a, b, c in zip(
            jax.tree.leaves(disc0), jax.tree.leaves(dp), jax.tree.leaves(dm), strict=True
        ):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=name)
            np.testing.assert_array_equal(np.asarray(a), np.asarray(c), err_msg=name)
        fd = (float(fp) - float(fm)) / (2 * h)
        g = float(getattr(grad, name))
        atol = 1e-7 * (1 + abs(f0)) / abs(x)
        assert math.isfinite(g), name
        np.testing.assert_allclose(g, fd, rtol=rtol, atol=atol, err_msg=name)
    return disc0


def _evidence_fn(dets, gt, layout, assoc, capacity=64):
    model = _model(layout)

    def fn(p):
        out = mk.track(
            dets,
            p,
            capacity=capacity,
            assoc=assoc,
            init_box=gt[0],
            model=model,
            context=0,
            regimes=(1.0,),
        )
        return out.log_evidence.sum(), (out.parent, out.det_index)

    return fn


@pytest.mark.parametrize("assoc", ["pda", "paper"])
@pytest.mark.parametrize("layout", ["blocks", "dense"])
def test_log_evidence_gradients(x64, layout, assoc):
    dets, gt = _sequence(5 if assoc == "pda" else 4)
    fn = _evidence_fn(dets, gt, layout, assoc)
    parent, _ = _fd_check(fn, _params(), SMOOTH_FIELDS)
    # a real mixture: many surviving children (the evidence sums over them)
    assert (np.asarray(parent) >= 0).sum() > 10


@pytest.mark.parametrize("layout", ["blocks", "dense"])
def test_log_evidence_gradients_with_births(x64, layout):
    """No init box: the first frame births from the detections (init_vel_std enters P0)."""
    dets, _ = _sequence(4, seed=1)
    model = _model(layout)

    def fn(p):
        out = mk.track(dets, p, capacity=64, model=model, context=0, regimes=(1.0,))
        return out.log_evidence.sum(), (out.parent, out.det_index)

    _fd_check(fn, _params(), SMOOTH_FIELDS)


@pytest.mark.parametrize("layout", ["blocks", "dense"])
def test_appearance_gradients(x64, layout):
    dets, gt = _sequence(5, embeddings=True)
    fn = _evidence_fn(dets, gt, layout, "pda")
    params = _params(appearance_weight=0.5, template_rate=0.3)
    _fd_check(fn, params, APPEARANCE_FIELDS + ("meas_std_pos",))


def test_smooth_gradient(x64):
    dets, gt = _sequence(6)

    def fn(p):
        out = mk.track(dets, p, capacity=64, init_box=gt[0], context=0, regimes=(1.0,))
        res = mk.smooth(out, dets, p, init_box=gt[0])
        ok = res.tracking[:, None]
        return jnp.sum(jnp.where(ok, res.box, 0.0)), (out.parent, out.det_index, res.det_index)

    _fd_check(fn, _params(), ("meas_std_pos", "accel_std_pos", "meas_std_size", "dt"))


def test_smooth_fixed_lag_gradient(x64):
    dets, gt = _sequence(6)

    def fn(p):
        out = mk.track(dets, p, capacity=64, init_box=gt[0], context=0, regimes=(1.0,))
        res = mk.smooth(out, dets, p, init_box=gt[0], lag=2)
        return jnp.sum(res.box**2) / 1e4, (out.parent, out.det_index, res.det_index)

    _fd_check(fn, _params(), ("meas_std_pos", "accel_std_size"))


def test_tracking_loss_gradient(x64):
    dets, gt = _sequence(6)
    gt_noisy = gt + np.array([1.5, -2.0, 1.0, 0.5])

    def fn(p):
        out = mk.track(dets, p, capacity=64, init_box=gt[0], context=0, regimes=(1.0,))
        loss, n = fit_mod.tracking_loss(out.mixture_box, jnp.asarray(gt_noisy))
        return loss, (out.parent, out.det_index, n)

    _fd_check(fn, _params(), ("meas_std_pos", "accel_std_pos", "meas_std_size"))


def test_fit_objective_gradient(x64):
    """`fit`'s jitted value_and_grad of `_objective` (log parameters) vs finite differences."""
    dets, gt = _sequence(6)
    fields = ("accel_std_pos", "meas_std_pos", "meas_std_size")
    params = _params()
    boxes, scores, valid, lengths = mk.multi.pad_arrays([dets])
    t_len = boxes.shape[1]
    data = (
        jnp.asarray(boxes),
        jnp.asarray(scores),
        jnp.asarray(valid),
        jnp.asarray(np.arange(t_len)[None, :] < np.asarray(lengths)[:, None]),
        jnp.asarray(gt[:1]),
        jnp.asarray((gt + 1.0)[None]),
    )
    static = dict(
        fields=fields,
        image_size=IMAGE,
        capacity=32,
        assoc="pda",
        model=models.constant_velocity(),
        n_scan=0,
        context=fit_mod.DEFAULT_CONTEXT,
        has_init=True,
        has_gt=True,
        use_map=False,
    )
    w = (jnp.asarray(1.0), jnp.asarray(1.0))  # evidence and tracking loss both on
    theta = {k: jnp.log(getattr(params, k)) for k in fields}
    (loss, (ev, tl)), grad = fit_mod._value_and_grad(theta, params, data, *w, **static)
    assert np.isfinite(float(ev)) and float(tl) > 0
    h = 1e-6
    for k in fields:
        plus = {**theta, k: theta[k] + h}
        minus = {**theta, k: theta[k] - h}
        fp = float(fit_mod._value(plus, params, data, *w, **static)[0])
        fm = float(fit_mod._value(minus, params, data, *w, **static)[0])
        fd = (fp - fm) / (2 * h)
        np.testing.assert_allclose(
            float(grad[k]), fd, rtol=1e-5, atol=1e-7 * (1 + abs(float(loss))), err_msg=k
        )


@pytest.mark.parametrize("context", [0, 4])
def test_gradient_is_finite_through_frames_where_no_child_exists(x64, context):
    # no init box and only second-stage detections (below score_threshold: they update, but
    # start nothing) on the first frames: every candidate is −inf there, and Z's logsumexp
    # must pass a 0 derivative back (log 0's own is NaN, and 0 · NaN would poison the sum)
    rng = np.random.default_rng(0)
    t_len, m = 10, 3
    boxes = np.stack(
        [
            np.column_stack([100 + 5 * np.arange(t_len) + 10 * j, 200 + 0 * np.arange(t_len)])
            for j in range(m)
        ],
        1,
    )
    boxes = np.concatenate(
        [boxes + rng.normal(0, 1, boxes.shape), np.full((t_len, m, 2), 40.0)], -1
    )
    scores = np.full((t_len, m), 0.9)
    scores[:4] = 0.2
    dets = mk.Detections.from_arrays(
        boxes, scores, np.ones((t_len, m), bool), image_size=IMAGE, fps=25
    )
    p = mk.Params.default(IMAGE, fps=25).replace(low_score_threshold=0.1)

    def f(q):
        out = mk.track(dets, p.replace(meas_rel_pos=q), capacity=4, context=context)
        return jnp.sum(out.frame_log_evidence)

    assert np.isfinite(float(jax.grad(f)(jnp.asarray(float(p.meas_rel_pos)))))
