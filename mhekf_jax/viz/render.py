"""Drawing a track over its video: overlay frames, the overlay video and a trajectory plot.

What an overlay frame shows (colours are RGB):

* **raw detections**: every valid detection as a thin box labelled with its score (blue);
* **hypotheses**: the live hypotheses, each drawn as the detection it was updated with
  (``Track.det_index``), filled with an opacity equal to the summed weight of the
  hypotheses that chose that detection: the filter's association probability of each box.
  The track keeps no per-hypothesis box, and a hypothesis updated with a detection sits
  close to it, so this is an honest picture of where the weight is. Predict-only
  hypotheses (det_index = -1) have no detection to show; their weight is in the label;
* **mixture box**: the weight-averaged box, thin and light;
* **MAP box**: the best hypothesis, thick green, solid when it was updated with a detection
  this frame and dashed while it only predicts (an occlusion, a miss), with a fading trail of
  its centre over the last frames;
* **ground truth** (optional): a thin white box;
* a header with the frame number, the number of live hypotheses, the MAP hypothesis's weight
  and the total weight of predict-only hypotheses.

The side-by-side mode (the paper's Fig. 5) puts the raw detector on the left (all detections
with scores, the highest-scoring one thick orange with fading dots at its last centres: what
you get by trusting the detector frame by frame) and the filtered track on the right.

OpenCV and matplotlib are imported lazily, inside the functions that draw.

Example:
    >>> import mhekf_jax as mk
    >>> dets, gt = mk.synthetic.make_scenario("easy", seed=0, num_frames=4, image_size=(64, 48))
    >>> out = mk.track(dets, capacity=4)
    >>> frame = np.zeros((48, 64, 3), np.uint8)
    >>> render_frame(frame, 0, dets, out).shape
    (48, 64, 3)
    >>> render_frame(frame, 0, dets, out, side_by_side=True).shape
    (48, 128, 3)
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from mhekf_jax.progress import Bar

__all__ = [
    "COLORS",
    "auto_scale",
    "hypothesis_weights",
    "id_color",
    "plot_trajectory",
    "render_frame",
    "render_objects_frame",
    "render_objects_video",
    "render_video",
    "top_detection_boxes",
]

COLORS = {
    "detection": (70, 150, 255),
    "map": (40, 230, 90),
    "mixture": (200, 255, 210),
    "hypothesis": (255, 80, 220),
    "raw_top": (255, 150, 30),
    "truth": (255, 255, 255),
    "text": (255, 255, 255),
    "header": (20, 20, 20),
}
"""RGB colours of the overlay's elements."""

TRAIL = 30
"""Default length of the fading centre trail (frames)."""


def _cv2():
    from mhekf_jax.viz.video import _cv2 as get

    return get()


def _track_record(track):
    from mhekf_jax.io.tracks import TrackRecord

    return TrackRecord.from_track(track)


def top_detection_boxes(dets) -> np.ndarray:
    """The highest-scoring valid detection of every frame, [T, 4] cxcywh, NaN where none.

    This is the naive "trust the detector" tracker the filter is compared with.

    Example:
        >>> from mhekf_jax.core.detections import Detections
        >>> d = Detections.from_frames([([[1, 1, 2, 2], [5, 5, 2, 2]], [0.4, 0.9]), ([], [])],
        ...                            image_size=(10, 10))
        >>> top_detection_boxes(d).tolist()
        [[5.0, 5.0, 2.0, 2.0], [nan, nan, nan, nan]]
    """
    boxes = np.asarray(dets.boxes, dtype=np.float64)
    valid = np.asarray(dets.valid, dtype=bool)
    t_len = boxes.shape[0]
    if boxes.shape[1] == 0:
        return np.full((t_len, 4), np.nan)
    scores = np.where(valid, np.asarray(dets.scores, dtype=np.float64), -np.inf)
    best = boxes[np.arange(t_len), np.argmax(scores, axis=1)]
    return np.where(valid.any(axis=1)[:, None], best, np.nan)


