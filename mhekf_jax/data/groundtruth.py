"""Ground-truth boxes of one target, from OTB, DAVIS and MOT annotation files.

Every loader returns a float64 NumPy array [T, 4] of (cx, cy, w, h) pixels, one row per frame
(0-based), with a NaN row where the target is absent. That is what `mhekf_jax.metrics` takes:
NaN ground-truth frames are left out of every metric.

========  =====================================  ===================================================
format    path                                   content
========  =====================================  ===================================================
``otb``   ``groundtruth_rect.txt``               ``x,y,w,h`` per line (comma, tab or space
                                                 separated), line i = frame i; top-left + size.
``mot``   ``gt/gt.txt``                          ``frame,id,x,y,w,h,conf,...``, frames 1-based; the
                                                 rows of ``target_id`` (rows with conf = 0, MOT16+
                                                 "ignore" entries, are skipped).
``davis`` a folder of ``*.png`` masks            one mask per frame in name order; the box is the
                                                 mask's tight box, x0 = min col, w = max - min + 1.
========  =====================================  ===================================================

The format is taken from ``format=``, else guessed: a folder is ``davis``; a file is ``mot``
when ``target_id`` is given or its first line has 7 or more comma-separated fields, else ``otb``.

Absent target: an OTB line of NaNs or with w = 0 or h = 0 (the convention of OTB and LaSOT
files for "not visible"), a frame a MOT file does not list for the id, an empty DAVIS mask.

Errors: a missing path raises `FileNotFoundError`; bad content raises `ValueError` naming the
file and the 1-based line (or the mask file).

Example:
    >>> import tempfile
    >>> from pathlib import Path
    >>> p = Path(tempfile.mkdtemp()) / "groundtruth_rect.txt"
    >>> _ = p.write_text("10,20,4,8\\n0,0,0,0\\n")
    >>> load_groundtruth(p).tolist()
    [[12.0, 24.0, 4.0, 8.0], [nan, nan, nan, nan]]
"""

from __future__ import annotations

import errno
import math
import os
import re
from pathlib import Path

import numpy as np

from mhekf_jax.core.detections import MAX_FILE_FRAMES

__all__ = ["load_groundtruth", "mot_track_lengths", "GT_FORMATS"]

GT_FORMATS = ("otb", "mot", "davis")
"""The ground-truth formats `load_groundtruth` reads."""
_MAX_FRAMES = MAX_FILE_FRAMES  # one bound for every reader (core/detections.py)
_SPLIT = re.compile(r"[,\s]+")


def load_groundtruth(
    path: str | os.PathLike,
    *,
    target_id: int | None = None,
    num_frames: int | None = None,
    format: str | None = None,
) -> np.ndarray:
    """Load one target's ground-truth boxes as a float64 [T, 4] cxcywh array (NaN = absent).

    Args:
        path: an OTB ``groundtruth_rect.txt``, a MOT ``gt.txt`` or a DAVIS mask folder.
        target_id: the MOT track id (required for MOT); for DAVIS, the label value of the
            object in multi-object (palette) masks; default: every non-zero pixel.
        num_frames: the sequence length T. Frames the file does not cover are NaN; a record
            beyond frame T is an error. Default: as many frames as the file covers (OTB: its
            lines, MOT: the largest frame number with a row for the id, DAVIS: the masks).
        format: "otb", "mot" or "davis"; default guessed (see the module docstring).

    Returns:
        float64 array [T, 4] of (cx, cy, w, h); rows where the target is absent are NaN.

    Raises:
        FileNotFoundError: the path does not exist.
        ValueError: bad content (naming the file and line), an unknown format, or a MOT file
            without ``target_id`` / with an id it does not contain.

    Example:
        >>> gt = load_groundtruth("/work/shared/data/otb-crossing/groundtruth_rect.txt")
        ... # doctest: +SKIP
        >>> gt.shape  # doctest: +SKIP
        (120, 4)
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(errno.ENOENT, "ground-truth path not found", str(path))
    if num_frames is not None:
        if isinstance(num_frames, bool) or int(num_frames) != num_frames or num_frames < 0:
            raise ValueError(f"num_frames must be a non-negative integer, got {num_frames!r}")
        num_frames = int(num_frames)
    fmt = _resolve_format(path, format, target_id)
    if fmt == "davis":
        return _load_davis(path, target_id, num_frames)
    if fmt == "mot":
        if target_id is None:
            lengths = mot_track_lengths(path)
            raise ValueError(
                f"{path}: a MOT ground-truth file holds several targets; pass target_id= "
                f"(ids: {sorted(lengths)})"
            )
        return _load_mot(path, target_id, num_frames)
    if target_id is not None:
        raise ValueError(f"{path}: target_id applies to MOT and DAVIS ground truth, not OTB")
    return _load_otb(path, num_frames)


def mot_track_lengths(path: str | os.PathLike) -> dict[int, int]:
    """Number of frames each id of a MOT ``gt.txt`` is annotated in (conf = 0 rows skipped).

    Example:
        >>> import tempfile
        >>> p = Path(tempfile.mkdtemp()) / "gt.txt"
        >>> _ = p.write_text("1,3,0,0,5,5,1,-1,-1,-1\\n2,3,1,0,5,5,1,-1,-1,-1\\n1,4,0,0,2,2,1\\n")
        >>> mot_track_lengths(p)
        {3: 2, 4: 1}
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(errno.ENOENT, "ground-truth path not found", str(path))
    counts: dict[int, int] = {}
    for _, tid, _, _ in _mot_rows(path):
        counts[tid] = counts.get(tid, 0) + 1
    return dict(sorted(counts.items()))


