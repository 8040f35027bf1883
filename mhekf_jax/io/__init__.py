"""Files: detections (`detections`: npz, MOTChallenge, COCO), tracks (`tracks`: JSON, MOT,
CSV), and the atomic writes both use (`atomic`).

Example:
    >>> from mhekf_jax.io import FORMATS
    >>> FORMATS
    ('npz', 'mot', 'coco')
"""

from mhekf_jax.io.atomic import (
    atomic_open,
    atomic_path,
    atomic_paths,
    atomic_write_bytes,
    atomic_write_text,
)
from mhekf_jax.io.detections import (
    EXTENSIONS,
    FORMATS,
    SCORE_TRANSFORMS,
    load_detections,
    read_seqinfo,
    save_detections,
    transform_scores,
)
from mhekf_jax.io.objects import ObjectRecord, load_objects, mot_rows, save_objects

__all__ = [
    "EXTENSIONS",
    "ObjectRecord",
    "FORMATS",
    "SCORE_TRANSFORMS",
    "atomic_open",
    "atomic_path",
    "atomic_paths",
    "atomic_write_bytes",
    "atomic_write_text",
    "load_detections",
    "load_objects",
    "mot_rows",
    "read_seqinfo",
    "save_detections",
    "save_objects",
    "transform_scores",
]
