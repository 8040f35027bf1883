"""mhekf-jax: a Multi-Hypothesis Extended Kalman Filter in JAX for open-vocabulary tracking.

Noisy per-frame detections of one text query go in (`Detections`); one smooth, consistent
track comes out (`track` -> `Track`). See SPEC.md for the filter's contract and
docs/DESIGN.md for the layers of this package.

Every public name is imported here explicitly, except the modules that need OpenCV, torch or
transformers (`video`, `render`, `demo`, `detect`, `cli`), which load on first use.

Example:
    >>> import mhekf_jax as mk
    >>> dets, gt = mk.synthetic.make_scenario("easy", seed=0)
    >>> out = mk.track(dets, mk.Params.default(dets.image_size), capacity=16)
    >>> out.map_box.shape
    (150, 4)
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

from mhekf_jax import io, reference
from mhekf_jax.analysis import appearance, multi
from mhekf_jax.analysis.adapt import track_adaptive
from mhekf_jax.analysis.fit import fit
from mhekf_jax.analysis.multi import stack_detections, track_many
from mhekf_jax.analysis.objects import Objects, track_objects, track_objects_adaptive
from mhekf_jax.analysis.smooth import smooth
from mhekf_jax.analysis.sweep import sweep
from mhekf_jax.core import models
from mhekf_jax.core.detections import Detections
from mhekf_jax.core.filter import DEFAULT_REGIMES, init, make_config, run, step, track
from mhekf_jax.core.memory import InsufficientMemoryError
from mhekf_jax.core.params import FilterConfig, Params, grid_params
from mhekf_jax.core.types import FilterState, Frame, Track
from mhekf_jax.data import groundtruth, synthetic
from mhekf_jax.data.groundtruth import load_groundtruth
from mhekf_jax.eval import baselines, metrics
from mhekf_jax.eval.metrics import evaluate
from mhekf_jax.io import load_detections, save_detections
from mhekf_jax.io import tracks as trackio
from mhekf_jax.native import topk_backend

if TYPE_CHECKING:  # for editors and type checkers; at run time these load on first use
    from mhekf_jax import cli, detect
    from mhekf_jax.detect import detect_frames, make_detector
    from mhekf_jax.viz import demo, render, video

__version__ = "0.1.0"

_LAZY_MODULES = {
    "video": "mhekf_jax.viz.video",
    "render": "mhekf_jax.viz.render",
    "demo": "mhekf_jax.viz.demo",
    "detect": "mhekf_jax.detect",
    "cli": "mhekf_jax.cli",
}
_LAZY_ATTRS = {"make_detector": "mhekf_jax.detect", "detect_frames": "mhekf_jax.detect"}

__all__ = [
    "DEFAULT_REGIMES",
    "Detections",
    "FilterConfig",
    "FilterState",
    "Frame",
    "InsufficientMemoryError",
    "Objects",
    "Params",
    "Track",
    "appearance",
    "baselines",
    "cli",
    "demo",
    "detect",
    "detect_frames",
    "evaluate",
    "fit",
    "grid_params",
    "groundtruth",
    "init",
    "io",
    "load_detections",
    "load_groundtruth",
    "make_config",
    "make_detector",
    "metrics",
    "models",
    "multi",
    "reference",
    "render",
    "run",
    "save_detections",
    "smooth",
    "stack_detections",
    "step",
    "sweep",
    "synthetic",
    "topk_backend",
    "track",
    "track_adaptive",
    "track_objects",
    "track_objects_adaptive",
    "track_many",
    "trackio",
    "video",
]


def __getattr__(name):
    if name in _LAZY_MODULES:
        return importlib.import_module(_LAZY_MODULES[name])
    if name in _LAZY_ATTRS:
        return getattr(importlib.import_module(_LAZY_ATTRS[name]), name)
    raise AttributeError(f"module 'mhekf_jax' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__))
