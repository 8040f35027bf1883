"""Detection files (SPEC §1): npz, MOTChallenge and COCO readers and writers.

Three formats, chosen by ``format=`` or by the file's extension:

========  ===========  ================================================================
format    extension    content
========  ===========  ================================================================
``npz``   ``.npz``     native: the padded arrays and all metadata; exact round trip.
``mot``   ``.txt``     MOTChallenge ``det.txt``: ``frame,id,x,y,w,h,score,...`` lines.
``coco``  ``.json``    COCO-style results: ``{"frame"|"image_id", "bbox", "score"}``.
========  ===========  ================================================================

Frame numbering. ``Detections`` frames are 0-based. MOT frame numbers are 1-based; a COCO
entry's ``frame`` (or, when absent, its ``image_id``) is read as a 0-based frame index.
``first_frame=`` shifts either (the number the file gives its first frame: t = number -
first_frame), for example ``first_frame=1`` for COCO results whose ``image_id`` counts from 1.

Metadata. ``npz`` and the ``coco`` files written by `save_detections` carry image size, fps,
query, detector, the number of frames and M. A MOT file carries none of them: image size, fps
and length come from the arguments, else from the sequence's ``seqinfo.ini``, else (length
only) from the largest frame number. Arguments always override what a file says.

Errors. A missing file raises `FileNotFoundError` (an `OSError`, with the path); everything
wrong with a file's content raises `ValueError` naming the file and where: ``line N``
(1-based) of a MOT file, ``entry N`` (0-based list index) of a COCO file, the array of an
npz file.

Scores. SPEC §1 wants scores in [0, 1]. By default a score outside it is an error naming its
line. Detectors that emit raw scores (logits, or confidences on another scale, as in some
public MOT15 detections) load with ``score_transform=``: ``"clip"`` (clip to [0, 1]),
``"minmax"`` ((s - min) / (max - min) over the file's valid detections, all 1 when they are
equal; note it depends on the file, so a fixed ``score_threshold`` means a fraction of the
file's range), ``"sigmoid"`` (1 / (1 + exp(-s)), for logits) or any monotone callable mapping
an array of raw scores to [0, 1]. (The MOT15 TUD files in ``shared/data/mot15-tud``, Faster
R-CNN detections from SORT, already score 0.50-0.9995 and load strictly, with
``image_size=(640, 480), fps=25``: they come without a ``seqinfo.ini``.)

Writes are atomic: `atomic_path` and friends write a temporary file beside the target and
``os.replace`` it into place, so a failing writer never leaves a partial file and an existing
file stays intact until the new one is complete.
"""

from __future__ import annotations

import configparser
import errno
import json
import math
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from mhekf_jax.core.detections import MAX_FILE_FRAMES, Detections, convert_boxes
from mhekf_jax.io.atomic import atomic_open, atomic_write_text

FORMATS = ("npz", "mot", "coco")
"""The detection file formats `load_detections` reads and `save_detections` writes."""
EXTENSIONS = {".npz": "npz", ".txt": "mot", ".json": "coco"}
"""The format each file extension stands for when no ``format`` is given."""
SCORE_TRANSFORMS = ("clip", "minmax", "sigmoid")
"""The named maps of raw detector scores to [0, 1] (`transform_scores`)."""
FORMAT_VERSION = 1  # of the npz and coco files `save_detections` writes
_COCO_TAG = "mhekf_jax.detections"
_MAX_FRAMES = MAX_FILE_FRAMES  # one bound for every reader (core/detections.py)
_MAX_SLOTS = 10**5  # largest max_detections a COCO header may ask for
_NPZ_KEYS = ("boxes", "scores", "valid", "image_size", "fps", "query", "detector")

ScoreTransform = str | Callable[[np.ndarray], Any] | None


# -- public API ----------------------------------------------------------------------------


