"""Side-by-side: the trackers people use, on the single-target protocol of five MOT15 sequences.

Protocol: `benchmarks/protocol.py` (every ground-truth id of >= 40 frames, from its first box,
on the frames it spans, every detection of a frame a measurement). Each peer runs with its
library's defaults, and with the sequence's frame rate where the library takes one:

=======================  ===================================================================
row                      what runs
=======================  ===================================================================
filterpy NN              `filterpy.kalman.KalmanFilter`, constant velocity on (cx, cy, w, h),
                         the detection of smallest Mahalanobis distance inside the 99 % chi²
                         gate (4 dof) updates, else predict only.
Stone Soup PDA           `PDAHypothesiser` + `PDA` associator + `KalmanPredictor` /
                         `KalmanUpdater`, combined by Stone Soup's `PDAUpdater`; the same model
                         and noise as filterpy NN; P_D, P_G and the clutter density are the
                         hypothesiser's defaults (see `STONESOUP_SETTINGS`).
motpy                    `motpy.MultiObjectTracker(dt=1/fps)`, everything else default.
trackers BoT-SORT        `trackers.BoTSORTTracker(frame_rate=fps, enable_cmc=False)`.
trackers ByteTrack       `trackers.ByteTrackTracker(frame_rate=fps)`.
trackers OC-SORT         `trackers.OCSORTTracker(frame_rate=fps)`.
trackers SORT            `trackers.SORTTracker(frame_rate=fps)`.
supervision ByteTrack    `supervision.ByteTrack(frame_rate=fps)`.
mhekf-pda                `mhekf_jax.track` with `Params.default` of the sequence, capacity 16,
                         ``assoc="pda"`` (reference; ``--no-mhekf`` leaves it out).
oracle                   each frame the detection of best IoU with the ground truth
                         (`mhekf_jax.eval.baselines.oracle`): the ceiling of a tracker that
                         reports detection boxes.
=======================  ===================================================================

filterpy and Stone Soup have no usable noise defaults (filterpy: identity matrices), so both
get one fixed model, stated in `KF_NOISE`: noise in units of the target's first box height,
time in seconds (dt = 1 / fps), continuous white-noise acceleration. It is a convention chosen
before running (DeepSORT's 1/20 of the height for the position measurement), not tuned here.

Multi-object trackers: the target is the id whose box best overlaps the *first* ground-truth
box, at the first frame where any output box (with a confirmed id) overlaps it; from then on
that id's box of each frame is the answer, frames without it are "not tracking" (failures),
and an identity switch loses the target for good. Frames before the id is picked are not
tracking either.

Writes ``benchmarks/results/eval_peers.md`` and ``eval_peers.json`` (atomically); a peer whose
package is missing is skipped with a line in the report (install: `requirements-peers.txt`).

Run from the repository root::

    python benchmarks/eval_peers.py              # everything (about 5 min on 2 shared cores)
    python benchmarks/eval_peers.py --quick      # smoke run: TUD-Campus, two targets, no files
    python benchmarks/eval_peers.py --no-mhekf   # the peers and the oracle only

``--only motpy,trackers`` runs some rows, ``--sequences`` some sequences, ``--out DIR`` writes
elsewhere, ``--no-pick-check`` skips the second run of the multi-object trackers with the
stricter id pick (`STRICT_PICK`, reported apart as a check).
"""

from __future__ import annotations

import argparse
import datetime
import inspect
import json
import math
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
from peerlib import sv_detections as _sv_detections  # noqa: E402

RESULTS = HERE / "results"
CAPACITY = 16
CHI2_99_4DOF = 13.276704135987622  # scipy.stats.chi2.ppf(0.99, 4)


@dataclass(frozen=True)
class Pick:
    """How a multi-object tracker's id is chosen: the first frame where an output box overlaps
    the reference box with IoU > ``min_iou``; the reference is the first ground-truth box
    (``against="first"``, the protocol) or the ground truth of that frame (``"frame"``)."""

    against: str = "first"
    min_iou: float = 0.0

    def describe(self) -> str:
        ref = (
            "the first ground-truth box"
            if self.against == "first"
            else "that frame's ground-truth box"
        )
        return f"IoU > {self.min_iou:g} with {ref}"


PROTOCOL_PICK = Pick("first", 0.0)
#: the second rule the report shows for the multi-object trackers (sensitivity, not the protocol)
STRICT_PICK = Pick("frame", 0.5)

