"""Multi-object trackers side by side on MOT15 public detections, scored by TrackEval.

Protocol
--------
Sequences (`benchmarks/protocol.py`): the target sequences TUD-Campus and TUD-Stadtmitte
(``shared/data/mot15-tud``), then, reported apart as *other sequences / validation*,
ADL-Rundle-6, ETH-Sunnyday and PETS09-S2L1 (``shared/data/mot15-more``). Input: every row of the
sequence's ``det/det.txt`` (the public Faster R-CNN detections of the SORT authors, scores in
[0.5, 1]), nothing filtered here; frame rate and image size from its ``seqinfo.ini``.

Every tracker sees the same detections frame by frame and runs with its library's defaults,
given the sequence's frame rate where it takes one; no camera-motion compensation, no
appearance (ReID), nothing tuned:

============================  ===============================================================
row                           what runs
============================  ===============================================================
trackers SORT                 `trackers.SORTTracker(frame_rate=fps)`
trackers ByteTrack            `trackers.ByteTrackTracker(frame_rate=fps)`
trackers OC-SORT              `trackers.OCSORTTracker(frame_rate=fps)`
trackers BoT-SORT (no CMC)    `trackers.BoTSORTTracker(frame_rate=fps, enable_cmc=False)`
supervision ByteTrack         `supervision.ByteTrack(frame_rate=fps)` (``update_with_detections``)
motpy                         `motpy.MultiObjectTracker(dt=1/fps)`
norfair                       `norfair.Tracker(distance_function="iou", distance_threshold=0.9)`
                              (norfair has no default for these two; 0.9 with IoU is what its
                              own MOTChallenge demo uses; everything else default; norfair
                              takes no frame rate)
mhekf-jax (ours, online)      `mhekf_jax.track_objects(dets, params=None, objects=32)`
                              (``params=None``: ``Params.default(image_size, fps=fps)``)
mhekf-jax (ours) + offline    the same table, then `mhekf_jax.analysis.objects.refine(rows,
refine                        fps)` (tracklets linked across gaps of up to 2 s, gaps filled by
                              linear interpolation: offline, it uses later frames)
mhekf-jax adaptive (ours,     `mhekf_jax.track_objects_adaptive(dets, params=None,
online)                       objects=32).objects`: the noise scaling of the largest frame
                              evidence among 18 (issue 22's choice for every instance)
mhekf-jax adaptive (ours) +   the same, then `refine`: what ``mhekf track --all`` writes
offline refine
mhekf-jax adaptive (ours,     the same adaptive table, its ids re-identified causally
online, ids relinked)         (`mhekf_jax.analysis.objects.link_online` with the offline
                              step's 2 s and 0.5 box heights; each decision uses only the
                              frames up to it): what ``mhekf track --all --online`` writes
trackers BoT-SORT (no CMC)    BoT-SORT's table through the same `refine`: is a gain the
+ our offline refine          filter's or the offline step's?
============================  ===============================================================

The offline step's two settings (2 s, 0.5 box heights) were chosen on TUD-Campus and
PETS09-S2L1 only (a 4 x 3 grid, HOTA of ours), before any other sequence was scored with it.

The trackers of ``trackers`` and ``supervision`` get `supervision.Detections` (x0, y0, x1, y1,
confidence, class 0) and report the *detection* box of each detection their confirmed tracks
matched (id -1 = not reported); motpy and norfair report their Kalman box of every active
track; ours reports the box of every confirmed object on the frames it took a detection
(`mhekf_jax.io.mot_rows`). Each output is
written as MOTChallenge rows (1-based frames, x, y, w, h) and scored with
`mhekf_jax.eval.mot.evaluate_mot` (TrackEval, benchmark MOT15 rules: IoU >= 0.5, ground-truth
rows with conf 0 ignored, no distractor classes): HOTA, DetA, AssA (averaged over TrackEval's
19 IoU thresholds), IDF1, MOTA, IDSW, FP, FN. `mhekf_jax.eval.mot.motmetrics_scores`
(py-motmetrics) recomputes IDF1 / MOTA / IDSW / FP / FN independently as a check; the report
gives the largest disagreement.

Speed, in the same run: wall time of the tracking loop only (per frame: build the library's
detection objects from NumPy arrays, step, collect (id, box) pairs), file reading and scoring
excluded, after one untimed warm-up run of the whole sequence; the median of ``--repeats``
timed runs, in ms per frame. Ours: `track_objects` plus ``jax.block_until_ready`` after a
warm-up (compiling) call, median of repeated calls, in µs per frame. A synthetic cost point:
`benchmarks.harness.make_detections` (T = 300 frames, M = 32 detections per frame, every slot
valid and scored in [0.3, 1]): ours with K = 32 objects with and without an ``init_box``
(``capacity=16``: with an init box the target's 16 hypotheses run too), and the peers on the
same frames.

Caveat: ours' `Params.default` was calibrated (`benchmarks/calibrate_defaults.py`, on the
single-target protocol) with TUD-Campus and PETS09-S2L1 in its training set; TUD-Stadtmitte,
ADL-Rundle-6 and ETH-Sunnyday were held out there. The report repeats this.

Run from the repository root, in the peers' virtual environment (`requirements-peers.txt`)::

    /tmp/peers-venv/bin/python benchmarks/eval_mot.py            # all five (~3 min, 2 cores)
    /tmp/peers-venv/bin/python benchmarks/eval_mot.py --sequences TUD-Campus --out /tmp/x

``--sequences`` chooses sequences (comma-separated), ``--only`` some trackers (substring
match), ``--repeats`` the timed runs per peer, ``--no-synthetic`` skips the cost point,
``--out DIR`` writes ``eval_mot.md`` and ``eval_mot.json`` (atomically) elsewhere than
``benchmarks/results``. A peer whose package is missing is skipped with a line in the report.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import shlex
import subprocess
import sys
import time
import traceback
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

T_START = time.perf_counter()
HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
for p in (str(ROOT), str(HERE)):
    if p not in sys.path:
        sys.path.insert(0, p)

import protocol  # noqa: E402
from peerlib import availability, git_line, to_xyxy, tracked, version_of  # noqa: E402
from peerlib import sv_detections as _sv_dets  # noqa: E402

RESULTS = HERE / "results"
SEQ_ORDER = (*protocol.TUD, *protocol.MORE)
OBJECTS = 32  # K of ours on the real sequences (the library default)
SYNTH = {"num_frames": 300, "num_dets": 32, "seed": 0, "objects": 32, "capacity": 16}
NORFAIR = {"distance_function": "iou", "distance_threshold": 0.9}
METRICS = ("HOTA", "DetA", "AssA", "IDF1", "MOTA", "IDSW", "FP", "FN")
PERCENT = ("HOTA", "DetA", "AssA", "IDF1", "MOTA")
OURS = "mhekf-jax (ours, online)"
OURS_REFINED = "mhekf-jax (ours) + offline refine"
OURS_ADAPT = "mhekf-jax adaptive (ours, online)"
OURS_ADAPT_REFINED = "mhekf-jax adaptive (ours) + offline refine"
OURS_ADAPT_RELINKED = "mhekf-jax adaptive (ours, online, ids relinked)"
REFINE = (
    "then `mhekf_jax.analysis.objects.refine(rows, fps)`: tracklets linked across gaps of up "
    "to 2 s, gaps filled by linear interpolation (offline)"
)


def is_ours(name: str) -> bool:
    return name.startswith("mhekf-jax")


def log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


# -- inputs ----------------------------------------------------------------------------------------


def frames_of(dets) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per frame: the valid detections as xyxy [n, 4] float64 and scores [n] (all of them)."""
    boxes = np.asarray(dets.boxes, np.float64)
    scores = np.asarray(dets.scores, np.float64)
    valid = np.asarray(dets.valid, bool)
    return [(to_xyxy(boxes[t][valid[t]]), scores[t][valid[t]]) for t in range(dets.num_frames)]


