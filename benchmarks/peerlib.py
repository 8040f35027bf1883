"""What the peer benchmarks share (`eval_peers.py`, single target; `eval_mot.py`, every
instance): the adapters from NumPy boxes to the `supervision` / `trackers` API and back, and
the version and availability checks of the pinned peers (`requirements-peers.txt`)."""

from __future__ import annotations

import importlib
import importlib.metadata

import numpy as np


def to_xyxy(b: np.ndarray) -> np.ndarray:
    """(cx, cy, w, h) rows -> (x0, y0, x1, y1) rows [n, 4]."""
    b = np.asarray(b, np.float64).reshape(-1, 4)
    return np.concatenate([b[:, :2] - b[:, 2:] / 2, b[:, :2] + b[:, 2:] / 2], axis=1)


def sv_detections(xyxy, scores):
    """`supervision.Detections` of one frame (class 0), the input of `trackers` and supervision."""
    import supervision as sv

    return sv.Detections(
        xyxy=np.asarray(xyxy, np.float32).reshape(-1, 4),
        confidence=np.asarray(scores, np.float32),
        class_id=np.zeros(len(scores), int),
    )


def tracked(out) -> list:
    """[(id, xyxy float64)] of the tracks a `supervision.Detections` output reports (id >= 0)."""
    ids = out.tracker_id
    if ids is None:
        return []
    return [
        (int(i), np.asarray(b, np.float64)) for i, b in zip(ids, out.xyxy, strict=True) if i >= 0
    ]


def version_of(dist: str) -> str | None:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return None


def availability(packages, modules) -> str | None:
    """None when every distribution is installed and every ``"module"`` or
    ``"module:attribute"`` imports, else why not (one line)."""
    for dist in packages:
        if dist != "mhekf-jax" and version_of(dist) is None:
            return f"package {dist!r} is not installed (see benchmarks/requirements-peers.txt)"
    for spec in modules:
        mod, _, attr = spec.partition(":")
        try:
            obj = importlib.import_module(mod)
        except Exception as e:  # noqa: BLE001 - any import failure skips the peer
            return f"import {mod} failed: {type(e).__name__}: {e}"
        if attr and not hasattr(obj, attr):
            return f"{mod} {version_of(packages[0])} has no {attr}"
    return None


def git_line(g) -> str:
    """One line on the checkout a report came from (``harness.machine_info()["git"]``)."""
    if not isinstance(g, dict):
        return f"git {g}"
    dirty = g.get("dirty_files") or []
    return f"git {str(g.get('commit', '?'))[:10]}" + (
        f" plus {len(dirty)} uncommitted change(s) to tracked files" if g.get("dirty") else ""
    )