def hypothesis_weights(rec, t: int, num_detections: int) -> tuple[np.ndarray, float]:
    """Summed hypothesis weight per detection slot of frame t, and the predict-only weight.

    Args:
        rec: a `TrackRecord` (or `Track`) with ``weights`` and ``det_index``.
        t: the frame.
        num_detections: M, the detection slots of the frame.

    Returns:
        ``(per_slot [M], predict_only)``; zeros when the record has no hypotheses.
    """
    per_slot = np.zeros(num_detections)
    if rec.weights is None or rec.det_index is None:
        return per_slot, 0.0
    w = np.asarray(rec.weights[t], dtype=np.float64)
    d = np.asarray(rec.det_index[t], dtype=np.int64)
    used = (w > 0) & (d >= 0) & (d < num_detections)
    np.add.at(per_slot, d[used], w[used])
    predict_only = float(w[(w > 0) & (d < 0)].sum())
    return per_slot, predict_only


# ---------------------------------------------------------------------------------------------
# drawing primitives (in place, on H x W x 3 uint8 RGB)


def _corners(box) -> tuple[int, int, int, int] | None:
    cx, cy, w, h = (float(v) for v in box)
    if not all(np.isfinite([cx, cy, w, h])):
        return None
    return (
        int(round(cx - w / 2)),
        int(round(cy - h / 2)),
        int(round(cx + w / 2)),
        int(round(cy + h / 2)),
    )


def _blend_rect(img, corners, color, alpha: float) -> None:
    """Fill a rectangle with ``color`` at opacity ``alpha`` (clipped to the image)."""
    x0, y0, x1, y1 = corners
    h, w = img.shape[:2]
    x0, x1 = max(x0, 0), min(x1, w)
    y0, y1 = max(y0, 0), min(y1, h)
    if x1 <= x0 or y1 <= y0 or alpha <= 0:
        return
    roi = img[y0:y1, x0:x1].astype(np.float32)
    roi += alpha * (np.asarray(color, np.float32) - roi)
    img[y0:y1, x0:x1] = roi.astype(np.uint8)


def _alpha_rectangle(img, corners, color, thickness: int, alpha: float) -> None:
    """A rectangle outline at opacity ``alpha``, blended only over its own bounding box."""
    cv2 = _cv2()
    x0, y0, x1, y1 = corners
    h, w = img.shape[:2]
    pad = thickness + 1
    rx0, ry0 = max(min(x0, x1) - pad, 0), max(min(y0, y1) - pad, 0)
    rx1, ry1 = min(max(x0, x1) + pad + 1, w), min(max(y0, y1) + pad + 1, h)
    if rx1 <= rx0 or ry1 <= ry0:
        return
    roi = img[ry0:ry1, rx0:rx1]
    drawn = roi.copy()
    cv2.rectangle(drawn, (x0 - rx0, y0 - ry0), (x1 - rx0, y1 - ry0), color, thickness, cv2.LINE_AA)
    img[ry0:ry1, rx0:rx1] = (roi * (1 - alpha) + drawn * alpha).astype(np.uint8)


def _dashed_rect(img, corners, color, thickness: int, dash: int = 8) -> None:
    cv2 = _cv2()
    x0, y0, x1, y1 = corners
    for (ax, ay), (bx, by) in (
        ((x0, y0), (x1, y0)),
        ((x1, y0), (x1, y1)),
        ((x1, y1), (x0, y1)),
        ((x0, y1), (x0, y0)),
    ):
        length = max(abs(bx - ax), abs(by - ay))
        for s in range(0, max(length, 1), 2 * dash):
            e = min(s + dash, length)
            f0, f1 = s / max(length, 1), e / max(length, 1)
            p = (int(ax + (bx - ax) * f0), int(ay + (by - ay) * f0))
            q = (int(ax + (bx - ax) * f1), int(ay + (by - ay) * f1))
            cv2.line(img, p, q, color, thickness, cv2.LINE_AA)


def _font_scale(img) -> float:
    return float(np.clip(img.shape[0] / 900.0, 0.32, 1.0))


