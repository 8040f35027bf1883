"""Multi-object (MOTChallenge) scoring through the field's own evaluators.

`evaluate_mot` scores a results file against a ground-truth file with TrackEval
(``trackeval.Evaluator`` and ``trackeval.datasets.MotChallenge2DBox``, the code behind the
MOTChallenge leaderboards): HOTA, CLEAR (MOTA, MOTP, IDSW, ...) and Identity (IDF1, ...).
`motmetrics_scores` computes IDF1, MOTA, IDSW, FP and FN a second, independent way, with
py-motmetrics' accumulator and metrics host, so the two can be checked against each other.
`read_mot` reads either kind of file.

Conventions:

* Files and arrays are MOTChallenge rows ``frame,id,x,y,w,h,conf,x,y,z``: frames 1-based,
  (x, y) the top-left corner and (w, h) the size in pixels, then a confidence and three world
  coordinates. 6 to 10 columns are accepted; missing ones are -1. Ground truth and results have
  the same layout.
* Scoring follows TrackEval's benchmark ``"MOT15"``: a box matches when IoU >= 0.5; ground-truth
  rows whose confidence is 0 are ignored (TrackEval truncates the confidence to an integer
  first, so any value in (-1, 1), 0.5 included, counts as 0); there are no classes and no
  distractor removal, so a result box on an ignored ground-truth box is a false positive. The
  results' world-coordinate columns are written as -1 for TrackEval, which would read their
  first one as a class and refuse values above 1.
* Each id may have at most one box per frame, in the ground truth and in the results.
* Scores are TrackEval's: fractions in [0, 1] (HOTA, DetA, AssA and LocA averaged over its 19
  IoU thresholds 0.05 ... 0.95, as its summaries do), counts as ints.

TrackEval and motmetrics are the optional extra ``mot``; TrackEval itself is installed without
its dependencies (`INSTALL` says how and why). Neither is imported until a function needs it;
a missing one is an ImportError giving the install commands.

Nothing process-wide is changed: TrackEval runs in a temporary folder, with its printing,
plotting, timing, error log and output files off. Only while it runs are ``sys.stdout`` and
``sys.stderr`` redirected (restored after), as TrackEval prints some messages unconditionally;
other threads printing at that moment are redirected too.

Example:
    >>> import tempfile
    >>> from pathlib import Path
    >>> p = Path(tempfile.mkdtemp()) / "gt.txt"
    >>> _ = p.write_text("1,1,10,20,30,40,1,-1,-1,-1\\n2,1,12,20,30,40\\n")
    >>> read_mot(p)[:, :7]
    array([[ 1.,  1., 10., 20., 30., 40.,  1.],
           [ 2.,  1., 12., 20., 30., 40., -1.]])
"""

from __future__ import annotations

import contextlib
import io
import math
import os
import re
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["COLUMNS", "INSTALL", "evaluate_mot", "motmetrics_scores", "read_mot"]

COLUMNS = ("frame", "id", "x", "y", "w", "h", "conf", "world x", "world y", "world z")
"""The ten columns of a MOTChallenge row, in order."""

INSTALL = (
    'python3 -m pip install motmetrics==1.4.0 "pandas>=2.2" "xmltodict>=0.13" "tabulate>=0.9" '
    '"pycocotools>=2.0.10" (or: python3 -m pip install -e ".[mot]" in a checkout), then '
    "python3 -m pip install --no-deps trackeval==1.3.0 (--no-deps: TrackEval's declared "
    "requirement opencv-python would replace opencv-python-headless)"
)
"""The install commands of the ``mot`` extra, as the ImportErrors give them."""

_TRACKER = "results"  # the tracker's folder name inside the temporary TrackEval layout
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")


# ---------------------------------------------------------------------------------------------
# reading and checking rows


