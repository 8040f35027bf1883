"""Track files: the filter's output saved for people and tools, and read back for render/eval.

Three formats, chosen by ``format=`` or by the file's extension:

========  ==========  =================================================================
format    extension   content
========  ==========  =================================================================
``json``  ``.json``   everything: metadata, and per frame the MAP box (cx, cy, w, h and
                      x, y, w, h), its 4 x 4 covariance, tracking, n_active, the mixture
                      box, Z_t and the live hypotheses (weight, det_index, parent).
``mot``   ``.txt``    MOTChallenge result lines ``frame,1,x,y,w,h,conf,-1,-1,-1``
                      (1-based frames; one line per tracked frame; conf = MAP weight).
``csv``   ``.csv``    one row per frame with a header: ``frame,tracking,n_active,cx,cy,
                      w,h,x,y,var_cx,var_cy,var_w,var_h,map_weight`` (empty when lost).
========  ==========  =================================================================

Frames are 0-based everywhere except in MOT files (1-based, as MOTChallenge has them). Boxes
of frames without a track are NaN in memory, ``null`` in JSON and empty in CSV. The JSON
layout is::

    {"format": "mhekf-track", "version": 1,
     "metadata": {"num_frames": T, "image_size": [W, H], "fps": ..., "query": ...,
                  "detector": ..., "capacity": ..., "assoc": ..., "model": ...,
                  "params": {...}, "init_box": ..., "detections": ...},
     "frames": [{"frame": 0, "tracking": true, "n_active": 3,
                 "box_cxcywh": [cx, cy, w, h], "box_xywh": [x, y, w, h],
                 "covariance": [[...4 x 4 of (cx, cy, w, h)...]],
                 "mixture_box_cxcywh": [...], "log_evidence": 0.0,
                 "hypotheses": {"weight": [...], "det_index": [...], "parent": [...]}},
                ...]}

A MOT file carries no metadata (T is the last frame with a line unless ``num_frames`` is
given); a CSV file carries only the covariance's diagonal. Writes are atomic
(`mhekf_jax.io.atomic_write_text`).

Example:
    >>> import tempfile
    >>> from pathlib import Path
    >>> import mhekf_jax as mk
    >>> dets, gt = mk.synthetic.make_scenario("easy", seed=0, num_frames=4, image_size=(64, 48))
    >>> out = mk.track(dets, capacity=4)
    >>> folder = Path(tempfile.mkdtemp())
    >>> rec = load_track(save_track(out, folder / "t.json", metadata={"query": "target"}))
    >>> rec.num_frames, rec.metadata["query"], bool(np.allclose(rec.map_box, out.map_box))
    (4, 'target', True)
    >>> load_track(save_track(out, folder / "t.txt")).tracking.tolist()
    [True, True, True, True]
"""

from __future__ import annotations

import csv
import dataclasses
import errno
import io
import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from mhekf_jax.core.detections import MAX_FILE_FRAMES

__all__ = ["TRACK_FORMATS", "TrackRecord", "load_track", "save_track", "track_format"]

TRACK_FORMATS = {".json": "json", ".txt": "mot", ".csv": "csv"}
"""Extension -> format of track files."""

_MAX_FRAMES = MAX_FILE_FRAMES  # one bound for every reader (core/detections.py)
_MAX_CAPACITY = 10**5  # hypothesis tables are padded to a file's capacity up to this
_MAX_COUNT = 2**62  # n_active is stored as int64

_CSV_HEADER = [
    "frame",
    "tracking",
    "n_active",
    "cx",
    "cy",
    "w",
    "h",
    "x",
    "y",
    "var_cx",
    "var_cy",
    "var_w",
    "var_h",
    "map_weight",
]