# -- peers -----------------------------------------------------------------------------------------
# A factory takes the sequence info and returns step(xyxy [n, 4], scores [n]) -> [(id, xyxy)].


def trackers_factory(cls_name: str, **extra):
    def make(info):
        import trackers

        tracker = getattr(trackers, cls_name)(frame_rate=float(info["fps"]), **extra)
        return lambda xyxy, s: tracked(tracker.update(_sv_dets(xyxy, s)))

    return make


def supervision_factory(info):
    import supervision as sv

    tracker = sv.ByteTrack(frame_rate=float(info["fps"]))
    return lambda xyxy, s: tracked(tracker.update_with_detections(_sv_dets(xyxy, s)))


def motpy_factory(info):
    from motpy import Detection, MultiObjectTracker

    mot = MultiObjectTracker(dt=1.0 / info["fps"])
    ids: dict[str, int] = {}  # motpy's ids are uuid strings: number them in order of appearance

    def step(xyxy, scores):
        tracks = mot.step(
            [Detection(box=b, score=float(s)) for b, s in zip(xyxy, scores, strict=True)]
        )
        return [(ids.setdefault(tr.id, len(ids) + 1), tr.box) for tr in tracks]

    return step


def norfair_factory(info):
    from norfair import Detection, Tracker

    tracker = Tracker(**NORFAIR)

    def step(xyxy, scores):
        dets = [
            Detection(points=b.reshape(2, 2), scores=np.array([s, s]))
            for b, s in zip(xyxy, scores, strict=True)
        ]
        return [(int(o.id), o.estimate.reshape(4)) for o in tracker.update(detections=dets)]

    return step