#: filterpy NN and Stone Soup PDA: one constant-velocity model on (cx, cy, w, h), time in
#: seconds, every std in units of h0 (the height of the target's first box).
KF_NOISE = {
    "meas_std": (0.05, 0.05, 0.10, 0.10),  # cx, cy, w, h  [h0]
    "accel_psd_std": (1.0, 1.0, 0.5, 0.5),  # sqrt of the spectral density [h0 / s^1.5]
    "init_vel_std": (1.0, 1.0, 0.25, 0.25),  # [h0 / s]
}
#: what Stone Soup's PDAHypothesiser is given (None = the library's default, stated in the report)
STONESOUP_SETTINGS = {"prob_detect": None, "prob_gate": None, "clutter_spatial_density": None}

MORE = protocol.MORE
SEQ_ORDER = (*protocol.TUD, *protocol.MORE)
METRIC_LABELS = (
    ("auc", "Success AUC"),
    ("precision20", "Precision @ 20 px"),
    ("mean_iou", "Mean IoU"),
)


def log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


# -- box helpers ---------------------------------------------------------------------------------


def to_cxcywh(b: np.ndarray) -> np.ndarray:
    b = np.asarray(b, np.float64).reshape(-1, 4)
    return np.concatenate([(b[:, :2] + b[:, 2:]) / 2, b[:, 2:] - b[:, :2]], axis=1)


def iou_xyxy(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of one box a [4] with boxes b [n, 4], both (x0, y0, x1, y1)."""
    lo = np.maximum(a[:2], b[:, :2])
    hi = np.minimum(a[2:], b[:, 2:])
    wh = np.clip(hi - lo, 0, None)
    inter = wh[:, 0] * wh[:, 1]
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1]) - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


def frame_dets(dets, t: int) -> tuple[np.ndarray, np.ndarray]:
    """Frame t's valid detections: boxes [n, 4] cxcywh, scores [n] (all are used)."""
    valid = np.asarray(dets.valid[t], bool)
    return np.asarray(dets.boxes[t], np.float64)[valid], np.asarray(dets.scores[t], np.float64)[
        valid
    ]


# -- the shared single-target Kalman model (filterpy NN, Stone Soup PDA) ---------------------------


def kf_matrices(h0: float, dt: float) -> dict:
    """F, Q, H, R, P0 in Stone Soup's state order (cx, vcx, cy, vcy, w, vw, h, vh)."""
    from scipy.linalg import block_diag

    f1 = np.array([[1.0, dt], [0.0, 1.0]])
    q1 = np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])  # continuous white-noise accel
    psd = [(s * h0) ** 2 for s in KF_NOISE["accel_psd_std"]]
    r = np.diag([(s * h0) ** 2 for s in KF_NOISE["meas_std"]])
    p0 = block_diag(
        *[
            np.diag([(m * h0) ** 2, (v * h0) ** 2])
            for m, v in zip(KF_NOISE["meas_std"], KF_NOISE["init_vel_std"], strict=True)
        ]
    )
    h = np.zeros((4, 8))
    h[[0, 1, 2, 3], [0, 2, 4, 6]] = 1.0
    return {
        "F": block_diag(f1, f1, f1, f1),
        "Q": block_diag(*[q * q1 for q in psd]),
        "H": h,
        "R": r,
        "P0": p0,
        "q_psd": psd,
    }


def interleave(box: np.ndarray) -> np.ndarray:
    """(cx, cy, w, h) -> (cx, 0, cy, 0, w, 0, h, 0)."""
    x = np.zeros(8)
    x[[0, 2, 4, 6]] = box
    return x


# -- runners -------------------------------------------------------------------------------------
# Each returns (boxes [T, 4] cxcywh with NaN where there is none, tracking [T] bool).


def run_filterpy_nn(case, info):
    from filterpy.common import Q_continuous_white_noise
    from filterpy.kalman import KalmanFilter
    from scipy.linalg import block_diag

    d, box = case.dets, np.asarray(case.init_box, np.float64)
    dt = 1.0 / info["fps"]
    m = kf_matrices(box[3], dt)
    kf = KalmanFilter(dim_x=8, dim_z=4)
    kf.F = m["F"]
    # filterpy's own helper for the same continuous white-noise Q (checked equal to m["Q"])
    kf.Q = block_diag(
        *[Q_continuous_white_noise(dim=2, dt=dt, spectral_density=q) for q in m["q_psd"]]
    )
    kf.H, kf.R = m["H"], m["R"]
    kf.x, kf.P = interleave(box), m["P0"].copy()
    t_len = d.num_frames
    out = np.full((t_len, 4), np.nan)
    out[0] = box
    for t in range(1, t_len):
        kf.predict()
        z, _ = frame_dets(d, t)
        if len(z):
            s = kf.H @ kf.P @ kf.H.T + kf.R
            y = z - (kf.H @ kf.x)[None]
            d2 = np.einsum("ni,ij,nj->n", y, np.linalg.inv(s), y)
            k = int(np.argmin(d2))
            if d2[k] <= CHI2_99_4DOF:
                kf.update(z[k])
        out[t] = np.asarray(kf.x).reshape(-1)[[0, 2, 4, 6]]
    return out, np.ones(t_len, bool)


