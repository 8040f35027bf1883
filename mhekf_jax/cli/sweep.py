"""``mhekf sweep``: a parameter sweep of one sequence from files, with a table and a heatmap.

::

    mhekf sweep DETS --gt GT --grid grid.json [--capacity 16] [--assoc pda]
                [--init-box x,y,w,h | --init-from-gt] [--id N] [--heatmap AXIS1,AXIS2]
                [--metric auc] [--image-size W,H] [--fps F] [--chunk-size C] [-o OUTDIR]

``grid.json`` maps Params field names to lists of values, e.g. ``{"meas_std_pos": [2, 4, 8],
"gate": [9, 16, 1e9]}``; the sweep runs their full product. ``GT`` is any ground truth
`mhekf_jax.data.groundtruth.load_groundtruth` reads (``--id`` picks the MOT track id).
``--init-box`` is the target's top-left box in frame 0; ``--init-from-gt`` starts from the
first ground-truth box and keeps only the frames the ground truth spans (the single-target
protocol). Writes ``OUTDIR/sweep_results.md`` and ``.csv`` (best first) and, with
``--heatmap``, ``OUTDIR/sweep_heatmap.png`` (the best metric over the other axes for each
pair of values). Exit status (as every ``mhekf`` command): 0 done, 2 bad usage or bad input
(a missing or malformed file, an unknown grid field), 1 a runtime failure (a write that
fails); errors are one line ``mhekf sweep: error: ...`` on stderr.

Example:
    >>> import argparse
    >>> sub = argparse.ArgumentParser(prog="mhekf").add_subparsers()
    >>> p = add_parser(sub)
    >>> a = p.parse_args(["d.txt", "--gt", "g.txt", "--grid", "grid.json", "--capacity", "8"])
    >>> a.capacity, a.assoc
    (8, 'pda')
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import sys
from pathlib import Path

import numpy as np

from mhekf_jax.cli.common import one_line
from mhekf_jax.core.filter import DEFAULT_CONTEXT

__all__ = ["add_parser", "run", "main", "write_heatmap"]

PROG = "mhekf sweep"


class UsageError(Exception):
    """Bad combination of arguments (exit 2)."""


def add_parser(
    subparsers, common: argparse.ArgumentParser | None = None
) -> argparse.ArgumentParser:
    """Add the ``sweep`` sub-command to an ``argparse`` subparsers object and return it.

    ``run`` becomes its handler (``func``). ``common``: the options `mhekf_jax.cli.main` gives
    every command (``--quiet``); without it (the stand-alone `main`) ``--quiet`` is added here.
    """
    p = subparsers.add_parser(
        "sweep",
        parents=[] if common is None else [common],
        help="sweep filter parameters against ground truth (table + heatmap)",
        description="Run the MHEKF for every setting of a parameter grid as one compiled, "
        "vmapped computation and score each against the ground truth.",
    )
    if common is None:
        p.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")
    p.add_argument("dets", metavar="DETS", help="detections file (.npz, MOT .txt, COCO .json)")
    p.add_argument("--gt", required=True, help="ground truth (OTB txt, MOT gt.txt, DAVIS folder)")
    p.add_argument("--grid", required=True, help="JSON file: Params field -> list of values")
    p.add_argument("--capacity", type=int, default=16, help="hypothesis slots (default 16)")
    p.add_argument("--assoc", choices=("pda", "paper"), default="pda")
    p.add_argument(
        "--context",
        type=int,
        default=DEFAULT_CONTEXT,
        metavar="K",
        help=f"context objects (default {DEFAULT_CONTEXT}; 0 = the SPEC filter)",
    )
    init = p.add_mutually_exclusive_group()
    init.add_argument(
        "--init-box", metavar="X,Y,W,H", help="target box (top-left, size) at frame 0"
    )
    init.add_argument(
        "--init-from-gt",
        action="store_true",
        help="start at the first ground-truth box, on the frames the GT spans",
    )
    p.add_argument("--id", type=int, default=None, help="MOT ground-truth track id")
    p.add_argument("--heatmap", metavar="AXIS1,AXIS2", help="two grid fields for a heatmap PNG")
    p.add_argument(
        "--metric",
        choices=("auc", "precision20", "mean_iou", "frames_lost"),
        default="auc",
        help="metric to rank and plot (default auc)",
    )
    p.add_argument(
        "--image-size", metavar="W,H", help="image size, for MOT files without seqinfo.ini"
    )
    p.add_argument("--fps", type=float, default=None, help="frame rate (MOT files)")
    p.add_argument("--chunk-size", type=int, default=2048, help="settings per compiled call")
    p.add_argument("--top", type=int, default=None, help="rows of the markdown table (all)")
    p.add_argument("-o", "--output", default=".", metavar="OUTDIR", help="output folder")
    p.set_defaults(func=run)
    return p


def _floats(text: str, n: int, what: str) -> list[float]:
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        raise UsageError(f"{what} must be {n} comma-separated numbers, got {text!r}") from None
    if len(vals) != n or not all(math.isfinite(v) for v in vals):
        raise UsageError(f"{what} must be {n} comma-separated finite numbers, got {text!r}")
    return vals


def _load_grid(path: str) -> dict[str, list[float]]:
    try:
        grid = json.loads(Path(path).read_text(encoding="utf-8"))
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON ({e})") from None
    if not isinstance(grid, dict) or not grid:
        raise ValueError(f"{path}: the grid must be a JSON object of field -> list of values")
    from mhekf_jax.core.params import Params

    for k, v in grid.items():
        if k not in Params._fields:
            raise ValueError(
                f"{path}: unknown Params field {k!r}; known: {', '.join(Params._fields)}"
            )
        if not isinstance(v, list) or not v:
            v = [v] if isinstance(v, int | float) and not isinstance(v, bool) else None
            if v is None:
                raise ValueError(f"{path}: field {k!r} must be a non-empty list of numbers")
            grid[k] = v
        if not all(isinstance(x, int | float) and not isinstance(x, bool) for x in grid[k]):
            raise ValueError(f"{path}: field {k!r} must be a list of numbers")
    return grid


def write_heatmap(result, axis1: str, axis2: str, path, metric: str = "auc") -> Path:
    """A heatmap PNG of ``result.pivot(axis1, axis2, metric)`` (matplotlib, Agg backend)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mhekf_jax.io import atomic_path

    v1, v2, table = result.pivot(axis1, axis2, metric)
    fig, ax = plt.subplots(figsize=(1.2 + 0.8 * len(v2), 1.2 + 0.6 * len(v1)))
    im = ax.imshow(table, cmap="viridis", aspect="auto", origin="lower")
    ax.set_xticks(range(len(v2)), [f"{v:g}" for v in v2], rotation=45)
    ax.set_yticks(range(len(v1)), [f"{v:g}" for v in v1])
    ax.set_xlabel(axis2)
    ax.set_ylabel(axis1)
    fmt = "{:.0f}" if metric == "frames_lost" else "{:.2f}"
    if table.size <= 400:
        mid = np.nanmean([np.nanmin(table), np.nanmax(table)])
        for i in range(len(v1)):
            for j in range(len(v2)):
                if np.isfinite(table[i, j]):
                    ax.text(
                        j,
                        i,
                        fmt.format(table[i, j]),
                        ha="center",
                        va="center",
                        fontsize=7,
                        color="k" if table[i, j] > mid else "w",
                    )
    others = [f for f in result.fields if f not in (axis1, axis2)]
    best = "min" if metric == "frames_lost" else "max"
    ax.set_title(f"{metric} ({best} over {', '.join(others)})" if others else metric, fontsize=9)
    fig.colorbar(im, ax=ax)
    fig.tight_layout()
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=120)
    plt.close(fig)
    return path


