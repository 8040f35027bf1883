"""The ``mhekf`` command: demo, detect, track, render, eval (and sweep).

::

    mhekf demo   [-o DIR] [--frames T] [--size WxH] [--seed S]
    mhekf detect VIDEO --query TEXT [--detector NAME] -o DETS
    mhekf track  DETS -o TRACK [--capacity N] [--assoc pda|paper] [--set name=value ...]
                 [--init-box x,y,w,h | --init-from-gt GT] [--model cv|log_size]
    mhekf render VIDEO DETS TRACK -o OUT.mp4 [--side-by-side] [--gt GT] [--trajectory PNG]
    mhekf eval   TRACK --gt GT [--id N] [--dets DETS] [--json OUT]
    mhekf sweep  ...  (see ``mhekf sweep --help``)

Conventions of every sub-command: ``--help`` shows an example; progress goes to stderr
(``--quiet`` silences it); outputs are written atomically (a temporary file renamed into
place), so an interrupted run never leaves a partial file. Exit status: 0 done, 1 runtime
failure (a detector that cannot run, a write that fails), 2 bad usage or bad input (a missing
file, an unreadable video, malformed detections, an unknown option value). Errors are one line
``mhekf <cmd>: error: ...`` on stderr, without a traceback (set ``MHEKF_TRACEBACK=1`` to see
one).

Example:
    >>> main(["track", "/nonexistent.npz", "-o", "t.json"])
    2
"""

from __future__ import annotations

import argparse
import math
import os
import re
import shutil
import sys
import time
import traceback
from pathlib import Path

__all__ = ["CLIError", "build_parser", "main"]

DETECTORS = ("grounding-dino-sam", "grounding-dino", "owlv2", "hog", "haar-face")
MODELS = {"cv": "constant_velocity", "log_size": "log_size"}
TRACK_SUFFIXES = (".json", ".txt", ".csv")
DETECTION_SUFFIXES = (".npz", ".txt", ".json")
VIDEO_OUT_SUFFIXES = (".mp4", ".avi", ".mov")


class CLIError(Exception):
    """An error to report as one line; ``code`` 2 for bad usage or input, 1 for a failure."""

    def __init__(self, message: str, code: int = 2):
        super().__init__(message)
        self.code = code


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors: ``mhekf <cmd>: error: ...`` and exit status 2."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


class _Formatter(argparse.HelpFormatter):
    """Wraps descriptions to the terminal, keeps the examples of the epilog as written."""

    def __init__(self, prog):
        super().__init__(prog, max_help_position=32, width=min(shutil.get_terminal_size().columns,
                                                               100))

    def _fill_text(self, text, width, indent):
        if text.startswith("example:"):
            return "".join(indent + line for line in text.splitlines(keepends=True))
        return super()._fill_text(text, width, indent)


# ---------------------------------------------------------------------------------------------
# progress and small parsers


class Progress:
    """Progress of long work on stderr: a live counter on a terminal, ~10 lines otherwise."""

    def __init__(self, label: str, *, what: str = "", quiet: bool = False, stream=None):
        self.label = label
        self.what = what
        self.quiet = quiet
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.start = time.perf_counter()
        self._last_decile = -1

    def __call__(self, done: int, total: int | None) -> None:
        if self.quiet:
            return
        elapsed = time.perf_counter() - self.start
        what = f"{self.what} " if self.what else ""
        if total:
            text = f"{self.label}: {what}{done}/{total} frames ({elapsed:.1f} s)"
            decile = int(10 * done / total)
        else:
            text = f"{self.label}: {what}{done} frames ({elapsed:.1f} s)"
            decile = done // 50
        if self.tty:
            self.stream.write("\r" + text + ("\n" if total and done >= total else ""))
            self.stream.flush()
        elif decile != self._last_decile:
            self._last_decile = decile
            print(text, file=self.stream, flush=True)

    def note(self, text: str) -> None:
        if not self.quiet:
            print(f"{self.label}: {text}", file=self.stream, flush=True)


