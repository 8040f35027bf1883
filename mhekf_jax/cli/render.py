"""``mhekf render``: draw the detections and the track over the video.

::

    mhekf render VIDEO DETS TRACK -o OUT.mp4 [--side-by-side] [--gt GT] [--trajectory PNG]
    mhekf render VIDEO DETS TRACKS --all -o OUT.mp4

With ``--all`` TRACKS is the output of ``mhekf track --all`` (MOT results .txt or the
objects .json): every object is drawn with its id in a colour that is stable across frames.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from mhekf_jax.cli.common import (
    CLIError,
    Formatter,
    Progress,
    align_gt,
    check_output,
    example,
    positive_float,
    positive_int,
    read_dets,
    read_gt,
    read_track,
    read_video,
)

__all__ = ["add_parser", "run"]

VIDEO_OUT_SUFFIXES = (".mp4", ".avi", ".mov")


def add_parser(subparsers, common: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add ``render`` to ``subparsers`` (``common``: the options every command has)."""
    p = subparsers.add_parser(
        "render",
        parents=[common],
        formatter_class=Formatter,
        help="draw detections and the track over the video",
        description="Write an overlay video: raw detections thin with their scores, the "
        "hypotheses faint by weight (each drawn as the detection it was updated with), the MAP "
        "box thick with a fading trail (dashed while it only predicts), frame number and live "
        "hypotheses. --side-by-side puts the raw detector (left) beside the filter (right).",
        epilog=example(
            "mhekf render ../shared/data/otb-crossing/img dets.npz track.json "
            "-o overlay.mp4 --side-by-side \\\n"
            "    --gt ../shared/data/otb-crossing/groundtruth_rect.txt "
            "--trajectory trajectory.png"
        ),
    )
    p.add_argument("video", metavar="VIDEO", help="video file or folder of frames")
    p.add_argument("dets", metavar="DETS", help="detections file the track came from")
    p.add_argument("track", metavar="TRACK", help="track file (.json, .txt, .csv)")
    p.add_argument("-o", "--output", required=True, metavar="OUT.mp4", help="video to write")
    p.add_argument("--side-by-side", action="store_true", help="raw | filtered panels")
    p.add_argument(
        "--all",
        action="store_true",
        help="TRACK holds every instance (mhekf track --all): draw every id, stable colours",
    )
    p.add_argument("--gt", default=None, help="ground truth to draw (thin dashed white)")
    p.add_argument("--id", type=int, default=None, help="MOT ground-truth id")
    p.add_argument(
        "--trajectory", default=None, metavar="PNG", help="also write the trajectory plot"
    )
    p.add_argument("--trail", type=positive_int, default=30, help="trail length in frames (30)")
    p.add_argument(
        "--scale",
        type=positive_float,
        default=None,
        help="resize frames by this factor (default: enough to be 480 px tall)",
    )
    p.add_argument(
        "--fps", type=positive_float, default=None, help="frame rate of a frame folder (default 30)"
    )
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    """Run ``mhekf render`` for parsed ``args``; returns the exit status."""
    from mhekf_jax.viz.render import auto_scale, plot_trajectory, render_video

    check_output(args.output, VIDEO_OUT_SUFFIXES, "-o")
    if args.trajectory is not None:
        check_output(args.trajectory, (".png",), "--trajectory")
    video = read_video(args.video, args.fps)
    if args.all:
        return _render_all(args, video)
    # text formats may lack the frame size and rate: the video's then; npz files carry theirs
    meta = (
        {}
        if Path(args.dets).suffix.lower() == ".npz"
        else {"image_size": video.size, "fps": video.fps}
    )
    dets = read_dets(args.dets, **meta)
    rec = read_track(args.track)
    prog = Progress("mhekf render", quiet=args.quiet)
    if rec.num_frames != dets.num_frames:
        raise CLIError(
            f"the track has {rec.num_frames} frames but the detections "
            f"{dets.num_frames}: render a track with the detections it came from"
        )
    if (
        rec.det_index is not None
        and rec.det_index.size
        and int(rec.det_index.max()) >= dets.max_detections
    ):
        raise CLIError(
            f"the track refers to detection slot {int(rec.det_index.max())} but the "
            f"detections have {dets.max_detections} per frame: not the same file"
        )
    if tuple(dets.image_size) != tuple(video.size):
        prog.note(
            f"warning: detections are for {dets.image_size[0]}x{dets.image_size[1]} "
            f"frames, the video is {video.size[0]}x{video.size[1]}"
        )
    gt = None
    if args.gt is not None:
        gt = align_gt(read_gt(args.gt, args.id), rec.num_frames, prog)
    total = min(video.num_frames, rec.num_frames)
    if total == 0:
        raise CLIError(_nothing_to_render(args, video, rec))
    if video.num_frames != rec.num_frames:
        prog.note(
            f"warning: the video has {video.num_frames} frames, the track "
            f"{rec.num_frames}; rendering {total}"
        )
    scale = auto_scale(video.size) if args.scale is None else args.scale
    n = render_video(
        video,
        dets,
        rec,
        args.output,
        fps=video.fps,
        side_by_side=args.side_by_side,
        gt=gt,
        trail=args.trail,
        num_frames=total,
        scale=scale,
        progress=prog.bars,
    )
    print(
        f"{args.output}: {n} frames"
        + (" (raw | filtered)" if args.side_by_side else "")
        + (f", frames scaled x{scale:g}" if scale != 1 else "")
    )
    if args.trajectory is not None:
        plot_trajectory(dets, rec, args.trajectory, gt=gt)
        print(f"{args.trajectory}: trajectory plot")
    return 0


def _render_all(args, video) -> int:
    """``--all``: every object of a ``mhekf track --all`` file, ids in stable colours."""
    from mhekf_jax.io.objects import load_objects
    from mhekf_jax.viz.render import auto_scale, render_objects_video

    if args.side_by_side or args.trajectory is not None or args.gt is not None:
        raise CLIError(
            "--all draws every object; --side-by-side, --gt and --trajectory are for one track"
        )
    meta = (
        {}
        if Path(args.dets).suffix.lower() == ".npz"
        else {"image_size": video.size, "fps": video.fps}
    )
    dets = read_dets(args.dets, **meta)
    try:
        rec = load_objects(args.track, num_frames=dets.num_frames)
    except ValueError as e:
        raise CLIError(str(e)) from None
    prog = Progress("mhekf render", quiet=args.quiet)
    total = min(video.num_frames, rec.num_frames)
    if total == 0:
        raise CLIError(_nothing_to_render(args, video, rec))
    scale = auto_scale(video.size) if args.scale is None else args.scale
    n = render_objects_video(
        video,
        rec,
        args.output,
        dets=dets,
        fps=video.fps,
        trail=args.trail,
        num_frames=total,
        scale=scale,
        progress=prog.bars,
    )
    print(f"{args.output}: {n} frames, {len(rec.ids)} ids")
    return 0


def _nothing_to_render(args, video, rec) -> str:
    """The one-line error of a render with no frame to draw (an empty track or video)."""
    empty = f"the video {args.video}" if video.num_frames == 0 else f"the track {args.track}"
    return f"nothing to render: {empty} has no frames"
