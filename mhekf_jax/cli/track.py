"""``mhekf track``: filter a detections file into one track (a file per query for a
multi-query file).

::

    mhekf track DETS -o TRACK [--capacity N] [--context K] [--assoc pda|paper]
                [--set name=value ...]
                [--init-box x,y,w,h | --init-from-gt GT]
                [--model cv|log_size|detector_bias]
                [--adapt | --no-adapt] [--adapt-evidence target|frame|blend]
                [--regimes M,...]
    mhekf track DETS --all -o tracks.txt [--objects K] [--confirm R] [--no-adapt]
    mhekf track DETS [--all] --video VIDEO ...

``--video`` (a video file or a folder of frames, frame t for detection frame t) gives every
detection an appearance embedding, the colour histogram of its crop
(`mhekf_jax.appearance.attach_color_histograms`), and turns the appearance term on with the
settings chosen on data: `mhekf_jax.analysis.objects.APPEARANCE` with ``--all``,
`mhekf_jax.appearance.TARGET_APPEARANCE` for one target (``--set`` overrides either).

One target is tracked by `mhekf_jax.track_adaptive` unless ``--no-adapt``: the filter under
the 18 scalings of its noise of `mhekf_jax.analysis.adapt.settings_grid` (process, the size's
process and measurement noise) in one vmapped scan, the track of the scaling with the largest
evidence kept (``--adapt-evidence``), the choice printed and written to the metadata
(``adapt``: the chosen setting, every setting's evidence and the unscaled ``base_params``;
``params`` are the ones the track was made with). A ``--set`` of a noise field keeps the
noise as given (no adapting) unless ``--adapt`` (or, for one target, ``--adapt-evidence``) is
passed too.
``--all`` makes the same choice for every instance by the frame's evidence
(`mhekf_jax.analysis.objects.track_objects_adaptive`; ``--no-adapt``: `track_objects`
once); a multi-query file runs the filter once.

With ``--all`` every instance is tracked (as above): ``tracks.txt`` gets the MOTChallenge
results ``frame,id,x,y,w,h,score,-1,-1,-1`` of the confirmed objects and ``tracks.json``
(same stem) every object with its existence. Unless ``--online``, the table
is refined offline (`mhekf_jax.analysis.objects.refine`: tracklets of one object linked
across gaps of up to ``--max-gap`` seconds, by colour as well as motion with ``--video``
(`mhekf_jax.analysis.objects.tracklet_appearance`), the gaps filled by interpolation; the
JSON gets the linked ids). With ``--online`` the table stays online: an object lost and found
again within ``--max-gap`` seconds keeps its id when the frame it is found on says so
(`mhekf_jax.analysis.objects.link_online`, causal; by colour as well as motion with
``--video``; ``--no-link``: the filter's own ids).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import re
from pathlib import Path

from mhekf_jax.analysis.adapt import (
    ACCEL,
    ACCEL_FIELDS,
    DEFAULT_EVIDENCE,
    EVIDENCES,
    FRAME_WEIGHT,
    MEAS,
    MEAS_FIELDS,
    SIZE,
    settings_grid,
    track_adaptive,
)
from mhekf_jax.cli.common import (
    CLIError,
    Formatter,
    Progress,
    about,
    box_xywh,
    check_output,
    example,
    non_negative_int,
    parse_set,
    positive_float,
    positive_int,
    read_dets,
    read_gt,
    score,
    size_wxh,
)
from mhekf_jax.core.filter import DEFAULT_CONTEXT

__all__ = ["add_parser", "run"]

NOISE_FIELDS = frozenset(ACCEL_FIELDS) | frozenset(MEAS_FIELDS)
"""The `Params` fields whose ``--set`` turns the default sequence-level choice off."""

MODELS = {"cv": "constant_velocity", "log_size": "log_size", "detector_bias": "detector_bias"}
TRACK_SUFFIXES = (".json", ".txt", ".csv")


def _listed(values) -> str:
    return ", ".join(f"{v:g}" for v in values)


def add_parser(subparsers, common: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add ``track`` to ``subparsers`` (``common``: the options every command has)."""
    p = subparsers.add_parser(
        "track",
        parents=[common],
        formatter_class=Formatter,
        help="filter detections into one track",
        description="Run the MHEKF over a detections file and write the track: .json (per "
        "frame box, covariance, tracking, n_active, hypotheses, plus metadata), .txt (MOT "
        "result lines) or .csv. --set changes any filter parameter (SPEC §5), e.g. "
        "--set meas_std_pos=4 --set gate=16.",
        epilog=example(
            "mhekf track dets.npz -o track.json\n"
            "mhekf track dets.npz -o track.csv --capacity 32 --assoc paper "
            "--set gate=16 --init-box 205,151,17,50\n"
            "mhekf track ../shared/data/mot15-tud/TUD-Campus/det/det.txt --all -o tracks.txt"
        ),
    )
    p.add_argument("dets", metavar="DETS", help="detections file (.npz, MOT .txt, COCO .json)")
    p.add_argument(
        "-o",
        "--output",
        required=True,
        metavar="TRACK",
        help="track file to write (.json, .txt, .csv)",
    )
    p.add_argument(
        "--capacity",
        type=positive_int,
        default=64,
        help="hypothesis slots (64; the default parameters keep 16 of them live, "
        "--set max_hypotheses=inf keeps all)",
    )
    p.add_argument(
        "--context",
        type=non_negative_int,
        default=DEFAULT_CONTEXT,
        metavar="K",
        help=f"context objects: other instances that compete for the detections "
        f"(default {DEFAULT_CONTEXT}; 0 = the SPEC filter)",
    )
    p.add_argument(
        "--assoc", choices=("pda", "paper"), default="pda", help="branching rule (default pda)"
    )
    p.add_argument(
        "--set", action="append", metavar="NAME=VALUE", help="set a filter parameter (repeatable)"
    )
    init = p.add_mutually_exclusive_group()
    init.add_argument(
        "--init-box",
        type=box_xywh,
        default=None,
        metavar="X,Y,W,H",
        help="the target's box in frame 0 (top-left corner and size)",
    )
    init.add_argument(
        "--init-from-gt",
        default=None,
        metavar="GT",
        help="start from frame 0 of this ground truth (with --id for MOT)",
    )
    p.add_argument("--id", type=int, default=None, help="MOT ground-truth id (--init-from-gt)")
    p.add_argument(
        "--model",
        choices=tuple(MODELS),
        default="cv",
        help="motion model: cv (constant velocity), log_size, or detector_bias (constant "
        "velocity with a detector error that persists over about 0.1 s)",
    )
    p.add_argument(
        "--image-size",
        type=size_wxh,
        default=None,
        metavar="WxH",
        help="frame size, for MOT det.txt files without seqinfo.ini",
    )
    p.add_argument("--fps", type=positive_float, default=None, help="frame rate (MOT files)")
    p.add_argument(
        "--video",
        metavar="VIDEO",
        default=None,
        help="video file or folder of the detections' frames: colour-histogram appearance "
        "for every detection (identities across crossings)",
    )
    p.add_argument(
        "--regimes",
        type=_regimes_arg,
        default=None,
        metavar="M1,M2,...",
        help="motion regimes: multipliers of the process-noise stds, one of them 1 "
        "(default: the calibrated set; 1 turns them off)",
    )
    p.add_argument(
        "--adapt",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="choose the noise scaling by the sequence's own evidence: a grid of "
        f"{len(settings_grid())} settings (process noise x {_listed(ACCEL)}; the size's x "
        f"{_listed(SIZE)} on top; measurement noise x {_listed(MEAS)}) "
        "in one vmapped run, the chosen one printed and kept in the metadata (default: on for "
        "one target and with --all (there by the frame's evidence), unless --set gives a noise "
        "field and --adapt-evidence is not given; off for a multi-query file; --no-adapt runs "
        "the filter once, at the noise --set gives or the defaults)",
    )
    p.add_argument(
        "--adapt-evidence",
        choices=tuple(EVIDENCES),
        default=None,
        help="what --adapt compares: the target's own evidence, that of every object in "
        f"the frame, or the target's plus {FRAME_WEIGHT:g} x the frame's (blend) (default: "
        f"{DEFAULT_EVIDENCE}, the choice of benchmarks/eval_robust.py)",
    )
    multi = p.add_argument_group("every instance (--all)")
    multi.add_argument(
        "--all",
        action="store_true",
        help="track every instance: -o X.txt (MOT results) and X.json, or -o X.json and X.txt",
    )
    multi.add_argument(
        "--objects",
        type=positive_int,
        default=None,
        metavar="K",
        help="object columns with --all (default 32; with --init-box the target is one)",
    )
    multi.add_argument(
        "--online",
        action="store_true",
        help="write an online table: no offline linking and gap filling; a lost object that "
        "reappears within --max-gap keeps its id when the frame it reappears on says so "
        "(causal re-identification, by colour as well as motion with --video)",
    )
    multi.add_argument(
        "--no-link",
        action="store_true",
        help="with --online: the filter's own ids, no re-identification",
    )
    multi.add_argument(
        "--max-gap",
        type=positive_float,
        default=None,
        metavar="S",
        help="longest gap (seconds) the offline step links and fills (default 2)",
    )
    multi.add_argument(
        "--confirm",
        type=score,
        default=None,
        metavar="R",
        help="existence at which an object is reported (default 0.5)",
    )
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    """Run ``mhekf track`` for parsed ``args``; returns the exit status."""
    import numpy as np

    import mhekf_jax as mk
    from mhekf_jax.io.tracks import save_track

    multi_query = _is_multi_query(args.dets)
    if multi_query and (args.adapt or args.adapt_evidence or args.regimes is not None):
        raise CLIError("--regimes, --adapt and --adapt-evidence are for a single-query file")
    if args.all and (args.adapt_evidence or args.regimes is not None):
        raise CLIError(
            "--regimes and --adapt-evidence are for one target (--all adapts by the frame's "
            "evidence)"
        )
    if args.adapt is False and args.adapt_evidence is not None:
        raise CLIError("--adapt-evidence needs --adapt (it is on by default)")
    changes = parse_set(args.set)
    if args.adapt is None:  # a noise the user gave is kept as given, unless asked to adapt
        asked = args.adapt_evidence is not None
        args.adapt = not multi_query and (asked or not (set(changes) & NOISE_FIELDS))
    multi_only = (args.objects, args.confirm, args.max_gap, args.online or None)
    if not args.all and any(v is not None for v in multi_only + (args.no_link or None,)):
        raise CLIError("--objects, --confirm, --online, --no-link and --max-gap need --all")
    if args.no_link and not args.online:
        raise CLIError("--no-link is for --online (the offline step always links)")
    if args.no_link and args.max_gap is not None:
        raise CLIError("--max-gap sets the linking's gap; --no-link has none")
    check_output(args.output, (".txt", ".json") if args.all else TRACK_SUFFIXES, "-o")
    image_size = args.image_size
    if multi_query:
        if args.all:
            raise CLIError("--all takes a single-query detections file")
        if args.video is not None:
            raise CLIError("--video takes a single-query detections file")
        return _track_multi_query(args, changes)
    dets = read_dets(args.dets, image_size=image_size, fps=args.fps)
    init_box = args.init_box
    if args.init_from_gt is not None:
        gt = read_gt(args.init_from_gt, args.id)
        if len(gt) == 0 or not np.isfinite(gt[0]).all():
            raise CLIError(
                f"--init-from-gt: the ground truth has no box in frame 0 ({args.init_from_gt})"
            )
        init_box = np.asarray(gt[0]).tolist()
    if dets.num_frames == 0 or not bool(np.asarray(dets.valid).any()):
        what = "no frames" if dets.num_frames == 0 else f"{dets.num_frames} frames, no detection"
        if dets.num_frames and init_box is not None:
            outcome = "the target only coasts from its init box"
        else:
            outcome = "the output has no " + ("objects" if args.all else "track")
        note = f"warning: {args.dets} has {what}: {outcome}"
        Progress("mhekf track", quiet=args.quiet).note(note)
    params = mk.Params.default(dets.image_size, fps=dets.fps)
    if args.video is not None:
        dets = _with_video_embeddings(dets, args.video, args.quiet)
        params = params.replace(**_appearance_defaults(args.all))
    params = params.replace(**changes)
    if args.all:
        return _track_all(args, dets, params, init_box)
    prog = Progress("mhekf track", quiet=args.quiet)
    prog.note(
        f"{dets.num_frames} frames, up to {dets.max_detections} detections each; "
        f"capacity {args.capacity}, context {args.context}, assoc {args.assoc}, "
        f"model {args.model}"
    )
    kw = dict(
        capacity=args.capacity,
        assoc=args.assoc,
        init_box=init_box,
        model=MODELS[args.model],
        context=args.context,
        regimes=args.regimes,
        pad_frames=True,  # one call per process: nearby lengths share the cached programs
    )
    adaptive = None
    knob = "--capacity (or --context, or --no-adapt)" if args.adapt else "--capacity (or --context)"
    with _refused_if_too_big(knob):
        if args.adapt:
            base_params = params
            adaptive = track_adaptive(
                dets, params, evidence=args.adapt_evidence or DEFAULT_EVIDENCE, **kw
            )
            out, params = adaptive.track, adaptive.params
            prog.note(_adapt_note(adaptive))
        else:
            out = mk.track(dets, params, **kw)
    meta = {
        "image_size": list(dets.image_size),
        "fps": dets.fps,
        "query": dets.query,
        "detector": dets.detector,
        "capacity": args.capacity,
        "context": args.context,
        "assoc": args.assoc,
        "model": MODELS[args.model],
        "params": params.to_dict(),
        "init_box": init_box,
        "detections": os.path.abspath(args.dets),
        "regimes": list(args.regimes or mk.DEFAULT_REGIMES),
    }
    if adaptive is not None:
        meta["adapt"] = _adapt_meta(adaptive, base_params)
    lost = np.asarray(out.lost)
    meta["lost_frames"] = np.flatnonzero(lost).tolist()
    save_track(out, args.output, metadata=meta)
    tracking = np.asarray(out.tracking)
    n_active = np.asarray(out.n_active)
    live = f"{float(n_active.mean()):.1f}" if n_active.size else "0"
    print(
        f"{args.output}: {dets.num_frames} frames, tracking in {int(tracking.sum())}, "
        f"lost in {int(lost.sum())}, mean live hypotheses {live}, "
        f"frame log evidence {float(np.sum(np.asarray(out.frame_log_evidence))):.1f}"
    )
    return 0


