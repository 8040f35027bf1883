"""Leave-one-sequence-out (LOSO) evaluation of filter configurations, with peers on the same cases.

The fixed split (every sequence one vote; written into every results file):

* **real** (`REAL`): the five MOT15 sequences of `benchmarks/protocol.py` with their public
  Faster R-CNN detections; each ground-truth id of >= 40 frames is a target.
* **sim-real** (`SIM_REAL`): real trajectories through the project's simulated detector
  (`mhekf_jax.data.synthetic.detect_trajectories`, detector knobs `SIM_DETECTOR`): OTB
  crossing and soccer (``groundtruth_rect.txt``; OTB gives no frame rate, 30 fps is
  assumed), DAVIS 2016 bmx-trees and breakdance (mask boxes; 24 fps assumed, DAVIS 2016's
  capture rate) and the ground-truth tracks of the five MOT15 sequences ("TUD-Campus/sim",
  ...: each target's ground-truth track is the target, every other ground-truth id of the
  sequence a look-alike detected exactly like it; the sequence's fps and image size). MOT
  ground truth also covers occluded people, so those stay detectable.
* **synthetic** (`SYNTHETIC`): the motion presets ``fast``, ``turns``, ``jumps``, ``zoom``,
  ``camera`` (`mhekf_jax.data.synthetic.MOTION_PRESETS`) and ``clutter``, ``occlusion``,
  ``distractors``, seeds `SYNTHETIC_SEEDS` (not the seeds 0-3 the defaults were calibrated on).

Cases: a real or sim-real target is started from its first ground-truth frame, and from 1/3
and 2/3 of its span when at least `MIN_FRAMES` frames remain (the start moves to the next
frame with ground truth), initialised with the ground-truth box there and scored from there
to its last ground-truth frame. A synthetic world is one case from frame 0.

Score of a case: mean IoU over its frames with ground truth (no box or not tracking: IoU 0)
and success AUC (`mhekf_jax.metrics`). A sequence's score is the mean over its cases, the
overall score the mean over sequences.

API::

    import robust                                    # with benchmarks/ on sys.path
    seqs = robust.sequences(quick=False)             # {name: [Case]}
    res = robust.run_candidate(seqs, robust.library_defaults,
                               dict(capacity=16, context=16))   # {name: {"mean_iou", "auc"}}
    robust.loso({"a": {s: r["mean_iou"] for s, r in res.items()}, ...})
    robust.run_peers(seqs)                           # the installed peers, same cases

`run_candidate` pads every case to a (T, M) bucket (T a power of two >= 64, M a multiple of
8; padding frames at the end change nothing, the filter is causal) and runs each bucket's
cases, in chunks of a fixed size, under one ``jax.vmap`` inside one ``jax.jit`` (detections,
init boxes and Params batched per case), so one compile per (bucket, static keywords).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import sys
import time
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
for _p in (str(ROOT), str(HERE)):
    if _p not in sys.path:
        sys.path.insert(0, _p)

import protocol  # noqa: E402

from mhekf_jax.core.detections import Detections  # noqa: E402
from mhekf_jax.data import synthetic  # noqa: E402
from mhekf_jax.data.groundtruth import load_groundtruth, mot_track_lengths  # noqa: E402

__all__ = [
    "GROUPS",
    "MIN_FRAMES",
    "REAL",
    "SIM_DETECTOR",
    "SIM_REAL",
    "SYNTHETIC",
    "SYNTHETIC_SEEDS",
    "Case",
    "loso",
    "mean_over",
    "run_candidate",
    "run_peers",
    "sequences",
    "split",
]

DATA = protocol.DATA
MIN_FRAMES = 40  # a later start needs at least this many frames left
START_FRACTIONS = (0.0, 1 / 3, 2 / 3)

REAL = ("TUD-Campus", "TUD-Stadtmitte", "ADL-Rundle-6", "ETH-Sunnyday", "PETS09-S2L1")
OTB_FPS = 30.0  # OTB has no frame rate: assumed
DAVIS_FPS = 24.0  # DAVIS 2016 (captured at 24 fps)
#: sim-real sequence -> (kind of source, path, fps or None for the MOT seqinfo)
SIM_REAL_SOURCES = {
    "otb-crossing": ("otb", DATA / "otb-crossing", OTB_FPS),
    "otb-soccer": ("otb", DATA / "otb-soccer", OTB_FPS),
    "davis-bmx-trees": ("davis", DATA / "davis2016" / "Annotations" / "480p" / "bmx-trees", 24.0),
    "davis-breakdance": (
        "davis",
        DATA / "davis2016" / "Annotations" / "480p" / "breakdance",
        DAVIS_FPS,
    ),
    **{f"{s}/sim": ("mot", s, None) for s in REAL},
}
SIM_REAL = tuple(SIM_REAL_SOURCES)
SIM_SEED = 0  # seed of the simulated detector (the target's index is added for MOT)
#: the simulated detector of the sim-real group: that of the motion presets,
#: `synthetic.MOTION_DETECTOR` (5 % / 8 % box-relative centre / log-size noise, 5 % misses,
#: one clutter box per frame on average; `ScenarioConfig`'s defaults otherwise)
SIM_DETECTOR = synthetic.ScenarioConfig(name="sim-real detector", **synthetic.MOTION_DETECTOR)
SYNTHETIC = ("fast", "turns", "jumps", "zoom", "camera", "clutter", "occlusion", "distractors")
SYNTHETIC_SEEDS = (100, 101, 102, 103)
GROUPS = {"real": REAL, "sim-real": SIM_REAL, "synthetic": SYNTHETIC}

QUICK = {  # the --quick smoke subset: one sequence per source kind, first starts only
    "real": ("TUD-Campus",),
    "sim-real": ("otb-crossing", "TUD-Campus/sim"),
    "synthetic": ("turns", "clutter"),
}
QUICK_SEEDS = (100,)


@dataclasses.dataclass(frozen=True, eq=False)
class Case:
    """One single-target run: detections from the init frame on, init box, ground truth.

    ``gt`` is [T, 4] (cx, cy, w, h) with NaN rows where the target is absent; ``kind`` is the
    group ("real", "sim-real", "synthetic"); ``label`` says which target and start.
    """

    dets: Detections
    init_box: np.ndarray
    gt: np.ndarray
    kind: str
    label: str = ""


def split() -> dict:
    """The fixed split as plain data (for the results files)."""
    return {
        "groups": {k: list(v) for k, v in GROUPS.items()},
        "min_frames": MIN_FRAMES,
        "start_fractions": list(START_FRACTIONS),
        "sim_real_sources": {
            k: {"kind": a, "source": str(b), "fps": c} for k, (a, b, c) in SIM_REAL_SOURCES.items()
        },
        "sim_detector": dataclasses.asdict(SIM_DETECTOR),
        "sim_seed": SIM_SEED,
        "synthetic_seeds": list(SYNTHETIC_SEEDS),
        "otb_fps_assumed": OTB_FPS,
        "davis_fps_assumed": DAVIS_FPS,
    }


# -- building the cases -----------------------------------------------------------------------


def start_frames(gt: np.ndarray, quick: bool = False) -> list[tuple[int, int]]:
    """[(start, stop)) of a target's runs: its first ground-truth frame, and 1/3 and 2/3 of its
    span when >= `MIN_FRAMES` frames remain (moved to the next frame with ground truth)."""
    present = np.isfinite(gt).all(-1)
    idx = np.flatnonzero(present)
    if idx.size == 0:
        return []
    first, stop = int(idx[0]), int(idx[-1]) + 1
    out = []
    for f in START_FRACTIONS[:1] if quick else START_FRACTIONS:
        a = first + int(math.floor(f * (stop - first)))
        a = int(idx[np.searchsorted(idx, a)])
        if (f == 0.0 or stop - a >= MIN_FRAMES) and (a, stop) not in out:
            out.append((a, stop))
    return out


def _cases_of_target(dets: Detections, gt: np.ndarray, kind: str, label: str, quick: bool):
    return [
        Case(dets.slice_frames(a, b), gt[a].copy(), gt[a:b].copy(), kind, f"{label} @{a}")
        for a, b in start_frames(gt, quick)
    ]


@functools.cache
def _mot_tracks(name: str) -> dict[int, np.ndarray]:
    """Every ground-truth id of a MOT sequence -> its [T, 4] track (NaN where absent)."""
    t_len = protocol.seqinfo(name)["num_frames"]
    path = protocol.gt_path(name)
    return {
        i: load_groundtruth(path, target_id=i, num_frames=t_len) for i in mot_track_lengths(path)
    }


def _real(name: str, quick: bool) -> list[Case]:
    dets = protocol.detections(name)
    tracks = _mot_tracks(name)
    ids = protocol.target_ids(name)[: 2 if quick else None]
    out = []
    for i in ids:
        out += _cases_of_target(dets, tracks[i], "real", f"id {i}", quick)
    return out


def people(seq: str, case: Case) -> tuple[np.ndarray, int]:
    """Every ground-truth id of a real case's MOT sequence over the case's frames, [N, T, 4]
    (NaN where absent; ids in increasing order), and the target's row: from the case's label
    (``id <i> @<start>``, `_real`)."""
    target, start = case.label.split(" @")
    target, start = int(target.split()[1]), int(start)
    tracks = _mot_tracks(seq)
    ids = sorted(tracks)
    t_len = case.dets.num_frames
    return np.stack([tracks[i][start : start + t_len] for i in ids]), ids.index(target)


def _image_size(kind: str, path: Path) -> tuple[int, int]:
    from PIL import Image

    first = (
        sorted((path / "img").glob("*.jpg"))[0] if kind == "otb" else sorted(path.glob("*.png"))[0]
    )
    with Image.open(first) as im:
        return tuple(int(v) for v in im.size)


def _sim_real(name: str, quick: bool) -> list[Case]:
    kind, src, fps = SIM_REAL_SOURCES[name]
    if kind == "mot":
        info = protocol.seqinfo(src)
        tracks = _mot_tracks(src)
        ids = protocol.target_ids(src)[: 2 if quick else None]
        out = []
        for k, i in enumerate(ids):
            others = np.stack([g for j, g in tracks.items() if j != i])
            dets = synthetic.detect_trajectories(
                tracks[i],
                others,
                image_size=info["image_size"],
                fps=info["fps"],
                config=SIM_DETECTOR,
                seed=SIM_SEED + k,
            )
            out += _cases_of_target(dets, tracks[i], "sim-real", f"id {i}", quick)
        return out
    path = Path(src)
    gt = load_groundtruth(path / "groundtruth_rect.txt" if kind == "otb" else path)
    size = _image_size(kind, path)
    dets = synthetic.detect_trajectories(
        gt, image_size=size, fps=fps, config=SIM_DETECTOR, seed=SIM_SEED
    )
    return _cases_of_target(dets, gt, "sim-real", name, quick)


def _synthetic(preset: str, quick: bool) -> list[Case]:
    out = []
    for seed in QUICK_SEEDS if quick else SYNTHETIC_SEEDS:
        dets, gt = synthetic.make_scenario(preset, seed=seed)
        out.append(Case(dets, gt[0].copy(), gt, "synthetic", f"seed {seed}"))
    return out


def sequences(quick: bool = False) -> dict[str, list[Case]]:
    """The split's sequences, in `GROUPS` order: name -> its cases (see the module docstring).

    ``quick``: the smoke subset `QUICK` (first starts only, two targets per MOT sequence, one
    seed).
    """
    names = QUICK if quick else GROUPS
    build = {"real": _real, "sim-real": _sim_real, "synthetic": _synthetic}
    return {s: build[g](s, quick) for g, seqs in names.items() for s in seqs}


def group_of(seq: str) -> str:
    return next(g for g, seqs in GROUPS.items() if seq in seqs)


# -- running a candidate ----------------------------------------------------------------------

#: frame-count buckets: a case is padded to the first that holds it (beyond: a power of two).
#: Compiling (about 5-10 s per shape on 2 cores) costs far more than running padded frames
#: (about 30 000 case-frames / s), so few, coarse buckets.
T_BUCKETS = (256, 1024)
CHUNK = 512  # at most this many cases per compiled call
S_MULTIPLE = 16  # the case count of a call is padded to a multiple of this (empty cases)


def bucket_t(t: int) -> int:
    for b in T_BUCKETS:
        if t <= b:
            return b
    return 1 << math.ceil(math.log2(max(t, 1)))


def bucket_m(m: int) -> int:
    return 8 * max(1, math.ceil(m / 8))


def _stack_params(ps: list):
    import jax
    import jax.numpy as jnp

    return jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *ps)


@functools.cache
def _runner(static: tuple, with_evidence: bool = False, per_frame: bool = False):
    """The jitted batch function for these static keywords (jit caches each shape).

    Per case: mean IoU, success AUC and, ``with_evidence``, over the counted frames Σ log Z_t
    (the target's, `Track.log_evidence`) and Σ E_t (every object's,
    `Track.frame_log_evidence`); NaN without. ``per_frame``: instead the frames' MAP box,
    tracking flag, log Z_t and E_t ([T, 4], [T], [T], [T]).
    """
    import jax
    import jax.numpy as jnp

    from mhekf_jax.core.filter import track
    from mhekf_jax.eval import metrics

    kwargs = dict(static)
    outputs = ("map_box", "tracking")
    if with_evidence or per_frame:
        outputs += ("log_evidence", "frame_log_evidence")

    def one(p, boxes, scores, valid, gt, counted, init):
        d = Detections(boxes, scores, valid, (1, 1))  # image size unused: params are given
        out = track(d, p, init_box=init, outputs=outputs, **kwargs)
        if per_frame:
            return out.map_box, out.tracking, out.log_evidence, out.frame_log_evidence
        m = metrics.compute(out.map_box, gt, valid=counted, tracking=out.tracking)
        if not with_evidence:
            nan = jnp.full((), jnp.nan, m.mean_iou.dtype)
            return m.mean_iou, m.auc, nan, nan
        z = jnp.sum(jnp.where(counted, out.log_evidence, 0.0))
        e = jnp.sum(jnp.where(counted, out.frame_log_evidence, 0.0))
        return m.mean_iou, m.auc, z, e

    return jax.jit(jax.vmap(one))


def _static_key(track_kwargs: Mapping) -> tuple:
    bad = {"outputs", "init_box"} & set(track_kwargs)
    if bad:
        raise ValueError(f"track_kwargs may not set {sorted(bad)} (the harness sets them)")
    return tuple(sorted(track_kwargs.items()))


#: the columns of `_run_flat`'s result
IOU, AUC, TARGET_EV, FRAME_EV = range(4)


def _run_flat(
    flat: list, static: tuple, with_evidence: bool = False, per_frame: bool = False
) -> tuple[np.ndarray | list, list, int]:
    """Run (case, params) items in (T, M) buckets: [len(flat), 4] (mean IoU, AUC, Σ log Z_t,
    Σ E_t; the two sums NaN unless ``with_evidence``) in the order given, the buckets used
    and the number of compiled calls. ``per_frame``: instead of the array, a list with each
    item's `_runner` per-frame arrays, cut to its case's frames."""
    import jax

    fn = _runner(static, with_evidence, per_frame)
    by_t: dict[int, list] = {}
    for j, item in enumerate(flat):
        by_t.setdefault(bucket_t(item[0].dets.num_frames), []).append((j, *item))
    buckets = {  # one M per frame bucket: the largest of its cases
        (t, bucket_m(max(it[1].dets.max_detections for it in items))): items
        for t, items in by_t.items()
    }
    res = [None] * len(flat) if per_frame else np.full((len(flat), 4), np.nan)
    calls = 0
    for (t_len, m), items in sorted(buckets.items()):
        for i0 in range(0, len(items), CHUNK):
            chunk = items[i0 : i0 + CHUNK]
            n = len(chunk)
            size = S_MULTIPLE * math.ceil(n / S_MULTIPLE)
            boxes = np.zeros((size, t_len, m, 4))
            boxes[..., 2:] = 1.0
            scores = np.zeros((size, t_len, m))
            valid = np.zeros((size, t_len, m), bool)
            gt = np.full((size, t_len, 4), np.nan)
            counted = np.zeros((size, t_len), bool)
            init = np.tile([0.0, 0.0, 1.0, 1.0], (size, 1))
            plist = []
            for j, (_, c, p) in enumerate(chunk):
                t, k = c.dets.num_frames, c.dets.max_detections
                boxes[j, :t, :k] = c.dets.boxes
                scores[j, :t, :k] = c.dets.scores
                valid[j, :t, :k] = c.dets.valid
                gt[j, :t] = c.gt
                counted[j, :t] = True
                init[j] = c.init_box
                plist.append(p)
            plist += [plist[0]] * (size - n)
            out = fn(_stack_params(plist), boxes, scores, valid, gt, counted, init)
            calls += 1
            if per_frame:
                out = [np.asarray(x) for x in jax.block_until_ready(out)]
                for j, (idx, c, _) in enumerate(chunk):
                    res[idx] = tuple(x[j, : c.dets.num_frames] for x in out)
                continue
            vals = np.stack([np.asarray(x, np.float64) for x in jax.block_until_ready(out)], 1)
            for j, (idx, _, _) in enumerate(chunk):
                res[idx] = vals[j]
    return res, sorted(buckets), calls


def _flat_cases(cases_by_seq: Mapping[str, list[Case]], params_fn: Callable) -> list:
    """[(sequence, index, case, params)] with `params_fn` called once per sequence (again
    only for a case of another image size or frame rate)."""
    flat = []
    for seq, cases in cases_by_seq.items():
        if not cases:
            continue
        d0 = cases[0].dets
        params = params_fn(tuple(d0.image_size), float(d0.fps))
        for k, c in enumerate(cases):
            if tuple(c.dets.image_size) != tuple(d0.image_size) or c.dets.fps != d0.fps:
                params_k = params_fn(tuple(c.dets.image_size), float(c.dets.fps))
            else:
                params_k = params
            flat.append((seq, k, c, params_k))
    return flat


def _per_sequence(cases_by_seq, flat, iou, auc, per_case: bool) -> dict:
    by_seq = {seq: (np.full(len(cs), np.nan), np.full(len(cs), np.nan))
              for seq, cs in cases_by_seq.items()}  # fmt: skip
    for (seq, k, _, _), a, b in zip(flat, iou, auc, strict=True):
        by_seq[seq][0][k], by_seq[seq][1][k] = a, b
    res = {}
    for seq, (i, a) in by_seq.items():
        res[seq] = {
            "mean_iou": float(np.mean(i)) if len(i) else math.nan,
            "auc": float(np.mean(a)) if len(a) else math.nan,
            "n": len(i),
        }
        if per_case:
            res[seq]["per_case_iou"] = i.tolist()
            res[seq]["per_case_auc"] = a.tolist()
    return res


def library_defaults(image_size, fps):
    """`Params.default` at a case's image size and frame rate: the ``params_fn`` of
    `run_candidate` and `run_adaptive` for the library's own defaults."""
    import mhekf_jax as mk

    return mk.Params.default(image_size, fps=fps)


