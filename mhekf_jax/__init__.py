"""mhekf-jax: a Multi-Hypothesis Extended Kalman Filter in JAX for open-vocabulary tracking.

Noisy per-frame detections of one text query go in (`Detections`); one smooth, consistent
track comes out (`track` -> `Track`). See SPEC.md for the filter's contract.

Example:
    >>> import mhekf_jax as mk
    >>> dets, gt = mk.synthetic.make_scenario("easy", seed=0)
    >>> out = mk.track(dets, mk.Params.default(dets.image_size), capacity=16)
    >>> out.map_box.shape
    (150, 4)
"""

from __future__ import annotations

import importlib

from mhekf_jax import models
from mhekf_jax.detections import Detections
from mhekf_jax.filter import init, make_config, run, step, track
from mhekf_jax.params import FilterConfig, Params, grid_params
from mhekf_jax.state import FilterState, Frame, Track

__version__ = "0.1.0"

_LAZY_MODULES = {
    "reference", "synthetic", "io", "detect", "metrics", "groundtruth", "baselines", "sweep",
    "video", "render", "trackio", "demo", "cli", "smooth", "fit", "multi", "appearance",
}
_LAZY_ATTRS = {
    "load_detections": "io",
    "save_detections": "io",
    "make_detector": "detect",
    "detect_frames": "detect",
    "load_groundtruth": "groundtruth",
    "evaluate": "metrics",
    "track_many": "multi",
    "stack_detections": "multi",
}

__all__ = [
    "Detections",
    "appearance",
    "FilterConfig",
    "FilterState",
    "Frame",
    "Params",
    "Track",
    "grid_params",
    "init",
    "evaluate",
    "fit",
    "load_detections",
    "load_groundtruth",
    "make_config",
    "models",
    "multi",
    "reference",
    "run",
    "save_detections",
    "smooth",
    "stack_detections",
    "step",
    "synthetic",
    "track",
    "track_many",
]


def __getattr__(name):
    # Submodules that pull in more than the core are imported on first use.
    if name in _LAZY_MODULES:
        return importlib.import_module(f"mhekf_jax.{name}")
    if name in _LAZY_ATTRS:
        return getattr(importlib.import_module(f"mhekf_jax.{_LAZY_ATTRS[name]}"), name)
    raise AttributeError(f"module 'mhekf_jax' has no attribute {name!r}")