def _appearance_defaults(every_instance: bool) -> dict:
    if every_instance:
        from mhekf_jax.analysis.objects import APPEARANCE

        return dict(APPEARANCE)
    from mhekf_jax.analysis.appearance import TARGET_APPEARANCE

    return dict(TARGET_APPEARANCE)


def _with_video_embeddings(dets, path: str, quiet: bool):
    """``dets`` with the colour histograms of their crops in the frames of ``path``."""
    import numpy as np

    from mhekf_jax.analysis.appearance import attach_color_histograms
    from mhekf_jax.cli.common import read_video

    video = read_video(path)
    if tuple(video.size) != tuple(dets.image_size):
        raise CLIError(
            f"--video {path}: frames are {video.size[0]}x{video.size[1]}, the detections' "
            f"image size is {dets.image_size[0]}x{dets.image_size[1]}"
        )
    Progress("mhekf track", quiet=quiet).note(
        f"--video: colour histograms of every detection from {path}"
    )
    frames = (np.ascontiguousarray(rgb[..., ::-1]) for rgb in video)  # RGB -> BGR
    try:
        return attach_color_histograms(dets, frames)
    except ValueError as e:  # a frame count that differs from the detections'
        raise CLIError(f"--video {path}: {e}") from None


def _regimes_arg(text: str) -> tuple[float, ...]:
    """``--regimes 0.33,1,3`` -> (0.33, 1.0, 3.0), checked like `FilterConfig.regimes`."""
    from mhekf_jax.core.params import check_regimes

    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"not a comma-separated list of numbers: {text!r}"
        ) from None
    try:
        return check_regimes(values)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _adapt_note(adaptive) -> str:
    """The progress line of a sequence-level choice (`track_adaptive` or
    `track_objects_adaptive`)."""
    import numpy as np

    s = adaptive.setting
    ev = np.asarray(adaptive.log_evidence, np.float64)
    if not np.isfinite(ev).any() or np.ptp(ev[np.isfinite(ev)]) == 0:
        return f"adapt: no evidence tells the {len(ev)} settings apart: kept the base noise"
    return (
        f"adapt: chose process noise x{s['accel']:g} (the size's x{s['accel'] * s['size']:g}), "
        f"measurement noise x{s['meas']:g} by the {adaptive.evidence} evidence (softmax weight "
        f"{float(adaptive.weights[adaptive.index]):.2f} over {len(adaptive.settings)} settings)"
    )