def run_candidate(
    cases_by_seq: Mapping[str, list[Case]],
    params_fn: Callable,
    track_kwargs: Mapping | None = None,
    *,
    per_case: bool = False,
) -> dict[str, dict]:
    """Score one configuration on every case: {sequence: {"mean_iou", "auc", "n"}}.

    Args:
        cases_by_seq: `sequences()`.
        params_fn: ``(image_size, fps) -> mhekf_jax.Params`` (called once per sequence).
        track_kwargs: static keywords passed straight to `mhekf_jax.track` (capacity,
            context, assoc, n_scan, model, ...; not ``outputs`` or ``init_box``).
        per_case: also return each case's scores (lists ``"per_case_iou"``, ``"per_case_auc"``).

    The result also holds ``"_timing"``: {"seconds", "calls", "buckets"} (first calls of a
    shape include its compile).
    """
    static = _static_key(track_kwargs or {})
    t0 = time.perf_counter()
    flat = _flat_cases(cases_by_seq, params_fn)
    vals, buckets, calls = _run_flat([(c, p) for _, _, c, p in flat], static)
    res = _per_sequence(cases_by_seq, flat, vals[:, IOU], vals[:, AUC], per_case)
    res["_timing"] = {"seconds": time.perf_counter() - t0, "calls": calls, "buckets": buckets}
    return res