def _label(
    img, text: str, org, color, *, scale: float | None = None, bg=(0, 0, 0), above: bool = True
) -> None:
    """Text with a dark background box; ``org`` is the box corner it hangs from."""
    cv2 = _cv2()
    scale = _font_scale(img) if scale is None else scale
    thick = 1
    (tw, th), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, thick)
    x, y = int(org[0]), int(org[1])
    h, w = img.shape[:2]
    x = int(np.clip(x, 0, max(w - tw - 2, 0)))
    top = y - th - base - 2 if above else y
    top = int(np.clip(top, 0, max(h - th - base - 2, 0)))
    _blend_rect(img, (x, top, x + tw + 2, top + th + base + 2), bg, 0.6)
    cv2.putText(
        img, text, (x + 1, top + th + 1), cv2.FONT_HERSHEY_SIMPLEX, scale, color, thick, cv2.LINE_AA
    )


def _trail(img, centres: np.ndarray, color, thickness: int) -> None:
    """Polyline of centres, oldest faintest (blended towards the image) and thinnest."""
    cv2 = _cv2()
    n = len(centres)
    for i in range(1, n):
        p, q = centres[i - 1], centres[i]
        if not (np.isfinite(p).all() and np.isfinite(q).all()):
            continue
        a = i / (n - 1) if n > 1 else 1.0
        p = (int(round(p[0])), int(round(p[1])))
        q = (int(round(q[0])), int(round(q[1])))
        t = max(1, int(round(thickness * (0.4 + 0.6 * a))))
        x0, x1 = sorted((p[0], q[0]))
        y0, y1 = sorted((p[1], q[1]))
        pad = t + 1
        h, w = img.shape[:2]
        rx0, ry0 = max(x0 - pad, 0), max(y0 - pad, 0)
        rx1, ry1 = min(x1 + pad + 1, w), min(y1 + pad + 1, h)
        if rx1 <= rx0 or ry1 <= ry0:
            continue
        roi = img[ry0:ry1, rx0:rx1]
        drawn = roi.copy()
        cv2.line(drawn, (p[0] - rx0, p[1] - ry0), (q[0] - rx0, q[1] - ry0), color, t, cv2.LINE_AA)
        alpha = 0.15 + 0.85 * a
        img[ry0:ry1, rx0:rx1] = (roi * (1 - alpha) + drawn * alpha).astype(np.uint8)


def _header(img, text: str, title: str | None = None) -> None:
    """A dark bar on top: ``text`` on the left, ``title`` on the right; shrinks to fit."""
    cv2 = _cv2()
    font = cv2.FONT_HERSHEY_SIMPLEX
    scale = _font_scale(img) * 1.1
    full = text + ("    " + title if title else "")
    while scale > 0.3 and cv2.getTextSize(full, font, scale, 1)[0][0] > img.shape[1] - 12:
        scale *= 0.9
    (_, th), base = cv2.getTextSize(full, font, scale, 1)
    bar = th + base + 8
    _blend_rect(img, (0, 0, img.shape[1], bar), COLORS["header"], 0.65)
    cv2.putText(img, text, (6, th + 4), font, scale, COLORS["text"], 1, cv2.LINE_AA)
    if title:
        (tw, _), _ = cv2.getTextSize(title, font, scale, 1)
        cv2.putText(
            img,
            title,
            (img.shape[1] - tw - 6, th + 4),
            font,
            scale,
            (255, 235, 120),
            1,
            cv2.LINE_AA,
        )


# ---------------------------------------------------------------------------------------------
# panels


def _draw_detections(img, boxes, scores, *, labels: bool, color=None, alpha: float = 1.0):
    cv2 = _cv2()
    color = COLORS["detection"] if color is None else color
    for box, score in zip(boxes, scores, strict=True):
        c = _corners(box)
        if c is None:
            continue
        if alpha >= 1.0:
            cv2.rectangle(img, c[:2], c[2:], color, 1, cv2.LINE_AA)
        else:
            _alpha_rectangle(img, c, color, 1, alpha)
        if labels:
            _label(img, f"{score:.2f}", (c[0], c[1]), color)