def _adapt_meta(adaptive, base_params) -> dict:
    """The metadata's ``adapt`` entry: the choice, every setting's evidence, the base noise."""
    return {
        "chosen": adaptive.setting,
        "evidence": adaptive.evidence,
        "settings": adaptive.settings,
        "log_evidence": [float(v) for v in adaptive.log_evidence],
        "base_params": base_params.to_dict(),
    }


def _track_all(args, dets, params, init_box) -> int:
    """``--all``: every instance, MOT results + JSON (written atomically, as a pair: an
    interrupted run leaves both old files or both new ones, never one of each)."""
    import numpy as np

    import mhekf_jax as mk
    from mhekf_jax.analysis import objects as objlib
    from mhekf_jax.io.atomic import atomic_paths
    from mhekf_jax.io.objects import mot_rows, save_mot_rows, save_objects

    k = objlib.DEFAULT_OBJECTS if args.objects is None else args.objects
    confirm = objlib.DEFAULT_CONFIRM if args.confirm is None else args.confirm
    max_gap = objlib.DEFAULT_MAX_GAP if args.max_gap is None else args.max_gap
    if init_box is not None and k < 2:
        raise CLIError("--objects must be >= 2 with an init box (the target and one more)")
    out = Path(args.output)
    mot_path = out.with_suffix(".txt")
    json_path = out.with_suffix(".json")
    Progress("mhekf track", quiet=args.quiet).note(
        f"{dets.num_frames} frames, up to {dets.max_detections} detections each; "
        f"every instance: {k} objects, confirm at {confirm:g}, model {args.model}"
    )
    others = ["--capacity"] if init_box is not None else []
    others += ["--no-adapt"] if args.adapt else []
    knob = "--objects" + (f" (or {', or '.join(others)})" if others else "")
    kw = dict(
        objects=k,
        capacity=args.capacity,
        init_box=init_box,
        confirm=confirm,
        assoc=args.assoc,
        model=MODELS[args.model],
        pad_frames=True,  # one call per process: nearby lengths share the cached programs
    )
    adaptive = None
    with _refused_if_too_big(knob):
        if args.adapt:
            base_params = params
            adaptive = objlib.track_objects_adaptive(dets, params, **kw)
            objs, params = adaptive.objects, adaptive.params
            Progress("mhekf track", quiet=args.quiet).note(_adapt_note(adaptive))
        else:
            objs = mk.track_objects(dets, params, **kw)
    objs = jax_to_numpy(objs)
    rows = mot_rows(objs)
    offline = online = None
    if args.online and not args.no_link and dets.fps:
        colour = dets.embeddings is not None  # --video: the colour rule as well
        mapping = objlib.link_online(objs, float(dets.fps), max_gap=max_gap, dets=dets)
        objs = objlib.relabel(objs, mapping)
        rows = mot_rows(objs)
        online = {
            "relink_max_gap_s": max_gap,
            "relink_max_dist": objlib.DEFAULT_MAX_DIST,
            "relink_by_colour": {
                "min_cos": objlib.DEFAULT_MIN_COS,
                "max_dist": objlib.DEFAULT_APPEARANCE_MAX_DIST,
            }
            if colour
            else None,
        }
    elif args.online and not args.no_link:
        Progress("mhekf track", quiet=args.quiet).note(
            "no frame rate (--fps): the online ids are the filter's own, not re-identified"
        )
    if not args.online:
        if not dets.fps:
            raise CLIError("the offline step needs the frame rate: give --fps (or --online)")
        # with embeddings (--video), tracklets are linked by colour as well as motion
        app = None if dets.embeddings is None else objlib.tracklet_appearance(objs, dets)
        rows, mapping = objlib.refine(rows, float(dets.fps), max_gap=max_gap, appearance=app)
        objs = objlib.relabel(objs, mapping)
        colour = None if app is None else {
            "min_cos": objlib.DEFAULT_MIN_COS, "max_dist": objlib.DEFAULT_APPEARANCE_MAX_DIST,
        }  # fmt: skip
        offline = {"link_and_fill_max_gap_s": max_gap, "link_by_colour": colour}
    meta = {
        "image_size": list(dets.image_size),
        "fps": dets.fps,
        "query": dets.query,
        "detector": dets.detector,
        "objects": k,
        "offline": offline,
        "online_relink": online,
        "capacity": args.capacity if init_box is not None else None,
        "confirm": confirm,
        "model": MODELS[args.model],
        "params": params.to_dict(),
        "init_box": init_box,
        "detections": os.path.abspath(args.dets),
    }
    if adaptive is not None:
        meta["adapt"] = _adapt_meta(adaptive, base_params)
    with atomic_paths(json_path, mot_path) as (json_tmp, mot_tmp):  # both or neither
        save_objects(objs, json_tmp, metadata=meta)
        save_mot_rows(rows, mot_tmp)
    kind = "linked, gaps filled" if offline else "online, ids relinked" if online else "online"
    print(
        f"{mot_path}, {json_path}: {dets.num_frames} frames, {len(np.unique(rows[:, 1]))} "
        f"objects, {len(rows)} boxes ({kind})"
    )
    return 0