@dataclass
class Peer:
    name: str
    packages: tuple[str, ...]  # distributions (version + skip check)
    modules: tuple[str, ...]  # "module" or "module:attribute" that must import
    make: Callable | None  # None: ours
    how: str
    output: str  # which box it reports
    refine: bool = False  # then `mhekf_jax.analysis.objects.refine` runs on its table
    adapt: bool = False  # ours: `track_objects_adaptive` (what `mhekf track --all` runs)
    relink: bool = False  # ours: ids re-identified causally (`link_online`)


DET_BOX = "the matched detection's box, for tracks it confirmed"


def peers() -> list[Peer]:
    tr = ("trackers", "supervision")
    return [
        Peer("trackers SORT", tr, ("trackers:SORTTracker",), trackers_factory("SORTTracker"),
             "trackers.SORTTracker(frame_rate=fps)", DET_BOX),
        Peer("trackers ByteTrack", tr, ("trackers:ByteTrackTracker",),
             trackers_factory("ByteTrackTracker"), "trackers.ByteTrackTracker(frame_rate=fps)",
             DET_BOX),
        Peer("trackers OC-SORT", tr, ("trackers:OCSORTTracker",),
             trackers_factory("OCSORTTracker"), "trackers.OCSORTTracker(frame_rate=fps)",
             DET_BOX),
        Peer("trackers BoT-SORT (no CMC)", tr, ("trackers:BoTSORTTracker",),
             trackers_factory("BoTSORTTracker", enable_cmc=False),
             "trackers.BoTSORTTracker(frame_rate=fps, enable_cmc=False)", DET_BOX),
        Peer("supervision ByteTrack", ("supervision",), ("supervision:ByteTrack",),
             supervision_factory, "supervision.ByteTrack(frame_rate=fps)", DET_BOX),
        Peer("motpy", ("motpy",), ("motpy",), motpy_factory,
             "motpy.MultiObjectTracker(dt=1/fps)", "its Kalman box of every active track"),
        Peer("norfair", ("norfair",), ("norfair",), norfair_factory,
             "norfair.Tracker(distance_function='iou', distance_threshold=0.9)",
             "its Kalman box (estimate) of every initialized track with a positive hit counter"),
        Peer(OURS, ("mhekf-jax",), ("mhekf_jax",), None,
             f"mhekf_jax.track_objects(dets, params=None, objects={OBJECTS})",
             "the box of every confirmed object on the frames it took a detection"),
        Peer(OURS_REFINED, ("mhekf-jax",), ("mhekf_jax",), None,
             f"mhekf_jax.track_objects(dets, params=None, objects={OBJECTS}), {REFINE}",
             "as ours, linked and gap-filled", refine=True),
        Peer(OURS_ADAPT, ("mhekf-jax",), ("mhekf_jax",), None,
             f"mhekf_jax.track_objects_adaptive(dets, params=None, objects={OBJECTS}).objects "
             "(the noise scaling of the largest frame evidence among 18)",
             "as ours", adapt=True),
        Peer(OURS_ADAPT_RELINKED, ("mhekf-jax",), ("mhekf_jax",), None,
             f"mhekf_jax.track_objects_adaptive(dets, params=None, objects={OBJECTS}).objects, "
             "then `relabel(objs, link_online(objs, fps))` (causal: what `mhekf track --all "
             "--online` writes)", "as ours", adapt=True, relink=True),
        Peer(OURS_ADAPT_REFINED, ("mhekf-jax",), ("mhekf_jax",), None,
             f"mhekf_jax.track_objects_adaptive(dets, params=None, objects={OBJECTS}).objects, "
             f"{REFINE} (what `mhekf track --all` writes)",
             "as ours, linked and gap-filled", refine=True, adapt=True),
        Peer("trackers BoT-SORT (no CMC) + our offline refine", tr,
             ("trackers:BoTSORTTracker",), trackers_factory("BoTSORTTracker", enable_cmc=False),
             f"trackers.BoTSORTTracker(frame_rate=fps, enable_cmc=False), {REFINE}",
             "as BoT-SORT, linked and gap-filled", refine=True),
    ]  # fmt: skip


# -- running ---------------------------------------------------------------------------------------


def run_loop(make, info, frames) -> tuple[list, float]:
    """One fresh tracker over ``frames``: ([(frame0, id, xyxy)], seconds of the loop)."""
    step = make(info)
    out = []
    t0 = time.perf_counter()
    for t, (xyxy, s) in enumerate(frames):
        for tid, b in step(xyxy, s):
            out.append((t, tid, b))
    return out, time.perf_counter() - t0