@dataclasses.dataclass(frozen=True, eq=False)
class TrackRecord:
    """A track on the host (NumPy), as saved and loaded; what `render` and `eval` read.

    Attributes:
        map_box: [T, 4] MAP box (cx, cy, w, h), NaN where not tracking.
        map_cov: [T, 4, 4] its covariance (NaN where unknown; CSV: diagonal only).
        tracking: [T] bool.
        n_active: [T] number of live hypotheses (0 where unknown).
        mixture_box: [T, 4] mixture box, or None (MOT, CSV).
        weights: [T, K] hypothesis weights best first (0 = empty), or None.
        det_index: [T, K] detection slot each hypothesis was updated with (-1: none), or None.
        parent: [T, K] slot of the previous frame each hypothesis came from, or None.
        log_evidence: [T] Z_t, or None.
        metadata: a dict of JSON-able values (image size, query, parameters, ...); in JSON
            files infinite or NaN numbers are stored as the strings "inf", "-inf", "nan".
    """

    map_box: np.ndarray
    map_cov: np.ndarray
    tracking: np.ndarray
    n_active: np.ndarray
    mixture_box: np.ndarray | None = None
    weights: np.ndarray | None = None
    det_index: np.ndarray | None = None
    parent: np.ndarray | None = None
    log_evidence: np.ndarray | None = None
    metadata: dict[str, Any] = dataclasses.field(default_factory=dict)

    @property
    def num_frames(self) -> int:
        """T, the number of frames."""
        return int(self.map_box.shape[0])

    @property
    def map_weight(self) -> np.ndarray:
        """[T] weight of the MAP hypothesis (1 where tracking and unknown, 0 where lost)."""
        if self.weights is not None and self.weights.shape[1] > 0:
            return np.where(self.tracking, self.weights[:, 0], 0.0)
        return self.tracking.astype(np.float64)

    @classmethod
    def from_track(cls, track, metadata: dict | None = None) -> TrackRecord:
        """Convert a `mhekf_jax.Track` (JAX arrays, unbatched) or return a TrackRecord as is.

        Example:
            >>> import mhekf_jax as mk
            >>> dets, _ = mk.synthetic.make_scenario("easy", seed=0, num_frames=4,
            ...                                      image_size=(64, 48))
            >>> TrackRecord.from_track(mk.track(dets, capacity=4)).weights.shape
            (4, 4)
        """
        if isinstance(track, TrackRecord):
            if metadata:
                return dataclasses.replace(track, metadata={**track.metadata, **metadata})
            return track
        box = np.asarray(track.map_box, dtype=np.float64)
        if box.ndim != 2 or box.shape[-1] != 4:
            raise ValueError(
                f"expected an unbatched Track with map_box [T, 4], got {list(box.shape)}"
            )
        return cls(
            map_box=box,
            map_cov=np.asarray(track.map_cov, dtype=np.float64),
            tracking=np.asarray(track.tracking, dtype=bool),
            n_active=np.asarray(track.n_active, dtype=np.int64),
            mixture_box=np.asarray(track.mixture_box, dtype=np.float64),
            weights=np.asarray(track.weights, dtype=np.float64),
            det_index=np.asarray(track.det_index, dtype=np.int64),
            parent=np.asarray(track.parent, dtype=np.int64),
            log_evidence=np.asarray(track.log_evidence, dtype=np.float64),
            metadata=dict(metadata or {}),
        )


def track_format(path: str | os.PathLike, format: str | None = None) -> str:
    """The track format of ``path`` ("json", "mot" or "csv"), from ``format`` or the extension.

    Example:
        >>> track_format("out/track.csv")
        'csv'
    """
    formats = sorted(set(TRACK_FORMATS.values()))
    if format is not None:
        if format not in formats:
            raise ValueError(f"track format must be one of {formats}, got {format!r}")
        return format
    suffix = Path(path).suffix.lower()
    if suffix not in TRACK_FORMATS:
        raise ValueError(
            f"cannot tell the track format of {str(path)!r} from its extension: use "
            f"{', '.join(TRACK_FORMATS)}"
        )
    return TRACK_FORMATS[suffix]


