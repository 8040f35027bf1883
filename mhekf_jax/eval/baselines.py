"""Baseline trackers with the inputs and outputs of `mhekf_jax.track`, for the evaluation.

Every baseline takes ``(dets, params=None, *, init_box=None, ...)`` like `track` and returns a
`Track`-like result with at least ``map_box`` [T, 4] (cx, cy, w, h; NaN when not tracking) and
``tracking`` [T]. A detection is *used* when valid and ``score >= params.score_threshold``
(SPEC §1), for every baseline. With ``init_box``, frame 0 outputs the init box and its
detections are not used (SPEC §7); without it a baseline starts at the first frame with a
used detection, on its highest-scoring one.

==================  ===========================================================================
name                what it reports each frame
==================  ===========================================================================
``raw``             the highest-scoring used detection; the last box held when there is none.
``nearest``         the used detection of best IoU with the last estimate (greedy); the last
                    box held when none overlaps it.
``kf``              the MHEKF with one hypothesis (capacity 1, ``"pda"``): a Kalman filter
                    that takes the most likely detection, or none, each frame.
``sort``            SORT (Bewley et al. 2016) restricted to the target: a Kalman track for every
                    detection, IoU + Hungarian association (`scipy.optimize.linear_sum_assignment`),
                    the box of the track that started from the target; other tracks compete
                    for the detections, which is what keeps the target's track off them.
``mhekf-paper``     the MHEKF, ``assoc="paper"``.
``mhekf-pda``       the MHEKF, ``assoc="pda"``.
==================  ===========================================================================

`oracle` (each frame the detection of best IoU with the ground truth) needs the ground truth,
so it is not one of `BASELINES`; it is the ceiling of any tracker that reports detections.

Example:
    >>> import mhekf_jax as mk
    >>> from mhekf_jax import baselines, metrics
    >>> dets, gt = mk.synthetic.make_scenario("clutter", seed=0, num_frames=40)
    >>> out = baselines.run_baseline("sort", dets, init_box=gt[0])
    >>> out.map_box.shape, bool(out.tracking.all())
    ((40, 4), True)
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from mhekf_jax.core.detections import Detections
from mhekf_jax.core.params import Params

__all__ = [
    "BASELINES",
    "BaselineTrack",
    "raw",
    "nearest",
    "kf",
    "sort",
    "mhekf",
    "oracle",
    "run_baseline",
]

BASELINES = ("raw", "nearest", "kf", "sort", "mhekf-paper", "mhekf-pda")
"""The baselines `run_baseline` knows, by name."""


class BaselineTrack(NamedTuple):
    """Per-frame output of a non-MHEKF baseline (the core fields of `Track`).

    Attributes:
        map_box: [T, 4] reported box (cx, cy, w, h), NaN when not tracking.
        tracking: [T] bool.
        det_index: [T] detection slot the box came from or was updated with (-1: none).
    """

    map_box: np.ndarray
    tracking: np.ndarray
    det_index: np.ndarray


# -- helpers ---------------------------------------------------------------------------------


def _setup(dets: Detections, params: Params | None, init_box):
    if not isinstance(dets, Detections):
        raise TypeError(f"dets must be a mhekf_jax.Detections, got {type(dets).__name__}")
    if params is None:
        params = Params.default(dets.image_size)
    thr = float(np.asarray(params.score_threshold))
    boxes = np.asarray(dets.boxes, dtype=np.float64)
    scores = np.asarray(dets.scores, dtype=np.float64)
    used = np.asarray(dets.valid, bool) & (scores >= thr)
    if init_box is not None:
        init_box = np.asarray(init_box, dtype=np.float64)
        if init_box.shape != (4,) or not np.isfinite(init_box).all():
            raise ValueError(f"init_box must be a finite (cx, cy, w, h) box, got {init_box!r}")
    return params, boxes, scores, used, init_box


def _iou_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of boxes a [n, 4] with b [m, 4] (cxcywh) → [n, m]."""
    a0, a1 = a[:, None, :2] - a[:, None, 2:] / 2, a[:, None, :2] + a[:, None, 2:] / 2
    b0, b1 = b[None, :, :2] - b[None, :, 2:] / 2, b[None, :, :2] + b[None, :, 2:] / 2
    wh = np.clip(np.minimum(a1, b1) - np.maximum(a0, b0), 0, None)
    inter = wh[..., 0] * wh[..., 1]
    union = (a[:, None, 2] * a[:, None, 3]) + (b[None, :, 2] * b[None, :, 3]) - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


def _greedy(dets, params, init_box, choose, first=None) -> BaselineTrack:
    """Shared loop of raw / nearest / oracle.

    ``choose(t, boxes_t, scores_t, last) -> k | None`` picks among frame t's used detections;
    ``first(t, boxes_t, scores_t)`` picks the first box when there is no estimate yet
    (default: the highest score).
    """
    params, boxes, scores, used, init_box = _setup(dets, params, init_box)
    t_len = boxes.shape[0]
    out = np.full((t_len, 4), np.nan)
    det_index = np.full(t_len, -1, np.int64)
    last = None
    for t in range(t_len):
        if t == 0 and init_box is not None:
            last = init_box
        else:
            idx = np.flatnonzero(used[t])
            if idx.size:
                if last is None:
                    k = (first or (lambda t, b, s: int(np.argmax(s))))(
                        t, boxes[t, idx], scores[t, idx]
                    )
                else:
                    k = choose(t, boxes[t, idx], scores[t, idx], last)
                i = None if k is None else idx[k]
                if i is not None:
                    last = boxes[t, i]
                    det_index[t] = i
        if last is not None:
            out[t] = last
    return BaselineTrack(out, np.isfinite(out).all(-1), det_index)