def rows_of(out: list) -> tuple[np.ndarray, dict]:
    """MOT rows [N, 10] from [(frame0, id, xyxy)]; non-finite boxes dropped, negative sizes
    clipped to 0 (both counted)."""
    rows = np.full((len(out), 10), -1.0)
    for n, (t, tid, b) in enumerate(out):
        b = np.asarray(b, np.float64).reshape(4)
        rows[n, :6] = (t + 1, tid, b[0], b[1], b[2] - b[0], b[3] - b[1])
    rows[:, 6] = 1.0
    finite = np.isfinite(rows).all(1)
    neg = (rows[:, 4:6] < 0).any(1) & finite
    rows = rows[finite]
    rows[:, 4:6] = np.clip(rows[:, 4:6], 0, None)
    order = np.lexsort((rows[:, 1], rows[:, 0]))
    return rows[order], {"dropped_nonfinite": int((~finite).sum()), "clipped": int(neg.sum())}


def time_ours(call, t_len: int, *, min_repeats: int = 5, budget_s: float = 1.0):
    """(last output, compile+first-call s, [seconds per timed call])."""
    t0 = time.perf_counter()
    out = call()
    first = time.perf_counter() - t0
    times: list[float] = []
    start = time.perf_counter()
    while len(times) < min_repeats or (time.perf_counter() - start < budget_s and len(times) < 200):
        t0 = time.perf_counter()
        out = call()
        times.append(time.perf_counter() - t0)
    return out, first, times


def ours_call(dets, adapt: bool = False, **kw):
    import jax

    import mhekf_jax as mk

    def call():
        if adapt:
            return jax.block_until_ready(mk.track_objects_adaptive(dets, **kw).objects)
        return jax.block_until_ready(mk.track_objects(dets, **kw))

    return call


def run_sequence(peer: Peer, name: str, repeats: int, model: str | None = None) -> dict:
    """One tracker on one sequence; ``model``: our filters' model (None: the library's)."""
    info = protocol.seqinfo(name)
    dets = protocol.detections(name)
    t_len = dets.num_frames
    res: dict = {"frames": t_len}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            if peer.make is None:
                import mhekf_jax as mk

                ours = {} if model is None else {"model": model}
                call = ours_call(dets, peer.adapt, params=None, objects=OBJECTS, **ours)
                objs, first, times = time_ours(call, t_len)
                if peer.relink:
                    import jax

                    from mhekf_jax.analysis.objects import link_online, relabel

                    objs = jax.tree.map(np.asarray, objs)
                    t0 = time.perf_counter()
                    objs = relabel(objs, link_online(objs, float(info["fps"])))
                    res["relink_ms_per_frame"] = 1e3 * (time.perf_counter() - t0) / t_len
                rows = mk.io.mot_rows(objs)
                res["checks"] = {}
                res["first_call_s"] = first
                res["us_per_frame"] = 1e6 * float(np.median(times)) / t_len
                res["us_per_frame"] += 1e3 * res.get("relink_ms_per_frame", 0.0)
                res["ms_per_frame"] = res["us_per_frame"] / 1e3
                res["timed_calls"] = len(times)
            else:
                frames = frames_of(dets)
                run_loop(peer.make, info, frames)  # warm-up
                secs = []
                for _ in range(max(1, repeats)):
                    out, s = run_loop(peer.make, info, frames)
                    secs.append(s)
                rows, res["checks"] = rows_of(out)
                res["ms_per_frame"] = 1e3 * float(np.median(secs)) / t_len
                res["timed_runs_s"] = secs
            if peer.refine:
                from mhekf_jax.analysis.objects import refine

                t0 = time.perf_counter()
                rows, _ = refine(rows, float(info["fps"]))
                extra = 1e3 * (time.perf_counter() - t0) / t_len
                res["refine_ms_per_frame"] = extra
                res["ms_per_frame"] += extra
                if "us_per_frame" in res:
                    res["us_per_frame"] += 1e3 * extra
            res["rows"] = int(len(rows))
            res["rows_frame1"] = int((rows[:, 0] == 1).sum()) if len(rows) else 0
            res["first_output_frame"] = int(rows[:, 0].min()) if len(rows) else None
            res["ids"] = int(len(np.unique(rows[:, 1]))) if len(rows) else 0
            res.update(score(name, rows))
        except Exception as e:  # noqa: BLE001 - a failing run is reported, not fatal
            res["error"] = f"{type(e).__name__}: {e}"
            res["traceback"] = traceback.format_exc(limit=6)
            log(f"  {peer.name} {name}: {res['error']}")
    res["warnings"] = {}
    for w in caught:
        key = f"{w.category.__name__}: {str(w.message)[:160]}"
        res["warnings"][key] = res["warnings"].get(key, 0) + 1
    return res