def run(args: argparse.Namespace) -> int:
    """Run ``mhekf sweep`` for parsed ``args``; returns the exit status (0, 1 or 2)."""
    from mhekf_jax.core.memory import InsufficientMemoryError

    try:
        return _run(args)
    except InsufficientMemoryError as e:  # refused before allocating: the settings are too big
        print(f"{PROG}: error: {e.message('--chunk-size (or --capacity)')}", file=sys.stderr)
        return 2
    except (UsageError, ValueError, TypeError, FileNotFoundError, IsADirectoryError) as e:
        print(f"{PROG}: error: {one_line(e)}", file=sys.stderr)
        return 2
    except (OSError, RuntimeError) as e:  # a write that fails, a backend that cannot run
        print(f"{PROG}: error: {one_line(e)}", file=sys.stderr)
        return 1


def _command(args) -> str:
    """The command line that reproduces ``args`` (for the results file)."""
    parts = [
        "mhekf",
        "sweep",
        args.dets,
        "--gt",
        args.gt,
        "--grid",
        args.grid,
        "--capacity",
        str(args.capacity),
        "--assoc",
        args.assoc,
    ]
    for flag, value in (
        ("--init-box", args.init_box),
        ("--id", args.id),
        ("--heatmap", args.heatmap),
        ("--image-size", args.image_size),
        ("--fps", args.fps),
        ("--top", args.top),
    ):
        if value is not None:
            parts += [flag, str(value)]
    if args.init_from_gt:
        parts.append("--init-from-gt")
    if args.metric != "auc":
        parts += ["--metric", args.metric]
    parts += ["-o", str(args.output)]
    return shlex.join(parts)