def run_adaptive(
    cases_by_seq: Mapping[str, list[Case]],
    params_fn: Callable,
    track_kwargs: Mapping | None,
    settings: list[dict] | None = None,
    *,
    per_case: bool = False,
    fixed: bool = False,
) -> dict[str, dict[str, dict]]:
    """The sequence-level choice of `mhekf_jax.track_adaptive`, scored on every case.

    Each case runs once per setting of ``settings`` (default
    `mhekf_jax.analysis.adapt.settings_grid()`, the library's default grid; each one
    `mhekf_jax.analysis.adapt.scale_noise` of the case's `Params`), and for each rule of
    `mhekf_jax.analysis.adapt.EVIDENCES` the setting `adapt.choose_setting` keeps ("target":
    the largest Σ_t log Z_t; "frame": the largest Σ_t E_t; "blend": the largest
    Σ_t log Z_t + `adapt.FRAME_WEIGHT` · Σ_t E_t) is scored.
    "hindsight" is the best setting per case by mean IoU: a ceiling, not a tracker. With
    ``fixed``, ``"fixed LABEL"`` is every case at one setting of the grid. Returns
    {rule: {sequence: {"mean_iou", "auc", "n", ...}}}; each `EVIDENCES` rule's result also holds
    ``"_chosen"`` (how often each setting was kept, and with ``per_case`` each sequence's
    ``"per_case_setting"``), the "target" one ``"_timing"``.
    """
    from mhekf_jax.analysis.adapt import (
        EVIDENCES,
        choose_setting,
        rule_score,
        scale_noise,
        settings_grid,
    )

    settings = settings_grid() if settings is None else list(settings)
    static = _static_key(track_kwargs or {})
    t0 = time.perf_counter()
    flat = _flat_cases(cases_by_seq, params_fn)
    items = [(c, scale_noise(p, **s)) for _, _, c, p in flat for s in settings]
    vals, buckets, calls = _run_flat(items, static, with_evidence=True)
    vals = vals.reshape(len(flat), len(settings), 4)
    rows = np.arange(len(flat))
    labels = [
        f"{s['accel']:g}x{s['meas']:g}" + (f"s{s['size']:g}" if s.get("size", 1.0) != 1 else "")
        for s in settings
    ]
    out = {}
    columns = {"log_evidence": TARGET_EV, "frame_log_evidence": FRAME_EV}  # `_run_flat`'s
    for rule in EVIDENCES:
        score = rule_score({f: vals[..., c] for f, c in columns.items()}, rule)  # [cases, S]
        pick = np.array([choose_setting(score[r], settings)[0] for r in rows], int)
        out[rule] = _per_sequence(
            cases_by_seq, flat, vals[rows, pick, IOU], vals[rows, pick, AUC], per_case
        )
        out[rule]["_chosen"] = {lab: int(np.sum(pick == g)) for g, lab in enumerate(labels)}
        if per_case:
            for (seq, k, _, _), g in zip(flat, pick, strict=True):
                out[rule][seq].setdefault("per_case_setting", [None] * len(cases_by_seq[seq]))
                out[rule][seq]["per_case_setting"][k] = labels[g]
    if fixed:
        for g, lab in enumerate(labels):
            out[f"fixed {lab}"] = _per_sequence(
                cases_by_seq, flat, vals[:, g, IOU], vals[:, g, AUC], per_case
            )
    best = np.argmax(vals[..., IOU], axis=1)
    out["hindsight"] = _per_sequence(
        cases_by_seq, flat, vals[rows, best, IOU], vals[rows, best, AUC], per_case
    )
    out["target"]["_timing"] = {
        "seconds": time.perf_counter() - t0, "calls": calls, "buckets": buckets,
    }  # fmt: skip
    return out