def score(name: str, rows: np.ndarray) -> dict:
    from mhekf_jax.eval.mot import evaluate_mot, motmetrics_scores

    info = protocol.seqinfo(name)
    gt = protocol.gt_path(name)
    te = evaluate_mot(
        gt, rows, seq_name=name, num_frames=info["num_frames"], image_size=info["image_size"]
    )
    out = {"trackeval": te}
    try:
        out["motmetrics"] = motmetrics_scores(gt, rows)
    except Exception as e:  # noqa: BLE001 - the check is optional
        out["motmetrics"] = {"error": f"{type(e).__name__}: {e}"}
    return out


def gt_frame1(name: str) -> int:
    from mhekf_jax.eval.mot import read_mot

    g = read_mot(protocol.gt_path(name))
    return int(((g[:, 0] == 1) & (np.trunc(g[:, 6]) != 0)).sum())


def synthetic(rows: list[Peer], repeats: int) -> dict:
    """The cost point: T x M = 300 x 32, every slot valid; ours with/without init_box, peers."""
    from harness import make_detections

    dets, target = make_detections(SYNTH["num_frames"], SYNTH["num_dets"], SYNTH["seed"])
    t_len = dets.num_frames
    info = {"fps": float(dets.fps), "image_size": tuple(dets.image_size)}
    res: dict = {"setup": {**SYNTH, "fps": info["fps"], "image_size": info["image_size"]}}
    k, h = SYNTH["objects"], SYNTH["capacity"]
    variants = {
        f"ours K={k}, no init_box": dict(params=None, objects=k),
        f"ours K={k} + init_box, capacity {h}": dict(
            params=None, objects=k, capacity=h, init_box=np.asarray(target[0])
        ),
    }
    for label, kw in variants.items():
        log(f"synthetic: {label}")
        _, first, times = time_ours(ours_call(dets, **kw), t_len)
        res[label] = {
            "us_per_frame": 1e6 * float(np.median(times)) / t_len,
            "us_per_frame_q1_q3": [1e6 * float(q) / t_len for q in np.percentile(times, [25, 75])],
            "first_call_s": first,
            "timed_calls": len(times),
        }
    frames = frames_of(dets)
    for peer in rows:
        if peer.make is None or peer.refine:
            continue
        log(f"synthetic: {peer.name}")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                run_loop(peer.make, info, frames)
                secs = [run_loop(peer.make, info, frames)[1] for _ in range(max(1, repeats))]
                res[peer.name] = {"ms_per_frame": 1e3 * float(np.median(secs)) / t_len}
            except Exception as e:  # noqa: BLE001
                res[peer.name] = {"error": f"{type(e).__name__}: {e}"}
    return res


# -- machine ---------------------------------------------------------------------------------------


def machine() -> dict:
    try:
        from harness import machine_info

        m = machine_info()
    except Exception as e:  # noqa: BLE001 - the report still says what it can
        import os
        import platform

        m = {"platform": platform.platform(), "cores": os.cpu_count(), "error": str(e)}
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, timeout=10).stdout
        fields = dict(
            (k.strip(), v.strip()) for k, _, v in (ln.partition(":") for ln in out.splitlines())
        )
        m["lscpu"] = {
            k: fields.get(k)
            for k in ("Model name", "CPU(s)", "Thread(s) per core", "Core(s) per socket")
        }
    except (OSError, subprocess.SubprocessError):
        pass
    return m


DISTS = (
    "trackers",
    "supervision",
    "motpy",
    "norfair",
    "filterpy",
    "mhekf-jax",
    "trackeval",
    "motmetrics",
    "jax",
    "jaxlib",
    "numpy",
    "scipy",
)