def run_stonesoup_pda(case, info):
    from stonesoup.dataassociator.probability import PDA
    from stonesoup.hypothesiser.probability import PDAHypothesiser
    from stonesoup.models.measurement.linear import LinearGaussian
    from stonesoup.models.transition.linear import (
        CombinedLinearGaussianTransitionModel,
        ConstantVelocity,
    )
    from stonesoup.predictor.kalman import KalmanPredictor
    from stonesoup.types.array import CovarianceMatrix, StateVector
    from stonesoup.types.detection import Detection
    from stonesoup.types.state import GaussianState
    from stonesoup.types.track import Track
    from stonesoup.updater.kalman import KalmanUpdater
    from stonesoup.updater.probability import PDAUpdater

    d, box = case.dets, np.asarray(case.init_box, np.float64)
    dt = 1.0 / info["fps"]
    m = kf_matrices(box[3], dt)
    transition = CombinedLinearGaussianTransitionModel([ConstantVelocity(q) for q in m["q_psd"]])
    meas = LinearGaussian(ndim_state=8, mapping=(0, 2, 4, 6), noise_covar=CovarianceMatrix(m["R"]))
    predictor = KalmanPredictor(transition)
    kwargs = {k: v for k, v in STONESOUP_SETTINGS.items() if v is not None}
    hypothesiser = PDAHypothesiser(predictor=predictor, updater=KalmanUpdater(meas), **kwargs)
    associator = PDA(hypothesiser=hypothesiser)
    updater = PDAUpdater(meas)
    t0 = datetime.datetime(2000, 1, 1)
    track = Track(
        [GaussianState(StateVector(interleave(box)), CovarianceMatrix(m["P0"]), timestamp=t0)]
    )
    t_len = d.num_frames
    out = np.full((t_len, 4), np.nan)
    out[0] = box
    for t in range(1, t_len):
        ts = t0 + datetime.timedelta(seconds=t * dt)
        z, _ = frame_dets(d, t)
        detections = {Detection(StateVector(b), timestamp=ts, measurement_model=meas) for b in z}
        hyps = associator.associate({track}, detections, ts)
        track.append(updater.update(hyps[track]))
        out[t] = np.asarray(track.state_vector, np.float64).reshape(-1)[[0, 2, 4, 6]]
    return out, np.ones(t_len, bool)


def follow(case, step: Callable[[np.ndarray, np.ndarray], list], pick: Pick = PROTOCOL_PICK):
    """The multi-object protocol around ``step(xyxy [n, 4], scores [n]) -> [(id, xyxy)]``.

    Each frame the tracker steps; until an id is chosen, the output boxes are compared with
    the reference box (``pick.against``: the first ground-truth box, or that frame's) and the
    best one's id is chosen once its IoU exceeds ``pick.min_iou``. Then that id's box is the
    answer; frames without it report nothing.
    """
    d = case.dets
    init = to_xyxy(case.init_box)[0]
    t_len = d.num_frames
    out = np.full((t_len, 4), np.nan)
    chosen = None
    for t in range(t_len):
        b, s = frame_dets(d, t)
        tracks = step(to_xyxy(b), s)
        if chosen is None and tracks:
            ref = init
            if pick.against == "frame":
                ref = to_xyxy(case.gt[t])[0] if np.isfinite(case.gt[t]).all() else None
            if ref is not None:
                ov = iou_xyxy(ref, np.stack([np.asarray(bb, np.float64) for _, bb in tracks]))
                k = int(np.argmax(ov))
                if ov[k] > pick.min_iou:
                    chosen = tracks[k][0]
        if chosen is not None:
            for tid, bb in tracks:
                if tid == chosen:
                    out[t] = to_cxcywh(bb)[0]
                    break
    return out, np.isfinite(out).all(-1)


def run_motpy(case, info):
    from motpy import Detection, MultiObjectTracker

    mot = MultiObjectTracker(dt=1.0 / info["fps"])

    def step(xyxy, scores):
        tracks = mot.step(
            [Detection(box=b, score=float(s)) for b, s in zip(xyxy, scores, strict=True)]
        )
        return [(tr.id, tr.box) for tr in tracks]

    return follow(case, step, info.get("pick", PROTOCOL_PICK))