def run_settings_frames(
    cases_by_seq: Mapping[str, list[Case]],
    params_fn: Callable,
    track_kwargs: Mapping | None,
    settings: list[dict] | None = None,
) -> tuple[list, list[dict]]:
    """Every case under every setting of ``settings`` (default the library's grid, as in
    `run_adaptive`), frame by frame: ([(sequence, index, case, {"box": [S, T, 4], "tracking":
    [S, T], "log_evidence": [S, T], "frame_log_evidence": [S, T]})], the settings)."""
    from mhekf_jax.analysis.adapt import scale_noise, settings_grid

    settings = settings_grid() if settings is None else list(settings)
    flat = _flat_cases(cases_by_seq, params_fn)
    items = [(c, scale_noise(p, **s)) for _, _, c, p in flat for s in settings]
    res, _, _ = _run_flat(items, _static_key(track_kwargs or {}), per_frame=True)
    out = []
    names = ("box", "tracking", "log_evidence", "frame_log_evidence")
    for n, (seq, k, c, _) in enumerate(flat):
        runs = res[n * len(settings) : (n + 1) * len(settings)]
        out.append((seq, k, c, {f: np.stack([r[i] for r in runs]) for i, f in enumerate(names)}))
    return out, settings


# -- peers ------------------------------------------------------------------------------------


