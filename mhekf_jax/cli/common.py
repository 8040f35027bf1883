"""What every ``mhekf`` sub-command shares: errors, the parser and help formatter, one-line
notes, argument types, and the loaders of input files.

Every loader turns any failure to read its file into a `CLIError` (exit status 2, bad input);
`check_output` refuses an output path before the long work starts. `main` turns a `CLIError`
into one line ``mhekf <cmd>: error: ...`` on stderr.

Example:
    >>> size_wxh("640x480")
    (640, 480)
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import sys
from pathlib import Path

__all__ = [
    "CLIError",
    "Formatter",
    "Parser",
    "Progress",
    "about",
    "align_gt",
    "box_xywh",
    "check_output",
    "example",
    "metrics_table",
    "one_line",
    "parse_set",
    "positive_float",
    "positive_int",
    "read_dets",
    "read_gt",
    "read_track",
    "read_video",
    "score",
    "size_wxh",
]


class CLIError(Exception):
    """An error to report as one line; ``code`` 2 for bad usage or input, 1 for a failure."""

    def __init__(self, message: str, code: int = 2):
        super().__init__(message)
        self.code = code


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors: ``mhekf <cmd>: error: ...`` and exit status 2."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


class Formatter(argparse.HelpFormatter):
    """Wraps descriptions to the terminal, keeps the examples of the epilog as written."""

    def __init__(self, prog):
        super().__init__(
            prog, max_help_position=32, width=min(shutil.get_terminal_size().columns, 100)
        )

    def _fill_text(self, text, width, indent):
        if text.startswith("example:"):
            return "".join(indent + line for line in text.splitlines(keepends=True))
        return super()._fill_text(text, width, indent)


# ---------------------------------------------------------------------------------------------
# notes and small parsers


class Progress:
    """One-line notes of a sub-command on stderr (``mhekf <cmd>: text``), silenced by --quiet.

    Not the progress bars: the library calls draw those (`mhekf_jax.progress.Bar`), given
    ``progress=self.bars`` (True, or False with --quiet).
    """

    def __init__(self, label: str, *, quiet: bool = False, stream=None):
        self.label = label
        self.quiet = quiet
        self.stream = stream or sys.stderr

    @property
    def bars(self) -> bool:
        """The ``progress`` argument for the library calls of this command."""
        return not self.quiet

    def note(self, text: str) -> None:
        if not self.quiet:
            print(f"{self.label}: {text}", file=self.stream, flush=True)


def size_wxh(text: str) -> tuple[int, int]:
    parts = text.lower().replace(",", "x").split("x")
    try:
        w, h = (int(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WxH such as 640x480, got {text!r}") from None
    if w < 16 or h < 16:
        raise argparse.ArgumentTypeError(f"width and height must be >= 16, got {text!r}")
    return w, h


def _int_at_least(text: str, low: int, what: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
    if v < low:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
    return v


def positive_int(text: str) -> int:
    return _int_at_least(text, 1, "a positive integer")


def non_negative_int(text: str) -> int:
    return _int_at_least(text, 0, "an integer >= 0")


def positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return v


def score(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1], got {text!r}") from None
    if not 0 <= v <= 1:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1], got {text!r}")
    return v


def box_xywh(text: str) -> list[float]:
    """``x,y,w,h`` (top-left corner and size, pixels) -> (cx, cy, w, h)."""
    parts = text.replace(" ", "").split(",")
    try:
        x, y, w, h = (float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected x,y,w,h (top-left corner and size in pixels), got {text!r}"
        ) from None
    if not all(math.isfinite(v) for v in (x, y, w, h)) or w <= 0 or h <= 0:
        raise argparse.ArgumentTypeError(f"expected finite x,y and w,h > 0, got {text!r}")
    return [x + w / 2, y + h / 2, w, h]


# field -> (check, what it must be)
_POSITIVE = (lambda v: v > 0, "> 0")
_SET_DOMAIN = {
    "dt": _POSITIVE,
    "accel_std_pos": _POSITIVE,
    "accel_std_size": _POSITIVE,
    "meas_std_pos": _POSITIVE,
    "meas_std_size": _POSITIVE,
    "init_vel_std": _POSITIVE,
    "score_threshold": (lambda v: 0 <= v <= 1, "in [0, 1]"),
    "clutter_density": _POSITIVE,
    "gate": _POSITIVE,
    "max_hypotheses": (lambda v: v >= 1, ">= 1 (inf = the capacity)"),
    "prune_threshold": (lambda v: 0 <= v < 1, "in [0, 1)"),
    "max_misses": (lambda v: v >= 1, ">= 1 (inf = never reset)"),
    "context_patience": (lambda v: v > 0, "> 0 (inf = off)"),
}


def parse_set(items: list[str] | None) -> dict[str, float]:
    """``["name=value", ...]`` -> ``{name: float}``, checked against the Params fields.

    Example:
        >>> parse_set(["gate=16", "max_misses=inf"])
        {'gate': 16.0, 'max_misses': inf}
    """
    from mhekf_jax.core.params import Params

    out: dict[str, float] = {}
    for item in items or []:
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise CLIError(f"--set expects name=value, got {item!r}")
        if name not in Params._fields:
            raise CLIError(f"--set: unknown parameter {name!r}; known: {', '.join(Params._fields)}")
        try:
            v = float(value)
        except ValueError:
            raise CLIError(f"--set {name}: expected a number, got {value!r}") from None
        check, what = _SET_DOMAIN.get(name, (lambda v: True, ""))
        if math.isnan(v) or not check(v):
            raise CLIError(f"--set {name}: must be {what}, got {value!r}")
        out[name] = v
    return out


def check_output(path: str, allowed: tuple[str, ...], what: str = "-o") -> None:
    """Refuse an output path before the long work: wrong extension (2), unwritable (1)."""
    p = Path(path)
    if p.suffix.lower() not in allowed:
        raise CLIError(f"{what} {path!r} must end in {', '.join(allowed)}")
    if p.is_dir():
        raise CLIError(f"{what} {path!r} is a folder; give a file name")
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise CLIError(f"cannot write {path}: {one_line(e)}", 1) from None
    if not os.access(p.parent, os.W_OK):
        raise CLIError(f"cannot write {path}: its folder is not writable", 1)


# ---------------------------------------------------------------------------------------------
# loading inputs (every failure is bad input: exit 2)


def read_dets(path: str, **kw):
    from mhekf_jax.io import load_detections

    p = Path(path)
    if not p.exists():
        raise CLIError(f"detections file not found: {path}")
    if p.is_dir():
        raise CLIError(f"detections path is a folder, not a file: {path}")
    try:
        return load_detections(p, **kw)
    except Exception as e:  # any failure to parse the file is bad input
        msg = about("cannot load detections", path, e)
        raise CLIError(msg.replace("pass image_size=(W, H)", "pass --image-size WxH")) from None


def read_video(path: str, fps: float | None = None):
    from mhekf_jax.viz.video import open_video

    try:
        return open_video(path, fps=fps)
    except ValueError as e:
        raise CLIError(str(e)) from None


def read_track(path: str, num_frames: int | None = None):
    from mhekf_jax.io.tracks import load_track

    try:
        return load_track(path, num_frames=num_frames)
    except FileNotFoundError:
        raise CLIError(f"track file not found: {path}") from None
    except Exception as e:  # any failure to parse the file is bad input
        raise CLIError(about("malformed track", path, e)) from None


def read_gt(path: str, target_id: int | None):
    from mhekf_jax.data.groundtruth import load_groundtruth

    if not Path(path).exists():
        raise CLIError(f"ground truth not found: {path}")
    try:
        return load_groundtruth(path, target_id=target_id)
    except Exception as e:  # any failure to parse the file is bad input
        msg = about("bad ground truth", path, e).replace("pass target_id=", "pass --id N")
        raise CLIError(msg) from None


def align_gt(gt, t_len: int, progress: Progress):
    import numpy as np

    if len(gt) > t_len:
        if np.isfinite(gt[t_len:]).any():
            progress.note(
                f"warning: the ground truth covers {len(gt)} frames, the track "
                f"{t_len}; evaluating the first {t_len}"
            )
        return gt[:t_len]
    if len(gt) < t_len:
        progress.note(
            f"warning: the ground truth covers {len(gt)} of the track's {t_len} "
            "frames; the rest are not counted"
        )
        pad = np.full((t_len - len(gt), 4), np.nan)
        return np.concatenate([gt, pad])
    return gt


def about(what: str, path, e: BaseException) -> str:
    """``what PATH: message``, without repeating the path when the message names it."""
    msg = one_line(e)
    return f"{what}: {msg}" if str(path) in msg else f"{what} {path}: {msg}"


def one_line(e: BaseException) -> str:
    if isinstance(e, OSError) and e.filename is not None:
        return f"{e.strerror or e}: {e.filename}"
    text = " ".join(str(e).split())
    return text or type(e).__name__


def metrics_table(rows: dict[str, dict[str, float]]) -> str:
    name_w = max(len(k) for k in rows)
    head = f"{'':{name_w}}  success AUC  precision@20px  mean IoU  frames lost"
    lines = [head]
    for name, m in rows.items():
        lines.append(
            f"{name:{name_w}}  {m['auc']:11.3f}  {m['precision20']:14.3f}  "
            f"{m['mean_iou']:8.3f}  {int(m['frames_lost']):11d}"
        )
    return "\n".join(lines)


def example(text: str) -> str:
    return "example:\n  " + "\n  ".join(text.strip().splitlines())