# ---------------------------------------------------------------------------------------------
# saving


def _short(x: float) -> float:
    """``x`` itself, written with the fewest digits that give it back.

    A float32 value (the filter's default dtype) is written as the shortest decimal that
    reads back to the same float32 ("8.051558" rather than "8.051558494567871").
    """
    x = float(x)
    f32 = np.float32(x)
    if math.isfinite(x) and float(f32) == x:
        return float(str(f32))
    return x


def _num(x) -> float | None:
    x = float(x)
    return _short(x) if math.isfinite(x) else None


def _nums(a) -> list | None:
    a = np.asarray(a, dtype=np.float64)
    if not np.isfinite(a).all():
        return None
    return np.vectorize(_short, otypes=[float])(a).tolist() if a.size else a.tolist()


def _jsonable(obj):
    """Metadata as strict JSON: NumPy scalars/arrays to Python, inf/nan to "inf"/"nan"."""
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return _jsonable(obj.item())
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    if isinstance(obj, float) and not math.isfinite(obj):
        return str(obj)
    return obj


def _xywh(box: np.ndarray) -> np.ndarray:
    return np.concatenate([box[..., :2] - box[..., 2:] / 2, box[..., 2:]], axis=-1)


def save_track(
    track, path: str | os.PathLike, *, metadata: dict | None = None, format: str | None = None
) -> Path:
    """Write a track atomically and return the path.

    Args:
        track: a `mhekf_jax.Track` (unbatched) or a `TrackRecord`.
        path: the output file; ``.json``, ``.txt`` (MOT) or ``.csv`` unless ``format`` says.
        metadata: JSON-able extras stored in the JSON file (merged over the record's own).
        format: "json", "mot" or "csv".

    Example:
        >>> import tempfile
        >>> rec = TrackRecord(np.array([[10., 20, 4, 6], [np.nan] * 4]),
        ...                   np.full((2, 4, 4), np.nan), np.array([True, False]),
        ...                   np.array([1, 0]))
        >>> p = save_track(rec, Path(tempfile.mkdtemp()) / "t.txt")
        >>> p.read_text()
        '1,1,8,17,4,6,1,-1,-1,-1\\n'
    """
    from mhekf_jax.io import atomic_write_text

    fmt = track_format(path, format)
    rec = TrackRecord.from_track(track, metadata)
    if fmt == "json":
        text = _to_json(rec)
    elif fmt == "mot":
        text = _to_mot(rec)
    else:
        text = _to_csv(rec)
    return atomic_write_text(path, text)


def _to_json(rec: TrackRecord) -> str:
    frames = []
    xywh = _xywh(rec.map_box)
    for t in range(rec.num_frames):
        tracking = bool(rec.tracking[t])
        entry: dict[str, Any] = {
            "frame": t,
            "tracking": tracking,
            "n_active": int(rec.n_active[t]),
            "box_cxcywh": _nums(rec.map_box[t]) if tracking else None,
            "box_xywh": _nums(xywh[t]) if tracking else None,
            "covariance": _nums(rec.map_cov[t]) if tracking else None,
        }
        if rec.mixture_box is not None:
            entry["mixture_box_cxcywh"] = _nums(rec.mixture_box[t]) if tracking else None
        if rec.log_evidence is not None:
            entry["log_evidence"] = _num(rec.log_evidence[t])
        if rec.weights is not None:
            live = np.flatnonzero(rec.weights[t] > 0)
            hyp: dict[str, list] = {"weight": _nums(rec.weights[t, live])}
            if rec.det_index is not None:
                hyp["det_index"] = rec.det_index[t, live].tolist()
            if rec.parent is not None:
                hyp["parent"] = rec.parent[t, live].tolist()
            entry["hypotheses"] = hyp
        frames.append(entry)
    meta = _jsonable({"num_frames": rec.num_frames, **rec.metadata})
    if rec.weights is not None:
        meta.setdefault("capacity", int(rec.weights.shape[1]))
    doc = {"format": "mhekf-track", "version": 1, "metadata": meta, "frames": frames}
    return json.dumps(doc, indent=None, separators=(",", ":"), allow_nan=False) + "\n"


