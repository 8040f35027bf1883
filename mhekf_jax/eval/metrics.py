"""Single-target tracking metrics in JAX (jit- and vmap-able), OTB conventions.

Boxes are (cx, cy, w, h) pixels, [..., T, 4]. Which frames count:

* a frame whose ground truth is absent (any NaN in the GT row) or masked out by ``valid``
  (e.g. padding) is left out of every metric;
* a frame where the tracker is not tracking (``tracking`` False, or a non-finite predicted
  box) is a failure: IoU 0 and infinite centre error.

With n the number of counted frames, IoU_t the overlap and e_t the centre distance:

* success curve S(τ) = #{t : IoU_t > τ} / n for τ in 0, 0.05, ..., 1 (21 thresholds, OTB);
* success AUC = mean over τ of S(τ) (the OTB "AUC");
* precision@p = #{t : e_t ≤ p} / n (OTB precision, p = 20 px);
* mean IoU = Σ IoU_t / n; frames lost = #{t : IoU_t = 0} (count, failures included).

With n = 0 the ratios are NaN.

Example:
    >>> import jax.numpy as jnp
    >>> gt = jnp.array([[50., 50, 20, 20], [60, 50, 20, 20]])
    >>> pred = jnp.array([[50., 50, 20, 20], [jnp.nan] * 4])
    >>> {k: round(v, 3) for k, v in evaluate(pred, gt).items()}
    {'auc': 0.476, 'precision20': 0.5, 'mean_iou': 0.5, 'frames_lost': 1.0}
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "THRESHOLDS",
    "Metrics",
    "iou",
    "center_error",
    "frame_scores",
    "success_curve",
    "success_auc",
    "precision_at",
    "mean_iou",
    "frames_lost",
    "compute",
    "evaluate",
]

#: IoU thresholds of the success curve, 0:0.05:1.
THRESHOLDS = np.linspace(0.0, 1.0, 21)
"""IoU thresholds of the success curve, 0:0.05:1."""


class Metrics(NamedTuple):
    """The summary metrics of one (pred, gt) pair as arrays (batched under vmap)."""

    auc: jax.Array
    precision20: jax.Array
    mean_iou: jax.Array
    frames_lost: jax.Array


def _corners(b):
    half = b[..., 2:] / 2
    return b[..., :2] - half, b[..., :2] + half


def iou(a, b):
    """Intersection over union of boxes [..., 4] (cx, cy, w, h); 0 when the union is empty.

    NaN in either box gives NaN.

    Example:
        >>> float(iou(jnp.array([5., 5, 10, 10]), jnp.array([10., 5, 10, 10])))
        0.3333333432674408
    """
    a, b = jnp.asarray(a), jnp.asarray(b)
    lo_a, hi_a = _corners(a)
    lo_b, hi_b = _corners(b)
    wh = jnp.clip(jnp.minimum(hi_a, hi_b) - jnp.maximum(lo_a, lo_b), 0.0)
    inter = wh[..., 0] * wh[..., 1]
    union = a[..., 2] * a[..., 3] + b[..., 2] * b[..., 3] - inter
    safe = jnp.where(union > 0, union, 1.0)
    return jnp.where(union > 0, inter / safe, jnp.where(jnp.isnan(union), jnp.nan, 0.0))


def center_error(a, b):
    """Euclidean distance between box centres [...] (px).

    Example:
        >>> float(center_error(jnp.array([0., 0, 1, 1]), jnp.array([3., 4, 1, 1])))
        5.0
    """
    d = jnp.asarray(a)[..., :2] - jnp.asarray(b)[..., :2]
    return jnp.sqrt(jnp.sum(d * d, axis=-1))


def frame_scores(pred, gt, valid=None, tracking=None):
    """Per-frame (IoU [T], centre error [T], counted mask [T]) with failures applied.

    IoU is 0 and the centre error ``inf`` on frames the tracker does not track; the mask is
    ``valid`` & "GT present". Values on uncounted frames are 0 (IoU) and ``inf`` (error).
    """
    pred, gt = jnp.asarray(pred), jnp.asarray(gt)
    counted = jnp.all(jnp.isfinite(gt), axis=-1)
    if valid is not None:
        counted = counted & jnp.asarray(valid, bool)
    ok = jnp.all(jnp.isfinite(pred), axis=-1) & counted
    if tracking is not None:
        ok = ok & jnp.asarray(tracking, bool)
    # Safe substitutes keep NaN out of the arithmetic (and out of gradients).
    dummy = jnp.array([0.0, 0.0, 1.0, 1.0], pred.dtype)
    p = jnp.where(ok[..., None], pred, dummy)
    g = jnp.where(counted[..., None], gt, dummy)
    ious = jnp.where(ok, iou(p, g), 0.0)
    err = jnp.where(ok, center_error(p, g), jnp.inf)
    return ious, err, counted


def _count(counted):
    return jnp.sum(counted, axis=-1)


def success_curve(pred, gt, valid=None, tracking=None):
    """OTB success curve [..., 21]: fraction of counted frames with IoU > τ, τ = 0:0.05:1.

    Example:
        >>> gt = jnp.array([[5., 5, 10, 10]])
        >>> c = success_curve(gt, gt)
        >>> c.shape, float(c[0]), float(c[-1])
        ((21,), 1.0, 0.0)
    """
    ious, _, counted = frame_scores(pred, gt, valid, tracking)
    thr = jnp.asarray(THRESHOLDS, ious.dtype)
    hits = (ious[..., :, None] > thr) & counted[..., :, None]
    return jnp.sum(hits, axis=-2) / _count(counted)[..., None]


def success_auc(pred, gt, valid=None, tracking=None):
    """Area under the success curve: the mean of its 21 points.

    Example:
        >>> gt = jnp.array([[5., 5, 10, 10]])
        >>> round(float(success_auc(gt, gt)), 4)
        0.9524
    """
    return jnp.mean(success_curve(pred, gt, valid, tracking), axis=-1)


def precision_at(pred, gt, px=20.0, valid=None, tracking=None):
    """Fraction of counted frames whose centre error is at most ``px`` pixels.

    Example:
        >>> gt = jnp.array([[5., 5, 10, 10], [5., 5, 10, 10]])
        >>> float(precision_at(gt + jnp.array([[0.], [30.]]), gt))
        0.5
    """
    _, err, counted = frame_scores(pred, gt, valid, tracking)
    return jnp.sum((err <= px) & counted, axis=-1) / _count(counted)


def mean_iou(pred, gt, valid=None, tracking=None):
    """Mean IoU over counted frames (failures count as 0).

    Example:
        >>> gt = jnp.array([[5., 5, 10, 10]])
        >>> float(mean_iou(gt, gt))
        1.0
    """
    ious, _, counted = frame_scores(pred, gt, valid, tracking)
    return jnp.sum(ious, axis=-1) / _count(counted)


def frames_lost(pred, gt, valid=None, tracking=None):
    """Number of counted frames with IoU = 0 (no overlap, or not tracking).

    Example:
        >>> gt = jnp.array([[5., 5, 10, 10], [5., 5, 10, 10]])
        >>> float(frames_lost(gt.at[1, 0].set(100.), gt))
        1.0
    """
    ious, _, counted = frame_scores(pred, gt, valid, tracking)
    return jnp.sum((ious <= 0) & counted, axis=-1).astype(ious.dtype)


def compute(pred, gt, valid=None, tracking=None, px=20.0) -> Metrics:
    """All summary metrics at once as arrays; pure, so it jits and vmaps.

    Example:
        >>> gt = jnp.array([[5., 5, 10, 10]])
        >>> m = jax.jit(compute)(gt, gt)
        >>> float(m.mean_iou), float(m.frames_lost)
        (1.0, 0.0)
    """
    ious, err, counted = frame_scores(pred, gt, valid, tracking)
    n = _count(counted)
    thr = jnp.asarray(THRESHOLDS, ious.dtype)
    curve = jnp.sum((ious[..., :, None] > thr) & counted[..., :, None], axis=-2) / n[..., None]
    return Metrics(
        auc=jnp.mean(curve, axis=-1),
        precision20=jnp.sum((err <= px) & counted, axis=-1) / n,
        mean_iou=jnp.sum(ious, axis=-1) / n,
        frames_lost=jnp.sum((ious <= 0) & counted, axis=-1).astype(ious.dtype),
    )


def evaluate(pred_boxes, gt_boxes, tracking=None, valid=None) -> dict[str, float]:
    """Summary metrics of one track as Python floats.

    Args:
        pred_boxes: predicted boxes [T, 4] (cx, cy, w, h), NaN where not tracking; or a
            `Track` (or any object with ``map_box`` and ``tracking``), whose MAP box is used.
        gt_boxes: ground truth [T, 4], NaN rows where the target is absent.
        tracking: optional [T] bool; False frames are failures.
        valid: optional [T] bool; False frames are not counted.

    Returns:
        ``{"auc", "precision20", "mean_iou", "frames_lost"}``.

    Example:
        >>> gt = np.array([[50., 50, 20, 20], [np.nan] * 4])
        >>> evaluate(gt, gt)["auc"] == evaluate(gt[:1], gt[:1])["auc"]
        True
    """
    if hasattr(pred_boxes, "map_box"):
        if tracking is None:
            tracking = pred_boxes.tracking
        pred_boxes = pred_boxes.map_box
    pred = np.asarray(pred_boxes, dtype=np.float64)
    gt = np.asarray(gt_boxes, dtype=np.float64)
    if pred.ndim != 2 or pred.shape[-1] != 4 or gt.shape != pred.shape:
        raise ValueError(
            f"pred_boxes and gt_boxes must both be [T, 4], got {list(pred.shape)} and "
            f"{list(gt.shape)}"
        )
    for name, arr in (("tracking", tracking), ("valid", valid)):
        if arr is not None and np.shape(arr) != pred.shape[:1]:
            raise ValueError(f"{name} must be [T] = {[pred.shape[0]]}, got {list(np.shape(arr))}")
    dtype = jnp.result_type(float)
    m = _compute_jit(jnp.asarray(pred, dtype), jnp.asarray(gt, dtype), valid, tracking)
    return {k: float(v) for k, v in m._asdict().items()}


_compute_jit = jax.jit(compute)