def run_peers(
    cases_by_seq: Mapping[str, list[Case]], *, log: Callable[[str], None] | None = None
) -> tuple[dict[str, dict], dict[str, str]]:
    """Every peer of `benchmarks/eval_peers.py` that is installed, on the same cases.

    Returns ({peer: {sequence: {"mean_iou", "auc", "n", "errors"}, "_timing": ...}},
    {peer: why skipped}). The oracle (best detection by IoU with the ground truth) is a
    ceiling, not a tracker.
    """
    import warnings

    import eval_peers
    from peerlib import availability

    done, skipped = {}, {}
    for peer in eval_peers.peers(with_mhekf=False):
        why = availability(peer.packages, peer.modules)
        if why is not None:
            skipped[peer.name] = why
            continue
        t0 = time.perf_counter()
        res = {}
        for seq, cases in cases_by_seq.items():
            ious, aucs, errors = [], [], 0
            for c in cases:
                info = {"fps": float(c.dets.fps), "name": seq, "image_size": c.dets.image_size}
                try:
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore")
                        boxes, tracking = peer.run(c, info)
                    s = protocol.score(boxes, tracking, c.gt)
                except Exception:  # noqa: BLE001 - a failing case scores 0, and is counted
                    errors += 1
                    s = {"mean_iou": 0.0, "auc": 0.0}
                ious.append(s["mean_iou"])
                aucs.append(s["auc"])
            res[seq] = {
                "mean_iou": float(np.mean(ious)),
                "auc": float(np.mean(aucs)),
                "n": len(cases),
                "errors": errors,
            }
        res["_timing"] = {"seconds": time.perf_counter() - t0}
        done[peer.name] = res
        if log:
            log(f"peer {peer.name}: {res['_timing']['seconds']:.1f} s")
    return done, skipped


# -- aggregation ------------------------------------------------------------------------------


def mean_over(scores: Mapping[str, float], seqs) -> float:
    vals = [scores[s] for s in seqs if s in scores]
    return float(np.mean(vals)) if vals else math.nan


def loso(matrix: Mapping[str, Mapping[str, float]]) -> dict[str, tuple[str, float]]:
    """Leave one sequence out: for each sequence s, the candidate with the best mean over the
    OTHER sequences, and its score on s. Ties go to the earlier candidate.

    Args:
        matrix: {candidate: {sequence: score}} (higher is better; every candidate scored on
            the same sequences).

    Example:
        >>> m = {"a": {"x": 0.9, "y": 0.1, "z": 0.5}, "b": {"x": 0.2, "y": 0.6, "z": 0.6}}
        >>> loso(m)
        {'x': ('b', 0.2), 'y': ('a', 0.1), 'z': ('a', 0.5)}
    """
    cands = list(matrix)
    seqs = [s for s in next(iter(matrix.values())) if not s.startswith("_")]
    out = {}
    for s in seqs:
        rest = [r for r in seqs if r != s]
        best = max(cands, key=lambda c: (mean_over(matrix[c], rest), -cands.index(c)))
        out[s] = (best, float(matrix[best][s]))
    return out