def load_detections(
    path: str | os.PathLike,
    *,
    format: str | None = None,
    image_size: tuple[int, int] | None = None,
    fps: float | None = None,
    query: str | None = None,
    detector: str | None = None,
    num_frames: int | None = None,
    first_frame: int | None = None,
    score_transform: ScoreTransform = None,
) -> Detections:
    """Read a detections file into a validated `Detections`.

    Args:
        path: the file (``.npz``, MOT ``.txt`` or COCO-style ``.json``).
        format: ``"npz"``, ``"mot"`` or ``"coco"``; default from the extension.
        image_size: (W, H); overrides the file. Required for MOT files without a
            ``seqinfo.ini`` (looked for in the parent of the file's folder, the MOT layout
            ``SEQ/det/det.txt`` + ``SEQ/seqinfo.ini``, then in the file's folder) and for
            COCO lists without an ``info`` header.
        fps: overrides the file (MOT: ``frameRate``); default 30.
        query: overrides the file; default "".
        detector: overrides the file; default "".
        num_frames: the sequence length T; every detection must lie in frames [0, T), frames
            the file does not mention are empty. Default: what the file says (npz, coco
            header, ``seqLength``), else the largest frame number present.
        first_frame: the number the file gives its first frame (mot/coco only): default 1
            for MOT, 0 for COCO.
        score_transform: None (scores must be in [0, 1]), ``"clip"``, ``"minmax"``,
            ``"sigmoid"`` or a callable; see the module docstring. Applied to valid
            detections before validation.

    Returns:
        The detections; within a frame, MOT lines and COCO entries fill slots in file order.

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: unknown format, or bad content, naming the file and the line (MOT),
            entry (COCO) or array (npz).

    Example:
        >>> import tempfile
        >>> p = Path(tempfile.mkdtemp()) / "det.txt"
        >>> _ = p.write_text("1,-1,10,20,4,8,0.9\\n3,-1,0,0,2,2,0.5\\n")
        >>> d = load_detections(p, image_size=(64, 48))
        >>> d.boxes.shape, d.boxes[0, 0].tolist()
        ((3, 1, 4), [12.0, 24.0, 4.0, 8.0])
    """
    path = Path(path)
    fmt = _resolve_format(path, format)
    if not path.exists():
        raise FileNotFoundError(errno.ENOENT, "detections file not found", str(path))
    if first_frame is not None:
        first_frame = _as_int(first_frame, "first_frame")
    if num_frames is not None:
        num_frames = _as_int(num_frames, "num_frames")
        if num_frames < 0:
            raise ValueError(f"num_frames must be >= 0, got {num_frames}")
    meta = {"image_size": image_size, "fps": fps, "query": query, "detector": detector}
    meta = {k: v for k, v in meta.items() if v is not None}
    if fmt == "npz":
        if first_frame is not None:
            raise ValueError("first_frame applies to 'mot' and 'coco' files, not 'npz'")
        return _load_npz(path, meta, num_frames, score_transform)
    if fmt == "mot":
        return _load_mot(
            path, meta, num_frames, 1 if first_frame is None else first_frame, score_transform
        )
    return _load_coco(
        path, meta, num_frames, 0 if first_frame is None else first_frame, score_transform
    )


def save_detections(
    dets: Detections, path: str | os.PathLike, *, format: str | None = None
) -> Path:
    """Write detections atomically (see `atomic_path`) and return the path.

    ``npz`` keeps everything (arrays, padding layout, metadata and, when present, the
    appearance ``embeddings``) bit for bit. ``coco`` writes
    ``{"info": {...metadata...}, "detections": [{"frame", "bbox", "score"}, ...]}``, which
    `load_detections` reads back with metadata, T and M. ``mot`` writes
    ``frame,-1,x,y,w,h,score,-1,-1,-1`` lines (1-based frames) and no metadata. Both text
    formats keep only valid slots, compacted in slot order, and write floats as shortest
    round-trip decimals; x, y are chosen so that reading recomputes the same centre, which
    makes the round trip exact for boxes whose top-left corner is not negative.

    Args:
        dets: the detections.
        path: the output file; parent directories are created.
        format: ``"npz"``, ``"mot"`` or ``"coco"``; default from the extension.

    Example:
        >>> import tempfile
        >>> d = Detections.from_frames([([[12, 24, 4, 8]], [0.9]), ([], [])],
        ...                            image_size=(64, 48), query="person")
        >>> p = save_detections(d, Path(tempfile.mkdtemp()) / "d.json")
        >>> e = load_detections(p)
        >>> e.query, e.num_frames, e.frame(0)[0].tolist()
        ('person', 2, [[12.0, 24.0, 4.0, 8.0]])
    """
    path = Path(path)
    fmt = _resolve_format(path, format)
    if fmt == "npz":
        extra = {}
        if dets.embeddings is not None:  # optional; files without it load as before
            extra["embeddings"] = np.asarray(dets.embeddings, dtype=np.float64)
        with atomic_open(path, "wb") as f:  # a file object: np.savez adds no ".npz"
            np.savez_compressed(
                f,
                **extra,
                boxes=np.asarray(dets.boxes, dtype=np.float64),
                scores=np.asarray(dets.scores, dtype=np.float64),
                valid=np.asarray(dets.valid, dtype=bool),
                image_size=np.asarray(dets.image_size, dtype=np.int64),
                fps=np.float64(dets.fps),
                query=np.str_(dets.query),
                detector=np.str_(dets.detector),
                format_version=np.int64(FORMAT_VERSION),
            )
        return path
    rows = _valid_rows(dets)
    text = _mot_text(rows) if fmt == "mot" else _coco_text(dets, rows)
    return atomic_write_text(path, text)