# -- baselines -------------------------------------------------------------------------------


def raw(dets: Detections, params: Params | None = None, *, init_box=None) -> BaselineTrack:
    """The highest-scoring used detection of each frame; the last box held when there is none.

    Example:
        >>> d = Detections.from_frames([([[5, 5, 2, 2], [9, 9, 2, 2]], [0.4, 0.8]), ([], [])],
        ...                            image_size=(20, 20))
        >>> raw(d).map_box.tolist()
        [[9.0, 9.0, 2.0, 2.0], [9.0, 9.0, 2.0, 2.0]]
    """
    return _greedy(dets, params, init_box, lambda t, b, s, last: int(np.argmax(s)))


def nearest(
    dets: Detections, params: Params | None = None, *, init_box=None, min_iou: float = 0.0
) -> BaselineTrack:
    """Greedy: the used detection of best IoU with the last estimate, if its IoU > ``min_iou``.

    Example:
        >>> d = Detections.from_frames([([[5, 5, 4, 4]], [0.9]), ([[6, 5, 4, 4], [15, 15, 4, 4]],
        ...                            [0.5, 0.9])], image_size=(20, 20))
        >>> nearest(d).map_box[1].tolist()
        [6.0, 5.0, 4.0, 4.0]
    """

    def choose(t, b, s, last):
        ov = _iou_matrix(last[None], b)[0]
        k = int(np.argmax(ov))
        return k if ov[k] > min_iou else None

    return _greedy(dets, params, init_box, choose)


def oracle(dets: Detections, gt, params: Params | None = None, *, init_box=None) -> BaselineTrack:
    """Each frame the used detection of best IoU with the ground truth ``gt`` [T, 4] (if > 0).

    The upper bound of a tracker that reports detection boxes. Frames where no detection
    overlaps the ground truth (or it is absent) hold the last box.

    Example:
        >>> d = Detections.from_frames([([[5, 5, 4, 4], [15, 15, 4, 4]], [0.9, 0.5])],
        ...                            image_size=(20, 20))
        >>> oracle(d, [[14, 15, 4, 4]]).map_box.tolist()
        [[15.0, 15.0, 4.0, 4.0]]
    """
    gt = np.asarray(gt, dtype=np.float64)
    if gt.shape != (dets.num_frames, 4):
        raise ValueError(f"gt must be [T, 4] = {[dets.num_frames, 4]}, got {list(gt.shape)}")

    def choose(t, b, s, last):
        if not np.isfinite(gt[t]).all():
            return None
        ov = _iou_matrix(gt[t][None], b)[0]
        k = int(np.argmax(ov))
        return k if ov[k] > 0 else None

    return _greedy(dets, params, init_box, choose, first=lambda t, b, s: choose(t, b, s, None))


def mhekf(
    dets: Detections,
    params: Params | None = None,
    *,
    capacity: int = 16,
    assoc: str = "pda",
    init_box=None,
    model=None,
):
    """The MHEKF itself (`mhekf_jax.track`), so it runs under the same harness."""
    from mhekf_jax.core.filter import track

    return track(dets, params, capacity=capacity, assoc=assoc, init_box=init_box, model=model)


def kf(dets: Detections, params: Params | None = None, *, init_box=None, model=None):
    """One-hypothesis MHEKF (capacity 1, "pda"): a Kalman filter that picks its measurement.

    Example:
        >>> import mhekf_jax as mk
        >>> dets, gt = mk.synthetic.make_scenario("easy", seed=0, num_frames=20)
        >>> int(kf(dets, init_box=gt[0]).n_active.max())
        1
    """
    return mhekf(dets, params, capacity=1, assoc="pda", init_box=init_box, model=model)


class _KalmanBox:
    """A constant-velocity Kalman track of one box (SPEC §2 model, NumPy, for `sort`).

    ``mats`` are the model's matrices from `mhekf_jax.core.models.linear_matrices`.
    """

    def __init__(self, box, mats: dict):
        self.f, self.q, self.r = mats["F"], mats["Q"], mats["R"]
        self.x = np.concatenate([box, np.zeros(4)])
        self.p = mats["P0"].copy()
        self.misses = 0

    def predict(self) -> np.ndarray:
        self.x = self.f @ self.x
        self.p = self.f @ self.p @ self.f.T + self.q
        if self.x[2] <= 0 or self.x[3] <= 0:  # SORT's guard: keep the box's size positive
            self.x[2:4] = np.maximum(self.x[2:4], 1e-3)
            self.x[6:8] = 0.0
        self.misses += 1
        return self.x[:4]

    def update(self, y) -> None:
        s = self.p[:4, :4] + self.r
        k = np.linalg.solve(s, self.p[:4, :]).T  # P Hᵀ S⁻¹ (S symmetric)
        self.x = self.x + k @ (y - self.x[:4])
        ikh = np.eye(8)
        ikh[:, :4] -= k
        self.p = ikh @ self.p @ ikh.T + k @ self.r @ k.T
        self.misses = 0


