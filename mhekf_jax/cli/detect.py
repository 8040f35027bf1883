"""``mhekf detect``: an open-vocabulary (or offline OpenCV) detector over a video.

::

    mhekf detect VIDEO --query TEXT [--detector NAME] -o DETS

A detector that cannot run (no weights offline, no torch) is a runtime failure (exit 1).
"""

from __future__ import annotations

import argparse

from mhekf_jax.cli.common import (
    CLIError,
    Formatter,
    Progress,
    check_output,
    example,
    one_line,
    positive_float,
    positive_int,
    read_video,
    score,
)

__all__ = ["add_parser", "run"]

DETECTORS = ("grounding-dino-sam", "grounding-dino", "owlv2", "hog", "haar-face")
DETECTION_SUFFIXES = (".npz", ".txt", ".json")


def add_parser(subparsers, common: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add ``detect`` to ``subparsers`` (``common``: the options every command has)."""
    p = subparsers.add_parser(
        "detect",
        parents=[common],
        formatter_class=Formatter,
        help="run an open-vocabulary (or offline OpenCV) detector over a video",
        description="Detect the text query in every frame of a video file or frame folder and "
        "write a detections file (.npz native, .txt MOT det.txt, .json COCO results). "
        "grounding-dino-sam (the paper's) and owlv2 need model weights (downloaded by "
        "transformers, or a local path with --model-id); hog ('person') and haar-face "
        "('face') run with OpenCV alone.",
        epilog=example(
            "mhekf detect ../shared/data/otb-crossing/img --query person "
            "--detector hog --resize 3x -o dets.npz\n"
            "mhekf detect clip.mp4 --query 'red car' -o dets.npz --device cuda"
        ),
    )
    p.add_argument("video", metavar="VIDEO", help="video file or folder of frames")
    p.add_argument("--query", required=True, metavar="TEXT", help="what to detect, in words")
    p.add_argument(
        "--detector",
        choices=DETECTORS,
        default="grounding-dino-sam",
        help="detector (default grounding-dino-sam)",
    )
    p.add_argument(
        "-o",
        "--output",
        required=True,
        metavar="DETS",
        help="detections file to write (.npz, .txt, .json)",
    )
    p.add_argument("--model-id", default=None, help="hub id or local folder of the weights")
    p.add_argument("--device", default=None, help="torch device (default cuda if available)")
    p.add_argument("--batch-size", type=positive_int, default=4, help="frames per batch (4)")
    p.add_argument(
        "--score-threshold", type=score, default=0.0, help="drop detections scoring below this (0)"
    )
    p.add_argument(
        "--resize",
        default=None,
        help="resize frames for the detector: a scale (0.5, 2x) or a long side (640)",
    )
    p.add_argument(
        "--fps", type=positive_float, default=None, help="frame rate of a frame folder (default 30)"
    )
    p.add_argument(
        "--max-frames",
        type=positive_int,
        default=None,
        metavar="N",
        help="detect only the first N frames",
    )
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    """Run ``mhekf detect`` for parsed ``args``; returns the exit status."""
    import itertools

    try:
        import mhekf_jax.detect as detect
    except ImportError as e:
        raise CLIError(f"the detector front-end is not available: {one_line(e)}", 1) from None
    if not hasattr(detect, "make_detector"):
        raise CLIError("the detector front-end (mhekf_jax.detect) is not installed here", 1)
    check_output(args.output, DETECTION_SUFFIXES, "-o")
    try:
        resize = (
            detect.parse_resize(args.resize) if hasattr(detect, "parse_resize") else args.resize
        )
    except ValueError as e:
        raise CLIError(f"--resize: {one_line(e)}") from None
    video = read_video(args.video, args.fps)
    total = video.num_frames if args.max_frames is None else min(video.num_frames, args.max_frames)
    prog = Progress("mhekf detect", quiet=args.quiet)
    prog.note(
        f"{video.path}: {video.num_frames} frames {video.size[0]}x{video.size[1]} at "
        f"{video.fps:g} fps; detector {args.detector}, query {args.query!r}"
    )
    try:
        detector = detect.make_detector(
            args.detector,
            args.query,
            model_id=args.model_id,
            device=args.device,
            score_threshold=args.score_threshold,
            resize=resize,
            batch_size=args.batch_size,
        )
    except detect.DetectorUnavailable as e:
        raise CLIError(one_line(e), 1) from None
    except ValueError as e:
        raise CLIError(one_line(e)) from None
    frames = itertools.islice(iter(video), total)
    try:
        dets = detect.detect_frames(
            frames,
            detector,
            image_size=video.size,
            fps=video.fps,
            num_frames=total,
            progress=prog.bars,
            out_path=args.output,
        )
    except detect.DetectorUnavailable as e:
        raise CLIError(one_line(e), 1) from None
    except ValueError as e:  # an unreadable frame of a folder
        raise CLIError(one_line(e)) from None
    from mhekf_jax.io import save_detections

    save_detections(dets, args.output)
    n = int(dets.valid.sum())
    print(
        f"{args.output}: {dets.num_frames} frames, {n} detections "
        f"({n / max(dets.num_frames, 1):.1f} per frame)"
    )
    return 0