def _frame_dets(dets, t):
    if dets is None or t >= dets.num_frames:
        return np.zeros((0, 4)), np.zeros(0), np.zeros(0, dtype=np.int64)
    valid = np.asarray(dets.valid[t], dtype=bool)
    slots = np.flatnonzero(valid)
    return (
        np.asarray(dets.boxes[t], dtype=np.float64)[slots],
        np.asarray(dets.scores[t], dtype=np.float64)[slots],
        slots,
    )


def _draw_truth(img, gt, t):
    if gt is None or t >= len(gt):
        return
    c = _corners(gt[t])
    if c is not None:
        _dashed_rect(img, c, COLORS["truth"], 1, dash=4)


def _dots(img, centres: np.ndarray, color, radius: int) -> None:
    """Fading dots at centres (oldest faintest): a trail that jumps stays readable."""
    cv2 = _cv2()
    n = len(centres)
    for i, p in enumerate(centres):
        if not np.isfinite(p).all():
            continue
        a = (i + 1) / n
        c = (int(round(p[0])), int(round(p[1])))
        r = max(1, int(round(radius * (0.5 + 0.5 * a))))
        x0, y0, x1, y1 = _clip_box(img, (c[0] - r - 1, c[1] - r - 1, c[0] + r + 2, c[1] + r + 2))
        if x1 <= x0 or y1 <= y0:
            continue
        roi = img[y0:y1, x0:x1]
        drawn = roi.copy()
        cv2.circle(drawn, (c[0] - x0, c[1] - y0), r, color, -1, cv2.LINE_AA)
        alpha = 0.2 + 0.8 * a
        img[y0:y1, x0:x1] = (roi * (1 - alpha) + drawn * alpha).astype(np.uint8)


def _clip_box(img, corners):
    h, w = img.shape[:2]
    x0, y0, x1, y1 = corners
    return max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)


def _raw_panel(img, t, dets, raw_top, gt, trail: int):
    cv2 = _cv2()
    boxes, scores, _ = _frame_dets(dets, t)
    _draw_truth(img, gt, t)
    _draw_detections(img, boxes, scores, labels=True)
    lo = max(0, t - trail + 1)
    thick = max(2, int(round(img.shape[0] / 160)))
    _dots(img, raw_top[lo : t + 1, :2], COLORS["raw_top"], thick + 1)
    c = _corners(raw_top[t]) if t < len(raw_top) else None
    if c is not None:
        cv2.rectangle(img, c[:2], c[2:], COLORS["raw_top"], thick, cv2.LINE_AA)
    n = len(scores)
    best = f", top {scores.max():.2f}" if n else ""
    _header(img, f"frame {t}  detections {n}{best}", "raw detector")


def _filtered_panel(img, t, dets, rec, gt, trail: int, *, labels: bool, title: str | None):
    cv2 = _cv2()
    boxes, scores, _ = _frame_dets(dets, t)
    _draw_truth(img, gt, t)
    _draw_detections(img, boxes, scores, labels=labels, alpha=1.0 if labels else 0.45)
    tracking = t < rec.num_frames and bool(rec.tracking[t])
    # hypotheses: the detections they were updated with, opacity = summed weight
    m = 0 if dets is None or t >= dets.num_frames else int(dets.max_detections)
    per_slot, predict_only = hypothesis_weights(rec, t, m) if tracking and m else (np.zeros(m), 0.0)
    if tracking and m:
        order = np.argsort(-per_slot)[:8]
        all_boxes = np.asarray(dets.boxes[t], dtype=np.float64)
        for s in order:
            a = float(per_slot[s])
            if a < 0.02:
                break
            c = _corners(all_boxes[s])
            if c is None:
                continue
            _blend_rect(img, c, COLORS["hypothesis"], 0.3 * a)
            _alpha_rectangle(img, c, COLORS["hypothesis"], 1, 0.3 + 0.7 * a)
    thick = max(2, int(round(img.shape[0] / 120)))
    lo = max(0, t - trail + 1)
    if rec.num_frames:
        hi = min(t + 1, rec.num_frames)
        centres = np.where(rec.tracking[lo:hi, None], rec.map_box[lo:hi, :2], np.nan)
        _trail(img, centres, COLORS["map"], max(1, thick - 1))
    header = f"frame {t}  "
    if tracking:
        if rec.mixture_box is not None:
            c = _corners(rec.mixture_box[t])
            if c is not None:
                cv2.rectangle(img, c[:2], c[2:], COLORS["mixture"], 1, cv2.LINE_AA)
        c = _corners(rec.map_box[t])
        updated = rec.det_index is None or int(rec.det_index[t, 0]) >= 0
        if c is not None:
            if updated:
                cv2.rectangle(img, c[:2], c[2:], COLORS["map"], thick, cv2.LINE_AA)
            else:
                _dashed_rect(img, c, COLORS["map"], thick)
            _label(
                img,
                "track" if updated else "track (predicted)",
                (c[0], c[3]),
                COLORS["map"],
                above=False,
            )
        header += f"hypotheses {int(rec.n_active[t])}  MAP w {float(rec.map_weight[t]):.2f}"
        if predict_only > 0.005:
            header += f"  predict-only {predict_only:.2f}"
    else:
        header += "no track"
    _header(img, header, title)