def transform_scores(raw, how: ScoreTransform) -> np.ndarray:
    """Map raw detector scores to [0, 1] (the ``score_transform`` of `load_detections`).

    Args:
        raw: scores, any shape.
        how: None (unchanged), ``"clip"``, ``"minmax"``, ``"sigmoid"`` or a callable.

    Example:
        >>> transform_scores([-1.0, 1.0, 9.0], "minmax").tolist()
        [0.0, 0.2, 1.0]
        >>> transform_scores([0.0], "sigmoid").tolist()
        [0.5]
    """
    s = np.asarray(raw, dtype=np.float64)
    if how is None:
        return s.copy()
    if callable(how):
        out = np.asarray(how(s.copy()), dtype=np.float64)
        if out.shape != s.shape:
            raise ValueError(
                f"score_transform returned shape {list(out.shape)} for scores of shape "
                f"{list(s.shape)}"
            )
        return out
    if how == "clip":
        return np.clip(s, 0.0, 1.0)
    if how == "minmax":
        if s.size == 0:
            return s.copy()
        lo, hi = float(np.min(s)), float(np.max(s))
        if hi == lo:
            return np.ones_like(s)
        return (s - lo) / (hi - lo)
    if how == "sigmoid":
        with np.errstate(over="ignore"):
            return 1.0 / (1.0 + np.exp(-s))
    raise ValueError(
        f"score_transform must be None, a callable or one of {SCORE_TRANSFORMS}, got {how!r}"
    )


# -- shared helpers ------------------------------------------------------------------------


def _resolve_format(path: Path, format: str | None) -> str:
    if format is not None:
        fmt = str(format).lower()
        if fmt not in FORMATS:
            raise ValueError(f"format must be one of {FORMATS}, got {format!r}")
        return fmt
    suffix = path.suffix.lower()
    if suffix not in EXTENSIONS:
        known = ", ".join(f"{e} ({f})" for e, f in EXTENSIONS.items())
        raise ValueError(
            f"{path}: cannot tell the detections format from the extension {suffix!r}; "
            f"use one of {known} or pass format= one of {FORMATS}"
        )
    return EXTENSIONS[suffix]


def _as_int(value, name: str) -> int:
    """An integral number (int, or a float/str holding one); bools are refused."""
    if isinstance(value, bool):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    try:
        f = float(value)
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"{name} must be an integer, got {_short_repr(value)}") from None
    if not f.is_integer():
        raise ValueError(f"{name} must be an integer, got {value!r}")
    return int(f)