# -- main ------------------------------------------------------------------------------------------


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sequences", help="comma-separated sequence names (default: all five)")
    ap.add_argument("--only", help="comma-separated tracker names (substring match)")
    ap.add_argument("--repeats", type=int, default=3, help="timed runs per peer and sequence")
    ap.add_argument("--no-synthetic", action="store_true", help="skip the synthetic cost point")
    ap.add_argument("--out", type=Path, default=RESULTS, help="folder of the two result files")
    ap.add_argument(
        "--model",
        default=None,
        help="our filters' model, a name of mhekf_jax.core.models.MODELS (default: constant "
        "velocity, the library's)",
    )
    args = ap.parse_args(argv)

    started = datetime.datetime.now(datetime.UTC)
    wall0 = time.perf_counter()
    seqs = list(SEQ_ORDER)
    if args.sequences:
        seqs = [s.strip() for s in args.sequences.split(",") if s.strip()]
        seqs = [s for s in SEQ_ORDER if s in seqs] + [s for s in seqs if s not in SEQ_ORDER]
    for s in seqs:
        protocol.seqinfo(s)  # unknown names fail here, listing the known ones
    rows = peers()
    if args.only:
        keys = [k.strip().lower() for k in args.only.split(",")]
        rows = [p for p in rows if any(k in p.name.lower() for k in keys)]

    results: dict = {}
    skipped: dict = {}
    for peer in rows:
        why = availability(peer.packages, peer.modules)
        if why:
            skipped[peer.name] = why
            log(f"SKIP {peer.name}: {why}")
            continue
        results[peer.name] = {}
        for name in seqs:
            log(f"{peer.name}: {name}")
            results[peer.name][name] = run_sequence(peer, name, args.repeats, args.model)
    ran = [p for p in rows if p.name in results]
    synth = None
    if not args.no_synthetic and any(p.make is None for p in ran):
        synth = synthetic(ran, args.repeats)

    cmd = [Path(sys.executable).as_posix(), "benchmarks/eval_mot.py"]
    cmd += argv if argv is not None else sys.argv[1:]
    report = {
        "command": shlex.join(cmd),
        "started": started.isoformat(timespec="seconds"),
        "wall_s": time.perf_counter() - wall0,
        "process_s": time.perf_counter() - T_START,
        "machine": machine(),
        "versions": {d: version_of(d) for d in DISTS},
        "sequences": {
            s: {
                **protocol.seqinfo(s),
                "group": "target" if s in protocol.TUD else "other / validation",
                "gt_boxes_frame1": gt_frame1(s),
                "detections": int(np.asarray(protocol.detections(s).valid).sum()),
            }
            for s in seqs
        },
        "trackers": {p.name: {"how": p.how, "reports": p.output} for p in rows},
        "norfair_settings": NORFAIR,
        "objects": OBJECTS,
        "skipped": skipped,
        "results": results,
        "synthetic": synth,
    }
    from mhekf_jax.io import atomic_write_text

    args.out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out / "eval_mot.json", json.dumps(report, indent=1, default=_json))
    atomic_write_text(args.out / "eval_mot.md", markdown(report, seqs))
    log(f"wrote {args.out / 'eval_mot.md'} in {report['wall_s']:.0f} s")
    return 0