def _fmt(x: float) -> str:
    # Shortest round-trip decimal; integers without ".0" (MOT files usually look like that).
    x = _short(x)
    return str(int(x)) if x.is_integer() and abs(x) < 2**53 else repr(x)


def _to_mot(rec: TrackRecord) -> str:
    lines = []
    xywh = _xywh(rec.map_box)
    weight = rec.map_weight
    for t in np.flatnonzero(rec.tracking & np.isfinite(rec.map_box).all(-1)):
        x, y, w, h = xywh[t]
        lines.append(
            f"{t + 1},1,{_fmt(x)},{_fmt(y)},{_fmt(w)},{_fmt(h)},{_fmt(weight[t])},-1,-1,-1\n"
        )
    return "".join(lines)


def _to_csv(rec: TrackRecord) -> str:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(_CSV_HEADER)
    xywh = _xywh(rec.map_box)
    weight = rec.map_weight
    for t in range(rec.num_frames):
        row: list[Any] = [t, int(bool(rec.tracking[t])), int(rec.n_active[t])]
        if rec.tracking[t] and np.isfinite(rec.map_box[t]).all():
            var = np.diagonal(rec.map_cov[t])
            row += [_fmt(v) for v in rec.map_box[t]] + [_fmt(v) for v in xywh[t, :2]]
            row += ["" if not np.isfinite(v) else _fmt(v) for v in var]
            row.append(_fmt(weight[t]))
        else:
            row += [""] * 11
        writer.writerow(row)
    return buf.getvalue()


# ---------------------------------------------------------------------------------------------
# loading


def load_track(
    path: str | os.PathLike, *, format: str | None = None, num_frames: int | None = None
) -> TrackRecord:
    """Read a track file written by `save_track` (or any MOT result file of one target).

    Args:
        path: a ``.json``, ``.txt`` (MOT) or ``.csv`` track file.
        format: "json", "mot" or "csv"; default from the extension.
        num_frames: the sequence length; needed by MOT files whose last frames are lost
            (default: the last frame with a line). Must not be shorter than the file.

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: malformed content, naming the file and the line or frame.

    Example:
        >>> import tempfile
        >>> p = Path(tempfile.mkdtemp()) / "t.txt"
        >>> _ = p.write_text("2,1,8,17,4,6,0.9,-1,-1,-1\\n")
        >>> rec = load_track(p, num_frames=3)
        >>> rec.tracking.tolist(), rec.map_box[1].tolist()
        ([False, True, False], [10.0, 20.0, 4.0, 6.0])
    """
    path = Path(path)
    fmt = track_format(path, format)
    if not path.is_file():
        if path.exists():
            raise ValueError(f"{path}: a track file is expected, this is a folder")
        raise FileNotFoundError(errno.ENOENT, "track file not found", str(path))
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise ValueError(f"{path}: not a text file (a {fmt} track file is expected)") from None
    if fmt == "json":
        rec = _from_json(path, text)
    elif fmt == "mot":
        rec = _from_mot(path, text)
    else:
        rec = _from_csv(path, text)
    if num_frames is not None:
        rec = _pad_to(path, rec, int(num_frames))
    return rec


def _empty(t_len: int) -> dict[str, np.ndarray]:
    return {
        "map_box": np.full((t_len, 4), np.nan),
        "map_cov": np.full((t_len, 4, 4), np.nan),
        "tracking": np.zeros(t_len, dtype=bool),
        "n_active": np.zeros(t_len, dtype=np.int64),
    }


