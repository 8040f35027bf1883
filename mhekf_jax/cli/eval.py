"""``mhekf eval``: score a track (and optionally the raw detector) against ground truth.

::

    mhekf eval TRACK --gt GT [--id N] [--dets DETS] [--json OUT]
"""

from __future__ import annotations

import argparse

from mhekf_jax.cli.common import (
    CLIError,
    Formatter,
    Progress,
    align_gt,
    check_output,
    example,
    metrics_table,
    read_dets,
    read_gt,
    read_track,
    size_wxh,
)

__all__ = ["add_parser", "run"]


def add_parser(subparsers, common: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add ``eval`` to ``subparsers`` (``common``: the options every command has)."""
    p = subparsers.add_parser(
        "eval",
        parents=[common],
        formatter_class=Formatter,
        help="score a track against ground truth",
        description="Print success AUC (OTB), precision at 20 px and mean IoU of a track "
        "against ground truth: an OTB groundtruth_rect.txt, a DAVIS mask folder, or a MOT "
        "gt.txt with --id. Frames without ground truth are not counted; frames without a "
        "track count as failures. --dets adds the raw detector (top score per frame).",
        epilog=example(
            "mhekf eval track.json --gt ../shared/data/otb-crossing/"
            "groundtruth_rect.txt --dets dets.npz\n"
            "mhekf eval track.txt --gt ../shared/data/mot15-tud/TUD-Campus/gt/"
            "gt.txt --id 3"
        ),
    )
    p.add_argument("track", metavar="TRACK", help="track file (.json, .txt, .csv)")
    p.add_argument("--gt", required=True, help="ground truth (OTB txt, DAVIS folder, MOT gt.txt)")
    p.add_argument("--id", type=int, default=None, help="target id in a MOT gt.txt")
    p.add_argument("--dets", default=None, help="also score the raw detector on this file")
    p.add_argument(
        "--image-size",
        type=size_wxh,
        default=None,
        metavar="WxH",
        help="frame size, for --dets MOT files without seqinfo.ini",
    )
    p.add_argument("--json", default=None, metavar="OUT", help="also write the scores as JSON")
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    """Run ``mhekf eval`` for parsed ``args``; returns the exit status."""
    import json

    import numpy as np

    from mhekf_jax.eval import metrics
    from mhekf_jax.io import atomic_write_text
    from mhekf_jax.viz.render import top_detection_boxes

    if args.json is not None:
        check_output(args.json, (".json",), "--json")
    gt = read_gt(args.gt, args.id)
    rec = read_track(args.track)
    prog = Progress("mhekf eval", quiet=args.quiet)
    gt = align_gt(gt, rec.num_frames, prog)
    rows = {"MHEKF (MAP track)": metrics.evaluate(rec.map_box, gt, tracking=rec.tracking)}
    if args.dets is not None:
        dets = read_dets(args.dets, image_size=args.image_size)
        if dets.num_frames != rec.num_frames:
            raise CLIError(
                f"the detections have {dets.num_frames} frames, the track {rec.num_frames}"
            )
        rows = {"raw detector (top score)": metrics.evaluate(top_detection_boxes(dets), gt), **rows}
    rows = {k: {m: float(v) for m, v in r.items()} for k, r in rows.items()}
    counted = int(np.isfinite(gt).all(-1).sum())
    print(f"{args.track}: {rec.num_frames} frames, ground truth in {counted}")
    print(metrics_table(rows))
    if args.json is not None:
        atomic_write_text(
            args.json,
            json.dumps({"num_frames": rec.num_frames, "gt_frames": counted, **rows}, indent=2)
            + "\n",
        )
    return 0
