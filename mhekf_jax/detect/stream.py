"""Streaming frames through a detector into a `Detections` file, with progress on stderr.

`detect_frames` reads frames one at a time from any iterable (a video reader), runs the
detector on ``detector.batch_size`` of them at once, and keeps only the small per-frame
results, so a video is never held in memory. With ``out_path`` it writes the detections of
the frames done so far every ``checkpoint_every`` frames, at the end, and when interrupted
(Ctrl-C or an error), always atomically through `mhekf_jax.save_detections`: the file on disk
is a complete, loadable `Detections` of a prefix of the video at every moment.
"""

from __future__ import annotations

import os
from collections.abc import Iterable

import numpy as np

from mhekf_jax.core.detections import Detections
from mhekf_jax.detect.detector import Detector, check_frame
from mhekf_jax.progress import Bar


def detect_frames(
    frames: Iterable[np.ndarray],
    detector: Detector,
    *,
    image_size: tuple[int, int],
    fps: float,
    num_frames: int | None = None,
    progress: bool | None = None,
    out_path: str | os.PathLike | None = None,
    checkpoint_every: int = 25,
    masks_path: str | os.PathLike | None = None,
) -> Detections:
    """Run ``detector`` over a stream of frames and collect a `Detections`.

    Args:
        frames: H x W x 3 uint8 RGB arrays, all of size ``image_size``.
        detector: from `make_detector`; frames go through it ``detector.batch_size`` at a time.
        image_size: (W, H) of every frame.
        fps: the video's frame rate (stored in the result).
        num_frames: the expected count, for the progress bar (None: unknown).
        progress: progress on stderr (`mhekf_jax.progress.Bar`): None, a bar only on a
            terminal; True, also a summary line elsewhere; False, nothing.
        out_path: write the detections here (any format `mhekf_jax.save_detections` knows)
            every ``checkpoint_every`` frames, at the end, and on interruption.
        checkpoint_every: frames between intermediate writes (0: only at the end).
        masks_path: with a detector that keeps masks (``grounding-dino-sam`` with
            ``keep_masks=True``), write them here (see `mhekf_jax.detect.masks`), at the same
            moments as ``out_path``.

    Returns:
        The detections, T = number of frames read, boxes in original pixels.

    Raises:
        ValueError: a frame is not H x W x 3 uint8 of ``image_size`` (naming the frame), or
            ``masks_path`` is given for a detector that keeps no masks.

    Example:
        >>> from mhekf_jax.detect import make_detector
        >>> frames = (np.zeros((48, 64, 3), np.uint8) for _ in range(3))
        >>> dets = detect_frames(frames, make_detector("hog", "person"), image_size=(64, 48),
        ...                      fps=25, progress=False)
        >>> dets.num_frames, dets.detector
        (3, 'hog')
    """
    from mhekf_jax.io import save_detections

    w, h = (int(v) for v in image_size)
    if masks_path is not None and not (detector.makes_masks and detector.keep_masks):
        raise ValueError(
            f"masks_path needs a detector that keeps masks (grounding-dino-sam with "
            f"keep_masks=True); {detector.name!r} keeps none"
        )
    store = None
    if masks_path is not None:
        from mhekf_jax.detect.masks import MaskStore

        store = MaskStore((w, h))
    results: list[tuple[np.ndarray, np.ndarray]] = []
    batch: list[np.ndarray] = []
    bar = Bar(num_frames, f"detect [{detector.name}]", unit="frames", progress=progress)
    last_saved = 0

    def build() -> Detections:
        return Detections.from_frames(
            results,
            image_size=(w, h),
            box_format="xyxy",
            fps=fps,
            query=detector.query,
            detector=detector.name,
        )

    def save() -> None:
        nonlocal last_saved
        if out_path is not None:
            save_detections(build(), out_path)
        if store is not None:
            store.save(masks_path)
        last_saved = len(results)

    def run_batch() -> None:
        out = detector(batch)
        results.extend(out)
        if store is not None:
            for m in detector.last_masks:
                store.append(m)
        bar.update(len(batch))
        batch.clear()
        if checkpoint_every and len(results) - last_saved >= checkpoint_every:
            save()

    finished = False
    try:
        for t, frame in enumerate(frames):
            frame = check_frame(frame, t)
            if frame.shape[:2] != (h, w):
                raise ValueError(
                    f"frame {t}: size {frame.shape[1]}x{frame.shape[0]} differs from "
                    f"image_size {w}x{h}"
                )
            batch.append(frame)
            if len(batch) == detector.batch_size:
                run_batch()
        if batch:
            run_batch()
        finished = True
    finally:
        bar.close(failed=not finished)
        if finished or len(results) > last_saved:
            save()  # the end, or what was done before an interruption
    return build()