def _size(text: str) -> tuple[int, int]:
    parts = text.lower().replace(",", "x").split("x")
    try:
        w, h = (int(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WxH such as 640x480, got {text!r}") from None
    if w < 16 or h < 16:
        raise argparse.ArgumentTypeError(f"width and height must be >= 16, got {text!r}")
    return w, h


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return v


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return v


def _score(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1], got {text!r}") from None
    if not 0 <= v <= 1:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1], got {text!r}")
    return v


def _box_xywh(text: str) -> list[float]:
    """``x,y,w,h`` (top-left corner and size, pixels) -> (cx, cy, w, h)."""
    parts = text.replace(" ", "").split(",")
    try:
        x, y, w, h = (float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected x,y,w,h (top-left corner and size in pixels), got {text!r}"
        ) from None
    if not all(math.isfinite(v) for v in (x, y, w, h)) or w <= 0 or h <= 0:
        raise argparse.ArgumentTypeError(f"expected finite x,y and w,h > 0, got {text!r}")
    return [x + w / 2, y + h / 2, w, h]


# field -> (check, what it must be)
_POSITIVE = (lambda v: v > 0, "> 0")
_SET_DOMAIN = {
    "dt": _POSITIVE,
    "accel_std_pos": _POSITIVE,
    "accel_std_size": _POSITIVE,
    "meas_std_pos": _POSITIVE,
    "meas_std_size": _POSITIVE,
    "init_vel_std": _POSITIVE,
    "score_threshold": (lambda v: 0 <= v <= 1, "in [0, 1]"),
    "clutter_density": _POSITIVE,
    "gate": _POSITIVE,
    "max_hypotheses": (lambda v: v >= 1, ">= 1 (inf = the capacity)"),
    "prune_threshold": (lambda v: 0 <= v < 1, "in [0, 1)"),
    "max_misses": (lambda v: v >= 1, ">= 1 (inf = never reset)"),
}


def parse_set(items: list[str] | None) -> dict[str, float]:
    """``["name=value", ...]`` -> ``{name: float}``, checked against the Params fields.

    Example:
        >>> parse_set(["gate=16", "max_misses=inf"])
        {'gate': 16.0, 'max_misses': inf}
    """
    from mhekf_jax.core.params import Params

    out: dict[str, float] = {}
    for item in items or []:
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise CLIError(f"--set expects name=value, got {item!r}")
        if name not in Params._fields:
            raise CLIError(f"--set: unknown parameter {name!r}; known: {', '.join(Params._fields)}")
        try:
            v = float(value)
        except ValueError:
            raise CLIError(f"--set {name}: expected a number, got {value!r}") from None
        check, what = _SET_DOMAIN.get(name, (lambda v: True, ""))
        if math.isnan(v) or not check(v):
            raise CLIError(f"--set {name}: must be {what}, got {value!r}")
        out[name] = v
    return out


def _check_output(path: str, allowed: tuple[str, ...], what: str = "-o") -> None:
    """Refuse an output path before the long work: wrong extension (2), unwritable (1)."""
    p = Path(path)
    if p.suffix.lower() not in allowed:
        raise CLIError(f"{what} {path!r} must end in {', '.join(allowed)}")
    if p.is_dir():
        raise CLIError(f"{what} {path!r} is a folder; give a file name")
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise CLIError(f"cannot write {path}: {_one_line(e)}", 1) from None
    if not os.access(p.parent, os.W_OK):
        raise CLIError(f"cannot write {path}: its folder is not writable", 1)


# ---------------------------------------------------------------------------------------------
# loading inputs (every failure is bad input: exit 2)


def _load_dets(path: str, **kw):
    from mhekf_jax.io import load_detections

    p = Path(path)
    if not p.exists():
        raise CLIError(f"detections file not found: {path}")
    if p.is_dir():
        raise CLIError(f"detections path is a folder, not a file: {path}")
    try:
        return load_detections(p, **kw)
    except Exception as e:  # any failure to parse the file is bad input
        msg = _about("cannot load detections", path, e)
        raise CLIError(msg.replace("pass image_size=(W, H)", "pass --image-size WxH")) from None


def _open_video(path: str, fps: float | None = None):
    from mhekf_jax.viz.video import open_video

    try:
        return open_video(path, fps=fps)
    except ValueError as e:
        raise CLIError(str(e)) from None


def _load_track(path: str, num_frames: int | None = None):
    from mhekf_jax.io.tracks import load_track

    try:
        return load_track(path, num_frames=num_frames)
    except FileNotFoundError:
        raise CLIError(f"track file not found: {path}") from None
    except Exception as e:  # any failure to parse the file is bad input
        raise CLIError(_about("malformed track", path, e)) from None


def _load_gt(path: str, target_id: int | None):
    try:
        from mhekf_jax.data.groundtruth import load_groundtruth
    except ImportError:  # pragma: no cover - the module lands separately
        raise CLIError("ground-truth loading (mhekf_jax.groundtruth) is not available", 1) from None
    if not Path(path).exists():
        raise CLIError(f"ground truth not found: {path}")
    try:
        return load_groundtruth(path, target_id=target_id)
    except Exception as e:  # any failure to parse the file is bad input
        msg = _about("bad ground truth", path, e).replace("pass target_id=", "pass --id N")
        raise CLIError(msg) from None


def _align_gt(gt, t_len: int, progress: Progress):
    import numpy as np

    if len(gt) > t_len:
        if np.isfinite(gt[t_len:]).any():
            progress.note(f"warning: the ground truth covers {len(gt)} frames, the track "
                          f"{t_len}; evaluating the first {t_len}")
        return gt[:t_len]
    if len(gt) < t_len:
        progress.note(f"warning: the ground truth covers {len(gt)} of the track's {t_len} "
                      "frames; the rest are not counted")
        pad = np.full((t_len - len(gt), 4), np.nan)
        return np.concatenate([gt, pad])
    return gt


def _about(what: str, path, e: BaseException) -> str:
    """``what PATH: message``, without repeating the path when the message names it."""
    msg = _one_line(e)
    return f"{what}: {msg}" if str(path) in msg else f"{what} {path}: {msg}"


def _one_line(e: BaseException) -> str:
    if isinstance(e, OSError) and e.filename is not None:
        return f"{e.strerror or e}: {e.filename}"
    text = " ".join(str(e).split())
    return text or type(e).__name__


# ---------------------------------------------------------------------------------------------
# sub-commands


def cmd_demo(args) -> int:
    from mhekf_jax.data.synthetic import PRESETS
    from mhekf_jax.viz.demo import DEMO_SCENARIO, run_demo

    scenario = DEMO_SCENARIO if args.scenario == "demo" else PRESETS[args.scenario]
    prog = Progress("mhekf demo", what="rendering", quiet=args.quiet)
    result = run_demo(
        args.output, num_frames=args.frames, image_size=args.size, seed=args.seed,
        scenario=scenario, capacity=args.capacity, progress=prog, log=prog.note,
    )
    m = result["metrics"]
    print(_metrics_table({"raw detector (top score)": m["raw"], "MHEKF (MAP track)": m["mhekf"]}))
    files = result["files"]
    out = Path(args.output)
    print(f"wrote {out}/: overlay.mp4 (raw | filtered), scene.mp4, track.json, trajectory.png, "
          f"detections.npz, groundtruth_rect.txt, metrics.json")
    print(f"done in {result['seconds']:.1f} s; watch: {files['overlay']}")
    return 0


def cmd_detect(args) -> int:
    import itertools

    try:
        import mhekf_jax.detect as detect
    except ImportError as e:
        raise CLIError(f"the detector front-end is not available: {_one_line(e)}", 1) from None
    if not hasattr(detect, "make_detector"):
        raise CLIError("the detector front-end (mhekf_jax.detect) is not installed here", 1)
    _check_output(args.output, DETECTION_SUFFIXES, "-o")
    try:
        resize = detect.parse_resize(args.resize) if hasattr(detect, "parse_resize") \
            else args.resize
    except ValueError as e:
        raise CLIError(f"--resize: {_one_line(e)}") from None
    video = _open_video(args.video, args.fps)
    total = video.num_frames if args.max_frames is None else min(video.num_frames,
                                                                  args.max_frames)
    prog = Progress("mhekf detect", quiet=args.quiet)
    prog.note(f"{video.path}: {video.num_frames} frames {video.size[0]}x{video.size[1]} at "
              f"{video.fps:g} fps; detector {args.detector}, query {args.query!r}")
    try:
        detector = detect.make_detector(
            args.detector, args.query, model_id=args.model_id, device=args.device,
            score_threshold=args.score_threshold, resize=resize, batch_size=args.batch_size,
        )
    except detect.DetectorUnavailable as e:
        raise CLIError(_one_line(e), 1) from None
    except ValueError as e:
        raise CLIError(_one_line(e)) from None
    frames = itertools.islice(iter(video), total)
    try:
        dets = detect.detect_frames(
            frames, detector, image_size=video.size, fps=video.fps, num_frames=total,
            progress=not args.quiet, out_path=args.output,
        )
    except detect.DetectorUnavailable as e:
        raise CLIError(_one_line(e), 1) from None
    except ValueError as e:  # an unreadable frame of a folder
        raise CLIError(_one_line(e)) from None
    from mhekf_jax.io import save_detections

    save_detections(dets, args.output)
    n = int(dets.valid.sum())
    print(f"{args.output}: {dets.num_frames} frames, {n} detections "
          f"({n / max(dets.num_frames, 1):.1f} per frame)")
    return 0


def cmd_track(args) -> int:
    import numpy as np

    import mhekf_jax as mk
    from mhekf_jax.io.tracks import save_track

    _check_output(args.output, TRACK_SUFFIXES, "-o")
    changes = parse_set(args.set)
    image_size = args.image_size
    if _is_multi_query(args.dets):
        return _track_multi_query(args, changes)
    dets = _load_dets(args.dets, image_size=image_size, fps=args.fps)
    init_box = args.init_box
    if args.init_from_gt is not None:
        gt = _load_gt(args.init_from_gt, args.id)
        if len(gt) == 0 or not np.isfinite(gt[0]).all():
            raise CLIError(f"--init-from-gt: the ground truth has no box in frame 0 "
                           f"({args.init_from_gt})")
        init_box = np.asarray(gt[0]).tolist()
    params = mk.Params.default(dets.image_size).replace(**changes)
    prog = Progress("mhekf track", quiet=args.quiet)
    prog.note(f"{dets.num_frames} frames, up to {dets.max_detections} detections each; "
              f"capacity {args.capacity}, assoc {args.assoc}, model {args.model}")
    out = mk.track(dets, params, capacity=args.capacity, assoc=args.assoc,
                   init_box=init_box, model=MODELS[args.model])
    meta = {
        "image_size": list(dets.image_size), "fps": dets.fps, "query": dets.query,
        "detector": dets.detector, "capacity": args.capacity, "assoc": args.assoc,
        "model": MODELS[args.model], "params": params.to_dict(), "init_box": init_box,
        "detections": os.path.abspath(args.dets),
    }
    save_track(out, args.output, metadata=meta)
    tracking = np.asarray(out.tracking)
    print(f"{args.output}: {dets.num_frames} frames, tracking in {int(tracking.sum())}, "
          f"mean live hypotheses {float(np.mean(np.asarray(out.n_active))):.1f}, "
          f"log evidence {float(np.sum(np.asarray(out.log_evidence))):.1f}")
    return 0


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
        raise CLIError("--init-box/--init-from-gt name one target; a multi-query file has "
                       "several queries: track without them, or split the file")
    try:
        stacked = multi.load_multi_detections(args.dets)
    except Exception as e:
        raise CLIError(_about("cannot load detections", args.dets, e)) from None
    params = mk.Params.default(stacked.image_size).replace(**changes)
    prog = Progress("mhekf track", quiet=args.quiet)
    prog.note(f"{stacked.num_queries} queries {list(stacked.queries)} in one call; "
              f"capacity {args.capacity}, assoc {args.assoc}, model {args.model}")
    out = multi.track_many(stacked, params, capacity=args.capacity, assoc=args.assoc,
                           model=MODELS[args.model])
    for query, one in zip(stacked.queries, multi.unstack(out, stacked), strict=True):
        path = _query_output(args.output, query)
        meta = {
            "image_size": list(stacked.image_size), "fps": stacked.fps, "query": query,
            "detector": stacked.detector, "capacity": args.capacity, "assoc": args.assoc,
            "model": MODELS[args.model], "params": params.to_dict(),
            "detections": os.path.abspath(args.dets),
        }
        save_track(one, path, metadata=meta)
        tracking = np.asarray(one.tracking)
        print(f"{path}: query {query!r}, {tracking.shape[0]} frames, tracking in "
              f"{int(tracking.sum())}")
    return 0


def cmd_render(args) -> int:
    from mhekf_jax.viz.render import auto_scale, plot_trajectory, render_video

    _check_output(args.output, VIDEO_OUT_SUFFIXES, "-o")
    if args.trajectory is not None:
        _check_output(args.trajectory, (".png",), "--trajectory")
    video = _open_video(args.video, args.fps)
    # text formats may lack the frame size and rate: the video's then; npz files carry theirs
    meta = {} if Path(args.dets).suffix.lower() == ".npz" else {"image_size": video.size,
                                                                 "fps": video.fps}
    dets = _load_dets(args.dets, **meta)
    rec = _load_track(args.track)
    prog = Progress("mhekf render", what="rendering", quiet=args.quiet)
    if rec.num_frames != dets.num_frames:
        raise CLIError(f"the track has {rec.num_frames} frames but the detections "
                       f"{dets.num_frames}: render a track with the detections it came from")
    if rec.det_index is not None and rec.det_index.size and \
            int(rec.det_index.max()) >= dets.max_detections:
        raise CLIError(f"the track refers to detection slot {int(rec.det_index.max())} but the "
                       f"detections have {dets.max_detections} per frame: not the same file")
    if tuple(dets.image_size) != tuple(video.size):
        prog.note(f"warning: detections are for {dets.image_size[0]}x{dets.image_size[1]} "
                  f"frames, the video is {video.size[0]}x{video.size[1]}")
    gt = None
    if args.gt is not None:
        gt = _align_gt(_load_gt(args.gt, args.id), rec.num_frames, prog)
    total = min(video.num_frames, rec.num_frames)
    if video.num_frames != rec.num_frames:
        prog.note(f"warning: the video has {video.num_frames} frames, the track "
                  f"{rec.num_frames}; rendering {total}")
    scale = auto_scale(video.size) if args.scale is None else args.scale
    n = render_video(video, dets, rec, args.output, fps=video.fps,
                     side_by_side=args.side_by_side, gt=gt, trail=args.trail,
                     num_frames=total, scale=scale, progress=prog)
    print(f"{args.output}: {n} frames" + (" (raw | filtered)" if args.side_by_side else "")
          + (f", frames scaled x{scale:g}" if scale != 1 else ""))
    if args.trajectory is not None:
        plot_trajectory(dets, rec, args.trajectory, gt=gt)
        print(f"{args.trajectory}: trajectory plot")
    return 0


def cmd_eval(args) -> int:
    import json

    import numpy as np

    from mhekf_jax.eval import metrics
    from mhekf_jax.io import atomic_write_text
    from mhekf_jax.viz.render import top_detection_boxes

    if args.json is not None:
        _check_output(args.json, (".json",), "--json")
    gt = _load_gt(args.gt, args.id)
    rec = _load_track(args.track)
    prog = Progress("mhekf eval", quiet=args.quiet)
    gt = _align_gt(gt, rec.num_frames, prog)
    rows = {"MHEKF (MAP track)": metrics.evaluate(rec.map_box, gt, tracking=rec.tracking)}
    if args.dets is not None:
        dets = _load_dets(args.dets, image_size=args.image_size)
        if dets.num_frames != rec.num_frames:
            raise CLIError(f"the detections have {dets.num_frames} frames, the track "
                           f"{rec.num_frames}")
        rows = {"raw detector (top score)": metrics.evaluate(top_detection_boxes(dets), gt),
                **rows}
    rows = {k: {m: float(v) for m, v in r.items()} for k, r in rows.items()}
    counted = int(np.isfinite(gt).all(-1).sum())
    print(f"{args.track}: {rec.num_frames} frames, ground truth in {counted}")
    print(_metrics_table(rows))
    if args.json is not None:
        atomic_write_text(args.json, json.dumps({"num_frames": rec.num_frames,
                                                 "gt_frames": counted, **rows}, indent=2) + "\n")
    return 0


def _metrics_table(rows: dict[str, dict[str, float]]) -> str:
    name_w = max(len(k) for k in rows)
    head = f"{'':{name_w}}  success AUC  precision@20px  mean IoU  frames lost"
    lines = [head]
    for name, m in rows.items():
        lines.append(f"{name:{name_w}}  {m['auc']:11.3f}  {m['precision20']:14.3f}  "
                     f"{m['mean_iou']:8.3f}  {int(m['frames_lost']):11d}")
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------
# the parser


def _example(text: str) -> str:
    return "example:\n  " + "\n  ".join(text.strip().splitlines())


def build_parser() -> argparse.ArgumentParser:
    """The ``mhekf`` argument parser with all sub-commands."""
    from mhekf_jax import __version__

    parser = _Parser(
        prog="mhekf", formatter_class=_Formatter,
        description="Turn noisy open-vocabulary detections into one smooth track "
        "(a multi-hypothesis extended Kalman filter in JAX).",
        epilog=_example("mhekf demo -o demo/       # offline: synthetic scene, no weights"),
    )
    parser.add_argument("--version", action="version", version=f"mhekf-jax {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")

    # -- demo ----------------------------------------------------------------------------------
    from mhekf_jax.data.synthetic import PRESETS
    from mhekf_jax.viz.demo import DEMO_SEED

    p = sub.add_parser(
        "demo", parents=[common], formatter_class=_Formatter,
        help="offline demo: render a synthetic scene, detect (simulated), track, draw",
        description="Render a synthetic scene (a target, look-alike distractors, an occluder, "
        "clutter), take the simulated noisy detector's output on it, track it, and write "
        "overlay.mp4 (raw | filtered), scene.mp4, track.json, trajectory.png, detections.npz "
        "and metrics.json. Needs no network and no model weights. Prints the accuracy of the "
        "raw detector (its top-scoring box per frame) and of the filter.",
        epilog=_example("mhekf demo -o demo/\nmhekf demo -o small/ --frames 60 --size 320x240 "
                        "--seed 3"),
    )
    p.add_argument("-o", "--output", default="mhekf-demo", metavar="DIR",
                   help="output folder (default: mhekf-demo)")
    p.add_argument("--frames", type=_positive_int, default=None, metavar="T",
                   help="number of frames (default 150)")
    p.add_argument("--size", type=_size, default=None, metavar="WxH",
                   help="frame size (default 640x480)")
    p.add_argument("--seed", type=int, default=DEMO_SEED,
                   help=f"world seed (default {DEMO_SEED})")
    p.add_argument("--scenario", choices=("demo", *PRESETS), default="demo",
                   help="world: the demo's, or a synthetic preset (default demo)")
    p.add_argument("--capacity", type=_positive_int, default=64, help="hypothesis slots (64)")
    p.set_defaults(func=cmd_demo)

    # -- detect --------------------------------------------------------------------------------
    p = sub.add_parser(
        "detect", parents=[common], formatter_class=_Formatter,
        help="run an open-vocabulary (or offline OpenCV) detector over a video",
        description="Detect the text query in every frame of a video file or frame folder and "
        "write a detections file (.npz native, .txt MOT det.txt, .json COCO results). "
        "grounding-dino-sam (the paper's) and owlv2 need model weights (downloaded by "
        "transformers, or a local path with --model-id); hog ('person') and haar-face "
        "('face') run with OpenCV alone.",
        epilog=_example("mhekf detect ../shared/data/otb-crossing/img --query person "
                        "--detector hog --resize 3x -o dets.npz\n"
                        "mhekf detect clip.mp4 --query 'red car' -o dets.npz --device cuda"),
    )
    p.add_argument("video", metavar="VIDEO", help="video file or folder of frames")
    p.add_argument("--query", required=True, metavar="TEXT", help="what to detect, in words")
    p.add_argument("--detector", choices=DETECTORS, default="grounding-dino-sam",
                   help="detector (default grounding-dino-sam)")
    p.add_argument("-o", "--output", required=True, metavar="DETS",
                   help="detections file to write (.npz, .txt, .json)")
    p.add_argument("--model-id", default=None, help="hub id or local folder of the weights")
    p.add_argument("--device", default=None, help="torch device (default cuda if available)")
    p.add_argument("--batch-size", type=_positive_int, default=4, help="frames per batch (4)")
    p.add_argument("--score-threshold", type=_score, default=0.0,
                   help="drop detections scoring below this (0)")
    p.add_argument("--resize", default=None,
                   help="resize frames for the detector: a scale (0.5, 2x) or a long side (640)")
    p.add_argument("--fps", type=_positive_float, default=None,
                   help="frame rate of a frame folder (default 30)")
    p.add_argument("--max-frames", type=_positive_int, default=None, metavar="N",
                   help="detect only the first N frames")
    p.set_defaults(func=cmd_detect)

    # -- track ---------------------------------------------------------------------------------
    p = sub.add_parser(
        "track", parents=[common], formatter_class=_Formatter,
        help="filter detections into one track",
        description="Run the MHEKF over a detections file and write the track: .json (per "
        "frame box, covariance, tracking, n_active, hypotheses, plus metadata), .txt (MOT "
        "result lines) or .csv. --set changes any filter parameter (SPEC §5), e.g. "
        "--set meas_std_pos=4 --set gate=16.",
        epilog=_example("mhekf track dets.npz -o track.json\n"
                        "mhekf track dets.npz -o track.csv --capacity 32 --assoc paper "
                        "--set gate=16 --init-box 205,151,17,50"),
    )
    p.add_argument("dets", metavar="DETS", help="detections file (.npz, MOT .txt, COCO .json)")
    p.add_argument("-o", "--output", required=True, metavar="TRACK",
                   help="track file to write (.json, .txt, .csv)")
    p.add_argument("--capacity", type=_positive_int, default=64, help="hypothesis slots (64)")
    p.add_argument("--assoc", choices=("pda", "paper"), default="pda",
                   help="branching rule (default pda)")
    p.add_argument("--set", action="append", metavar="NAME=VALUE",
                   help="set a filter parameter (repeatable)")
    init = p.add_mutually_exclusive_group()
    init.add_argument("--init-box", type=_box_xywh, default=None, metavar="X,Y,W,H",
                      help="the target's box in frame 0 (top-left corner and size)")
    init.add_argument("--init-from-gt", default=None, metavar="GT",
                      help="start from frame 0 of this ground truth (with --id for MOT)")
    p.add_argument("--id", type=int, default=None, help="MOT ground-truth id (--init-from-gt)")
    p.add_argument("--model", choices=tuple(MODELS), default="cv",
                   help="motion model: cv (constant velocity) or log_size")
    p.add_argument("--image-size", type=_size, default=None, metavar="WxH",
                   help="frame size, for MOT det.txt files without seqinfo.ini")
    p.add_argument("--fps", type=_positive_float, default=None, help="frame rate (MOT files)")
    p.set_defaults(func=cmd_track)

    # -- render --------------------------------------------------------------------------------
    p = sub.add_parser(
        "render", parents=[common], formatter_class=_Formatter,
        help="draw detections and the track over the video",
        description="Write an overlay video: raw detections thin with their scores, the "
        "hypotheses faint by weight (each drawn as the detection it was updated with), the MAP "
        "box thick with a fading trail (dashed while it only predicts), frame number and live "
        "hypotheses. --side-by-side puts the raw detector (left) beside the filter (right).",
        epilog=_example("mhekf render ../shared/data/otb-crossing/img dets.npz track.json "
                        "-o overlay.mp4 --side-by-side \\\n"
                        "    --gt ../shared/data/otb-crossing/groundtruth_rect.txt "
                        "--trajectory trajectory.png"),
    )
    p.add_argument("video", metavar="VIDEO", help="video file or folder of frames")
    p.add_argument("dets", metavar="DETS", help="detections file the track came from")
    p.add_argument("track", metavar="TRACK", help="track file (.json, .txt, .csv)")
    p.add_argument("-o", "--output", required=True, metavar="OUT.mp4", help="video to write")
    p.add_argument("--side-by-side", action="store_true", help="raw | filtered panels")
    p.add_argument("--gt", default=None, help="ground truth to draw (thin dashed white)")
    p.add_argument("--id", type=int, default=None, help="MOT ground-truth id")
    p.add_argument("--trajectory", default=None, metavar="PNG",
                   help="also write the trajectory plot")
    p.add_argument("--trail", type=_positive_int, default=30, help="trail length in frames (30)")
    p.add_argument("--scale", type=_positive_float, default=None,
                   help="resize frames by this factor (default: enough to be 480 px tall)")
    p.add_argument("--fps", type=_positive_float, default=None,
                   help="frame rate of a frame folder (default 30)")
    p.set_defaults(func=cmd_render)

    # -- eval ----------------------------------------------------------------------------------
    p = sub.add_parser(
        "eval", parents=[common], formatter_class=_Formatter,
        help="score a track against ground truth",
        description="Print success AUC (OTB), precision at 20 px and mean IoU of a track "
        "against ground truth: an OTB groundtruth_rect.txt, a DAVIS mask folder, or a MOT "
        "gt.txt with --id. Frames without ground truth are not counted; frames without a "
        "track count as failures. --dets adds the raw detector (top score per frame).",
        epilog=_example("mhekf eval track.json --gt ../shared/data/otb-crossing/"
                        "groundtruth_rect.txt --dets dets.npz\n"
                        "mhekf eval track.txt --gt ../shared/data/mot15-tud/TUD-Campus/gt/"
                        "gt.txt --id 3"),
    )
    p.add_argument("track", metavar="TRACK", help="track file (.json, .txt, .csv)")
    p.add_argument("--gt", required=True, help="ground truth (OTB txt, DAVIS folder, MOT gt.txt)")
    p.add_argument("--id", type=int, default=None, help="target id in a MOT gt.txt")
    p.add_argument("--dets", default=None, help="also score the raw detector on this file")
    p.add_argument("--image-size", type=_size, default=None, metavar="WxH",
                   help="frame size, for --dets MOT files without seqinfo.ini")
    p.add_argument("--json", default=None, metavar="OUT", help="also write the scores as JSON")
    p.set_defaults(func=cmd_eval)

    # -- sweep (its own module) ----------------------------------------------------------------
    try:
        from mhekf_jax.cli.main import sweep as sweep_cli
    except ImportError:
        p = sub.add_parser("sweep", help="parameter sweep (not available in this installation)",
                           add_help=False)
        p.add_argument("rest", nargs=argparse.REMAINDER)
        p.set_defaults(func=_sweep_missing)
    else:
        p = sweep_cli.add_parser(sub)
        p.set_defaults(func=sweep_cli.run, _external=True)
    return parser


def _sweep_missing(args) -> int:
    raise CLIError("the sweep sub-command (mhekf_jax.sweep_cli) is not available", 1)


def _configure_cpu(command: str) -> None:
    """XLA:CPU's fastest settings for this process (`mhekf_jax.compile.configure_cpu`).

    One thread and one device for the single-sequence commands, one device per core for
    ``sweep``. Nothing changes once JAX has started (a caller that ran JAX before `main`)
    or with ``MHEKF_XLA_DEFAULTS=1``.
    """
    from mhekf_jax import compile as mk_compile

    if command not in ("demo", "track", "sweep") or mk_compile.xla_defaults_requested():
        return
    devices = mk_compile.usable_cores() if command == "sweep" else 1
    mk_compile.configure_cpu(devices=devices)


def main(argv: list[str] | None = None) -> int:
    """Run ``mhekf`` with ``argv`` (default ``sys.argv[1:]``); returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        print("mhekf: error: a command is required: demo, detect, track, render, eval, sweep "
              "(see 'mhekf --help')", file=sys.stderr)
        return 2
    prog = f"mhekf {args.command}"
    _configure_cpu(args.command)
    try:
        return int(args.func(args) or 0)
    except CLIError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return e.code
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # e.g. `mhekf eval ... | head -1`
        return 0
    except Exception as e:  # a runtime failure: one line, traceback only on request
        if os.environ.get("MHEKF_TRACEBACK"):
            traceback.print_exc()
        print(f"{prog}: error: {type(e).__name__}: {_one_line(e)}", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