def make_trackers_runner(cls_name: str, **extra):
    def run(case, info):
        import trackers

        tracker = getattr(trackers, cls_name)(frame_rate=float(info["fps"]), **extra)
        return follow(
            case,
            lambda xyxy, s: tracked(tracker.update(_sv_detections(xyxy, s))),
            info.get("pick", PROTOCOL_PICK),
        )

    return run


def run_supervision_bytetrack(case, info):
    import supervision as sv

    tracker = sv.ByteTrack(frame_rate=float(info["fps"]))
    return follow(
        case,
        lambda xyxy, s: tracked(tracker.update_with_detections(_sv_detections(xyxy, s))),
        info.get("pick", PROTOCOL_PICK),
    )


def run_oracle(case, info):
    from mhekf_jax.eval import baselines

    out = baselines.oracle(case.dets, case.gt, init_box=case.init_box)
    return np.asarray(out.map_box, np.float64), np.asarray(out.tracking, bool)


# -- mhekf-jax (reference) -----------------------------------------------------------------------


def mhekf_params(info):
    """`Params.default` of the sequence (with its fps where `Params.default` takes one)."""
    import mhekf_jax as mk

    if "fps" in inspect.signature(mk.Params.default).parameters:
        return mk.Params.default(info["image_size"], fps=info["fps"])
    return mk.Params.default(info["image_size"])


def bucket(n: int) -> int:
    return max(64, 1 << math.ceil(math.log2(max(n, 1))))


class MhekfRunner:
    """`mhekf_jax.track(dets, Params.default, capacity=16, assoc="pda", init_box=...)`.

    Targets are padded to power-of-two frame counts (>= 64) and one detection count per
    sequence, so jit compiles a few shapes, not one per target; the filter is causal, so the
    first T outputs are those of the unpadded run. Each new shape is run once untimed first
    (its compile time is reported apart).
    """

    def __init__(self):
        self.compile_s = 0.0
        self.seen: set = set()
        self.max_m: dict = {}

    def __call__(self, case, info):
        import jax

        import mhekf_jax as mk

        d = case.dets
        shape = (bucket(d.num_frames), self.max_m.get(info["name"], d.max_detections))
        dp = protocol.padded(d, *shape)
        params = mhekf_params(info)

        def call():
            out = mk.track(dp, params, capacity=CAPACITY, assoc="pda", init_box=case.init_box)
            return jax.block_until_ready((out.map_box, out.tracking))

        key = (shape, tuple(dp.image_size), float(dp.fps))
        if key not in self.seen:
            t0 = time.perf_counter()
            call()
            self.compile_s += time.perf_counter() - t0
            self.seen.add(key)
            raise _Untimed  # tells the driver to start its clock again and call once more
        box, tracking = call()
        t = d.num_frames
        return np.asarray(box, np.float64)[:t], np.asarray(tracking, bool)[:t]


class _Untimed(Exception):
    pass


# -- registry -------------------------------------------------------------------------------------


@dataclass
class Peer:
    name: str
    packages: tuple[str, ...]  # distribution names (for the version and the skip check)
    modules: tuple[str, ...]  # what must import ("module" or "module:attribute")
    run: Callable
    how: str
    multi: bool = False  # a multi-object tracker (the id-pick rule applies)