def _read_text(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as e:
        raise ValueError(f"{path}: not UTF-8 text ({e})") from None


def _build(
    path: Path,
    meta: dict,
    frames: np.ndarray,
    boxes: np.ndarray,
    scores: np.ndarray,
    where: list[str],
    num_frames: int,
    max_detections: int = 0,
    score_transform: ScoreTransform = None,
) -> Detections:
    """Pad per-detection records (frame, cxcywh box, raw score) into a `Detections`.

    ``where[n]`` names record n in error messages ("line 7", "entry 3").
    """
    if score_transform is not None:
        scores = transform_scores(scores, score_transform)
        bad = ~np.isfinite(scores) | (scores < 0) | (scores > 1)
        if bad.any():
            n = int(np.argmax(bad))
            raise ValueError(
                f"{path} {where[n]}: score_transform gave {scores[n]!r}, outside [0, 1]"
            )
    with np.errstate(over="ignore", invalid="ignore"):
        bad = ~np.isfinite(boxes).all(-1)
    if bad.any():
        n = int(np.argmax(bad))
        raise ValueError(f"{path} {where[n]}: box overflows to a non-finite (cx, cy, w, h)")
    slot = np.zeros(frames.shape, dtype=np.int64)
    seen = np.zeros(num_frames, dtype=np.int64)
    for n, t in enumerate(frames.tolist()):  # file order within a frame -> slot order
        slot[n] = seen[t]
        seen[t] += 1
    m = max(int(seen.max(initial=0)), max_detections)
    padded_boxes = np.zeros((num_frames, m, 4))
    padded_scores = np.zeros((num_frames, m))
    valid = np.zeros((num_frames, m), dtype=bool)
    padded_boxes[frames, slot] = boxes
    padded_scores[frames, slot] = scores
    valid[frames, slot] = True
    if "image_size" not in meta:
        raise ValueError(f"{path}: the file does not give the image size; pass image_size=(W, H)")
    if "fps" in meta:
        _check_fps(path, meta["fps"])
    try:
        return Detections.from_arrays(padded_boxes, padded_scores, valid, **meta)
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None


def _check_fps(path: Path, fps) -> None:
    try:
        ok = math.isfinite(float(fps)) and float(fps) > 0
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ValueError(f"{path}: the frame rate (fps) must be a positive number, got {fps!r}")


def _check_record(
    path: Path,
    where: str,
    frame: float,
    x: float,
    y: float,
    w: float,
    h: float,
    score: float,
    first_frame: int,
    num_frames: int | None,
    strict_scores: bool,
) -> int:
    """Check one detection record; return its 0-based frame index."""

    def fail(msg: str) -> ValueError:
        return ValueError(f"{path} {where}: {msg}")

    for name, v in (("frame", frame), ("x", x), ("y", y), ("w", w), ("h", h), ("score", score)):
        if not math.isfinite(v):
            raise fail(f"field {name!r} is not finite: {v!r}")
    if not frame.is_integer():
        raise fail(f"field 'frame' must be an integer, got {frame!r}")
    if frame < first_frame:
        raise fail(f"frame number {int(frame)} is before the first frame {first_frame}")
    t = int(frame) - first_frame
    if num_frames is not None and t >= num_frames:
        raise fail(
            f"frame number {int(frame)} is beyond the sequence's {num_frames} frames "
            f"(numbered from {first_frame})"
        )
    if num_frames is None and t >= _MAX_FRAMES:  # a typo must not allocate T = 10**12 frames
        raise fail(f"frame number {int(frame)} is implausibly large; pass num_frames= to allow it")
    if w < 0:
        raise fail(f"field 'w' (width) is negative: {w!r}")
    if h < 0:
        raise fail(f"field 'h' (height) is negative: {h!r}")
    if strict_scores and not 0 <= score <= 1:
        raise fail(
            f"field 'score' = {score!r} is outside [0, 1]; pass score_transform= "
            f"(one of {SCORE_TRANSFORMS} or a callable) to map raw scores"
        )
    return t


def _length(num_frames: int | None, frames: np.ndarray) -> int:
    if num_frames is not None:
        return num_frames
    return int(frames.max()) + 1 if frames.size else 0


def _valid_rows(dets: Detections) -> list[tuple[int, list[float], float]]:
    """(frame, [x, y, w, h], score) of every valid slot, frame-major, slot order."""
    valid = np.asarray(dets.valid, dtype=bool)
    t_idx, m_idx = np.nonzero(valid)
    boxes = np.asarray(dets.boxes, dtype=np.float64)[t_idx, m_idx]
    xywh = _xywh_exact(boxes)
    scores = np.asarray(dets.scores, dtype=np.float64)[t_idx, m_idx]
    return list(zip(t_idx.tolist(), xywh.tolist(), scores.tolist(), strict=True))


def _xywh_exact(cxcywh: np.ndarray) -> np.ndarray:
    """xywh whose xywh -> cxcywh conversion gives back ``cxcywh`` exactly where it can.

    ``x = cx - w/2`` rounds, and reading recomputes ``cx' = x + w/2``, which may miss cx by an
    ulp. Any x with cx' == cx reads back exactly; among them this prefers the one with the
    fewest decimals (so a file read and written again keeps its text, e.g. ``281.931``), then
    one a few ulps from ``cx - w/2`` (one exists whenever x >= 0); failing both, the plain x.
    """
    xywh = convert_boxes(cxcywh, "cxcywh", "xywh")
    if xywh.size == 0:
        return xywh
    target, plain = cxcywh[:, :2], xywh[:, :2]
    best = plain.copy()
    done = np.zeros(plain.shape, dtype=bool)

    def consider(cand: np.ndarray) -> None:
        with np.errstate(over="ignore", invalid="ignore"):
            trial = np.concatenate([cand, xywh[:, 2:]], axis=1)
            hit = (convert_boxes(trial, "xywh", "cxcywh")[:, :2] == target) & ~done
        best[hit] = cand[hit]
        done[hit] = True

    with np.errstate(over="ignore", invalid="ignore"):
        for decimals in range(16):  # short decimals first
            consider(np.round(plain, decimals))
    consider(plain)
    for k in (1, -1, 2, -2, 3, -3):
        cand = plain
        for _ in range(abs(k)):
            cand = np.nextafter(cand, np.inf if k > 0 else -np.inf)
        consider(cand)
    return np.concatenate([best, xywh[:, 2:]], axis=1)


def _num(v: float) -> str:
    """The shortest decimal that reads back as ``v`` (integers without a trailing ".0")."""
    if v.is_integer() and abs(v) < 2**53:
        return str(int(v))
    return repr(v)


# -- npz -----------------------------------------------------------------------------------


def _one_line(e: BaseException) -> str:
    return " ".join(str(e).split()) or type(e).__name__


def _read_npz(path: Path) -> tuple[dict[str, np.ndarray], np.ndarray | None]:
    """The arrays of a detections .npz; any failure to read the archive is a ValueError."""
    with open(path, "rb") as f:  # our own handle: closed even when numpy gives up half-way
        try:
            archive = np.load(f, allow_pickle=False)
        except Exception as e:  # numpy's, zipfile's and zlib's many ways to refuse a file
            raise ValueError(
                f"{path}: not a readable .npz detections file ({_one_line(e)})"
            ) from None
        if isinstance(archive, np.ndarray):
            raise ValueError(f"{path}: holds a single array, not a .npz detections archive")
        with archive:
            missing = [k for k in (*_NPZ_KEYS, "format_version") if k not in archive.files]
            if missing:
                raise ValueError(f"{path}: missing array(s) {missing}; not a detections .npz")
            try:
                data = {k: archive[k] for k in (*_NPZ_KEYS, "format_version")}
                emb = archive["embeddings"] if "embeddings" in archive.files else None
            except Exception as e:  # a corrupt member: bad CRC, zlib stream, .npy header...
                raise ValueError(f"{path}: corrupt .npz archive ({_one_line(e)})") from None
    return data, emb


def _npz_array(path: Path, name: str, a: np.ndarray, kinds: str, what: str, shape=None):
    """``a`` (the archive's array ``name``) if its dtype kind is one of ``kinds`` and, when
    given, its shape is ``shape``."""
    if a.dtype.kind not in kinds or (shape is not None and a.shape != shape):
        raise ValueError(
            f"{path}: array {name!r} must be {what}, got {a.dtype} of shape {list(a.shape)}"
        )
    return a


def _load_npz(path: Path, meta: dict, num_frames, score_transform) -> Detections:
    data, emb = _read_npz(path)

    def field(name, kinds, what, shape=None):
        return _npz_array(path, name, data[name], kinds, what, shape)

    version = field("format_version", "iu", "an integer", ()).item()
    if version > FORMAT_VERSION:
        raise ValueError(
            f"{path}: format_version {version} is newer than this reader "
            f"({FORMAT_VERSION}); upgrade mhekf_jax"
        )
    boxes = field("boxes", "biuf", "numeric")
    scores = field("scores", "biuf", "numeric")
    valid = field("valid", "biu", "boolean").astype(bool)
    if emb is not None:
        emb = _npz_array(path, "embeddings", emb, "biuf", "numeric")
    field("image_size", "iuf", "two numbers (W, H)", (2,))
    field("fps", "iuf", "a number", ())
    for name in ("query", "detector"):
        field(name, "U", "a string", ())
    shapes_ok = boxes.ndim == 3 and boxes.shape[-1] == 4
    if not (shapes_ok and scores.shape == valid.shape == boxes.shape[:2]):
        raise ValueError(
            f"{path}: arrays 'boxes' {list(boxes.shape)}, 'scores' "
            f"{list(scores.shape)}, 'valid' {list(valid.shape)} must have shapes "
            f"[T, M, 4], [T, M], [T, M]"
        )
    if score_transform is not None:  # on valid slots only: padding must not move "minmax"
        scores = np.array(scores, dtype=np.float64)
        scores[valid] = transform_scores(scores[valid], score_transform)
    if num_frames is not None:
        t_len, m = valid.shape
        if num_frames < t_len:
            raise ValueError(f"{path}: holds {t_len} frames, more than num_frames={num_frames}")
        extra = int(num_frames) - t_len
        boxes = np.concatenate([boxes, np.zeros((extra, m, 4))])
        scores = np.concatenate([scores, np.zeros((extra, m))])
        valid = np.concatenate([valid, np.zeros((extra, m), dtype=bool)])
        if emb is not None and emb.ndim == 3:
            emb = np.concatenate([emb, np.zeros((extra, m, emb.shape[-1]))])
    stored = {
        "image_size": tuple(data["image_size"].tolist()),
        "fps": float(data["fps"]),
        "query": str(data["query"]),
        "detector": str(data["detector"]),
    }
    _check_fps(path, (stored | meta)["fps"])
    try:
        return Detections.from_arrays(boxes, scores, valid, embeddings=emb, **(stored | meta))
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None


# -- MOTChallenge --------------------------------------------------------------------------


def read_seqinfo(path: str | os.PathLike) -> dict[str, Any]:
    """Read a MOTChallenge ``seqinfo.ini``: image size, fps and length when present.

    Returns:
        A dict with any of ``image_size`` (W, H), ``fps``, ``num_frames`` and ``name``.

    Example:
        >>> import tempfile
        >>> p = Path(tempfile.mkdtemp()) / "seqinfo.ini"
        >>> _ = p.write_text("[Sequence]\\nname=X\\nimWidth=640\\nimHeight=480\\nframeRate=25\\n")
        >>> read_seqinfo(p)
        {'name': 'X', 'fps': 25.0, 'image_size': (640, 480)}
    """
    path = Path(path)
    parser = configparser.ConfigParser(interpolation=None)
    try:
        parser.read_string(_read_text(path), source=str(path))
    except configparser.Error as e:
        raise ValueError(f"{path}: not a valid seqinfo.ini ({_one_line(e)})") from None
    section = next((parser[s] for s in parser.sections() if s.lower() == "sequence"), None)
    if section is None:
        raise ValueError(f"{path}: no [Sequence] section")
    out: dict[str, Any] = {}
    if "name" in section:
        out["name"] = section["name"]
    try:
        if "framerate" in section:
            out["fps"] = float(section["framerate"])
        if "seqlength" in section:
            out["num_frames"] = _counted(section["seqlength"], "seqLength", _MAX_FRAMES)
        if "imwidth" in section and "imheight" in section:
            out["image_size"] = (
                _as_int(section["imwidth"], "imWidth"),
                _as_int(section["imheight"], "imHeight"),
            )
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None
    return out


def _find_seqinfo(det_path: Path) -> dict[str, Any]:
    for candidate in (det_path.parent.parent / "seqinfo.ini", det_path.parent / "seqinfo.ini"):
        if candidate.is_file():
            return read_seqinfo(candidate)
    return {}


def _load_mot(path: Path, meta: dict, num_frames, first_frame: int, score_transform) -> Detections:
    seqinfo = _find_seqinfo(path)
    for key in ("image_size", "fps"):
        if key in seqinfo:
            meta.setdefault(key, seqinfo[key])
    if num_frames is None:
        num_frames = seqinfo.get("num_frames")
    if "image_size" not in meta:
        raise ValueError(
            f"{path}: MOT files do not give the image size and no seqinfo.ini "
            f"was found beside it; pass image_size=(W, H)"
        )
    frames, boxes, scores, where = [], [], [], []
    for lineno, raw_line in enumerate(_read_text(path).split("\n"), 1):
        line = raw_line.strip()
        if not line:
            continue
        fields = line.split(",")
        if len(fields) < 7:
            raise ValueError(
                f"{path} line {lineno}: expected at least 7 comma-separated values, got "
                f"{len(fields)} (MOT lines are frame,id,x,y,w,h,score,...)"
            )
        values = []
        for col, name in ((0, "frame"), (2, "x"), (3, "y"), (4, "w"), (5, "h"), (6, "score")):
            try:
                values.append(float(fields[col]))
            except ValueError:
                raise ValueError(
                    f"{path} line {lineno}: field {name!r} (column {col + 1}) is "
                    f"not a number: {fields[col].strip()!r}"
                ) from None
        t = _check_record(
            path,
            f"line {lineno}",
            *values,
            first_frame,
            num_frames,
            strict_scores=score_transform is None,
        )
        frames.append(t)
        boxes.append(values[1:5])
        scores.append(values[5])
        where.append(f"line {lineno}")
    return _build_from_rows(
        path, meta, frames, boxes, scores, where, num_frames, score_transform=score_transform
    )


def _build_from_rows(
    path, meta, frames, boxes, scores, where, num_frames, *build_args, **build_kwargs
) -> Detections:
    """Rows of (frame, xywh box, score) read from a text format → padded `Detections`."""
    frames_arr = np.asarray(frames, dtype=np.int64)
    with np.errstate(over="ignore", invalid="ignore"):
        cxcywh = convert_boxes(np.asarray(boxes, dtype=np.float64).reshape(-1, 4), "xywh", "cxcywh")
    return _build(
        path,
        meta,
        frames_arr,
        cxcywh,
        np.asarray(scores, dtype=np.float64),
        where,
        _length(num_frames, frames_arr),
        *build_args,
        **build_kwargs,
    )


def _mot_text(rows) -> str:
    return "".join(
        f"{t + 1},-1,{_num(x)},{_num(y)},{_num(w)},{_num(h)},{_num(s)},-1,-1,-1\n"
        for t, (x, y, w, h), s in rows
    )


# -- COCO-style results --------------------------------------------------------------------


def _load_coco(path: Path, meta: dict, num_frames, first_frame: int, score_transform) -> Detections:
    try:
        data = json.loads(_read_text(path))
    except json.JSONDecodeError as e:
        raise ValueError(
            f"{path} line {e.lineno} column {e.colno}: invalid JSON: {e.msg}"
        ) from None
    info: dict = {}
    if isinstance(data, dict):
        if "detections" not in data:
            raise ValueError(
                f"{path}: expected a list of detections or an object with a "
                f"'detections' list, got an object with keys {sorted(data)}"
            )
        info = data.get("info", {})
        if not isinstance(info, dict):
            raise ValueError(f"{path}: 'info' must be an object, got {type(info).__name__}")
        data = data["detections"]
    if not isinstance(data, list):
        raise ValueError(f"{path}: expected a list of detections, got {type(data).__name__}")
    max_detections = 0
    if info:
        try:
            info_meta, info_len, max_detections = _coco_info(info)
        except ValueError as e:
            raise ValueError(f"{path} 'info': {e}") from None
        for key, v in info_meta.items():
            meta.setdefault(key, v)
        if num_frames is None:
            num_frames = info_len
    frames, boxes, scores, where = [], [], [], []
    for n, entry in enumerate(data):
        here = f"entry {n}"
        values = _coco_entry(path, here, entry)
        t = _check_record(
            path, here, *values, first_frame, num_frames, strict_scores=score_transform is None
        )
        frames.append(t)
        boxes.append(values[1:5])
        scores.append(values[5])
        where.append(here)
    return _build_from_rows(
        path, meta, frames, boxes, scores, where, num_frames, max_detections, score_transform
    )


def _json_number(value, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"{what} must be a number, got {_short_repr(value)}")
    try:
        return float(value)
    except OverflowError:
        raise ValueError(f"{what} is too large: {_short_repr(value)}") from None


def _short_repr(value, limit: int = 60) -> str:
    """``repr(value)``, cut to ``limit`` characters (a JSON integer may have thousands)."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _coco_entry(path: Path, where: str, entry) -> tuple[float, ...]:
    """(frame, x, y, w, h, score) of one COCO entry, type-checked (ranges are checked later)."""
    try:
        if not isinstance(entry, dict):
            raise ValueError(f"must be an object, got {type(entry).__name__}")
        key = "frame" if "frame" in entry else "image_id" if "image_id" in entry else None
        if key is None:
            raise ValueError("has neither 'frame' nor 'image_id'")
        frame = _json_number(entry[key], f"field {key!r}")
        for field in ("bbox", "score"):
            if field not in entry:
                raise ValueError(f"missing field {field!r}")
        bbox = entry["bbox"]
        if not isinstance(bbox, list) or len(bbox) != 4:
            raise ValueError(f"field 'bbox' must be a list [x, y, w, h], got {bbox!r}")
        x, y, w, h = (_json_number(v, "field 'bbox'") for v in bbox)
        score = _json_number(entry["score"], "field 'score'")
    except ValueError as e:
        raise ValueError(f"{path} {where}: {e}") from None
    return frame, x, y, w, h, score


def _coco_info(info: dict) -> tuple[dict, int | None, int]:
    version = info.get("format_version", FORMAT_VERSION)
    if _as_int(version, "format_version") > FORMAT_VERSION:
        raise ValueError(
            f"format_version {version} is newer than this reader "
            f"({FORMAT_VERSION}); upgrade mhekf_jax"
        )
    meta = {k: info[k] for k in ("image_size", "fps", "query", "detector") if k in info}
    if "image_size" in meta:
        size = meta["image_size"]
        if not isinstance(size, list) or len(size) != 2:
            raise ValueError(f"field 'image_size' must be [W, H], got {size!r}")
        meta["image_size"] = tuple(_as_int(v, "image_size") for v in size)
    if "fps" in meta:
        meta["fps"] = _json_number(meta["fps"], "field 'fps'")
    for key in ("query", "detector"):
        if key in meta and not isinstance(meta[key], str):
            raise ValueError(f"field {key!r} must be a string, got {_short_repr(meta[key])}")
    num_frames = info.get("num_frames")
    if num_frames is not None:
        num_frames = _counted(num_frames, "num_frames", _MAX_FRAMES)
    return meta, num_frames, _counted(info.get("max_detections", 0), "max_detections", _MAX_SLOTS)


def _counted(value, name: str, most: int) -> int:
    """An integer in [0, most]: a size read from a file, checked before it is allocated."""
    n = _as_int(value, name)
    if not 0 <= n <= most:
        raise ValueError(f"{name} must be in [0, {most}], got {n}")
    return n


def _coco_text(dets: Detections, rows) -> str:
    info = {
        "format": _COCO_TAG,
        "format_version": FORMAT_VERSION,
        "image_size": [int(v) for v in dets.image_size],
        "fps": float(dets.fps),
        "query": dets.query,
        "detector": dets.detector,
        "num_frames": dets.num_frames,
        "max_detections": dets.max_detections,
        "bbox": "[x, y, w, h] top-left corner and size in pixels; frame is 0-based",
    }
    entries = [json.dumps({"frame": t, "bbox": xywh, "score": s}) for t, xywh, s in rows]
    body = "[\n  " + ",\n  ".join(entries) + "\n ]" if entries else "[]"
    return '{"info": ' + json.dumps(info) + ',\n "detections": ' + body + "}\n"