def _pad_to(path: Path, rec: TrackRecord, t_len: int) -> TrackRecord:
    if t_len < rec.num_frames:
        raise ValueError(f"{path}: has {rec.num_frames} frames, more than num_frames={t_len}")
    extra = t_len - rec.num_frames
    if extra == 0:
        return rec

    def pad(a, fill):
        if a is None:
            return None
        return np.concatenate([a, np.full((extra, *a.shape[1:]), fill, dtype=a.dtype)])

    return dataclasses.replace(
        rec,
        map_box=pad(rec.map_box, np.nan),
        map_cov=pad(rec.map_cov, np.nan),
        tracking=pad(rec.tracking, False),
        n_active=pad(rec.n_active, 0),
        mixture_box=pad(rec.mixture_box, np.nan),
        weights=pad(rec.weights, 0.0),
        det_index=pad(rec.det_index, -1),
        parent=pad(rec.parent, -1),
        log_evidence=pad(rec.log_evidence, 0.0),
        metadata={**rec.metadata, "num_frames": t_len},
    )


def _box(path: Path, t: int, value, key: str, shape=(4,)) -> np.ndarray:
    if value is None:
        return np.full(shape, np.nan)
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"{path}: frame {t}: field '{key}' is not numeric") from None
    if arr.shape != shape or not np.isfinite(arr).all():
        raise ValueError(
            f"{path}: frame {t}: field '{key}' must be {len(shape)}-d {list(shape)} of finite "
            f"numbers, got {value!r}"
        )
    return arr


def _from_json(path: Path, text: str) -> TrackRecord:
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON (line {e.lineno}: {e.msg})") from None
    except RecursionError:
        raise ValueError(f"{path}: not valid JSON (nested too deeply)") from None
    if not isinstance(doc, dict) or doc.get("format") != "mhekf-track":
        raise ValueError(f'{path}: not an mhekf track file (no "format": "mhekf-track")')
    frames = doc.get("frames")
    meta = doc.get("metadata", {})
    if not isinstance(frames, list) or not isinstance(meta, dict):
        raise ValueError(f"{path}: fields 'frames' (a list) and 'metadata' (an object) expected")
    t_len = len(frames)
    out = _empty(t_len)
    has_mix = any(isinstance(f, dict) and "mixture_box_cxcywh" in f for f in frames)
    has_ev = any(isinstance(f, dict) and "log_evidence" in f for f in frames)
    has_hyp = any(isinstance(f, dict) and "hypotheses" in f for f in frames)
    mix = np.full((t_len, 4), np.nan)
    log_ev = np.zeros(t_len)
    hyps: list[dict] = []
    for t, f in enumerate(frames):
        if not isinstance(f, dict):
            raise ValueError(f"{path}: frame {t}: an object expected, got {type(f).__name__}")
        if f.get("frame", t) != t:
            raise ValueError(
                f"{path}: entry {t} says frame {f.get('frame')!r}; frames must be "
                "0, 1, 2, ... in order"
            )
        tracking = f.get("tracking")
        if not isinstance(tracking, bool):
            raise ValueError(f"{path}: frame {t}: field 'tracking' must be true or false")
        n_active = f.get("n_active", 0)
        count = isinstance(n_active, int) and not isinstance(n_active, bool)
        if not count or not 0 <= n_active <= _MAX_COUNT:
            raise ValueError(f"{path}: frame {t}: field 'n_active' must be a count")
        out["tracking"][t] = tracking
        out["n_active"][t] = n_active
        if tracking:
            if f.get("box_cxcywh") is None:
                raise ValueError(f"{path}: frame {t}: tracking frame without 'box_cxcywh'")
            out["map_box"][t] = _box(path, t, f["box_cxcywh"], "box_cxcywh")
            out["map_cov"][t] = _box(path, t, f.get("covariance"), "covariance", (4, 4))
            if has_mix:
                mix[t] = _box(path, t, f.get("mixture_box_cxcywh"), "mixture_box_cxcywh")
        if has_ev:
            v = f.get("log_evidence")
            if v is not None and (isinstance(v, bool) or not isinstance(v, int | float)):
                raise ValueError(f"{path}: frame {t}: field 'log_evidence' must be a number")
            try:
                log_ev[t] = np.nan if v is None else float(v)
            except OverflowError:
                raise ValueError(f"{path}: frame {t}: field 'log_evidence' is too large") from None
        h = f.get("hypotheses", {})
        if not isinstance(h, dict):
            raise ValueError(f"{path}: frame {t}: field 'hypotheses' must be an object")
        hyps.append(h)
    weights = det_index = parent = None
    if has_hyp:
        weights, det_index, parent = _hypothesis_arrays(path, hyps, meta)
    meta = dict(meta)
    meta["num_frames"] = t_len
    return TrackRecord(
        **out,
        mixture_box=mix if has_mix else None,
        weights=weights,
        det_index=det_index,
        parent=parent,
        log_evidence=log_ev if has_ev else None,
        metadata=meta,
    )


