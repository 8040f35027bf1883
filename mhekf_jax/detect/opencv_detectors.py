"""Detectors that need no download: OpenCV's HOG people detector and its Haar face cascade.

Both give raw weights on their own scales; `logistic_score` maps them to [0, 1] with constants
measured on the frames in ``shared/data`` (OpenCV 4.14, all detections pooled, people who are
not the tracked target counted as true detections of the query):

=========  =======================================  ===================  ==================
detector   raw weight                               seen (10/50/90 %)    mapping
=========  =======================================  ===================  ==================
hog        SVM margin of the window (``weights``)   0.48 / 1.05 / 1.54   center 1.0, s 0.25
haar-face  ``levelWeights`` of the last stage       1.58 / 4.55 / 8.04   center 4.5, s 1.5
=========  =======================================  ===================  ==================

The center is the pooled median and the scale puts the 10th and 90th percentiles near 0.1 and
0.9 (s = (q90 - q10) / (2 ln 9)). HOG was pooled over OTB Crossing at 2x and 3x, DAVIS
breakdance at 0.5x and 1x and bmx-trees at 1x (200 detections, weights 0.07 to 2.0); Haar over
OTB Soccer at 1x and 0.5x and DAVIS breakdance at 1x (211 detections, weights -0.65 to 11.2).
``score_center=`` and ``score_scale=`` override them.

HOG's window is 64 x 128 pixels: people smaller than that need ``resize`` > 1 (OTB Crossing's
pedestrian, 13-22 x 31-53 px, needs 2x-3x). Both run on the CPU; ``device`` is ignored.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from mhekf_jax.detect.detector import (
    Detector,
    DetectorUnavailable,
    FrameResult,
    Resize,
    logistic_score,
    resized_size,
)

HOG_SCORE_CENTER = 1.0
HOG_SCORE_SCALE = 0.25
HAAR_SCORE_CENTER = 4.5
HAAR_SCORE_SCALE = 1.5
HAAR_FACE_CASCADE = "haarcascade_frontalface_default.xml"

_PERSON_WORDS = {
    "person", "persons", "people", "pedestrian", "pedestrians", "human", "humans", "man",
    "men", "woman", "women", "child", "children", "boy", "girl", "player", "dancer", "walker",
    "runner", "rider", "body", "athlete", "skater",
}  # fmt: skip
_FACE_WORDS = {"face", "faces", "head", "heads"}


def _import_cv2():
    try:
        import cv2
    except ImportError:
        raise DetectorUnavailable(
            "OpenCV is not installed: pip install opencv-python-headless"
        ) from None
    return cv2


def _warn_query(name: str, query: str, words: set[str], finds: str) -> None:
    if not set(query.lower().replace(".", " ").replace(",", " ").split()) & words:
        warnings.warn(
            f"the {name} detector finds {finds} whatever the query; {query!r} is kept as a label",
            UserWarning,
            stacklevel=4,
        )


def _resize_frame(cv2, frame: np.ndarray, resize: Resize) -> tuple[np.ndarray, float, float]:
    """The frame resized, and the factors (sx, sy) from original to resized pixels."""
    h, w = frame.shape[:2]
    nw, nh = resized_size(w, h, resize)
    if (nw, nh) == (w, h):
        return frame, 1.0, 1.0
    interp = cv2.INTER_AREA if nw * nh < w * h else cv2.INTER_LINEAR
    return cv2.resize(frame, (nw, nh), interpolation=interp), nw / w, nh / h


def _rects_to_xyxy(rects, sx: float, sy: float) -> np.ndarray:
    r = np.asarray(rects, dtype=np.float64).reshape(-1, 4)
    return np.stack(
        [r[:, 0] / sx, r[:, 1] / sy, (r[:, 0] + r[:, 2]) / sx, (r[:, 1] + r[:, 3]) / sy], axis=-1
    )


class HogDetector(Detector):
    """OpenCV's HOG + linear SVM people detector (Dalal & Triggs), default "person" model.

    Score = ``logistic_score(weight, score_center, score_scale)`` (see the module docstring).

    Example:
        >>> det = HogDetector("person", resize=2.0)
        >>> boxes, scores = det([np.zeros((48, 64, 3), np.uint8)])[0]
        >>> boxes.shape, scores.shape
        ((0, 4), (0,))
    """

    name = "hog"

    def __init__(
        self,
        query: str = "person",
        *,
        score_threshold: float = 0.0,
        resize: Resize = None,
        batch_size: int = 4,
        max_detections: int | None = 16,
        nms_iou: float | None = None,
        win_stride: int = 8,
        padding: int = 8,
        scale: float = 1.05,
        hit_threshold: float = 0.0,
        score_center: float = HOG_SCORE_CENTER,
        score_scale: float = HOG_SCORE_SCALE,
    ):
        """Build the detector.

        Args:
            query: recorded as given; a query that names no person warns.
            win_stride: window step in pixels (of the resized frame).
            padding: border padding in pixels added around each window.
            scale: step between pyramid levels.
            hit_threshold: SVM margin a window needs (OpenCV's ``hitThreshold``).
            score_center, score_scale: the logistic score mapping.
            Others: see `Detector`.
        """
        super().__init__(
            query,
            score_threshold=score_threshold,
            resize=resize,
            batch_size=batch_size,
            max_detections=max_detections,
            nms_iou=nms_iou,
        )
        _warn_query(self.name, self.query, _PERSON_WORDS, "upright people")
        self._cv2 = cv2 = _import_cv2()
        self._hog = cv2.HOGDescriptor()
        self._hog.setSVMDetector(cv2.HOGDescriptor_getDefaultPeopleDetector())
        self._params = dict(
            hitThreshold=float(hit_threshold),
            winStride=(int(win_stride), int(win_stride)),
            padding=(int(padding), int(padding)),
            scale=float(scale),
        )
        self._score = (float(score_center), float(score_scale))

    def raw_weights(self, frame: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(boxes [n, 4] xyxy original pixels, raw SVM weights [n]) of one RGB frame."""
        img, sx, sy = _resize_frame(self._cv2, frame, self.resize)
        win_w, win_h = self._hog.winSize
        if img.shape[0] < win_h or img.shape[1] < win_w:  # no window fits (and OpenCV crashes)
            return np.zeros((0, 4)), np.zeros(0)
        rects, weights = self._hog.detectMultiScale(img, **self._params)
        return _rects_to_xyxy(rects, sx, sy), np.asarray(weights, dtype=np.float64).reshape(-1)

    def _detect_batch(self, frames: list[np.ndarray]) -> list[FrameResult]:
        out = []
        for frame in frames:
            boxes, weights = self.raw_weights(frame)
            out.append((boxes, logistic_score(weights, *self._score)))
        return out


class HaarFaceDetector(Detector):
    """OpenCV's Viola-Jones Haar cascade, by default the frontal-face one.

    Runs ``detectMultiScale3(..., outputRejectLevels=True)`` on the grey frame and scores each
    box by ``logistic_score(levelWeight, score_center, score_scale)`` (see the module
    docstring). ``model_id`` may name another cascade: an XML file, or a file name in
    ``cv2.data.haarcascades`` (``haarcascade_fullbody.xml``); the score constants were measured
    for the frontal-face cascade.

    Example:
        >>> det = HaarFaceDetector("face")
        >>> boxes, scores = det([np.zeros((48, 64, 3), np.uint8)])[0]
        >>> boxes.shape
        (0, 4)
    """

    name = "haar-face"

    def __init__(
        self,
        query: str = "face",
        *,
        model_id: str | None = None,
        score_threshold: float = 0.0,
        resize: Resize = None,
        batch_size: int = 4,
        max_detections: int | None = 16,
        nms_iou: float | None = None,
        scale_factor: float = 1.1,
        min_neighbors: int = 3,
        min_size: int = 0,
        score_center: float = HAAR_SCORE_CENTER,
        score_scale: float = HAAR_SCORE_SCALE,
    ):
        """Build the detector.

        Args:
            query: recorded as given; a query that names no face warns (default cascade only).
            model_id: a cascade XML path or a name in ``cv2.data.haarcascades``.
            scale_factor: step between pyramid levels.
            min_neighbors: overlapping raw hits a detection needs.
            min_size: smallest box side, in original-frame pixels.
            score_center, score_scale: the logistic score mapping.
            Others: see `Detector`.

        Raises:
            DetectorUnavailable: the cascade file cannot be loaded.
        """
        super().__init__(
            query,
            score_threshold=score_threshold,
            resize=resize,
            batch_size=batch_size,
            max_detections=max_detections,
            nms_iou=nms_iou,
        )
        self._cv2 = cv2 = _import_cv2()
        name = model_id or HAAR_FACE_CASCADE
        path = Path(name).expanduser()
        if not path.is_file():
            path = Path(cv2.data.haarcascades) / name
        self._cascade = cv2.CascadeClassifier(str(path)) if path.is_file() else None
        if self._cascade is None or self._cascade.empty():
            raise DetectorUnavailable(
                f"Haar cascade {name!r} could not be loaded: give a cascade XML file or a name "
                f"from cv2.data.haarcascades such as {HAAR_FACE_CASCADE}"
            )
        self.model_id = str(path)
        if model_id is None:
            _warn_query(self.name, self.query, _FACE_WORDS, "frontal faces")
        self._scale_factor = float(scale_factor)
        self._min_neighbors = int(min_neighbors)
        self._min_size = int(min_size)
        self._score = (float(score_center), float(score_scale))

    def raw_weights(self, frame: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(boxes [n, 4] xyxy original pixels, raw level weights [n]) of one RGB frame."""
        cv2 = self._cv2
        img, sx, sy = _resize_frame(cv2, frame, self.resize)
        grey = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
        side = round(self._min_size * min(sx, sy))
        rects, _levels, weights = self._cascade.detectMultiScale3(
            grey,
            scaleFactor=self._scale_factor,
            minNeighbors=self._min_neighbors,
            minSize=(side, side),
            outputRejectLevels=True,
        )
        return _rects_to_xyxy(rects, sx, sy), np.asarray(weights, dtype=np.float64).reshape(-1)

    def _detect_batch(self, frames: list[np.ndarray]) -> list[FrameResult]:
        out = []
        for frame in frames:
            boxes, weights = self.raw_weights(frame)
            out.append((boxes, logistic_score(weights, *self._score)))
        return out