def render_frame(
    frame: np.ndarray,
    t: int,
    dets=None,
    track=None,
    *,
    gt=None,
    side_by_side: bool = False,
    trail: int = TRAIL,
    raw_top=None,
) -> np.ndarray:
    """Draw frame t's overlay on a copy of ``frame`` (H x W x 3 uint8 RGB).

    Args:
        frame: the video frame.
        t: its index (0-based).
        dets: the `Detections` the track was computed from (None: draw no detections).
        track: a `Track` or `TrackRecord` (None: draw only the detections).
        gt: optional [T, 4] ground-truth boxes (cx, cy, w, h), NaN where absent.
        side_by_side: return ``[raw | filtered]`` (twice as wide).
        trail: frames of centre trail to draw.
        raw_top: `top_detection_boxes` of ``dets`` (computed when None; pass it when
            drawing many frames).

    Returns:
        The overlay frame, ``uint8`` RGB.
    """
    img = np.ascontiguousarray(frame, dtype=np.uint8)
    rec = None if track is None else _track_record(track)
    if raw_top is None and dets is not None and side_by_side:
        raw_top = top_detection_boxes(dets)
    if rec is None:
        from mhekf_jax.io.tracks import TrackRecord

        rec = TrackRecord(
            np.zeros((0, 4)), np.zeros((0, 4, 4)), np.zeros(0, bool), np.zeros(0, np.int64)
        )
    if not side_by_side:
        out = img.copy()
        _filtered_panel(out, t, dets, rec, gt, trail, labels=True, title=None)
        return out
    left, right = img.copy(), img.copy()
    _raw_panel(left, t, dets, raw_top if raw_top is not None else np.zeros((0, 4)), gt, trail)
    _filtered_panel(right, t, dets, rec, gt, trail, labels=False, title="MHEKF")
    sep = max(1, img.shape[1] // 320)
    left[:, -sep:] = 0
    return np.concatenate([left, right], axis=1)


def render_video(
    frames: Iterable[np.ndarray],
    dets,
    track,
    out_path: str | os.PathLike,
    *,
    fps: float = 30.0,
    side_by_side: bool = False,
    gt=None,
    trail: int = TRAIL,
    num_frames: int | None = None,
    scale: float | None = None,
    progress: bool | None = None,
) -> int:
    """Stream ``frames`` into an overlay mp4 at ``out_path`` (written atomically).

    Args:
        frames: an iterable of RGB frames (a `mhekf_jax.video.VideoReader`, a generator).
        dets: the `Detections` the track was computed from.
        track: a `Track` or `TrackRecord` of the same sequence.
        out_path: the ``.mp4`` to write.
        fps: its frame rate.
        side_by_side: raw | filtered panels (see the module docstring).
        gt: optional [T, 4] ground truth to draw.
        trail: length of the centre trails (frames).
        num_frames: stop after this many frames (default: all that ``frames`` yields).
        scale: resize the frames (and everything drawn) by this factor before drawing, so
            that small videos get legible labels; see `auto_scale`. None or 1: as they are.
        progress: progress on stderr (`mhekf_jax.progress.Bar`): None, a bar only on a
            terminal; True, also a summary line elsewhere; False, nothing.

    Returns:
        The number of frames written.

    Example:
        >>> import tempfile, mhekf_jax as mk
        >>> dets, gt = mk.synthetic.make_scenario("easy", seed=0, num_frames=4, image_size=(64, 48))
        >>> frames = (np.zeros((48, 64, 3), np.uint8) for _ in range(4))
        >>> out = Path(tempfile.mkdtemp()) / "o.mp4"
        >>> render_video(frames, dets, mk.track(dets, capacity=4), out, side_by_side=True)
        4
    """

    rec = _track_record(track)
    if scale is not None and scale != 1:
        if not (np.isfinite(scale) and scale > 0):
            raise ValueError(f"scale must be a positive number, got {scale!r}")
        dets, rec, gt = _scaled(dets, rec, gt, float(scale))
    raw_top = top_detection_boxes(dets) if dets is not None else np.zeros((0, 4))
    total = num_frames if num_frames is not None else rec.num_frames

    def draw(frame, t):
        return render_frame(
            frame, t, dets, rec, gt=gt, side_by_side=side_by_side, trail=trail, raw_top=raw_top
        )

    return _write_video(frames, draw, out_path, fps, num_frames, scale, total, progress)


def _write_video(frames, draw, out_path, fps, num_frames, scale, total, progress) -> int:
    """Resize (``scale``), draw (``draw(frame, t)``) and write each frame to ``out_path``
    (atomically, `mhekf_jax.viz.video.VideoWriter`); returns how many were written."""
    from mhekf_jax.viz.video import VideoWriter

    count = 0
    writer = None
    bar = Bar(total, "rendering", unit="frames", progress=progress)
    try:
        for frame in frames:
            if num_frames is not None and count >= num_frames:
                break
            if scale is not None and scale != 1:
                frame = _resize(frame, scale)
            img = draw(frame, count)
            if writer is None:
                writer = VideoWriter(out_path, fps=fps, size=(img.shape[1], img.shape[0]))
                writer.__enter__()
            writer.write(img)
            count += 1
            bar.update()
    except BaseException as e:
        bar.close(failed=True)
        if writer is not None:
            writer.__exit__(type(e), e, e.__traceback__)
        raise
    bar.close(failed=writer is None)
    if writer is None:
        raise ValueError(f"no frames to render into {out_path}")
    writer.__exit__(None, None, None)
    return count


def id_color(ident: int) -> tuple[int, int, int]:
    """A stable, bright RGB colour for object id ``ident`` (golden-ratio steps in hue, so
    consecutive ids differ strongly; the same id gets the same colour in every frame and file).

    Example:
        >>> id_color(1) == id_color(1), id_color(1) != id_color(2)
        (True, True)
    """
    import colorsys

    h = (0.13 + 0.618033988749895 * int(ident)) % 1.0
    r, g, b = colorsys.hsv_to_rgb(h, 0.85, 1.0)
    return int(r * 255), int(g * 255), int(b * 255)


def render_objects_frame(frame: np.ndarray, t: int, objects, *, dets=None, trail: int = TRAIL):
    """Draw frame t of a multi-object record: every object's box in its id's colour
    (`id_color`) with its id and score, a fading trail of its centre, and (if ``dets``) the
    raw detections thin. ``objects`` is a `mhekf_jax.io.objects.ObjectRecord`.

    Example:
        >>> from mhekf_jax.io.objects import ObjectRecord
        >>> rec = ObjectRecord([[(1, np.array([20., 20, 10, 10]), 0.9)]], {})
        >>> render_objects_frame(np.zeros((48, 64, 3), np.uint8), 0, rec).shape
        (48, 64, 3)
    """
    img = np.ascontiguousarray(frame, dtype=np.uint8).copy()
    if dets is not None and t < dets.num_frames:
        boxes, scores, _ = _frame_dets(dets, t)
        _draw_detections(img, boxes, scores, labels=False, alpha=0.6)
    cv2 = _cv2()
    frames = objects.frames
    current = frames[t] if t < len(frames) else []
    for ident, box, _score in current:
        color = id_color(ident)
        past = []
        for u in range(max(0, t - trail + 1), t + 1):
            match = [b for i, b, _ in frames[u] if i == ident]
            past.append(match[0][:2] if match else np.full(2, np.nan))
        if len(past) > 1:
            _trail(img, np.asarray(past), color, 2)
        c = _corners(box)
        if c is None:
            continue
        c = _clip_box(img, c)
        cv2.rectangle(img, c[:2], c[2:], color, 2, cv2.LINE_AA)
        _label(img, f"{ident}", (c[0], c[1]), color)
    _header(img, f"frame {t}  objects {len(current)}")
    return img


def render_objects_video(
    frames: Iterable[np.ndarray],
    objects,
    out_path: str | os.PathLike,
    *,
    dets=None,
    fps: float = 30.0,
    trail: int = TRAIL,
    num_frames: int | None = None,
    scale: float | None = None,
    progress: bool | None = None,
) -> int:
    """Stream ``frames`` into an mp4 of every object (`render_objects_frame`), atomically.
    Returns the number of frames written; ``progress`` as for `render_video`."""
    from mhekf_jax.io.objects import ObjectRecord

    s = 1.0 if scale is None else float(scale)
    if not (np.isfinite(s) and s > 0):
        raise ValueError(f"scale must be a positive number, got {scale!r}")
    if s != 1:
        objects = ObjectRecord(
            [[(i, b * s, sc) for i, b, sc in f] for f in objects.frames], objects.metadata
        )
        if dets is not None:
            w, h = dets.image_size
            size = (int(round(w * s)), int(round(h * s)))
            dets = dets.replace(boxes=np.asarray(dets.boxes) * s, image_size=size)
    total = num_frames if num_frames is not None else objects.num_frames

    def draw(frame, t):
        return render_objects_frame(frame, t, objects, dets=dets, trail=trail)

    return _write_video(frames, draw, out_path, fps, num_frames, s, total, progress)


def auto_scale(size: tuple[int, int], min_height: int = 480) -> float:
    """An integer upscaling factor that makes frames of ``size`` (W, H) at least
    ``min_height`` pixels tall (1 for frames that already are).

    Example:
        >>> auto_scale((360, 240)), auto_scale((854, 480)), auto_scale((160, 100))
        (2.0, 1.0, 5.0)
    """
    return float(max(1, math.ceil(min_height / max(int(size[1]), 1))))


def _resize(frame: np.ndarray, scale: float) -> np.ndarray:
    cv2 = _cv2()
    h, w = frame.shape[:2]
    size = (max(1, int(round(w * scale))), max(1, int(round(h * scale))))
    return cv2.resize(np.ascontiguousarray(frame), size, interpolation=cv2.INTER_LINEAR)


def _scaled(dets, rec, gt, s: float):
    """Copies of detections, track and ground truth with every box scaled by ``s``."""
    import dataclasses

    if dets is not None:
        w, h = dets.image_size
        dets = dets.replace(
            boxes=np.asarray(dets.boxes) * s, image_size=(int(round(w * s)), int(round(h * s)))
        )
    rec = dataclasses.replace(
        rec,
        map_box=rec.map_box * s,
        map_cov=rec.map_cov * s * s,
        mixture_box=None if rec.mixture_box is None else rec.mixture_box * s,
    )
    if gt is not None:
        gt = np.asarray(gt, dtype=np.float64) * s
    return dets, rec, gt


# ---------------------------------------------------------------------------------------------
# trajectory plot


def plot_trajectory(
    dets, track, out_path: str | os.PathLike, *, gt=None, title: str | None = None
) -> Path:
    """PNG of raw detection centres vs the filtered track over time (and GT if given).

    Three panels: x(t) and y(t) of every valid detection (dots, darker = higher score), the
    highest-scoring detection per frame (orange) and the MAP track (green, with a ±2σ band
    where a covariance is known), and the image-plane path. Written atomically with
    matplotlib's Agg backend.

    Args:
        dets: the `Detections`.
        track: a `Track` or `TrackRecord`.
        out_path: the ``.png`` to write.
        gt: optional [T, 4] ground truth (cx, cy, w, h).
        title: figure title (default: the query and detector of ``dets``).

    Returns:
        The path.

    Example:
        >>> import tempfile, mhekf_jax as mk
        >>> dets, gt = mk.synthetic.make_scenario("easy", seed=0, num_frames=4, image_size=(64, 48))
        >>> out = plot_trajectory(dets, mk.track(dets, capacity=4), Path(tempfile.mkdtemp())
        ...                       / "t.png", gt=gt)
        >>> out.stat().st_size > 0
        True
    """
    from matplotlib.figure import Figure  # no pyplot: Figure.savefig renders with Agg

    from mhekf_jax.io import atomic_path

    rec = _track_record(track)
    t_len = rec.num_frames
    boxes = np.asarray(dets.boxes, dtype=np.float64)
    valid = np.asarray(dets.valid, dtype=bool)
    scores = np.asarray(dets.scores, dtype=np.float64)
    tt = np.broadcast_to(np.arange(boxes.shape[0])[:, None], valid.shape)
    raw_top = top_detection_boxes(dets)
    frames = np.arange(t_len)
    map_box = np.where(rec.tracking[:, None], rec.map_box, np.nan)
    std = np.sqrt(np.clip(np.diagonal(rec.map_cov, axis1=1, axis2=2)[:, :2], 0, None))

    fig = Figure(figsize=(13, 4.2), dpi=100, layout="constrained")
    axes = fig.subplots(1, 3, gridspec_kw={"width_ratios": [1.2, 1.2, 1]})
    w_img, h_img = dets.image_size
    for k, (ax, name) in enumerate(
        zip(axes[:2], ("x (centre, px)", "y (centre, px)"), strict=True)
    ):
        ax.scatter(
            tt[valid],
            boxes[..., k][valid],
            s=6,
            c=scores[valid],
            cmap="Blues",
            vmin=-0.3,
            vmax=1.0,
            linewidths=0,
            label="detections (darker: higher score)",
        )
        ax.scatter(
            np.arange(len(raw_top)),
            raw_top[:, k],
            s=9,
            marker="x",
            color="tab:orange",
            linewidths=0.8,
            label="top-score detection",
        )
        if gt is not None:
            ax.plot(
                np.arange(len(gt)),
                np.asarray(gt)[:, k],
                color="black",
                lw=1.2,
                ls="--",
                label="ground truth",
            )
        ok = np.isfinite(std[:, k])
        ax.fill_between(
            frames,
            np.where(ok, map_box[:, k] - 2 * std[:, k], np.nan),
            np.where(ok, map_box[:, k] + 2 * std[:, k], np.nan),
            color="tab:green",
            alpha=0.25,
            lw=0,
        )
        ax.plot(frames, map_box[:, k], color="tab:green", lw=2, label="MHEKF (MAP) ± 2σ")
        ax.set_xlabel("frame")
        ax.set_ylabel(name)
        ax.set_xlim(0, max(t_len - 1, 1))
        ax.set_ylim(0, w_img if k == 0 else h_img)
        if k == 1:
            ax.invert_yaxis()
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best", fontsize=7, framealpha=0.8)
    ax = axes[2]
    ax.scatter(
        boxes[..., 0][valid],
        boxes[..., 1][valid],
        s=5,
        c=scores[valid],
        cmap="Blues",
        vmin=-0.3,
        vmax=1.0,
        linewidths=0,
    )
    if gt is not None:
        ax.plot(np.asarray(gt)[:, 0], np.asarray(gt)[:, 1], color="black", lw=1.2, ls="--")
    ax.plot(map_box[:, 0], map_box[:, 1], color="tab:green", lw=2)
    ax.set_xlim(0, w_img)
    ax.set_ylim(h_img, 0)
    ax.set_aspect("equal")
    ax.set_title("image plane", fontsize=9)
    ax.set_xlabel("x (px)")
    ax.set_ylabel("y (px)")
    if title is None:
        title = f"query {dets.query!r}" + (f", detector {dets.detector}" if dets.detector else "")
    fig.suptitle(title, fontsize=10)
    with atomic_path(out_path) as tmp:
        fig.savefig(tmp, format="png")
    return Path(out_path)