def _hypothesis_arrays(path: Path, hyps: list[dict], meta: dict):
    for t, h in enumerate(hyps):
        for key in ("weight", "det_index", "parent"):
            if not isinstance(h.get(key, []), list):
                raise ValueError(f"{path}: frame {t}: field 'hypotheses.{key}' must be a list")
    width = max((len(h.get("weight", [])) for h in hyps), default=0)
    cap = meta.get("capacity")
    # pad to the capacity the file names (as the Track had it), unless that is implausible
    if isinstance(cap, int) and not isinstance(cap, bool) and width <= cap <= _MAX_CAPACITY:
        width = cap
    t_len = len(hyps)
    weights = np.zeros((t_len, width))
    det_index = np.full((t_len, width), -1, dtype=np.int64)
    parent = np.full((t_len, width), -1, dtype=np.int64)
    for t, h in enumerate(hyps):
        w = h.get("weight", [])
        try:
            w = np.asarray(w, dtype=np.float64).reshape(-1)
            d = np.asarray(h.get("det_index", [-1] * len(w)), dtype=np.int64).reshape(-1)
            p = np.asarray(h.get("parent", [-1] * len(w)), dtype=np.int64).reshape(-1)
        except (TypeError, ValueError, OverflowError):
            raise ValueError(f"{path}: frame {t}: field 'hypotheses' is not numeric") from None
        if not (len(d) == len(p) == len(w)) or not np.isfinite(w).all() or (w < 0).any():
            raise ValueError(
                f"{path}: frame {t}: 'hypotheses' needs equally long lists and weights >= 0"
            )
        n = len(w)
        weights[t, :n], det_index[t, :n], parent[t, :n] = w, d, p
    return weights, det_index, parent