def peers(with_mhekf: bool) -> list[Peer]:
    rows = [
        Peer(
            "filterpy NN",
            ("filterpy",),
            ("filterpy.kalman",),
            run_filterpy_nn,
            "KalmanFilter, CV on (cx, cy, w, h), nearest neighbour in the 99 % chi² gate (4 dof)",
        ),
        Peer(
            "Stone Soup PDA",
            ("stonesoup",),
            ("stonesoup.hypothesiser.probability", "stonesoup.updater.probability"),
            run_stonesoup_pda,
            "PDAHypothesiser + PDA + KalmanPredictor/KalmanUpdater, PDAUpdater combines",
        ),
        Peer("motpy", ("motpy",), ("motpy",), run_motpy, "MultiObjectTracker(dt=1/fps)", True),
        Peer(
            "trackers BoT-SORT (no CMC)",
            ("trackers", "supervision"),
            ("trackers:BoTSORTTracker",),
            make_trackers_runner("BoTSORTTracker", enable_cmc=False),
            "BoTSORTTracker(frame_rate=fps, enable_cmc=False)",
            True,
        ),
        Peer(
            "trackers ByteTrack",
            ("trackers", "supervision"),
            ("trackers:ByteTrackTracker",),
            make_trackers_runner("ByteTrackTracker"),
            "ByteTrackTracker(frame_rate=fps)",
            True,
        ),
        Peer(
            "trackers OC-SORT",
            ("trackers", "supervision"),
            ("trackers:OCSORTTracker",),
            make_trackers_runner("OCSORTTracker"),
            "OCSORTTracker(frame_rate=fps)",
            True,
        ),
        Peer(
            "trackers SORT",
            ("trackers", "supervision"),
            ("trackers:SORTTracker",),
            make_trackers_runner("SORTTracker"),
            "SORTTracker(frame_rate=fps)",
            True,
        ),
        Peer(
            "supervision ByteTrack",
            ("supervision",),
            ("supervision:ByteTrack",),
            run_supervision_bytetrack,
            "supervision.ByteTrack(frame_rate=fps)",
            True,
        ),
    ]
    if with_mhekf:
        rows.append(
            Peer(
                "mhekf-pda (Params.default)",
                ("mhekf-jax",),
                ("mhekf_jax",),
                MhekfRunner(),
                f"mhekf_jax.track(dets, Params.default(image_size, fps), capacity={CAPACITY}, "
                "assoc='pda')",
            )
        )
    rows.append(
        Peer(
            "oracle",
            ("mhekf-jax",),
            ("mhekf_jax",),
            run_oracle,
            "best detection by IoU with the ground truth (mhekf_jax.eval.baselines.oracle)",
        )
    )
    return rows


# -- driver ---------------------------------------------------------------------------------------


def run_peer(peer: Peer, seq_cases: dict, ids: dict, pick: Pick = PROTOCOL_PICK) -> dict:
    """Every target of every sequence; per-target metrics, means, time, errors, warnings."""
    per_seq = {}
    caught: dict[str, int] = {}
    total_s = total_frames = 0
    if isinstance(peer.run, MhekfRunner):
        for name, cs in seq_cases.items():
            peer.run.max_m[name] = max(c.dets.max_detections for c in cs)
    for name, cs in seq_cases.items():
        info = {**protocol.seqinfo(name), "pick": pick}
        rows, seq_s, seq_frames = [], 0.0, 0
        for tid, case in zip(ids[name], cs, strict=True):
            row = {"id": int(tid), "frames": int(case.dets.num_frames)}
            with warnings.catch_warnings(record=True) as w:
                warnings.simplefilter("always")
                try:
                    while True:
                        t0 = time.perf_counter()
                        try:
                            boxes, tracking = peer.run(case, info)
                        except _Untimed:
                            continue
                        break
                    dt = time.perf_counter() - t0
                    row.update(protocol.score(boxes, tracking, case.gt))
                    row["tracking_frac"] = float(np.mean(tracking))
                    seq_s += dt
                    seq_frames += case.dets.num_frames
                except Exception as e:  # noqa: BLE001 - a failing target is reported, not fatal
                    row["error"] = f"{type(e).__name__}: {e}"
                    log(f"  {peer.name} {name} id {tid}: {row['error']}")
                    row["traceback"] = traceback.format_exc(limit=4)
            for item in w:
                key = f"{item.category.__name__}: {str(item.message)[:160]}"
                caught[key] = caught.get(key, 0) + 1
            rows.append(row)
        ok = [r for r in rows if "error" not in r]
        mean = {
            k: float(np.mean([r[k] for r in ok])) if ok else float("nan") for k in protocol.METRICS
        }
        per_seq[name] = {
            "n": len(rows),
            "n_ok": len(ok),
            "mean": mean,
            "per_target": rows,
            "seconds": seq_s,
            "frames": seq_frames,
            "ms_per_frame": 1e3 * seq_s / seq_frames if seq_frames else float("nan"),
        }
        total_s += seq_s
        total_frames += seq_frames
        log(
            f"  {peer.name:28s} {name:15s} AUC {mean['auc']:.3f} ({len(ok)}/{len(rows)}) "
            f"{per_seq[name]['ms_per_frame']:.2f} ms/frame"
        )
    more = [per_seq[s]["mean"] for s in MORE if s in per_seq and per_seq[s]["n_ok"]]
    res = {
        "sequences": per_seq,
        "mean_more": (
            {k: float(np.mean([m[k] for m in more])) for k in protocol.METRICS}
            if len(more) == len([s for s in MORE if s in per_seq]) and more
            else None
        ),
        "seconds": total_s,
        "frames": total_frames,
        "ms_per_frame": 1e3 * total_s / total_frames if total_frames else float("nan"),
        "warnings": caught,
    }
    if isinstance(peer.run, MhekfRunner):
        res["compile_s"] = peer.run.compile_s
    return res