def sort(
    dets: Detections,
    params: Params | None = None,
    *,
    init_box=None,
    iou_threshold: float = 0.3,
    max_age: int = 1,
) -> BaselineTrack:
    """SORT restricted to the target: IoU + Hungarian association over all tracks.

    Each frame every track predicts; the cost matrix is 1 − IoU(predicted boxes, used
    detections) and `scipy.optimize.linear_sum_assignment` matches them; pairs with IoU below
    ``iou_threshold`` are refused. Matched tracks update, unmatched detections start new tracks,
    other tracks unmatched for more than ``max_age`` frames are deleted (SORT's defaults: 0.3, 1).
    The target's track is never deleted: unmatched, it reports its prediction (coasting),
    so it can be re-associated later. The filter is the SPEC's constant-velocity model with
    ``params``' noise, its box-relative parts evaluated once at the init box (SORT's
    matrices are constants); ``params=None`` means `Params.spec_default` (pixels, frames).

    Example:
        >>> import mhekf_jax as mk
        >>> dets, gt = mk.synthetic.make_scenario("easy", seed=0, num_frames=20)
        >>> sort(dets, init_box=gt[0]).map_box.shape
        (20, 4)
    """
    from scipy.optimize import linear_sum_assignment

    from mhekf_jax.core.models import linear_matrices

    if params is None and isinstance(dets, Detections):
        params = Params.spec_default(dets.image_size)
    params, boxes, scores, used, init_box = _setup(dets, params, init_box)
    # box-relative noise (Params.default) is frozen at the init box's size: SORT's matrices
    # are constants
    mats = {k: np.asarray(v, np.float64) for k, v in linear_matrices(params, init_box).items()}
    t_len = boxes.shape[0]
    out = np.full((t_len, 4), np.nan)
    det_index = np.full(t_len, -1, np.int64)
    target: _KalmanBox | None = None
    others: list[_KalmanBox] = []
    for t in range(t_len):
        idx = np.flatnonzero(used[t])
        y = boxes[t, idx]
        if target is None:
            if t == 0 and init_box is not None:
                target = _KalmanBox(init_box, mats)
                tracks = [target]
                pred = init_box[None]
            elif idx.size:
                k = int(np.argmax(scores[t, idx]))
                target = _KalmanBox(y[k], mats)
                det_index[t] = idx[k]
                others = [_KalmanBox(b, mats) for j, b in enumerate(y) if j != k]
                out[t] = y[k]
                continue
            else:
                continue
        else:
            tracks = [target, *others]
            pred = np.stack([tr.predict() for tr in tracks])
        matched_tracks, matched_dets = set(), set()
        if idx.size:
            ov = _iou_matrix(pred, y)
            rows, cols = linear_sum_assignment(1.0 - ov)
            for r, c in zip(rows, cols, strict=True):
                if ov[r, c] >= iou_threshold:
                    matched_tracks.add(r)
                    matched_dets.add(c)
                    if t == 0 and r == 0:  # the init frame: the target stays at init_box
                        continue
                    tracks[r].update(y[c])
                    if r == 0:
                        det_index[t] = idx[c]
        others = [tr for tr in others if tr.misses <= max_age]
        others += [_KalmanBox(y[c], mats) for c in range(len(idx)) if c not in matched_dets]
        out[t] = init_box if (t == 0 and init_box is not None) else target.x[:4]
    return BaselineTrack(out, np.isfinite(out).all(-1), det_index)


def run_baseline(
    name: str,
    dets: Detections,
    params: Params | None = None,
    *,
    init_box=None,
    capacity: int = 16,
    model=None,
):
    """Run one of `BASELINES` by name with the `track`-like signature.

    ``capacity`` and ``model`` apply to the MHEKF variants (``model`` also to ``kf``).

    Example:
        >>> import mhekf_jax as mk
        >>> dets, gt = mk.synthetic.make_scenario("easy", seed=0, num_frames=20)
        >>> [run_baseline(n, dets, init_box=gt[0]).map_box.shape[0] for n in BASELINES]
        [20, 20, 20, 20, 20, 20]
    """
    if name == "raw":
        return raw(dets, params, init_box=init_box)
    if name == "nearest":
        return nearest(dets, params, init_box=init_box)
    if name == "kf":
        return kf(dets, params, init_box=init_box, model=model)
    if name == "sort":
        return sort(dets, params, init_box=init_box)
    if name in ("mhekf-paper", "mhekf-pda"):
        return mhekf(
            dets,
            params,
            capacity=capacity,
            assoc=name.split("-")[1],
            init_box=init_box,
            model=model,
        )
    raise ValueError(f"unknown baseline {name!r}; baselines: {', '.join(BASELINES)}")
