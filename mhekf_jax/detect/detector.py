"""The `Detector` interface shared by every front-end detector, and its host-side helpers.

A detector maps a list of frames (H x W x 3 uint8 RGB arrays) to one ``(boxes, scores)`` pair
per frame: ``boxes`` [n, 4] float64 (x0, y0, x1, y1) in the original frame's pixels and
``scores`` [n] float64 in [0, 1], sorted by decreasing score. Every detector runs the same
selection after its raw output (`select_detections`): clip boxes to the image, drop boxes of
zero area and scores not above ``score_threshold``, optional non-maximum suppression, then keep
the ``max_detections`` best.

Nothing here imports cv2, torch or transformers; the concrete detectors import them lazily.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

Resize = float | int | None


class DetectorUnavailable(RuntimeError):
    """A detector cannot run here (missing weights offline, missing package); the message is
    one sentence saying how to make it available."""


def logistic_score(raw, center: float, scale: float) -> np.ndarray:
    """Map raw detector weights to (0, 1) by ``1 / (1 + exp(-(raw - center) / scale))``.

    Monotone increasing; ``center`` maps to 0.5 and ``center +- 2.2 * scale`` to about 0.9 and
    0.1.

    Example:
        >>> logistic_score([1.0, 2.0], center=1.0, scale=0.25).round(3).tolist()
        [0.5, 0.982]
    """
    raw = np.asarray(raw, dtype=np.float64)
    return 0.5 * (1.0 + np.tanh((raw - center) / (2.0 * scale)))  # = logistic, overflow-free


def parse_resize(text: str | float | int | None) -> Resize:
    """Read a resize option as written on a command line.

    ``"0.5"``, ``"2x"`` and ``"1.5x"`` are scale factors (float); ``"640"`` and ``"640px"``
    set the frame's longer side in pixels (int); ``""``, ``"none"`` and ``None`` mean no
    resize.

    Raises:
        ValueError: for anything else, naming the accepted forms.

    Example:
        >>> parse_resize("2x"), parse_resize("0.5"), parse_resize("640"), parse_resize(None)
        (2.0, 0.5, 640, None)
    """
    if text is None or isinstance(text, int | float) and not isinstance(text, bool):
        return check_resize(text)
    s = str(text).strip().lower()
    if s in ("", "none", "off", "1x"):
        return None
    try:
        if s.endswith("px"):
            return check_resize(int(s[:-2]))
        if s.endswith("x"):
            return check_resize(float(s[:-1]))
        return check_resize(float(s) if "." in s or "e" in s else int(s))
    except ValueError:
        raise ValueError(
            f"resize must be a scale factor (0.5, 2x) or a long side in pixels (640), got {text!r}"
        ) from None


def check_resize(resize: Resize) -> Resize:
    """Validate a resize option: None, a float scale factor > 0, or an int long side >= 16."""
    if resize is None:
        return None
    if isinstance(resize, bool) or not isinstance(resize, int | float):
        raise ValueError(f"resize must be None, a float scale or an int long side, got {resize!r}")
    if isinstance(resize, int):
        if resize < 16:
            raise ValueError(
                f"resize={resize} is an int, read as the long side in pixels, and must be >= 16; "
                f"write {float(resize)} for a scale factor"
            )
        return resize
    if not (math.isfinite(resize) and resize > 0):
        raise ValueError(f"resize scale factor must be finite and > 0, got {resize}")
    return float(resize)


def resized_size(width: int, height: int, resize: Resize) -> tuple[int, int]:
    """The (W', H') a frame of size (W, H) is resized to (at least 1 pixel each side).

    A float is a scale factor; an int is the target length of the longer side.

    Example:
        >>> resized_size(854, 480, 0.5), resized_size(854, 480, 427), resized_size(360, 240, None)
        ((427, 240), (427, 240), (360, 240))
    """
    if resize is None:
        return int(width), int(height)
    s = resize / max(width, height) if isinstance(resize, int) else resize
    return max(1, round(width * s)), max(1, round(height * s))


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU matrix [n, m] of xyxy boxes ``a`` [n, 4] and ``b`` [m, 4] (0 where a union is 0)."""
    a = np.asarray(a, dtype=np.float64)[:, None, :]
    b = np.asarray(b, dtype=np.float64)[None, :, :]
    iw = np.clip(np.minimum(a[..., 2], b[..., 2]) - np.maximum(a[..., 0], b[..., 0]), 0, None)
    ih = np.clip(np.minimum(a[..., 3], b[..., 3]) - np.maximum(a[..., 1], b[..., 1]), 0, None)
    inter = iw * ih
    area_a = (a[..., 2] - a[..., 0]) * (a[..., 3] - a[..., 1])
    area_b = (b[..., 2] - b[..., 0]) * (b[..., 3] - b[..., 1])
    union = area_a + area_b - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


