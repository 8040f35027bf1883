"""Multi-object track files: `mhekf_jax.track_objects` output saved and read back.

Two formats, chosen by ``format=`` or by the file's extension:

========  ==========  =================================================================
format    extension   content
========  ==========  =================================================================
``mot``   ``.txt``    MOTChallenge results ``frame,id,x,y,w,h,score,-1,-1,-1`` (1-based
                      frames), one line per confirmed object on each frame it took a
                      detection (none while it coasts); score = existence; 4 decimals.
``json``  ``.json``   metadata, and per frame every live object: id, box (cx, cy, w, h
                      and x, y, w, h), existence and whether it is confirmed.
========  ==========  =================================================================

The JSON layout is::

    {"format": "mhekf-objects", "version": 1,
     "metadata": {"num_frames": T, "objects": K, ...},
     "frames": [{"frame": 0, "objects": [{"id": 1, "box_cxcywh": [...], "box_xywh": [...],
                                          "exist": 0.97, "confirmed": true,
                                          "detected": true}, ...]}, ...]}

Writes are atomic (`mhekf_jax.io.atomic_write_text`). `load_objects` reads either format
back as an `ObjectRecord` of per-frame rows; a MOT file holds only what it was written with
(confirmed rows, existence as score).

Example:
    >>> import tempfile
    >>> from pathlib import Path
    >>> import numpy as np
    >>> from mhekf_jax.analysis.objects import Objects
    >>> objs = Objects(np.array([[[10., 20, 4, 6], [np.nan] * 4]]), np.array([[1, -1]]),
    ...                np.array([[0.9, 0.0]]), np.array([[True, False]]),
    ...                np.array([[True, False]]), np.array([[0, -1]]))
    >>> p = save_objects(objs, Path(tempfile.mkdtemp()) / "tracks.txt")
    >>> p.read_text()
    '1,1,8,17,4,6,0.9,-1,-1,-1\\n'
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import numpy as np

from mhekf_jax.core.detections import MAX_FILE_FRAMES
from mhekf_jax.io.tracks import _fmt, _jsonable, _nums, _short, _xywh

__all__ = [
    "OBJECT_FORMATS",
    "ObjectRecord",
    "load_objects",
    "mot_rows",
    "save_mot_rows",
    "save_objects",
]

OBJECT_FORMATS = ("mot", "json")
_MAX_FRAMES = MAX_FILE_FRAMES  # one bound for every reader (core/detections.py)


def _format(path: str | os.PathLike, format: str | None) -> str:
    if format is not None:
        if format not in OBJECT_FORMATS:
            raise ValueError(f"unknown objects format {format!r}; known: {OBJECT_FORMATS}")
        return format
    ext = Path(path).suffix.lower()
    if ext == ".json":
        return "json"
    if ext in (".txt", ".mot"):
        return "mot"
    raise ValueError(f"{path}: cannot tell the format from {ext!r}; use .txt (MOT) or .json")


def _arrays(objs):
    box = np.asarray(objs.box, np.float64)
    ids = np.asarray(objs.id)
    exist = np.asarray(objs.exist, np.float64)
    confirmed = np.asarray(objs.confirmed, bool)
    if box.ndim != 3 or ids.shape != box.shape[:2]:
        raise ValueError(f"objects must be unbatched [T, K, ...], got box {list(box.shape)}")
    return box, ids, exist, confirmed


def mot_rows(objs, *, confirmed_only: bool = True, coasting: bool = False) -> np.ndarray:
    """MOTChallenge rows [N, 10] (frame 1-based, id, x, y, w, h, score, -1, -1, -1), sorted
    by frame then id: confirmed objects (all, if ``confirmed_only`` is False) on the frames
    they took a detection (every live frame, if ``coasting``).

    Example:
        >>> from mhekf_jax.analysis.objects import Objects
        >>> o = Objects(np.array([[[10., 20, 4, 6]]]), np.array([[3]]), np.array([[0.5]]),
        ...             np.array([[True]]), np.array([[True]]), np.array([[2]]))
        >>> mot_rows(o).tolist()
        [[1.0, 3.0, 8.0, 17.0, 4.0, 6.0, 0.5, -1.0, -1.0, -1.0]]
    """
    box, ids, exist, confirmed = _arrays(objs)
    keep = (ids > 0) & np.isfinite(box).all(-1)
    if confirmed_only:
        keep &= confirmed
    if not coasting:
        keep &= np.asarray(objs.detected, bool)
    t, k = np.nonzero(keep)
    rows = np.full((len(t), 10), -1.0)
    rows[:, 0] = t + 1
    rows[:, 1] = ids[t, k]
    rows[:, 2:6] = _xywh(box[t, k])
    rows[:, 6] = exist[t, k]
    order = np.lexsort((rows[:, 1], rows[:, 0]))
    return rows[order]


def save_objects(
    objs, path: str | os.PathLike, *, metadata: dict | None = None, format: str | None = None
) -> Path:
    """Write `Objects` atomically as MOTChallenge results (.txt) or JSON (.json)."""
    from mhekf_jax.io import atomic_write_text

    fmt = _format(path, format)
    if fmt == "mot":
        return save_mot_rows(mot_rows(objs), path)
    box, ids, exist, confirmed = _arrays(objs)
    detected = np.asarray(objs.detected, bool)
    xywh = _xywh(box)
    frames = []
    for t in range(box.shape[0]):
        live = np.flatnonzero((ids[t] > 0) & np.isfinite(box[t]).all(-1))
        entries = [
            {
                "id": int(ids[t, k]),
                "box_cxcywh": _nums(box[t, k]),
                "box_xywh": _nums(xywh[t, k]),
                "exist": _short(exist[t, k]),
                "confirmed": bool(confirmed[t, k]),
                "detected": bool(detected[t, k]),
            }
            for k in live
        ]
        frames.append({"frame": t, "objects": entries})
    meta = _jsonable({"num_frames": box.shape[0], "objects": box.shape[1], **(metadata or {})})
    doc = {"format": "mhekf-objects", "version": 1, "metadata": meta, "frames": frames}
    text = json.dumps(doc, separators=(",", ":"), allow_nan=False) + "\n"
    return atomic_write_text(path, text)


def save_mot_rows(rows, path: str | os.PathLike) -> Path:
    """Write a MOT table [N, ≥7] (e.g. `mot_rows`, or `mhekf_jax.analysis.objects.refine`'s)
    atomically as ``frame,id,x,y,w,h,score,-1,-1,-1`` lines, 4 decimals."""
    from mhekf_jax.io import atomic_write_text

    lines = [
        ",".join([str(int(r[0])), str(int(r[1]))] + [_fmt(round(float(v), 4)) for v in r[2:7]])
        + ",-1,-1,-1\n"
        for r in np.asarray(rows, np.float64)
    ]
    return atomic_write_text(path, "".join(lines))


@dataclasses.dataclass
class ObjectRecord:
    """Objects read back from a file: per-frame lists of (id, (cx, cy, w, h), score)."""

    frames: list[list[tuple[int, np.ndarray, float]]]
    metadata: dict

    @property
    def num_frames(self) -> int:
        """T, the number of frames."""
        return len(self.frames)

    @property
    def ids(self) -> list[int]:
        """Every id in the file, ascending."""
        return sorted({i for f in self.frames for i, _, _ in f})


def load_objects(
    path: str | os.PathLike, *, format: str | None = None, num_frames: int | None = None
) -> ObjectRecord:
    """Read a file written by `save_objects` (or any MOTChallenge results file).

    Bad input raises `ValueError` naming the file, the line (MOT) or frame (JSON) and field.
    ``num_frames`` pads (or checks) the length; a MOT file is otherwise as long as its last
    frame. Only confirmed objects of a JSON file are returned, coasting frames included.
    """
    path = Path(path)
    fmt = _format(path, format)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise ValueError(f"{path}: cannot read: {e.strerror or e}") from None
    except UnicodeDecodeError as e:
        raise ValueError(f"{path}: not UTF-8 text ({e.reason} at byte {e.start})") from None
    if fmt == "json":
        frames, meta = _from_json(path, text)
    else:
        frames, meta = _from_mot(path, text), {}
    if num_frames is not None:
        if len(frames) > num_frames:
            raise ValueError(f"{path}: has frames up to {len(frames)}, more than {num_frames}")
        frames += [[] for _ in range(num_frames - len(frames))]
    return ObjectRecord(frames, meta)


def _from_mot(path: Path, text: str) -> list:
    rows: dict[int, list] = {}
    last = 0
    for n, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        parts = line.split(",")
        if len(parts) < 6:
            raise ValueError(f"{path}, line {n}: expected at least 6 comma-separated fields")
        try:
            vals = [float(p) for p in parts[:7]]
        except ValueError:
            raise ValueError(
                f"{path}, line {n}: fields must be numbers: {line.strip()!r}"
            ) from None
        frame, ident, x, y, w, h = vals[:6]
        score = vals[6] if len(vals) > 6 else 1.0
        if not np.isfinite(vals).all():
            raise ValueError(f"{path}, line {n}: every field must be finite: {line.strip()!r}")
        if not (1 <= frame <= _MAX_FRAMES and frame == int(frame)):
            raise ValueError(
                f"{path}, line {n}: frame must be an integer >= 1 (at most {_MAX_FRAMES}), got "
                f"{parts[0]}"
            )
        if ident != int(ident) or ident < 1:
            raise ValueError(f"{path}, line {n}: id must be an integer >= 1, got {parts[1]}")
        if w < 0 or h < 0:
            raise ValueError(f"{path}, line {n}: width and height must be >= 0")
        t = int(frame) - 1
        rows.setdefault(t, []).append((int(ident), np.array([x + w / 2, y + h / 2, w, h]), score))
        last = max(last, t + 1)
    return [sorted(rows.get(t, []), key=lambda r: r[0]) for t in range(last)]


def _from_json(path: Path, text: str):
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON (line {e.lineno}): {e.msg}") from None
    except RecursionError:
        raise ValueError(f"{path}: not valid JSON (nested too deeply)") from None
    if not isinstance(doc, dict) or doc.get("format") != "mhekf-objects":
        raise ValueError(f'{path}: not an mhekf-objects file ("format" is missing or other)')
    if not isinstance(doc.get("frames", []), list) or not isinstance(doc.get("metadata", {}), dict):
        raise ValueError(f"{path}: fields 'frames' (a list) and 'metadata' (an object) expected")
    frames = []
    for t, entry in enumerate(doc.get("frames", [])):
        rows = []
        objs = entry.get("objects", []) if isinstance(entry, dict) else None
        if not isinstance(objs, list):
            raise ValueError(f"{path}, frame {t}: an object with an 'objects' list expected")
        for obj in objs:
            if not isinstance(obj, dict):
                raise ValueError(f"{path}, frame {t}: each object must be a JSON object")
            try:
                box = np.asarray(obj["box_cxcywh"], np.float64)
                ident = obj["id"]
                score = float(obj.get("exist", 1.0))
            except (KeyError, TypeError, ValueError, OverflowError) as e:
                raise ValueError(f"{path}, frame {t}: bad object field ({e})") from None
            if isinstance(ident, bool) or not isinstance(ident, int) or ident < 1:
                raise ValueError(f"{path}, frame {t}: 'id' must be an integer >= 1, got {ident!r}")
            if box.shape != (4,) or not np.isfinite(box).all():
                raise ValueError(f"{path}, frame {t}, id {ident}: box_cxcywh must be 4 numbers")
            if obj.get("confirmed", True):
                rows.append((ident, box, score))
        frames.append(rows)
    return frames, dict(doc.get("metadata", {}))