def machine() -> dict:
    try:
        from harness import machine_info

        return machine_info()
    except Exception as e:  # noqa: BLE001 - the report still says what it can
        import os
        import platform

        return {"platform": platform.platform(), "cores": os.cpu_count(), "error": str(e)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="TUD-Campus, two targets, no files")
    ap.add_argument("--no-mhekf", action="store_true", help="leave out the mhekf-jax rows")
    ap.add_argument("--only", help="comma-separated tracker names (substring match) to run")
    ap.add_argument("--sequences", help="comma-separated sequence names (default: all five)")
    ap.add_argument(
        "--no-pick-check",
        action="store_true",
        help="skip the second run of the multi-object trackers with the stricter id pick "
        f"({STRICT_PICK.describe()})",
    )
    ap.add_argument("--out", type=Path, default=RESULTS, help="folder of the two result files")
    args = ap.parse_args(argv)

    started = datetime.datetime.now(datetime.UTC)
    wall0 = time.perf_counter()
    seqs = list(SEQ_ORDER)
    if args.sequences:
        seqs = [s.strip() for s in args.sequences.split(",")]
    if args.quick:
        seqs = ["TUD-Campus"]
    seq_cases, ids = {}, {}
    for name in seqs:
        cs = protocol.cases(name)
        tids = list(protocol.target_ids(name))
        if args.quick:
            cs, tids = cs[:2], tids[:2]
        seq_cases[name], ids[name] = cs, tids
        info = protocol.seqinfo(name)
        log(
            f"{name}: {info['image_size'][0]}x{info['image_size'][1]} @ {info['fps']:g} fps, "
            f"{len(cs)} targets, {sum(c.dets.num_frames for c in cs)} target frames"
        )

    rows = peers(not args.no_mhekf)
    if args.only:
        keys = [k.strip().lower() for k in args.only.split(",")]
        rows = [p for p in rows if any(k in p.name.lower() for k in keys)]
    results, skipped = {}, {}
    for peer in rows:
        why = availability(peer.packages, peer.modules)
        if why:
            skipped[peer.name] = why
            log(f"SKIP {peer.name}: {why}")
            continue
        log(f"{peer.name}")
        results[peer.name] = run_peer(peer, seq_cases, ids)
    strict = {}
    if not (args.quick or args.no_pick_check):
        for peer in rows:
            if peer.multi and peer.name in results:
                log(f"{peer.name}, id picked with {STRICT_PICK.describe()}")
                strict[peer.name] = run_peer(peer, seq_cases, ids, STRICT_PICK)

    dists = (
        "filterpy",
        "stonesoup",
        "motpy",
        "trackers",
        "supervision",
        "mhekf-jax",
        "numpy",
        "scipy",
        "jax",
    )
    report = {
        "command": "python "
        + " ".join(["benchmarks/eval_peers.py", *(argv if argv is not None else sys.argv[1:])]),
        "python_executable": sys.executable,
        "started": started.isoformat(timespec="seconds"),
        "wall_s": time.perf_counter() - wall0,
        "process_s": time.perf_counter() - T_START,
        "machine": machine(),
        "versions": {d: version_of(d) for d in dists},
        "protocol": {
            "min_frames": protocol.MIN_FRAMES,
            "data": str(protocol.DATA),
            "sequences": {
                s: {**{k: v for k, v in protocol.seqinfo(s).items()}, "target_ids": ids[s]}
                for s in seqs
            },
        },
        "kf_noise": KF_NOISE,
        "chi2_gate": CHI2_99_4DOF,
        "pick": {"protocol": PROTOCOL_PICK.describe(), "check": STRICT_PICK.describe()},
        "stonesoup_settings": stonesoup_effective(),
        "capacity": CAPACITY,
        "trackers": {p.name: p.how for p in rows},
        "skipped": skipped,
        "results": results,
        "results_strict_pick": strict,
    }
    if args.quick:
        print(
            json.dumps(
                {
                    t: {s: r["sequences"][s]["mean"]["auc"] for s in seqs}
                    for t, r in results.items()
                },
                indent=1,
            )
        )
        if skipped:
            print(json.dumps({"skipped": skipped}, indent=1))
        return 0
    from mhekf_jax.io import atomic_write_text

    args.out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(
        args.out / "eval_peers.json", json.dumps(report, indent=1, default=_json_default)
    )
    atomic_write_text(args.out / "eval_peers.md", markdown(report, seqs))
    log(f"wrote {args.out / 'eval_peers.md'} in {report['wall_s']:.0f} s")
    return 0


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, tuple | set):
        return list(o)
    return str(o)


