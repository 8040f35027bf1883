"""``mhekf eval``: score a track (and optionally the raw detector) against ground truth, or,
with ``--mot``, a multi-object MOTChallenge results file with TrackEval (`mhekf_jax.eval.mot`).

::

    mhekf eval TRACK --gt GT [--id N] [--dets DETS] [--json OUT]
    mhekf eval --mot RESULTS.txt --gt GT.txt [--json OUT]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from mhekf_jax.cli.common import (
    CLIError,
    Formatter,
    Progress,
    about,
    align_gt,
    check_output,
    example,
    metrics_table,
    one_line,
    read_dets,
    read_gt,
    read_track,
    size_wxh,
)

__all__ = ["MOT_COLUMNS", "add_parser", "run", "run_mot"]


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
        "track count as failures. --dets adds the raw detector (top score per frame). "
        "With --mot, TRACK is a MOTChallenge results file of every object, scored against a "
        "MOT gt.txt by TrackEval (HOTA, IDF1, MOTA, ...; MOT15 rules: IoU >= 0.5, ground-truth "
        "rows of confidence 0 ignored), the sequence length from the seqinfo.ini beside the gt "
        "folder when there is one; it needs the 'mot' extra.",
        epilog=example(
            "mhekf eval track.json --gt ../shared/data/otb-crossing/"
            "groundtruth_rect.txt --dets dets.npz\n"
            "mhekf eval track.txt --gt ../shared/data/mot15-tud/TUD-Campus/gt/"
            "gt.txt --id 3\n"
            "mhekf eval --mot results.txt --gt ../shared/data/mot15-tud/TUD-Campus/gt/"
            "gt.txt --json mot.json"
        ),
    )
    p.add_argument(
        "track", metavar="TRACK", help="track file (.json, .txt, .csv); with --mot MOT results"
    )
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
    p.add_argument(
        "--mot",
        action="store_true",
        help="TRACK is a MOTChallenge results file (all objects): score it with TrackEval",
    )
    p.add_argument("--json", default=None, metavar="OUT", help="also write the scores as JSON")
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    """Run ``mhekf eval`` for parsed ``args``; returns the exit status."""
    import json

    import numpy as np

    if getattr(args, "mot", False):
        return run_mot(args)

    from mhekf_jax.eval import metrics
    from mhekf_jax.io import atomic_write_text
    from mhekf_jax.viz.render import top_detection_boxes

    if args.json is not None:
        check_output(args.json, (".json",), "--json")
    gt = read_gt(args.gt, args.id)
    rec = read_track(args.track)
    prog = Progress("mhekf eval", quiet=args.quiet)
    gt = align_gt(gt, rec.num_frames, prog)
    if not np.isfinite(gt).all(-1).any():  # every metric would be 0/0
        if rec.num_frames == 0:
            raise CLIError(f"nothing to score: the track {args.track} has no frames")
        raise CLIError(
            f"nothing to score: none of the {rec.num_frames} frames of {args.track} has a "
            f"ground-truth box in {args.gt}"
        )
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


MOT_COLUMNS = ("HOTA", "IDF1", "MOTA", "IDSW", "DetA", "AssA", "FP", "FN")
"""The scores ``mhekf eval --mot`` prints; its JSON has every score of
`mhekf_jax.eval.mot.evaluate_mot`."""


def run_mot(args) -> int:
    """``mhekf eval --mot``: score MOT results ``args.track`` against ``args.gt`` with TrackEval.

    Prints `MOT_COLUMNS` and writes every score to ``args.json`` (atomically) when given. The
    sequence length is the ``seqLength`` of the seqinfo.ini beside the gt folder (or beside
    gt.txt), else the last frame of either file. Bad input exits 2, a missing evaluator 1.
    """
    import json

    from mhekf_jax.eval import mot
    from mhekf_jax.io import atomic_write_text

    if args.id is not None or args.dets is not None:
        raise CLIError("--id and --dets do not apply with --mot (it scores every object)")
    if args.json is not None:
        check_output(args.json, (".json",), "--json")
    gt_rows = _read_mot_rows(args.gt, "ground truth")
    res_rows = _read_mot_rows(args.track, "MOT results")
    if len(gt_rows) == 0:  # TrackEval would score it, as 0 (or a negative MOTA)
        raise CLIError(f"nothing to score: the ground truth {args.gt} has no rows")
    ini, seqinfo = _mot_seqinfo(Path(args.gt))
    num_frames = seqinfo.get("num_frames")
    if num_frames is None:
        num_frames = max([1] + [int(r[:, 0].max()) for r in (gt_rows, res_rows) if len(r)])
    try:
        scores = mot.evaluate_mot(
            args.gt,
            args.track,
            num_frames=num_frames,
            image_size=args.image_size or seqinfo.get("image_size"),
        )
    except ImportError as e:
        raise CLIError(f"cannot score MOT results: {one_line(e)}", 1) from None
    except ValueError as e:
        msg = about("cannot score MOT results", args.track, e)
        if "past the sequence" in msg and "num_frames" in seqinfo:
            msg += f" (seqLength of {ini})"
        raise CLIError(msg) from None
    print(
        f"{args.track}: {num_frames} frames, {scores['GT_IDs']} ground-truth ids, "
        f"{scores['IDs']} result ids ({scores['evaluator']}, MOT15 rules)"
    )
    print(_mot_table(scores))
    if args.json is not None:
        record = {"results": str(args.track), "gt": str(args.gt), "num_frames": num_frames}
        atomic_write_text(args.json, json.dumps({**record, **scores}, indent=2) + "\n")
    return 0


def _read_mot_rows(path: str, what: str):
    from mhekf_jax.eval.mot import read_mot

    p = Path(path)
    if not p.exists():
        raise CLIError(f"{what} not found: {path}")
    if p.is_dir():
        raise CLIError(f"{what} path is a folder, not a file: {path}")
    try:
        return read_mot(p)
    except Exception as e:  # any failure to read the file is bad input
        raise CLIError(about(f"bad {what}", path, e)) from None


def _mot_seqinfo(gt_path: Path) -> tuple[Path | None, dict]:
    """(path, contents) of the seqinfo.ini beside the gt folder (``SEQ/seqinfo.ini`` for
    ``SEQ/gt/gt.txt``) or beside gt.txt; (None, {}) when there is none."""
    from mhekf_jax.io import read_seqinfo

    for candidate in (gt_path.parent.parent / "seqinfo.ini", gt_path.parent / "seqinfo.ini"):
        if candidate.is_file():
            try:
                return candidate, read_seqinfo(candidate)
            except Exception as e:  # a broken seqinfo.ini is bad input
                raise CLIError(about("bad seqinfo.ini", candidate, e)) from None
    return None, {}


def _mot_table(scores: dict) -> str:
    """`MOT_COLUMNS` as a two-line table: fractions with 3 decimals, counts as integers."""
    head, row = [], []
    for name in MOT_COLUMNS:
        v = scores[name]
        text = f"{v:d}" if isinstance(v, int) else f"{v:.3f}"
        width = max(len(name), len(text))
        head.append(f"{name:>{width}}")
        row.append(f"{text:>{width}}")
    return "  ".join(head) + "\n" + "  ".join(row)