# -- format detection ------------------------------------------------------------------------


def _resolve_format(path: Path, format: str | None, target_id) -> str:
    if format is not None:
        if format not in GT_FORMATS:
            raise ValueError(f"format must be one of {GT_FORMATS}, got {format!r}")
        if format == "davis" and not path.is_dir():
            raise ValueError(f"{path}: DAVIS ground truth is a folder of mask PNGs")
        if format != "davis" and path.is_dir():
            raise ValueError(f"{path}: is a folder; {format.upper()} ground truth is a file")
        return format
    if path.is_dir():
        return "davis"
    if target_id is not None:
        return "mot"
    for line in _read_text(path).split("\n"):
        if line.strip():
            return "mot" if len(line.split(",")) >= 7 else "otb"
    return "otb"


def _read_text(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as e:
        raise ValueError(f"{path}: not UTF-8 text ({e})") from None


def _as_box(path: Path, lineno: int, fields: list[str], names: tuple[str, ...]) -> list[float]:
    values = []
    for text, name in zip(fields, names, strict=True):
        try:
            values.append(float(text))
        except ValueError:
            raise ValueError(
                f"{path} line {lineno}: field {name!r} is not a number: {text!r}"
            ) from None
    return values


def _cxcywh(x: float, y: float, w: float, h: float) -> list[float]:
    return [x + w / 2, y + h / 2, w, h]


def _sized(rows: dict[int, list[float]], length: int) -> np.ndarray:
    out = np.full((length, 4), np.nan)
    for t, box in rows.items():
        out[t] = box
    return out


# -- OTB -------------------------------------------------------------------------------------


def _load_otb(path: Path, num_frames: int | None) -> np.ndarray:
    rows: dict[int, list[float]] = {}
    t = 0
    lines = _read_text(path).split("\n")
    while lines and not lines[-1].strip():  # trailing blank lines end the file
        lines.pop()
    for lineno, raw in enumerate(lines, 1):
        line = raw.strip()
        if not line:
            raise ValueError(f"{path} line {lineno}: empty line (one x,y,w,h line per frame)")
        fields = [f for f in _SPLIT.split(line) if f]
        if len(fields) != 4:
            raise ValueError(
                f"{path} line {lineno}: expected 4 values x,y,w,h (comma, tab or space "
                f"separated), got {len(fields)}: {line!r}"
            )
        x, y, w, h = _as_box(path, lineno, fields, ("x", "y", "w", "h"))
        if num_frames is not None and t >= num_frames:
            raise ValueError(
                f"{path} line {lineno}: the file has more lines than num_frames={num_frames}"
            )
        if all(math.isnan(v) for v in (x, y, w, h)):
            t += 1
            continue
        for name, v in (("x", x), ("y", y), ("w", w), ("h", h)):
            if not math.isfinite(v):
                raise ValueError(f"{path} line {lineno}: field {name!r} is not finite: {v!r}")
        if w < 0 or h < 0:
            raise ValueError(
                f"{path} line {lineno}: negative {'width' if w < 0 else 'height'} ({w!r} x {h!r})"
            )
        if w > 0 and h > 0:
            rows[t] = _cxcywh(x, y, w, h)
        t += 1
    return _sized(rows, t if num_frames is None else num_frames)


# -- MOT -------------------------------------------------------------------------------------


def _mot_rows(path: Path):
    """Yield (lineno, id, frame 0-based, [x, y, w, h]) for every kept row of a MOT gt file."""
    for lineno, raw in enumerate(_read_text(path).split("\n"), 1):
        line = raw.strip()
        if not line:
            continue
        fields = line.split(",")
        if len(fields) < 6:
            raise ValueError(
                f"{path} line {lineno}: expected at least 6 comma-separated values "
                f"frame,id,x,y,w,h[,conf,...], got {len(fields)}"
            )
        frame, tid, x, y, w, h = _as_box(
            path, lineno, fields[:6], ("frame", "id", "x", "y", "w", "h")
        )
        if len(fields) >= 7:
            (conf,) = _as_box(path, lineno, fields[6:7], ("conf",))
            if conf == 0:  # MOT16+ marks ignored / non-target entries with conf 0
                continue
        for name, v in (("frame", frame), ("id", tid), ("x", x), ("y", y), ("w", w), ("h", h)):
            if not math.isfinite(v):
                raise ValueError(f"{path} line {lineno}: field {name!r} is not finite: {v!r}")
        if not frame.is_integer() or frame < 1:
            raise ValueError(
                f"{path} line {lineno}: field 'frame' must be an integer >= 1 (MOT frames are "
                f"1-based), got {fields[0].strip()!r}"
            )
        if frame > _MAX_FRAMES:
            raise ValueError(
                f"{path} line {lineno}: frame number {int(frame)} is implausibly large"
            )
        if not tid.is_integer():
            raise ValueError(f"{path} line {lineno}: field 'id' must be an integer, got {tid!r}")
        if w < 0 or h < 0:
            raise ValueError(
                f"{path} line {lineno}: negative {'width' if w < 0 else 'height'} ({w!r} x {h!r})"
            )
        yield lineno, int(tid), int(frame) - 1, [x, y, w, h]


def _load_mot(path: Path, target_id, num_frames: int | None) -> np.ndarray:
    if isinstance(target_id, bool) or not float(target_id).is_integer():
        raise ValueError(f"target_id must be an integer, got {target_id!r}")
    target_id = int(target_id)
    rows: dict[int, list[float]] = {}
    line_of: dict[int, int] = {}  # frame -> the line that gave it
    ids = set()
    for lineno, tid, t, (x, y, w, h) in _mot_rows(path):
        ids.add(tid)
        if tid != target_id:
            continue
        if num_frames is not None and t >= num_frames:
            raise ValueError(
                f"{path} line {lineno}: frame number {t + 1} is beyond num_frames={num_frames}"
            )
        if t in rows:
            raise ValueError(
                f"{path} line {lineno}: id {tid} appears twice in frame {t + 1} (line "
                f"{line_of[t]} and line {lineno})"
            )
        rows[t] = _cxcywh(x, y, w, h)
        line_of[t] = lineno
    if not rows:
        raise ValueError(f"{path}: no rows for target_id={target_id} (ids: {sorted(ids)})")
    length = max(rows) + 1 if num_frames is None else num_frames
    return _sized(rows, length)


# -- DAVIS -----------------------------------------------------------------------------------


def _read_mask(file: Path) -> np.ndarray:
    """A 2-D integer mask; PIL if present, else OpenCV (both imported lazily)."""
    try:
        from PIL import Image
    except ImportError:  # pragma: no cover - PIL is nearly always there
        Image = None
    if Image is not None:
        try:
            with Image.open(file) as im:
                # palette PNGs keep their label indices; anything else collapses to one channel
                if im.mode not in ("P", "L", "1", "I", "I;16"):
                    im = im.convert("L")
                arr = np.asarray(im)
        except Exception as e:  # PIL's decoders fail in many ways (OSError, ValueError, ...)
            msg = " ".join(str(e).split()) or type(e).__name__
            raise ValueError(f"{file}: cannot read the mask image ({msg})") from None
    else:  # pragma: no cover
        import cv2

        arr = cv2.imread(str(file), cv2.IMREAD_UNCHANGED)
        if arr is None:
            raise ValueError(f"{file}: cannot read the mask image")
        if arr.ndim == 3:
            arr = arr.max(axis=-1)
    if arr.ndim != 2:
        raise ValueError(f"{file}: expected a single-channel mask, got shape {arr.shape}")
    return arr


def _mask_box(mask: np.ndarray) -> list[float] | None:
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    if rows.size == 0:
        return None
    x0, x1, y0, y1 = cols[0], cols[-1], rows[0], rows[-1]
    return _cxcywh(float(x0), float(y0), float(x1 - x0 + 1), float(y1 - y0 + 1))


def _load_davis(path: Path, target_id, num_frames: int | None) -> np.ndarray:
    files = sorted(p for p in path.iterdir() if p.suffix.lower() == ".png")
    if not files:
        raise ValueError(f"{path}: no .png mask files in the folder")
    if num_frames is not None and len(files) > num_frames:
        raise ValueError(
            f"{path}: {len(files)} masks for num_frames={num_frames} (first extra: "
            f"{files[num_frames].name})"
        )
    rows: dict[int, list[float]] = {}
    for t, file in enumerate(files):
        mask = _read_mask(file)
        box = _mask_box(mask != 0 if target_id is None else mask == int(target_id))
        if box is not None:
            rows[t] = box
    return _sized(rows, len(files) if num_frames is None else num_frames)