def stonesoup_effective() -> dict:
    """The PDAHypothesiser values in force: ours where set, else the library's defaults."""
    out = {}
    try:
        from stonesoup.hypothesiser.probability import PDAHypothesiser

        props = PDAHypothesiser.properties
        for k, v in STONESOUP_SETTINGS.items():
            default = props[k].default
            force = v if v is not None else default
            out[k] = {
                "set": v,
                "in_force": None if force is None else float(force),
                "library_default": None if default is None else float(default),
            }
    except Exception as e:  # noqa: BLE001
        out["error"] = str(e)
    return out


# -- report ---------------------------------------------------------------------------------------


def fmt(v, nd=3) -> str:
    return "–" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{nd}f}"


def markdown(rep: dict, seqs: list[str]) -> str:
    res = rep["results"]
    m = rep["machine"]
    prot = rep["protocol"]["sequences"]
    more_cols = all(s in seqs for s in MORE)
    head = [f"{s} ({len(prot[s]['target_ids'])})" for s in seqs]
    if more_cols:
        head.append("mean MOT15-more (3)")
    v = rep["versions"]
    ss = rep["stonesoup_settings"]
    lines = [
        "# Peer trackers on the single-target protocol (five MOT15 sequences)",
        "",
        f"Made by `{rep['command']}` (interpreter `{rep['python_executable']}`) on "
        f"{rep['started']}, {m.get('cpu', '?')}, {m.get('cores', '?')} cores, "
        f"{m.get('platform', '?')}, load average at start "
        f"{[round(x, 2) for x in m.get('load_avg', [])]} (a shared machine: other jobs ran "
        f"beside this one, so the times are indicative); {git_line(m.get('git'))}. Total wall "
        f"time {rep['wall_s']:.0f} s.",
        "",
        "Versions: " + ", ".join(f"{k} {v[k] or 'not installed'}" for k in v) + ". The peers "
        "are installed as `benchmarks/requirements-peers.txt` says (a venv with "
        "`--system-site-packages`, `pip install --no-deps`), so the project's environment is "
        "unchanged; a peer whose package is missing is skipped and listed under *What ran*.",
        "",
        "Protocol (`benchmarks/protocol.py`): every ground-truth id annotated (conf != 0) in "
        f">= {rep['protocol']['min_frames']} frames is a target; a tracker starts from its first "
        "ground-truth box and runs on the frames from its first to its last annotation, with "
        "every detection of a frame (the SORT authors' Faster R-CNN detections) as a "
        "measurement. Image size and frame rate from each `seqinfo.ini`. Metrics "
        "(`mhekf_jax.metrics`, OTB conventions): success AUC, precision at 20 px, mean IoU; a "
        "frame without a reported box counts as a failure, frames without ground truth are left "
        "out. Cells are means over the sequence's targets (n in the header); the last column is "
        "the mean of the three MOT15-more sequence means.",
        "",
        "Multi-object trackers (motpy, trackers, supervision): the target is the id whose box "
        "best overlaps the first ground-truth box, at the first frame where any output box with "
        "a confirmed id overlaps it (IoU > 0); afterwards that id's box is the answer each "
        "frame, a frame without it is not tracking, and an identity switch loses the target "
        "for good. These trackers report the matched detection's box (trackers, supervision) or "
        "their Kalman box (motpy) only for tracks they output that frame.",
        "",
    ]
    for key, label in METRIC_LABELS:
        lines += [
            f"## {label}",
            "",
            "| tracker | " + " | ".join(head) + " |",
            "|---|" + "---|" * len(head),
        ]
        for name, r in res.items():
            cells = []
            for s in seqs:
                sr = r["sequences"][s]
                c = fmt(sr["mean"][key])
                if sr["n_ok"] < sr["n"]:
                    c += f" ({sr['n_ok']}/{sr['n']} ran)"
                cells.append(c)
            if more_cols:
                cells.append(fmt(r["mean_more"][key]) if r["mean_more"] else "–")
            label_name = f"*{name}*" if name == "oracle" else name
            lines.append(f"| {label_name} | " + " | ".join(cells) + " |")
        lines.append("")
    strict = rep.get("results_strict_pick") or {}
    if strict:
        lines += [
            "### The multi-object trackers with a stricter id pick (a check, not the protocol)",
            "",
            f"Success AUC when the id is picked at the first frame where an output box overlaps "
            f"{STRICT_PICK.describe().split('with ', 1)[1]} with IoU > {STRICT_PICK.min_iou:g} "
            "(the rule above uses the first box and IoU > 0, and so can lock onto a neighbour "
            "who occludes the target at its first frame). This rule looks at the ground truth "
            "after the first frame, so it favours these trackers.",
            "",
            "| tracker | " + " | ".join(head) + " |",
            "|---|" + "---|" * len(head),
        ]
        for name, r in strict.items():
            cells = [fmt(r["sequences"][s]["mean"]["auc"]) for s in seqs]
            if more_cols:
                cells.append(fmt(r["mean_more"]["auc"]) if r["mean_more"] else "–")
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        lines.append("")
    lines += [
        "## Wall time (ms per frame)",
        "",
        "Time inside the tracker per processed target frame (one Python process, trackers run "
        "one after the other, the scoring excluded). mhekf: padded frames included, "
        "compilation excluded (given apart).",
        "",
        "| tracker | " + " | ".join(seqs) + " | all | frames |",
        "|---|" + "---|" * (len(seqs) + 2),
    ]
    for name, r in res.items():
        cells = [fmt(r["sequences"][s]["ms_per_frame"], 2) for s in seqs]
        extra = f" (+ {r['compile_s']:.1f} s compile)" if "compile_s" in r else ""
        lines.append(
            f"| {name} | "
            + " | ".join(cells)
            + f" | {fmt(r['ms_per_frame'], 2)}{extra} | {r['frames']} |"
        )
    lines += ["", "## What ran", ""]
    for name, how in rep["trackers"].items():
        if name in rep["skipped"]:
            lines.append(f"- **{name}: skipped** — {rep['skipped'][name]}.")
        else:
            lines.append(f"- {name}: `{how}`.")
    kn = rep["kf_noise"]
    ps = ss.get("prob_detect", {})
    pg = ss.get("prob_gate", {})
    cd = ss.get("clutter_spatial_density", {})
    lines += [
        "",
        "filterpy NN and Stone Soup PDA share one constant-velocity model on (cx, cy, w, h) "
        "with time in seconds (dt = 1/fps) and continuous white-noise acceleration; in units of "
        "h0, the height of the target's first box: measurement std (cx, cy, w, h) "
        f"{kn['meas_std']} h0, acceleration spectral density std {kn['accel_psd_std']} "
        f"h0/s^1.5, initial velocity std {kn['init_vel_std']} h0/s, initial position std = "
        "the measurement std. (filterpy's defaults are identity matrices, Stone Soup's models "
        "have no default noise, so these had to be chosen; fixed before running, not tuned.) "
        f"filterpy's gate: Mahalanobis² <= {rep['chi2_gate']:.3f} (chi² 99 %, 4 dof).",
        "",
        "Stone Soup PDA: nothing set on the PDAHypothesiser, the library's defaults are in "
        f"force: P_D = {fmt(ps.get('in_force'), 2)}, P_G = {fmt(pg.get('in_force'), 2)}, "
        "clutter_spatial_density = "
        + (
            "None (the library default: estimated each frame from the number of validated "
            "measurements in the gate volume, the non-parametric PDA)"
            if cd.get("in_force") is None
            else f"{cd['in_force']:g}"
        )
        + "; Stone Soup's `PDAUpdater` (innovation form) combines the hypotheses.",
        "",
    ]
    errs = [
        (name, s, row["id"], row["error"])
        for name, r in res.items()
        for s, sr in r["sequences"].items()
        for row in sr["per_target"]
        if "error" in row
    ]
    if errs:
        lines += ["## Failures", ""]
        lines += [f"- {n}, {s} id {i}: `{e}`" for n, s, i, e in errs]
        lines.append("")
    warn = {n: r["warnings"] for n, r in res.items() if r["warnings"]}
    if warn:
        lines += ["## Warnings the libraries raised (count)", ""]
        for n, ws in warn.items():
            for msg, c in ws.items():
                lines.append(f"- {n}: {c} x `{msg}`")
        lines.append("")
    lines += ["## Per target success AUC", ""]
    for s in seqs:
        tids = prot[s]["target_ids"]
        lines += [f"{s}:", "", "| tracker | " + " | ".join(f"id {i}" for i in tids) + " |"]
        lines.append("|---|" + "---|" * len(tids))
        for name, r in res.items():
            cells = [
                fmt(row.get("auc"), 2) if "error" not in row else "err"
                for row in r["sequences"][s]["per_target"]
            ]
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