def nms(boxes: np.ndarray, scores: np.ndarray, iou: float) -> np.ndarray:
    """Greedy non-maximum suppression; the kept indices in decreasing score order.

    Example:
        >>> nms(np.array([[0, 0, 10, 10], [1, 1, 10, 10], [20, 20, 30, 30]]),
        ...     np.array([0.9, 0.8, 0.7]), iou=0.5).tolist()
        [0, 2]
    """
    order = np.argsort(-np.asarray(scores), kind="stable")
    ious = box_iou(boxes, boxes)
    keep: list[int] = []
    suppressed = np.zeros(len(order), dtype=bool)
    for i in order:
        if suppressed[i]:
            continue
        keep.append(int(i))
        suppressed |= ious[i] > iou
    return np.asarray(keep, dtype=np.int64)


def select_detections(
    boxes,
    scores,
    image_size: tuple[int, int],
    *,
    score_threshold: float = 0.0,
    nms_iou: float | None = None,
    max_detections: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Indices of the detections to keep, best first, and the clipped boxes.

    Steps: clip boxes to [0, W] x [0, H]; drop non-finite boxes, boxes of zero area and scores
    not strictly above ``score_threshold``; greedy NMS at ``nms_iou`` (None: none); keep the
    ``max_detections`` highest scores (None: all).

    Returns:
        (keep [k] int indices into the inputs, clipped boxes [n, 4]).
    """
    w, h = image_size
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    scores = np.asarray(scores, dtype=np.float64).reshape(-1)
    with np.errstate(invalid="ignore"):
        clipped = np.stack(
            [
                np.clip(boxes[:, 0], 0, w),
                np.clip(boxes[:, 1], 0, h),
                np.clip(boxes[:, 2], 0, w),
                np.clip(boxes[:, 3], 0, h),
            ],
            axis=-1,
        )
        ok = (
            np.isfinite(clipped).all(-1)
            & np.isfinite(scores)
            & (clipped[:, 2] > clipped[:, 0])
            & (clipped[:, 3] > clipped[:, 1])
            & (scores > score_threshold)
        )
    idx = np.flatnonzero(ok)
    if nms_iou is not None and idx.size:
        idx = idx[nms(clipped[idx], scores[idx], nms_iou)]
    else:
        idx = idx[np.argsort(-scores[idx], kind="stable")]
    if max_detections is not None:
        idx = idx[:max_detections]
    return idx, clipped


def mask_box(mask: np.ndarray) -> np.ndarray | None:
    """The tight xyxy box of a bool mask [H, W] (x1, y1 exclusive), or None when empty.

    Example:
        >>> m = np.zeros((5, 6), bool); m[1:3, 2:5] = True
        >>> mask_box(m).tolist()
        [2.0, 1.0, 5.0, 3.0]
    """
    rows = np.flatnonzero(mask.any(axis=1))
    if rows.size == 0:
        return None
    cols = np.flatnonzero(mask.any(axis=0))
    return np.array([cols[0], rows[0], cols[-1] + 1, rows[-1] + 1], dtype=np.float64)


def check_frame(frame, index: int) -> np.ndarray:
    """Return ``frame`` as a C-contiguous H x W x 3 uint8 array, or raise ValueError."""
    arr = np.asarray(frame)
    if arr.dtype != np.uint8 or arr.ndim != 3 or arr.shape[2] != 3 or 0 in arr.shape:
        raise ValueError(
            f"frame {index}: expected an H x W x 3 uint8 RGB array, got shape "
            f"{list(arr.shape)} and dtype {arr.dtype}"
        )
    return np.ascontiguousarray(arr)


FrameResult = tuple[np.ndarray, np.ndarray]


def _batches(frames: list[np.ndarray], size: int) -> list[list[np.ndarray]]:
    """Consecutive runs of at most ``size`` frames of one shape (models batch one size)."""
    out: list[list[np.ndarray]] = []
    for f in frames:
        if out and len(out[-1]) < size and out[-1][0].shape == f.shape:
            out[-1].append(f)
        else:
            out.append([f])
    return out


class Detector:
    """Base class: a callable from frames to per-frame ``(boxes_xyxy [n, 4], scores [n])``.

    Subclasses set ``name`` and implement `_detect_batch` (raw boxes in original pixels, scores
    in [0, 1]); they may override `_refine` to post-process the selected detections (SAM does).

    Attributes:
        name: the detector's registry name ("hog", "owlv2", ...).
        query: the text query it answers.
        batch_size: frames per forward pass.
        score_threshold: detections must score strictly above it.
        resize: None, a float scale factor, or an int long side (see `resized_size`).
        max_detections: per-frame cap after NMS (None: no cap).
        nms_iou: IoU above which a lower-scoring box is suppressed (None: no NMS).
        model_id: the weights (a hub id, a folder or a file), or None.
        device: where it runs ("cpu" for the OpenCV detectors).
        keep_masks: whether `last_masks` is filled (detectors that make masks).
        last_masks: after a call with ``keep_masks``, one bool array [n, H, W] per frame.
    """

    name = "detector"
    makes_masks = False

    def __init__(
        self,
        query: str,
        *,
        score_threshold: float = 0.0,
        resize: Resize = None,
        batch_size: int = 4,
        max_detections: int | None = 16,
        nms_iou: float | None = None,
    ):
        if not isinstance(query, str) or not query.strip():
            raise ValueError(f"query must be a non-empty string, got {query!r}")
        if not (isinstance(batch_size, int) and batch_size >= 1):
            raise ValueError(f"batch_size must be an int >= 1, got {batch_size!r}")
        if not (isinstance(score_threshold, int | float) and 0 <= score_threshold <= 1):
            raise ValueError(f"score_threshold must be in [0, 1], got {score_threshold!r}")
        if max_detections is not None and not (
            isinstance(max_detections, int) and max_detections >= 1
        ):
            raise ValueError(f"max_detections must be None or an int >= 1, got {max_detections!r}")
        if nms_iou is not None and not (0 < nms_iou <= 1):
            raise ValueError(f"nms_iou must be None or in (0, 1], got {nms_iou!r}")
        self.query = query.strip()
        self.score_threshold = float(score_threshold)
        self.resize = check_resize(resize)
        self.batch_size = batch_size
        self.max_detections = max_detections
        self.nms_iou = nms_iou
        self.model_id: str | None = None
        self.device = "cpu"
        self.keep_masks = False
        self.last_masks: list[np.ndarray] | None = None

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(name={self.name!r}, query={self.query!r}, "
            f"model_id={self.model_id!r}, resize={self.resize!r}, batch_size={self.batch_size})"
        )

    def __call__(self, frames: Sequence[np.ndarray]) -> list[FrameResult]:
        """Detect in each frame.

        Args:
            frames: H x W x 3 uint8 RGB arrays (any number and sizes; processed in runs of at
                most ``batch_size`` frames of one size).

        Returns:
            One ``(boxes [n, 4] xyxy original pixels, scores [n] in [0, 1])`` per frame, best
            score first.
        """
        frames = [check_frame(f, i) for i, f in enumerate(frames)]
        results: list[FrameResult] = []
        masks: list[np.ndarray] = []
        for chunk in _batches(frames, self.batch_size):
            selected = []
            for frame, (boxes, scores) in zip(chunk, self._detect_batch(chunk), strict=True):
                h, w = frame.shape[:2]
                keep, clipped = select_detections(
                    boxes,
                    scores,
                    (w, h),
                    score_threshold=self.score_threshold,
                    nms_iou=self.nms_iou,
                    max_detections=self.max_detections,
                )
                scores = np.clip(np.asarray(scores, dtype=np.float64).reshape(-1)[keep], 0, 1)
                selected.append((clipped[keep], scores))
            refined, chunk_masks = self._refine(chunk, selected)
            results.extend(refined)
            if chunk_masks is not None:
                masks.extend(chunk_masks)
        self.last_masks = masks if self.keep_masks else None
        return results

    # -- subclass hooks ------------------------------------------------------------------
    def _detect_batch(self, frames: list[np.ndarray]) -> list[FrameResult]:
        raise NotImplementedError

    def _refine(
        self, frames: list[np.ndarray], selected: list[FrameResult]
    ) -> tuple[list[FrameResult], list[np.ndarray] | None]:
        return selected, None