def _run(args) -> int:
    image_size = None
    if args.image_size:
        w, h = _floats(args.image_size, 2, "--image-size")
        image_size = (int(w), int(h))
    axes = None
    if args.heatmap:
        axes = [a.strip() for a in args.heatmap.split(",")]
        if len(axes) != 2 or axes[0] == axes[1]:
            raise UsageError(f"--heatmap needs two different grid fields, got {args.heatmap!r}")
    if args.capacity < 1:
        raise UsageError(f"--capacity must be >= 1, got {args.capacity}")
    if args.context < 0:
        raise UsageError(f"--context must be >= 0, got {args.context}")
    if args.chunk_size < 1:
        raise UsageError(f"--chunk-size must be >= 1, got {args.chunk_size}")
    init_box = None
    if args.init_box:
        x, y, w, h = _floats(args.init_box, 4, "--init-box")
        init_box = np.array([x + w / 2, y + h / 2, w, h])
    grid = _load_grid(args.grid)
    if axes:
        for a in axes:
            if a not in grid:
                raise UsageError(f"--heatmap axis {a!r} is not a field of the grid {list(grid)}")

    from mhekf_jax.analysis.sweep import single_target, sweep
    from mhekf_jax.data.groundtruth import load_groundtruth
    from mhekf_jax.io import atomic_paths, atomic_write_text, load_detections

    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)  # fail before the sweep, not after it
    dets = load_detections(args.dets, image_size=image_size, fps=args.fps)
    if dets.num_frames == 0:
        raise ValueError(f"{args.dets} has no frames: nothing to sweep")
    if not np.asarray(dets.valid).any() and not args.quiet:
        print(
            f"{PROG}: warning: {args.dets} has no detection: every setting tracks the same",
            file=sys.stderr,
        )
    gt = load_groundtruth(args.gt, target_id=args.id, num_frames=dets.num_frames)
    if args.init_from_gt:
        dets, gt, init_box = single_target(dets, gt)
    result = sweep(
        dets,
        gt,
        grid,
        capacity=args.capacity,
        assoc=args.assoc,
        init_box=init_box,
        chunk_size=args.chunk_size,
        context=args.context,
        progress=not args.quiet,
        pad_frames=True,  # one sweep per process: nearby lengths share the cached programs
    )

    t = result.timing
    head = (
        f"# mhekf sweep\n\nCommand: `{_command(args)}`\n\n"
        f"`{Path(args.dets).name}` vs `{Path(args.gt).name}`: "
        f"{t['num_settings']} settings, {dets.num_frames} frames, capacity {args.capacity}, "
        f"assoc {args.assoc}; {t['total_s']:.1f} s ({t['compile_s']:.1f} s compile) on "
        f"{t['num_devices']} {t['backend']} device(s).\n\n"
    )
    names = ["sweep_results.md", "sweep_results.csv"] + (["sweep_heatmap.png"] if axes else [])
    with atomic_paths(*(out / n for n in names)) as tmps:  # all of them, or none (a kill)
        table = result.to_table(sort_by=args.metric, top=args.top)
        atomic_write_text(tmps[0], head + table + "\n")
        atomic_write_text(tmps[1], result.to_table("csv", sort_by=args.metric))
        if axes:
            write_heatmap(result, axes[0], axes[1], tmps[2], args.metric)
    best = result.best(args.metric)
    print(
        f"best {args.metric} = {best[args.metric]:.4f} at "
        + ", ".join(f"{k}={v:g}" for k, v in best["setting"].items())
        + f" ({t['num_settings']} settings in {t['total_s']:.1f} s); wrote {out}"
    )
    return 0


def main(argv=None) -> int:
    """Stand-alone entry point: a parser with only ``sweep`` (no `configure_process`)."""
    parser = argparse.ArgumentParser(prog="mhekf")
    sub = parser.add_subparsers(dest="command", required=True)
    add_parser(sub)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