def read_mot(path: str | os.PathLike) -> np.ndarray:
    """Read a MOTChallenge ground-truth or results file into a float64 array [N, 10].

    Lines are ``frame,id,x,y,w,h[,conf,x,y,z]`` (6 to 10 comma-separated numbers, a trailing
    comma allowed); missing columns are -1 and blank lines are skipped, so an empty file gives
    shape (0, 10). Frames must be whole numbers >= 1, ids whole numbers >= 0, w and h >= 0,
    every value finite.

    Raises:
        FileNotFoundError / OSError: the file cannot be read.
        ValueError: a malformed line, naming the file, the line number and the field.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as e:
        raise ValueError(f"{path}: not UTF-8 text ({e.reason} at byte {e.start})") from None
    rows = []
    for lineno, raw in enumerate(text.split("\n"), 1):
        line = raw.strip()
        if not line:
            continue
        fields = [f.strip() for f in line.split(",")]
        if len(fields) > 1 and fields[-1] == "":
            fields.pop()
        if not 6 <= len(fields) <= 10:
            raise ValueError(
                f"{path} line {lineno}: expected 6 to 10 comma-separated fields "
                f"(frame,id,x,y,w,h[,conf,x,y,z]), got {len(fields)}"
            )
        row = np.full(10, -1.0)
        for k, field in enumerate(fields):
            where = f"{path} line {lineno}, field {k + 1} ({COLUMNS[k]})"
            try:
                value = float(field)
            except ValueError:
                raise ValueError(f"{where}: expected a number, got {field!r}") from None
            problem = _problem(k, value)
            if problem:
                raise ValueError(f"{where}: expected {problem}, got {field!r}")
            row[k] = value
        rows.append(row)
    return np.array(rows, dtype=np.float64).reshape(-1, 10)


def _problem(column: int, value: float) -> str | None:
    """What ``value`` must be in ``column`` when it is not (None when it is fine)."""
    if not math.isfinite(value):
        return "a finite number"
    if column == 0 and not (value.is_integer() and value >= 1):
        return "a whole number >= 1 (frames are 1-based)"
    if column == 1 and not (value.is_integer() and value >= 0):
        return "a whole number >= 0"
    if column in (4, 5) and value < 0:
        return "a number >= 0"
    return None


def _rows(data, what: str) -> tuple[np.ndarray, str]:
    """``data`` (a path, or an array [N, >= 6] of MOT rows) -> (checked rows [N, 10], its name)."""
    if isinstance(data, (str, os.PathLike)):
        return read_mot(data), str(data)
    try:
        a = np.asarray(data, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{what}: expected a path or an array of MOT rows ({e})") from None
    if a.size == 0:
        return np.empty((0, 10)), what
    if a.ndim != 2 or a.shape[1] < 6:
        raise ValueError(
            f"{what}: expected an array [N, >= 6] of MOT rows (frame,id,x,y,w,h,...), "
            f"got shape {a.shape}"
        )
    rows = np.full((len(a), 10), -1.0)
    rows[:, : min(10, a.shape[1])] = a[:, :10]
    for k in range(10):
        bad = [i for i, v in enumerate(rows[:, k].tolist()) if _problem(k, v)]
        if bad:
            i = bad[0]
            raise ValueError(
                f"{what} row {i} (from 0), column {k + 1} ({COLUMNS[k]}): expected "
                f"{_problem(k, rows[i, k])}, got {rows[i, k]!r}"
            )
    return rows, what


def _check_unique(rows: np.ndarray, where: str) -> None:
    """Refuse an id with two boxes in one frame (both evaluators need one box per id)."""
    if len(rows) == 0:
        return
    keys, counts = np.unique(rows[:, :2], axis=0, return_counts=True)
    if (counts > 1).any():
        frame, ident = keys[np.argmax(counts > 1)]
        raise ValueError(
            f"{where}: id {int(ident)} has more than one box in frame {int(frame)} "
            "(each id may have one box per frame)"
        )


def _sequence_length(num_frames, *named_rows: tuple[np.ndarray, str]) -> int:
    """``num_frames`` checked against the frames of the rows, or their last frame (>= 1)."""
    last = max((int(r[:, 0].max()) for r, _ in named_rows if len(r)), default=0)
    if num_frames is None:
        return max(last, 1)
    try:
        whole = not isinstance(num_frames, bool) and int(num_frames) == num_frames >= 1
    except (TypeError, ValueError, OverflowError):
        whole = False
    if not whole:
        raise ValueError(f"num_frames must be a whole number >= 1, got {num_frames!r}")
    num_frames = int(num_frames)
    for rows, where in named_rows:
        if len(rows) and rows[:, 0].max() > num_frames:
            raise ValueError(
                f"{where}: frame {int(rows[:, 0].max())} is past the sequence's {num_frames} frames"
            )
    return num_frames


def _number(v: float) -> str:
    """A value as MOT text: whole numbers without a decimal point, others exactly (repr)."""
    return str(int(v)) if v.is_integer() else repr(v)


def _write_rows(path: Path, rows: np.ndarray) -> None:
    path.write_text("".join(",".join(_number(v) for v in r) + "\n" for r in rows.tolist()))


# ---------------------------------------------------------------------------------------------
# the evaluators


def _trackeval():
    """Import TrackEval (quietly: its dataset package prints when an optional import fails)."""
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            import trackeval
    except ImportError as e:
        raise ImportError(f"TrackEval is not importable ({e}); install it with: {INSTALL}") from e
    return trackeval


def _motmetrics():
    try:
        import motmetrics
    except ImportError as e:
        raise ImportError(
            f"py-motmetrics is not importable ({e}); install it with: {INSTALL}"
        ) from e
    return motmetrics


def evaluate_mot(
    gt,
    results,
    *,
    seq_name: str = "seq",
    num_frames: int | None = None,
    image_size: tuple[int, int] | None = None,
) -> dict[str, Any]:
    """Score MOT ``results`` against ``gt`` with TrackEval (HOTA, CLEAR, Identity; MOT15 rules).

    Args:
        gt: path of a MOTChallenge txt file, or an array [N, >= 6] of MOT rows.
        results: the same for the tracker's output.
        seq_name: the sequence's name inside TrackEval (letters, digits, ``._-``).
        num_frames: the sequence length (seqLength); default the last frame in gt or results.
        image_size: (W, H), written to the sequence's seqinfo.ini; MOT15 scoring does not use
            it.

    Returns:
        A flat dict: ``HOTA``, ``DetA``, ``AssA``, ``LocA``, ``IDF1``, ``IDP``, ``IDR``,
        ``MOTA``, ``MOTP`` (floats, fractions as TrackEval gives them), ``IDSW``, ``FP``,
        ``FN``, ``Frag``, ``MT``, ``ML``, ``GT_IDs``, ``IDs`` (the results' ids) (ints), and
        ``evaluator`` (``"trackeval <version>"``).

    Raises:
        ImportError: TrackEval is not installed (the message gives the install commands).
        ValueError: malformed input (naming the file and line, or the array row), an id twice in
            a frame, a frame past ``num_frames``, or anything TrackEval refuses.
    """
    trackeval = _trackeval()
    gt_rows, gt_where = _rows(gt, "gt")
    res_rows, res_where = _rows(results, "results")
    _check_unique(gt_rows, gt_where)
    _check_unique(res_rows, res_where)
    length = _sequence_length(num_frames, (gt_rows, gt_where), (res_rows, res_where))
    if not isinstance(seq_name, str) or not _NAME.fullmatch(seq_name) or seq_name == "COMBINED_SEQ":
        raise ValueError(
            f"seq_name must be letters, digits and ._- (starting with a letter or digit), "
            f"got {seq_name!r}"
        )
    ini = f"[Sequence]\nname={seq_name}\nseqLength={length}\n"
    if image_size is not None:
        try:
            w, h = (int(v) for v in image_size)
        except (TypeError, ValueError):
            raise ValueError(f"image_size must be (W, H), got {image_size!r}") from None
        ini += f"imWidth={w}\nimHeight={h}\n"
    # TrackEval reads the results' 8th column as a class and refuses values above 1; in MOT
    # files it is a world coordinate, which 2-D scoring does not use.
    res_rows = res_rows.copy()
    res_rows[:, 7:] = -1.0

    with tempfile.TemporaryDirectory(prefix="mhekf-mot-") as tmp:
        root = Path(tmp)
        seq_dir = root / "gt" / seq_name
        (seq_dir / "gt").mkdir(parents=True)
        _write_rows(seq_dir / "gt" / "gt.txt", gt_rows)
        (seq_dir / "seqinfo.ini").write_text(ini)
        seqmap = root / "seqmap.txt"
        seqmap.write_text(f"name\n{seq_name}\n")
        tracker_dir = root / "trackers" / _TRACKER / "data"
        tracker_dir.mkdir(parents=True)
        _write_rows(tracker_dir / f"{seq_name}.txt", res_rows)

        eval_config = {
            "USE_PARALLEL": False,
            "BREAK_ON_ERROR": True,
            "RETURN_ON_ERROR": False,
            "LOG_ON_ERROR": None,
            "PRINT_RESULTS": False,
            "PRINT_ONLY_COMBINED": False,
            "PRINT_CONFIG": False,
            "TIME_PROGRESS": False,
            "DISPLAY_LESS_PROGRESS": True,
            "OUTPUT_SUMMARY": False,
            "OUTPUT_EMPTY_CLASSES": False,
            "OUTPUT_DETAILED": False,
            "PLOT_CURVES": False,
        }
        dataset_config = {
            "GT_FOLDER": str(root / "gt"),
            "TRACKERS_FOLDER": str(root / "trackers"),
            "OUTPUT_FOLDER": str(root / "output"),
            "TRACKERS_TO_EVAL": [_TRACKER],
            "CLASSES_TO_EVAL": ["pedestrian"],
            "BENCHMARK": "MOT15",
            "SPLIT_TO_EVAL": "train",
            "INPUT_AS_ZIP": False,
            "PRINT_CONFIG": False,
            "DO_PREPROC": True,
            "TRACKER_SUB_FOLDER": "data",
            "OUTPUT_SUB_FOLDER": "",
            "SEQMAP_FILE": str(seqmap),
            "SKIP_SPLIT_FOL": True,
        }
        metric_config = {"THRESHOLD": 0.5, "PRINT_CONFIG": False}
        log = io.StringIO()
        try:
            with contextlib.redirect_stdout(log), contextlib.redirect_stderr(log):
                evaluator = trackeval.Evaluator(eval_config)
                dataset = trackeval.datasets.MotChallenge2DBox(dataset_config)
                metrics = [
                    trackeval.metrics.HOTA(),
                    trackeval.metrics.CLEAR(dict(metric_config)),
                    trackeval.metrics.Identity(dict(metric_config)),
                ]
                output, _ = evaluator.evaluate([dataset], metrics)
        except trackeval.utils.TrackEvalException as e:
            raise ValueError(f"TrackEval refused the input: {e}") from None

    res = output[dataset.get_name()][_TRACKER]["COMBINED_SEQ"]["pedestrian"]
    hota, clear, ident, count = res["HOTA"], res["CLEAR"], res["Identity"], res["Count"]
    version = getattr(trackeval, "__version__", None) or _dist_version("trackeval")
    return {
        "HOTA": float(np.mean(hota["HOTA"])),
        "DetA": float(np.mean(hota["DetA"])),
        "AssA": float(np.mean(hota["AssA"])),
        "LocA": float(np.mean(hota["LocA"])),
        "IDF1": float(ident["IDF1"]),
        "IDP": float(ident["IDP"]),
        "IDR": float(ident["IDR"]),
        "MOTA": float(clear["MOTA"]),
        "MOTP": float(clear["MOTP"]),
        "IDSW": int(clear["IDSW"]),
        "FP": int(clear["CLR_FP"]),
        "FN": int(clear["CLR_FN"]),
        "Frag": int(clear["Frag"]),
        "MT": int(clear["MT"]),
        "ML": int(clear["ML"]),
        "GT_IDs": int(count["GT_IDs"]),
        "IDs": int(count["IDs"]),
        "evaluator": f"trackeval {version}",
    }


def _iou_distance(gt_xywh: np.ndarray, res_xywh: np.ndarray, min_iou: float = 0.5) -> np.ndarray:
    """[n, m] distances 1 - IoU between x,y,w,h boxes, NaN (no match) where IoU < ``min_iou``.

    (``motmetrics.distances.iou_matrix`` does the same but calls ``np.asfarray``, gone in
    NumPy 2.)
    """
    a = gt_xywh[:, None, :]
    b = res_xywh[None, :, :]
    iw = np.minimum(a[..., 0] + a[..., 2], b[..., 0] + b[..., 2]) - np.maximum(a[..., 0], b[..., 0])
    ih = np.minimum(a[..., 1] + a[..., 3], b[..., 1] + b[..., 3]) - np.maximum(a[..., 1], b[..., 1])
    inter = np.clip(iw, 0, None) * np.clip(ih, 0, None)
    union = a[..., 2] * a[..., 3] + b[..., 2] * b[..., 3] - inter
    iou = np.divide(inter, union, out=np.zeros_like(inter), where=union > 0)
    dist = 1.0 - iou
    dist[iou < min_iou] = np.nan
    return dist


def motmetrics_scores(gt, results) -> dict[str, Any]:
    """IDF1, MOTA, IDSW, FP and FN of ``results`` against ``gt`` by py-motmetrics.

    An evaluator independent of TrackEval's code, under the same rules: a match needs
    IoU >= 0.5 (distances 1 - IoU, computed here); ground-truth rows whose confidence truncates
    to 0 are dropped, as TrackEval's MOT15 preprocessing drops them.

    Args:
        gt: path of a MOTChallenge txt file, or an array [N, >= 6] of MOT rows.
        results: the same for the tracker's output.

    Returns:
        ``{"IDF1": float, "MOTA": float, "IDSW": int, "FP": int, "FN": int,
        "evaluator": "motmetrics <version>"}``.

    Raises:
        ImportError: py-motmetrics is not installed (the message gives the install commands).
        ValueError: malformed input or an id twice in a frame.
    """
    mm = _motmetrics()
    gt_rows, gt_where = _rows(gt, "gt")
    res_rows, res_where = _rows(results, "results")
    _check_unique(gt_rows, gt_where)
    _check_unique(res_rows, res_where)
    gt_rows = gt_rows[np.trunc(gt_rows[:, 6]) != 0]

    acc = mm.MOTAccumulator(auto_id=False)
    for frame in np.union1d(gt_rows[:, 0], res_rows[:, 0]).tolist():
        g = gt_rows[gt_rows[:, 0] == frame]
        r = res_rows[res_rows[:, 0] == frame]
        acc.update(
            g[:, 1].astype(int).tolist(),
            r[:, 1].astype(int).tolist(),
            _iou_distance(g[:, 2:6], r[:, 2:6]),
            frameid=int(frame),
        )
    names = ["idf1", "mota", "num_switches", "num_false_positives", "num_misses"]
    summary = mm.metrics.create().compute(acc, metrics=names, name="seq")
    s = summary.loc["seq"]
    version = getattr(mm, "__version__", None) or _dist_version("motmetrics")
    return {
        "IDF1": float(s["idf1"]),
        "MOTA": float(s["mota"]),
        "IDSW": int(s["num_switches"]),
        "FP": int(s["num_false_positives"]),
        "FN": int(s["num_misses"]),
        "evaluator": f"motmetrics {version}",
    }


def _dist_version(name: str) -> str:
    from importlib import metadata

    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return "(unknown version)"
