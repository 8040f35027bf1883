"""`make_detector`: build a detector by name, checking its options before anything loads."""

from __future__ import annotations

import inspect

from mhekf_jax.detect.detector import Detector, Resize

DETECTORS = ("grounding-dino-sam", "grounding-dino", "owlv2", "hog", "haar-face")
"""Detector names, open-vocabulary first; "hog" and "haar-face" need no download."""

DEFAULT_QUERIES = {"hog": "person", "haar-face": "face"}


def _classes():
    from mhekf_jax.detect.opencv_detectors import HaarFaceDetector, HogDetector
    from mhekf_jax.detect.transformers_detectors import GroundingDinoDetector, Owlv2Detector

    return {
        "grounding-dino-sam": (GroundingDinoDetector, {"sam": True}),
        "grounding-dino": (GroundingDinoDetector, {"sam": False}),
        "owlv2": (Owlv2Detector, {}),
        "hog": (HogDetector, {}),
        "haar-face": (HaarFaceDetector, {}),
    }


def detector_options(name: str) -> tuple[str, ...]:
    """The keyword options ``make_detector(name, ...)`` accepts besides the common ones.

    Example:
        >>> detector_options("hog")
        ('max_detections', 'nms_iou', 'win_stride', 'padding', 'scale', 'hit_threshold', \
'score_center', 'score_scale')
    """
    cls, fixed = _lookup(name)
    common = {"query", "model_id", "device", "score_threshold", "resize", "batch_size"}
    params = inspect.signature(cls.__init__).parameters
    return tuple(p for p in params if p != "self" and p not in common and p not in fixed)


def _lookup(name: str):
    table = _classes()
    if name not in table:
        raise ValueError(f"unknown detector {name!r}; choose one of {', '.join(DETECTORS)}")
    return table[name]


def make_detector(
    name: str,
    query: str | None = None,
    *,
    model_id: str | None = None,
    device: str | None = None,
    score_threshold: float = 0.0,
    resize: Resize = None,
    batch_size: int = 4,
    **opts,
) -> Detector:
    """Build the detector called ``name`` for a text query.

    Args:
        name: one of `DETECTORS`: "grounding-dino-sam", "grounding-dino", "owlv2", "hog",
            "haar-face".
        query: the text query; "hog" defaults to "person", "haar-face" to "face".
        model_id: hub id or local folder of the weights (for "haar-face": a cascade XML);
            default the detector's own ("IDEA-Research/grounding-dino-tiny", ...).
        device: torch device for the transformers detectors; default cuda when available,
            else cpu. The OpenCV detectors run on the CPU and ignore it.
        score_threshold: keep detections scoring strictly above it.
        resize: None, a float scale factor (2.0) or an int long side in pixels (640); boxes
            are always returned in original pixels (`parse_resize` reads "2x" / "640").
        batch_size: frames per forward pass.
        **opts: per-detector options (`detector_options`): ``max_detections`` (16),
            ``nms_iou``; ``sam_model_id`` and ``keep_masks`` for "grounding-dino-sam";
            ``win_stride``, ``scale``, ... for "hog"; ``min_neighbors``, ... for "haar-face";
            ``score_center`` / ``score_scale`` of the OpenCV score mapping.

    Raises:
        ValueError: unknown name or option, or a bad option value (one line).
        DetectorUnavailable: the weights or packages are missing (one sentence saying how to
            provide them).

    Example:
        >>> det = make_detector("hog", resize=2.0)
        >>> det.name, det.query, det.batch_size
        ('hog', 'person', 4)
    """
    cls, fixed = _lookup(name)
    allowed = detector_options(name)
    unknown = sorted(set(opts) - set(allowed))
    if unknown:
        raise ValueError(
            f"detector {name!r} has no option {unknown[0]!r}; its options are {', '.join(allowed)}"
        )
    if query is None:
        if name not in DEFAULT_QUERIES:
            raise ValueError(f"detector {name!r} needs a text query")
        query = DEFAULT_QUERIES[name]
    kwargs = dict(score_threshold=score_threshold, resize=resize, batch_size=batch_size)
    params = inspect.signature(cls.__init__).parameters
    if "device" in params:
        kwargs["device"] = device
    if model_id is not None:
        if "model_id" not in params:
            raise ValueError(f"detector {name!r} takes no model id (it has built-in weights)")
        kwargs["model_id"] = model_id
    return cls(query, **kwargs, **fixed, **opts)