@contextlib.contextmanager
def _refused_if_too_big(knob: str):
    """A computation the library refuses for memory (before allocating) exits 2, naming the
    command-line ``knob`` to lower."""
    from mhekf_jax.core.memory import InsufficientMemoryError

    try:
        yield
    except InsufficientMemoryError as e:
        raise CLIError(e.message(knob)) from None


def jax_to_numpy(tree):
    import jax
    import numpy as np

    return jax.tree.map(np.asarray, tree)


def _is_multi_query(path: str) -> bool:
    from mhekf_jax.analysis import multi

    p = Path(path)
    return p.is_file() and p.suffix.lower() == ".npz" and multi.is_multi_query_file(p)


def _query_output(output: str, query: str) -> str:
    """track.json + "black hat" → track.black-hat.json"""
    slug = re.sub(r"[^A-Za-z0-9._-]+", "-", query).strip("-") or "query"
    p = Path(output)
    return str(p.with_name(f"{p.stem}.{slug}{p.suffix}"))


def _track_multi_query(args, changes) -> int:
    """`mhekf track` on a multi-query file: all queries in one vmapped call, a file each."""
    import numpy as np

    import mhekf_jax as mk
    from mhekf_jax.analysis import multi
    from mhekf_jax.io.tracks import save_track

    if args.init_from_gt is not None or args.init_box is not None:
        raise CLIError(
            "--init-box/--init-from-gt name one target; a multi-query file has "
            "several queries: track without them, or split the file"
        )
    try:
        stacked = multi.load_multi_detections(args.dets)
    except Exception as e:
        raise CLIError(about("cannot load detections", args.dets, e)) from None
    params = mk.Params.default(stacked.image_size, fps=stacked.fps).replace(**changes)
    prog = Progress("mhekf track", quiet=args.quiet)
    prog.note(
        f"{stacked.num_queries} queries {list(stacked.queries)} in one call; "
        f"capacity {args.capacity}, assoc {args.assoc}, model {args.model}"
    )
    out = multi.track_many(
        stacked,
        params,
        capacity=args.capacity,
        assoc=args.assoc,
        model=MODELS[args.model],
        context=args.context,
        pad_frames=True,  # one call per process: nearby lengths share the cached programs
    )
    for query, one in zip(stacked.queries, multi.unstack(out, stacked), strict=True):
        path = _query_output(args.output, query)
        meta = {
            "image_size": list(stacked.image_size),
            "fps": stacked.fps,
            "query": query,
            "detector": stacked.detector,
            "capacity": args.capacity,
            "context": args.context,
            "assoc": args.assoc,
            "model": MODELS[args.model],
            "params": params.to_dict(),
            "detections": os.path.abspath(args.dets),
        }
        save_track(one, path, metadata=meta)
        tracking = np.asarray(one.tracking)
        print(
            f"{path}: query {query!r}, {tracking.shape[0]} frames, tracking in "
            f"{int(tracking.sum())}"
        )
    return 0
