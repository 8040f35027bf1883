"""Detector front-end: frames + a text query -> `mhekf_jax.Detections` (issue 4).

Five detectors (`DETECTORS`), built by `make_detector`:

* ``grounding-dino-sam``: Grounding DINO boxes refined by SAM to their masks' tight boxes
  (the paper's pipeline); ``grounding-dino`` without SAM; ``owlv2``. These need torch and
  transformers and the weights (hub id or local folder; offline without them they raise
  `DetectorUnavailable` with one sentence saying how to provide them).
* ``hog`` (people) and ``haar-face`` (faces): OpenCV, no download.

A detector is called on a list of H x W x 3 uint8 RGB frames and returns one
``(boxes_xyxy [n, 4] original pixels, scores [n] in [0, 1])`` per frame. `detect_frames`
streams a video through one in batches with progress on stderr and writes the `Detections` file
as it goes.

Nothing heavy is imported here: cv2, torch and transformers load when a detector is built.

Example:
    >>> import numpy as np
    >>> from mhekf_jax.detect import detect_frames, make_detector
    >>> det = make_detector("haar-face", "face")
    >>> frames = [np.full((60, 80, 3), 128, np.uint8)] * 2
    >>> dets = detect_frames(frames, det, image_size=(80, 60), fps=30, progress=False)
    >>> dets.num_frames, dets.query
    (2, 'face')
"""

from __future__ import annotations

from mhekf_jax.detect.detector import (
    Detector,
    DetectorUnavailable,
    logistic_score,
    parse_resize,
    resized_size,
)
from mhekf_jax.detect.masks import MaskStore, load_masks, save_masks
from mhekf_jax.detect.registry import DETECTORS, detector_options, make_detector
from mhekf_jax.detect.stream import detect_frames

__all__ = [
    "DETECTORS",
    "Detector",
    "DetectorUnavailable",
    "MaskStore",
    "detect_frames",
    "detector_options",
    "load_masks",
    "logistic_score",
    "make_detector",
    "parse_resize",
    "resized_size",
    "save_masks",
]