def _from_mot(path: Path, text: str) -> TrackRecord:
    rows: dict[int, tuple[list[float], float]] = {}
    line_of: dict[int, int] = {}  # frame -> the line that gave it
    first_id: tuple[float, int] | None = None  # (id, line) of the first row
    for lineno, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        fields = [s for s in line.replace(",", " ").split()]
        try:
            values = [float(v) for v in fields]
        except ValueError:
            raise ValueError(f"{path}: line {lineno}: not numeric: {line.strip()!r}") from None
        if len(values) < 6:
            raise ValueError(
                f"{path}: line {lineno}: a MOT line needs frame,id,x,y,w,h[,conf,...], got "
                f"{len(values)} fields"
            )
        frame, tid, x, y, w, h = values[:6]
        conf = values[6] if len(values) > 6 else 1.0
        if not (frame.is_integer() and 1 <= frame <= _MAX_FRAMES):
            raise ValueError(
                f"{path}: line {lineno}: frame must be an integer >= 1 (at most "
                f"{_MAX_FRAMES}), got {fields[0]}"
            )
        if not all(math.isfinite(v) for v in (x, y, w, h)) or w < 0 or h < 0:
            raise ValueError(f"{path}: line {lineno}: the box must be finite with w, h >= 0")
        if not math.isfinite(tid):
            raise ValueError(f"{path}: line {lineno}: the id must be finite, got {fields[1]}")
        if first_id is None:
            first_id = (tid, lineno)
        elif tid != first_id[0]:
            raise ValueError(
                f"{path}: line {lineno}: a track file holds one target, this one has id "
                f"{tid:g} here and id {first_id[0]:g} on line {first_id[1]}"
            )
        t = int(frame) - 1
        if t in rows:
            raise ValueError(
                f"{path}: line {lineno}: frame {int(frame)} appears twice (line "
                f"{line_of[t]} and line {lineno})"
            )
        rows[t] = ([x + w / 2, y + h / 2, w, h], conf)
        line_of[t] = lineno
    t_len = max(rows, default=-1) + 1
    out = _empty(t_len)
    weights = np.zeros((t_len, 1))
    for t, (box, conf) in rows.items():
        out["map_box"][t] = box
        out["tracking"][t] = True
        out["n_active"][t] = 1
        weights[t, 0] = conf if 0 <= conf <= 1 else 1.0
    return TrackRecord(**out, weights=weights, metadata={"num_frames": t_len})


def _csv_rows(path: Path, text: str):
    """(first line, fields) of every CSV record; a malformed record is a ValueError."""
    reader = csv.reader(io.StringIO(text))
    while True:
        start = reader.line_num + 1  # a quoted field may span lines: name the first
        try:
            row = next(reader)
        except StopIteration:
            return
        except csv.Error as e:
            raise ValueError(f"{path}: line {start}: not CSV ({e})") from None
        yield start, row


def _from_csv(path: Path, text: str) -> TrackRecord:
    rows = _csv_rows(path, text)
    header = next(rows, (1, None))[1]
    if header is None or [h.strip() for h in header[: len(_CSV_HEADER)]] != _CSV_HEADER:
        raise ValueError(f"{path}: line 1: the header must be {','.join(_CSV_HEADER)}")
    parsed = []
    for lineno, row in rows:
        if not row:
            continue
        if len(row) < len(_CSV_HEADER):
            raise ValueError(
                f"{path}: line {lineno}: {len(_CSV_HEADER)} fields expected, got {len(row)}"
            )
        try:
            frame, tracking, n_active = int(row[0]), int(row[1]), int(row[2])
            vals = [float(v) if v.strip() else np.nan for v in row[3 : len(_CSV_HEADER)]]
        except ValueError:
            raise ValueError(f"{path}: line {lineno}: not numeric: {','.join(row)!r}") from None
        if frame != len(parsed):
            raise ValueError(f"{path}: line {lineno}: frame {frame}, expected {len(parsed)}")
        if tracking not in (0, 1):
            raise ValueError(f"{path}: line {lineno}: field 'tracking' must be 0 or 1")
        if not 0 <= n_active <= _MAX_COUNT:
            raise ValueError(f"{path}: line {lineno}: field 'n_active' must be a count")
        if tracking and not np.isfinite(vals[:4]).all():
            raise ValueError(f"{path}: line {lineno}: a tracking frame needs cx,cy,w,h")
        parsed.append((bool(tracking), n_active, vals))
    t_len = len(parsed)
    out = _empty(t_len)
    weights = np.zeros((t_len, 1))
    for t, (tracking, n_active, vals) in enumerate(parsed):
        out["tracking"][t] = tracking
        out["n_active"][t] = n_active
        if tracking:
            out["map_box"][t] = vals[:4]
            out["map_cov"][t] = np.diag(vals[6:10])
            weights[t, 0] = vals[10] if np.isfinite(vals[10]) else 1.0
    return TrackRecord(**out, weights=weights, metadata={"num_frames": t_len})
