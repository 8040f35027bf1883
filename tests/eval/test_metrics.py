"""Metrics: the JAX implementation against a plain NumPy version of the OTB definitions."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mhekf_jax.eval import metrics


def np_iou(a, b):
    a0, a1 = a[:, :2] - a[:, 2:] / 2, a[:, :2] + a[:, 2:] / 2
    b0, b1 = b[:, :2] - b[:, 2:] / 2, b[:, :2] + b[:, 2:] / 2
    wh = np.clip(np.minimum(a1, b1) - np.maximum(a0, b0), 0, None)
    inter = wh[:, 0] * wh[:, 1]
    union = a[:, 2] * a[:, 3] + b[:, 2] * b[:, 3] - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1), 0.0)


def np_metrics(pred, gt, tracking=None, valid=None):
    """OTB metrics by frame loop: failures = IoU 0 / error inf, absent GT skipped."""
    ious, errs = [], []
    for t in range(len(gt)):
        if not np.isfinite(gt[t]).all() or (valid is not None and not valid[t]):
            continue
        if not np.isfinite(pred[t]).all() or (tracking is not None and not tracking[t]):
            ious.append(0.0)
            errs.append(np.inf)
            continue
        ious.append(float(np_iou(pred[t : t + 1], gt[t : t + 1])[0]))
        errs.append(float(np.hypot(*(pred[t, :2] - gt[t, :2]))))
    ious, errs = np.array(ious), np.array(errs)
    curve = np.array([np.mean(ious > thr) for thr in np.linspace(0, 1, 21)])
    return {
        "auc": curve.mean(),
        "precision20": np.mean(errs <= 20),
        "mean_iou": ious.mean(),
        "frames_lost": float(np.sum(ious <= 0)),
        "curve": curve,
    }


def random_case(seed, t_len=60):
    rng = np.random.default_rng(seed)
    gt = np.column_stack([rng.uniform(0, 300, (t_len, 2)), rng.uniform(5, 60, (t_len, 2))])
    pred = gt + rng.normal(0, 1, (t_len, 4)) * np.array([15, 15, 5, 5])
    pred[:, 2:] = np.abs(pred[:, 2:])
    pred[rng.random(t_len) < 0.1] = np.nan  # not tracking
    gt[rng.random(t_len) < 0.1] = np.nan  # target absent
    tracking = rng.random(t_len) > 0.1
    valid = rng.random(t_len) > 0.1
    return pred, gt, tracking, valid


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_evaluate_matches_numpy(seed, x64):
    pred, gt, tracking, valid = random_case(seed)
    got = metrics.evaluate(pred, gt, tracking=tracking, valid=valid)
    want = np_metrics(pred, gt, tracking, valid)
    for k in ("auc", "precision20", "mean_iou", "frames_lost"):
        np.testing.assert_allclose(got[k], want[k], rtol=1e-12, err_msg=k)
    curve = metrics.success_curve(pred, gt, valid=valid, tracking=tracking)
    np.testing.assert_allclose(np.asarray(curve), want["curve"], rtol=1e-12)


def test_iou_matches_numpy_and_edge_cases(x64):
    pred, gt, _, _ = random_case(3)
    ok = np.isfinite(pred).all(1) & np.isfinite(gt).all(1)
    np.testing.assert_allclose(np.asarray(metrics.iou(pred[ok], gt[ok])), np_iou(pred[ok], gt[ok]))
    box = jnp.array([5.0, 5, 10, 10])
    assert float(metrics.iou(box, box)) == 1.0
    assert float(metrics.iou(box, box + jnp.array([100.0, 0, 0, 0]))) == 0.0
    assert float(metrics.iou(jnp.zeros(4), jnp.zeros(4))) == 0.0  # empty union
    assert np.isnan(float(metrics.iou(box, jnp.full(4, jnp.nan))))


def test_not_tracking_counts_as_failure_and_absent_gt_is_excluded():
    gt = np.array([[50.0, 50, 20, 20], [50, 50, 20, 20], [np.nan] * 4])
    pred = gt.copy()
    pred[2] = [0, 0, 1, 1]  # anything on an absent-GT frame is ignored
    full = metrics.evaluate(pred, gt)
    assert full["mean_iou"] == 1.0 and full["frames_lost"] == 0.0
    lost = metrics.evaluate(pred, gt, tracking=np.array([True, False, True]))
    assert lost["mean_iou"] == 0.5 and lost["precision20"] == 0.5 and lost["frames_lost"] == 1.0


def test_evaluate_takes_a_track_like_object():
    gt = np.array([[50.0, 50, 20, 20], [50, 50, 20, 20]])

    class T:
        map_box = gt
        tracking = np.array([True, False])

    assert metrics.evaluate(T(), gt)["mean_iou"] == 0.5


def test_metrics_jit_vmap_equal_loop(x64):
    cases = [random_case(s) for s in range(4)]
    pred = jnp.stack([c[0] for c in cases])
    gt = jnp.stack([c[1] for c in cases])
    trk = jnp.stack([c[2] for c in cases])
    batched = jax.jit(jax.vmap(metrics.compute))(pred, gt, None, trk)
    for i, c in enumerate(cases):
        one = metrics.evaluate(c[0], c[1], tracking=c[2])
        for k, v in one.items():
            np.testing.assert_allclose(float(getattr(batched, k)[i]), v, rtol=1e-12)


def test_evaluate_rejects_mismatched_shapes():
    with pytest.raises(ValueError, match=r"\[T, 4\]"):
        metrics.evaluate(np.zeros((3, 4)), np.zeros((4, 4)))
    with pytest.raises(ValueError, match="tracking"):
        metrics.evaluate(np.zeros((3, 4)), np.zeros((3, 4)), tracking=np.ones(2, bool))


def test_no_counted_frames_gives_nan():
    m = metrics.evaluate(np.zeros((2, 4)), np.full((2, 4), np.nan))
    assert np.isnan(m["auc"]) and m["frames_lost"] == 0.0
