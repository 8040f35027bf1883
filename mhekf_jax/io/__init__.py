"""Files: detections (`detections`: npz, MOTChallenge, COCO), tracks (`tracks`: JSON, MOT,
CSV), and the atomic writes both use (`atomic`).

Example:
    >>> from mhekf_jax.io import FORMATS
    >>> FORMATS
    ('npz', 'mot', 'coco')
"""

from mhekf_jax.io.atomic import atomic_open, atomic_path, atomic_write_bytes, atomic_write_text
from mhekf_jax.io.detections import (
    EXTENSIONS,
    FORMATS,
    SCORE_TRANSFORMS,
    load_detections,
    read_seqinfo,
    save_detections,
    transform_scores,
)

__all__ = [
    "EXTENSIONS",
    "FORMATS",
    "SCORE_TRANSFORMS",
    "atomic_open",
    "atomic_path",
    "atomic_write_bytes",
    "atomic_write_text",
    "load_detections",
    "read_seqinfo",
    "save_detections",
    "transform_scores",
]
