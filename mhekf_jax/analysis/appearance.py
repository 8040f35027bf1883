"""Appearance embeddings of detections: colour histograms of the box crops (OpenCV, offline).

The filter's appearance term (issue 6 part 4) needs one vector per detection slot,
``Detections.embeddings`` [T, M, D]. `color_histograms` computes the offline default, an
L2-normalised joint colour histogram of each valid box crop (``bins``³ values), zeros for
padding and for boxes with no pixel inside the image; `attach_color_histograms` returns a copy
of the detections carrying them. A detector's own features can be attached the same way with
`Detections.with_embeddings`. `init_embedding` is the same histogram of the target's own init
box, for ``mhekf_jax.track(..., init_embedding=...)``.

Frames are BGR, as OpenCV reads them (``cv2.imread``, ``cv2.VideoCapture``). The frames of
`mhekf_jax.video.open_video` are RGB: pass ``(f[..., ::-1] for f in open_video(path))``.

With embeddings, every hypothesis carries a unit template; an updated child of parent k and
detection i gets ``appearance_weight · cos(template_k, ê_i)`` added to its log-weight, and its
template becomes normalise((1 − ρ)·template_k + ρ·ê_i), ρ = ``template_rate`` (births start at
ê_i; an ``init_box`` hypothesis starts at its ``init_embedding`` when one is given, else at
zero, so that its first update, possibly on a look-alike, sets the template). The weight is
a traced `Params` field (default 0: off), so it can be swept under ``jax.vmap``.

OpenCV is imported only when a histogram is computed.

Example:
    >>> import numpy as np
    >>> frame = np.zeros((20, 20, 3), np.uint8); frame[:, :10] = (0, 0, 255)  # red left half
    >>> d = Detections.from_frames([([[5, 10, 10, 20], [15, 10, 10, 20]], [0.9, 0.8])],
    ...                            image_size=(20, 20))
    >>> e = color_histograms([frame], d, bins=4)
    >>> e.shape, round(float(np.linalg.norm(e[0, 0])), 6), float(e[0, 0] @ e[0, 1])
    ((1, 2, 64), 1.0, 0.0)
    >>> bool(np.array_equal(init_embedding(frame, [5, 10, 10, 20], bins=4), e[0, 0]))
    True
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from mhekf_jax.core.detections import Detections

__all__ = [
    "COLOR_SPACES",
    "TARGET_APPEARANCE",
    "attach_color_histograms",
    "color_histograms",
    "crop_histogram",
    "init_embedding",
]

COLOR_SPACES = ("hsv", "bgr", "lab")
"""The colour spaces the histograms can be computed in (``space=``)."""

TARGET_APPEARANCE = {"appearance_weight": 0.5, "template_rate": 0.05}
"""The single target's appearance settings of ``mhekf track --video``: those chosen on
TUD-Campus (and validated on TUD-Stadtmitte) by `benchmarks/eval_appearance.py`
(`benchmarks/results/eval_appearance.md`). `mhekf_jax.track` itself keeps
``appearance_weight`` 0 unless it is set."""


def _as_image(frame, t: int) -> np.ndarray:
    """A BGR uint8 image [H, W, 3] from an array (BGR, as OpenCV reads) or an image path."""
    import cv2

    if isinstance(frame, str | bytes) or hasattr(frame, "__fspath__"):
        img = cv2.imread(str(frame), cv2.IMREAD_COLOR)
        if img is None:
            raise ValueError(f"frame {t}: cannot read image {frame!r}")
        return img
    img = np.asarray(frame)
    if img.ndim == 2:
        img = cv2.cvtColor(img.astype(np.uint8), cv2.COLOR_GRAY2BGR)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"frame {t}: expected an [H, W, 3] BGR image, got {list(img.shape)}")
    return np.ascontiguousarray(img.astype(np.uint8, copy=False))


def _check_histogram(bins, space: str) -> int:
    """``bins`` as an int, after checking it and ``space`` (ValueError otherwise)."""
    if space not in COLOR_SPACES:
        raise ValueError(f"space must be one of {COLOR_SPACES}, got {space!r}")
    if isinstance(bins, bool) or not isinstance(bins, int | np.integer) or bins < 1:
        raise ValueError(f"bins must be a positive integer, got {bins!r}")
    return int(bins)


def crop_histogram(image: np.ndarray, box, *, bins: int = 8, space: str = "hsv") -> np.ndarray:
    """L2-normalised ``bins``³ colour histogram of one (cx, cy, w, h) box of a BGR image.

    The box is clipped to the image; an empty crop gives zeros. In HSV the hue range is
    OpenCV's [0, 180).
    """
    import cv2

    if space not in COLOR_SPACES:
        raise ValueError(f"space must be one of {COLOR_SPACES}, got {space!r}")
    h_img, w_img = image.shape[:2]
    cx, cy, w, h = (float(v) for v in box)
    x0, y0 = max(int(np.floor(cx - w / 2)), 0), max(int(np.floor(cy - h / 2)), 0)
    x1, y1 = min(int(np.ceil(cx + w / 2)), w_img), min(int(np.ceil(cy + h / 2)), h_img)
    out = np.zeros(bins**3)
    if x1 <= x0 or y1 <= y0:
        return out
    crop = np.ascontiguousarray(image[y0:y1, x0:x1])
    if space == "hsv":
        crop, ranges = cv2.cvtColor(crop, cv2.COLOR_BGR2HSV), [0, 180, 0, 256, 0, 256]
    elif space == "lab":
        crop, ranges = cv2.cvtColor(crop, cv2.COLOR_BGR2LAB), [0, 256] * 3
    else:
        ranges = [0, 256] * 3
    hist = cv2.calcHist([crop], [0, 1, 2], None, [bins] * 3, ranges).reshape(-1)
    hist = hist.astype(np.float64)
    norm = np.linalg.norm(hist)
    return hist / norm if norm > 0 else out


def color_histograms(
    frames_iterable: Iterable, dets: Detections, *, bins: int = 8, space: str = "hsv"
) -> np.ndarray:
    """Embeddings [T, M, bins³]: the colour histogram of each valid box crop, zeros for padding.

    Args:
        frames_iterable: the T frames in order, BGR uint8 arrays [H, W, 3] (as
            ``cv2.imread`` / ``cv2.VideoCapture`` give them) or image paths.
        dets: the detections of those frames.
        bins: bins per channel (D = bins³).
        space: "hsv" (default), "bgr" or "lab".

    Raises:
        ValueError: on a bad ``bins``/``space`` or when the frame count differs from T.
    """
    bins = _check_histogram(bins, space)
    t_len, m = dets.num_frames, dets.max_detections
    boxes, valid = np.asarray(dets.boxes), np.asarray(dets.valid)
    out = np.zeros((t_len, m, int(bins) ** 3))
    n = 0
    for t, frame in enumerate(frames_iterable):
        if t >= t_len:
            raise ValueError(f"got more frames than the detections' T = {t_len}")
        n += 1
        if not valid[t].any():
            continue
        img = _as_image(frame, t)
        for i in np.flatnonzero(valid[t]):
            out[t, i] = crop_histogram(img, boxes[t, i], bins=int(bins), space=space)
    if n != t_len:
        raise ValueError(f"got {n} frames for detections with T = {t_len}")
    return out


def attach_color_histograms(
    dets: Detections, frames_iterable: Iterable, *, bins: int = 8, space: str = "hsv"
) -> Detections:
    """A copy of ``dets`` carrying `color_histograms` as its ``embeddings``."""
    return dets.with_embeddings(color_histograms(frames_iterable, dets, bins=bins, space=space))


def init_embedding(frame, box, *, bins: int = 8, space: str = "hsv") -> np.ndarray:
    """The [bins³] embedding of the target's init box: its crop's colour histogram.

    Exactly the histogram `color_histograms` gives a detection with the same box in the same
    frame (`crop_histogram`, L2-normalised), so ``mhekf_jax.track(dets, init_box=box,
    init_embedding=init_embedding(frame0, box))`` compares the detections with the target's
    own appearance from the first update on, instead of with whichever detection that update
    took. Use the same ``bins`` and ``space`` as for the detections' embeddings.

    Args:
        frame: the init frame (the frame of ``box``; with an ``init_box``, frame 0 of the
            detections), a BGR uint8 array [H, W, 3] or an image path.
        box: the init box (cx, cy, w, h) in pixels.
        bins: bins per channel (D = bins³).
        space: "hsv" (default), "bgr" or "lab".

    Returns:
        A float64 [bins³] vector of unit norm, or all zeros when the box has no pixel inside
        the image (the same convention as `color_histograms`). A zero ``init_embedding`` is
        the same as none in `mhekf_jax.track`: the init hypothesis then starts with a zero
        template.

    Raises:
        ValueError: on a bad ``bins``/``space``, a box that is not 4 finite numbers with
            w, h >= 0, or a frame that is not an image.

    Example:
        >>> frame = np.zeros((20, 20, 3), np.uint8); frame[:, :10] = (0, 0, 255)
        >>> e = init_embedding(frame, [5, 10, 10, 20], bins=4)
        >>> e.shape, round(float(e @ e), 6), int(np.flatnonzero(e)[0])  # red: hue bin 0
        ((64,), 1.0, 15)
        >>> float(np.abs(init_embedding(frame, [50, 50, 4, 4], bins=4)).sum())  # off image
        0.0
    """
    bins = _check_histogram(bins, space)
    b = np.asarray(box, dtype=np.float64)
    if b.shape != (4,) or not np.isfinite(b).all() or (b[2:] < 0).any():
        raise ValueError(f"box must be a finite (cx, cy, w, h) box with w, h >= 0, got {box!r}")
    return crop_histogram(_as_image(frame, 0), b, bins=bins, space=space)
