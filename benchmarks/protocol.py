"""The single-target protocol on five real MOT15 sequences, importable by benchmark scripts.

Sequences: TUD-Campus and TUD-Stadtmitte (``shared/data/mot15-tud``), ADL-Rundle-6,
ETH-Sunnyday and PETS09-S2L1 (``shared/data/mot15-more``): real Faster R-CNN detections (the
SORT authors'), MOT15 ground truth, five image sizes / frame rates between them.

Protocol (as `benchmarks/eval_real.py` does it on TUD): every ground-truth id annotated in
>= `MIN_FRAMES` frames is a target (rows with conf 0, the MOTChallenge "ignore" entries, are
left out by `mhekf_jax.data.groundtruth`, both when counting and when loading); a target's
case is `mhekf_jax.analysis.sweep.single_target`: the frames from its first to its last
ground-truth frame, started from its first ground-truth box, with every detection of a frame
as a measurement (the other people are real distractors). Image size and frame rate come
from each sequence's ``seqinfo.ini``.

Example::

    from benchmarks import protocol            # or: sys.path.insert(0, "benchmarks")
    for name in protocol.SEQUENCES:
        for case in protocol.cases(name):
            out = my_tracker(case.dets, init_box=case.init_box)
            print(name, protocol.score(out.boxes, out.tracking, case.gt)["auc"])
"""

from __future__ import annotations

import functools
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from mhekf_jax import metrics  # noqa: E402
from mhekf_jax.analysis.sweep import SweepCase, single_target  # noqa: E402
from mhekf_jax.data.groundtruth import load_groundtruth, mot_track_lengths  # noqa: E402
from mhekf_jax.io import load_detections, read_seqinfo  # noqa: E402

__all__ = [
    "DATA",
    "MIN_FRAMES",
    "MORE",
    "SEQUENCES",
    "TUD",
    "cases",
    "detections",
    "gt_path",
    "padded",
    "score",
    "seqinfo",
    "target_ids",
]

DATA = ROOT.parent / "shared" / "data"
if not DATA.exists():
    DATA = Path("/work/shared/data")

MIN_FRAMES = 40
TUD = ("TUD-Campus", "TUD-Stadtmitte")
MORE = ("ADL-Rundle-6", "ETH-Sunnyday", "PETS09-S2L1")
#: sequence name -> its data folder (``det/det.txt``, ``gt/gt.txt``, ``seqinfo.ini``)
SEQUENCES: dict[str, Path] = {
    **{s: DATA / "mot15-tud" / s for s in TUD},
    **{s: DATA / "mot15-more" / s for s in MORE},
}

#: the metrics `score` returns (those of `mhekf_jax.metrics.evaluate`)
METRICS = ("auc", "precision20", "mean_iou", "frames_lost")


def _root(name: str) -> Path:
    if name not in SEQUENCES:
        raise KeyError(f"unknown sequence {name!r}; sequences: {', '.join(SEQUENCES)}")
    return SEQUENCES[name]


@functools.cache
def seqinfo(name: str) -> dict:
    """``{"name", "image_size": (W, H), "fps", "num_frames"}`` from the sequence's seqinfo.ini.

    Read from its imWidth, imHeight, frameRate and seqLength; a missing field is an error.
    """
    path = _root(name) / "seqinfo.ini"
    info = read_seqinfo(path)
    for key in ("image_size", "fps", "num_frames"):
        if key not in info:
            raise ValueError(f"{path}: no {key} (imWidth/imHeight, frameRate, seqLength)")
    return {"name": info.get("name", name), **info}


def gt_path(name: str) -> Path:
    return _root(name) / "gt" / "gt.txt"


@functools.cache
def detections(name: str):
    """The sequence's `Detections` (``det/det.txt``), with its seqinfo image size and fps."""
    info = seqinfo(name)
    return load_detections(
        _root(name) / "det" / "det.txt",
        image_size=info["image_size"],
        fps=info["fps"],
        num_frames=info["num_frames"],
    )


@functools.cache
def target_ids(name: str) -> tuple[int, ...]:
    """The ids annotated (conf != 0) in >= `MIN_FRAMES` frames, in id order."""
    return tuple(i for i, n in mot_track_lengths(gt_path(name)).items() if n >= MIN_FRAMES)


def cases(name: str) -> list[SweepCase]:
    """One `SweepCase` per target of `target_ids` (same order): cropped dets, gt, init box."""
    dets = detections(name)
    return [
        single_target(
            dets, load_groundtruth(gt_path(name), target_id=i, num_frames=dets.num_frames)
        )
        for i in target_ids(name)
    ]


def padded(d, t_len: int, m: int):
    """``d`` with empty frames appended and padding slots added (SPEC §1: no effect).

    The filter is causal, so the first T outputs are unchanged; one shape per group of
    sequences means one compilation instead of one per target.
    """
    t, k = d.num_frames, d.max_detections
    boxes = np.zeros((t_len, m, 4))
    scores = np.zeros((t_len, m))
    valid = np.zeros((t_len, m), bool)
    boxes[:t, :k], scores[:t, :k], valid[:t, :k] = d.boxes, d.scores, d.valid
    return d.replace(boxes=boxes, scores=scores, valid=valid)


def score(boxes, tracking, gt) -> dict[str, float]:
    """OTB metrics of one track: success AUC, precision@20 px, mean IoU, frames lost.

    Args:
        boxes: [T, 4] reported (cx, cy, w, h), NaN where there is none.
        tracking: [T] bool, False where the tracker reports no box (a failure), or None
            (then a frame tracks where its box is finite).
        gt: [T, 4] ground truth, NaN rows where the target is absent (left out).
    """
    boxes = np.asarray(boxes, np.float64)
    if tracking is None:
        tracking = np.isfinite(boxes).all(-1)
    return metrics.evaluate(boxes, np.asarray(gt, np.float64), tracking=np.asarray(tracking, bool))