def _json(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, tuple | set):
        return list(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


# -- report ----------------------------------------------------------------------------------------


def fmt_metric(k: str, v) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "–"
    return f"{100 * v:.1f}" if k in PERCENT else str(int(v))


def fmt_ms(r: dict, ours: bool) -> str:
    if "ms_per_frame" not in r:
        return "–"
    if ours:
        return f"{r['ms_per_frame']:.3f} ({r['us_per_frame']:.0f} µs)"
    return f"{r['ms_per_frame']:.2f}"


def max_disagreement(res: dict) -> tuple[tuple, tuple]:
    """Largest |TrackEval - motmetrics| over IDF1/MOTA (fraction) and over IDSW/FP/FN (count),
    each as (difference, tracker, sequence, metric)."""
    frac, count = (0.0, "", "", ""), (0, "", "", "")
    for name, per in res.items():
        for s, r in per.items():
            te, mm = r.get("trackeval"), r.get("motmetrics")
            if not te or not mm or "error" in mm:
                continue
            for k in ("IDF1", "MOTA"):
                if abs(te[k] - mm[k]) > frac[0]:
                    frac = (abs(te[k] - mm[k]), name, s, k)
            for k in ("IDSW", "FP", "FN"):
                if abs(te[k] - mm[k]) > count[0]:
                    count = (abs(te[k] - mm[k]), name, s, k)
    return frac, count


def markdown(rep: dict, seqs: list[str]) -> str:
    res = rep["results"]
    m = rep["machine"]
    lc = m.get("lscpu", {}) or {}
    v = rep["versions"]
    seqinfo = rep["sequences"]
    lines = [
        "# Multi-object trackers on MOT15 public detections (TrackEval, MOT15 rules)",
        "",
        f"Command: `{rep['command']}` (from the repository root), started {rep['started']}; "
        f"total wall time {rep['wall_s']:.0f} s.",
        "",
        f"Machine: {lc.get('Model name') or m.get('cpu', '?')}, {m.get('cores', '?')} cores "
        f"(lscpu: {lc.get('CPU(s)', '?')} CPU(s), {lc.get('Thread(s) per core', '?')} thread(s) "
        f"per core), {m.get('platform', '?')}, load average at the end "
        f"{[round(x, 2) for x in m.get('load_avg', [])]} (a shared machine: other jobs ran "
        f"beside this one, so times are indicative); {git_line(m.get('git'))}.",
        "",
        "Versions: " + ", ".join(f"{k} {v[k] or 'not installed'}" for k in v) + ".",
        "",
        "Protocol (the docstring of `benchmarks/eval_mot.py` has it in full): every tracker gets "
        "all rows of the sequence's `det/det.txt` (public Faster R-CNN detections, scores 0.5–1) "
        "frame by frame, with its library defaults and the sequence's frame rate where it takes "
        "one; no camera-motion compensation, no ReID, nothing tuned. Scored by "
        "`mhekf_jax.eval.mot.evaluate_mot` (TrackEval, benchmark MOT15: IoU ≥ 0.5, gt rows with "
        "conf 0 ignored). HOTA, DetA, AssA, IDF1, MOTA in %; IDSW, FP, FN counts. ms/frame: the "
        "tracking loop only (detection objects built from arrays, step, outputs collected), after "
        "one warm-up run, median of the timed runs; ours: `track_objects` + "
        "`block_until_ready` after a compiling call (µs in brackets).",
        "",
    ]
    groups = [
        ("Target sequences", [s for s in seqs if seqinfo[s]["group"] == "target"]),
        ("Other sequences / validation", [s for s in seqs if seqinfo[s]["group"] != "target"]),
    ]
    for title, names in groups:
        if not names:
            continue
        lines += [f"## {title}", ""]
        for s in names:
            si = seqinfo[s]
            w, h = si["image_size"]
            lines += [
                f"### {s} ({si['num_frames']} frames, {w}x{h}, {si['fps']:g} fps, "
                f"{si['detections']} detections)",
                "",
                "| tracker | " + " | ".join(METRICS) + " | ms/frame |",
                "|---|" + "---:|" * (len(METRICS) + 1),
            ]
            for name, per in res.items():
                r = per[s]
                if "error" in r:
                    lines.append(f"| {name} | error: `{r['error'][:80]}` |")
                    continue
                te = r["trackeval"]
                cells = [fmt_metric(k, te[k]) for k in METRICS]
                label = f"**{name}**" if is_ours(name) else name
                lines.append(
                    f"| {label} | " + " | ".join(cells) + f" | {fmt_ms(r, is_ours(name))} |"
                )
            lines.append("")
    for metric in ("HOTA", "IDF1") if len(seqs) > 1 else ():
        lines += [
            f"## {metric} at a glance",
            "",
            "| tracker | " + " | ".join(seqs) + " |",
            "|---|" + "---:|" * len(seqs),
        ]
        for name, per in res.items():
            cells = [
                fmt_metric(metric, per[s]["trackeval"][metric]) if "trackeval" in per[s] else "–"
                for s in seqs
            ]
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        lines.append("")

    syn = rep.get("synthetic")
    tud = [s for s in seqs if s in protocol.TUD]
    if syn:
        st = syn["setup"]
        lines += [
            "## Speed",
            "",
            f"ms per frame. Synthetic: `benchmarks.harness.make_detections` "
            f"({st['num_frames']} frames x {st['num_dets']} detections, every slot valid, scores "
            f"0.3–1, one target among scattered boxes, {st['image_size'][0]}x"
            f"{st['image_size'][1]} @ {st['fps']:g} fps), the same frames for every tracker.",
            "",
            "| tracker | " + " | ".join(tud) + f" | synthetic M = {st['num_dets']} |",
            "|---|" + "---:|" * (len(tud) + 1),
        ]
        for name, per in res.items():
            cells = [fmt_ms(per[s], is_ours(name)) for s in tud]
            if "refine" in name:  # its offline step's cost is in the real-sequence cells
                lines.append(f"| {name} | " + " | ".join(cells) + " | – |")
                continue
            if name == OURS:
                for label, r in syn.items():
                    if label.startswith("ours"):
                        us = r["us_per_frame"]
                        lines.append(
                            f"| **{label}** | "
                            + " | ".join(cells)
                            + f" | {us / 1e3:.3f} ({us:.0f} µs) |"
                        )
                        cells = ["" for _ in tud]
                continue
            sr = syn.get(name, {})
            sc = f"{sr['ms_per_frame']:.2f}" if "ms_per_frame" in sr else "–"
            lines.append(f"| {name} | " + " | ".join(cells) + f" | {sc} |")
        lines += [
            "",
            f"Ours on the real sequences: K = {rep['objects']} object columns, no init box (the "
            "TUD cells of the first ours row). With an init box, column 0 is the queried target "
            "with its capacity-16 hypothesis set and K − 1 context objects.",
            "",
        ]
        compile_s = {s: res[OURS][s].get("first_call_s") for s in seqs} if OURS in res else {}
        if compile_s:
            lines += [
                "Ours, first (compiling) call: "
                + ", ".join(f"{s} {v:.1f} s" for s, v in compile_s.items() if v is not None)
                + "; synthetic: "
                + ", ".join(
                    f"{k} {r['first_call_s']:.1f} s" for k, r in syn.items() if k.startswith("ours")
                )
                + ".",
                "",
            ]

    lines += [
        "## Caveats",
        "",
        "- Whose data the defaults saw: ours' `Params.default` was calibrated "
        "(`benchmarks/calibrate_defaults.py`, single-target success AUC, context rules "
        "included) with TUD-Campus and PETS09-S2L1 in its training set; TUD-Stadtmitte, "
        "ADL-Rundle-6 and ETH-Sunnyday were held out. The peers' defaults are their "
        "libraries' own; nothing was tuned here for anyone.",
        "- Frame rate: `trackers` scales `lost_track_buffer` (30, in frames at 30 fps) to "
        "ceil(fps/30 x 30) frames, i.e. one second; supervision to int(fps/30 x 30); the Kalman "
        "filters of both step once per frame whatever the rate. motpy uses dt = 1/fps in its "
        "Kalman model. norfair counts frames only (its `hit_counter_max` 15 and "
        "initialization delay 7 frames are 0.5 s at 30 fps but 2 s / 1 s at 7 fps). Ours: "
        "`Params.default(image_size, fps=fps)` (time in seconds).",
        "- What is reported: the `trackers` / supervision rows report the matched detection box "
        "and nothing for a track that is coasting (so no coasting false positives, but no boxes "
        "through missed detections); motpy, norfair and ours report their filtered box, also while "
        "coasting. norfair tracks a box as its two corner points, and some of its estimated boxes "
        "come out with negative width or height (clipped to 0, counted below).",
        "- Speed: the peers step online, one Python call per frame; ours runs the whole sequence "
        "as one jitted `lax.scan` (offline, all frames given at once), so its per-frame figure "
        "has no per-frame dispatch in it. A different M (detection slots per frame) is a "
        "different compiled shape; the cost is not monotone in M. On this shared machine the "
        "peers' ms/frame moved by up to 2x between otherwise identical runs.",
        "",
        "## What ran",
        "",
    ]
    for name, t in rep["trackers"].items():
        if name in rep["skipped"]:
            lines.append(f"- **{name}: skipped** — {rep['skipped'][name]}.")
        else:
            lines.append(f"- {name}: `{t['how']}`; reports {t['reports']}.")
    lines += [
        "",
        "### Output on the first frame",
        "",
        "Rows each tracker reports in frame 1 (ground-truth boxes there in brackets): "
        "trackers that wait for a track to be confirmed report nothing on the frame a "
        "track is born.",
        "",
        "| tracker | " + " | ".join(f"{s} ({seqinfo[s]['gt_boxes_frame1']})" for s in seqs) + " |",
        "|---|" + "---:|" * len(seqs),
    ]
    for name, per in res.items():
        cells = []
        for s in seqs:
            r = per[s]
            c = str(r.get("rows_frame1", "–"))
            if r.get("first_output_frame") not in (None, 1):
                c += f" (first at {r['first_output_frame']})"
            cells.append(c)
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    frac, count = max_disagreement(res)
    lines += [
        "",
        "### Check: py-motmetrics",
        "",
        "`mhekf_jax.eval.mot.motmetrics_scores` recomputes IDF1, MOTA, IDSW, FP and FN with "
        f"py-motmetrics {v.get('motmetrics') or '?'}: the largest difference from TrackEval over "
        f"every tracker and sequence is {100 * frac[0]:.2f} points over IDF1 and MOTA"
        + (f" ({frac[3]}, {frac[1]}, {frac[2]})" if frac[0] else "")
        + f" and {count[0]} over IDSW, FP and FN"
        + (f" ({count[3]}, {count[1]}, {count[2]})" if count[0] else "")
        + ".",
        "",
    ]
    fixes = [
        f"{n} {s}: {r['checks']}"
        for n, per in res.items()
        for s, r in per.items()
        if any(r.get("checks", {}).values())
    ]
    if fixes:
        lines += ["Output boxes fixed before scoring: " + "; ".join(fixes) + ".", ""]
    warn = {}
    for n, per in res.items():
        for r in per.values():
            for msg, c in r.get("warnings", {}).items():
                warn.setdefault(n, {}).setdefault(msg, 0)
                warn[n][msg] += c
    if warn:
        lines += ["### Warnings the libraries raised (count over the sequences)", ""]
        for n, ws in warn.items():
            for msg, c in ws.items():
                lines.append(f"- {n}: {c} x `{msg}`")
        lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
