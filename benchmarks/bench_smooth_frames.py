"""`smooth` with the frame axis padded to its bucket (issue 24, item 3): many lengths in one
process.

`mhekf_jax.smooth` is compiled for the sequence's length T, so a notebook that smooths the
tracks of many sequences (or of one sequence from many starting frames) compiles it once per
distinct T, even when the tracks came from ``track(..., pad_frames=True)``, which shares one
filter program per `mhekf_jax.core.detections.frame_bucket`. With ``pad_frames=True`` smooth
runs T as its bucket too (frames without a track appended, the outputs cut back). In one
process, side by side with the commit before (``BENCH_BEFORE``, default 4f65294, imported as a
renamed copy by `harness.renamed_package`):

- **many lengths**: TUD-Campus's first T frames for T = 56 ... 71 (16 lengths, 4 buckets),
  their tracks computed first (capacity 16, the defaults, ``pad_frames=True``, the first
  frame's first detection as ``init_box``; not timed), then one `smooth` per length, the full
  smoother and a fixed lag of 5: the loop's wall time, compiles included, the commit before
  against ``pad_frames=True``; two rounds, the order swapped, JAX's caches cleared before each
  loop;
- **steady state**: what the padding costs a warm `smooth` (µs per frame, median of
  alternating repetitions) at T = 129, run as 144 (the most padding a bucket adds);
- **same outputs**: every field of the commit before's `smooth` and of ``pad_frames=True``'s,
  at padded lengths, compared with `np.array_equal`.

Run from the repository root::

    python benchmarks/bench_smooth_frames.py            # about 2 minutes on 2 cores
    python benchmarks/bench_smooth_frames.py --quick
"""

from __future__ import annotations

import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import jax  # noqa: E402
import numpy as np  # noqa: E402

import mhekf_jax as mk  # noqa: E402
from benchmarks import harness  # noqa: E402
from mhekf_jax.core.detections import frame_bucket  # noqa: E402

DEFAULT_BEFORE = "4f65294"  # main before `smooth` took pad_frames
BEFORE = os.environ.get("BENCH_BEFORE", DEFAULT_BEFORE)
SEQUENCE = ROOT.parent / "shared" / "data" / "mot15-tud" / "TUD-Campus" / "det" / "det.txt"
LAGS = (None, 5)


def tracks(dets, lengths):
    """Per length: (the first T frames, the init box, their track), with this tree's `track`
    (``pad_frames=True``); the same inputs for both packages' `smooth`."""
    out = {}
    for t in lengths:
        d = dets.slice_frames(0, t)
        box = np.asarray(d.boxes[0][0])
        out[t] = (d, box, jax.tree.map(np.asarray, mk.track(d, capacity=16, init_box=box,
                                                             pad_frames=True)))  # fmt: skip
    return out


def smooth_of(pkg, dets, kw):
    """`pkg.smooth` of an item of `tracks`, on ``dets`` (``pkg``'s own `Detections` of the
    same sequence) cut to the item's length."""

    def call(item, lag):
        d, box, tr = item
        d = dets if d.num_frames == dets.num_frames else dets.slice_frames(0, d.num_frames)
        res = pkg.smooth(tr, d, lag=lag, init_box=box, **kw)
        return jax.block_until_ready(res)

    return call


def loop(call, items, lag):
    start = time.perf_counter()
    for item in items:
        call(item, lag)
    return time.perf_counter() - start


def main() -> int:
    args, command, start = harness.cli(__doc__.splitlines()[0])
    if BEFORE != DEFAULT_BEFORE:
        command = f"BENCH_BEFORE={BEFORE} {command}"
    old = harness.before_package(BEFORE)
    dets = mk.io.load_detections(SEQUENCE)
    lengths = list(range(57, 61)) if args.quick else list(range(56, 72))
    buckets = sorted({frame_bucket(t) for t in lengths})
    items = tracks(dets, lengths)
    old_dets = old.io.load_detections(SEQUENCE)
    variants = {
        "before": smooth_of(old, old_dets, {}),
        "after, pad_frames": smooth_of(mk, dets, {"pad_frames": True}),
    }
    walls, loads = [], []
    for r, order in enumerate((("before", "after, pad_frames"), ("after, pad_frames", "before"))):
        row = {}
        for lag in LAGS:
            for name in order:
                jax.clear_caches()
                row[(lag, name)] = loop(variants[name], list(items.values()), lag)
                harness.log(f"round {r + 1} lag {lag} {name}: {row[(lag, name)]:.2f} s")
        walls.append(row)
        loads.append(harness.load_avg())
    t_steady = 129
    steady_item = tracks(harness.tiled(dets, t_steady), [t_steady])[t_steady]
    steady = {
        "before": smooth_of(old, harness.tiled(old_dets, t_steady), {}),
        "after, pad_frames": smooth_of(mk, steady_item[0], {"pad_frames": True}),
    }
    reps = 5 if args.quick else 31
    times = {name: [] for name in variants}
    for call in steady.values():
        call(steady_item, None)  # compile
    for _ in range(reps):
        for name, call in steady.items():
            s = time.perf_counter()
            call(steady_item, None)
            times[name].append(time.perf_counter() - s)
    us = {name: 1e6 * statistics.median(v) / t_steady for name, v in times.items()}
    ratio = statistics.median(
        a / b for a, b in zip(times["after, pad_frames"], times["before"], strict=True)
    )
    loads.append(harness.load_avg())
    checked = [t for t in lengths if frame_bucket(t) != t][:3] + [t_steady]
    pairs = [(variants, items[t]) for t in checked[:-1]] + [(steady, steady_item)]
    same = {
        str(lag): all(
            harness.same_outputs(calls["before"](item, lag), calls["after, pad_frames"](item, lag))
            for calls, item in pairs
        )
        for lag in LAGS
    }
    wall = time.perf_counter() - start
    lines = [
        harness.header_md(
            "`smooth` with the frame axis padded to its bucket: many lengths in one process",
            "What does a loop of `smooth` over sequences of many lengths cost with T padded to "
            "`frame_bucket(T)`, against the commit before, and what do the empty frames cost?",
            command,
            harness.machine_info(),
            wall,
            loads,
        ),
        f"Before: `{BEFORE}` (a renamed copy in the same process). TUD-Campus's first T frames, "
        f"T = {lengths[0]} ... {lengths[-1]} ({len(lengths)} lengths, buckets "
        f"{', '.join(map(str, buckets))}), their tracks computed first (capacity 16, the "
        "defaults, `pad_frames=True`, not timed), then one `smooth` per length, JAX's caches "
        "cleared before each loop. *After* is this tree with `pad_frames=True`.",
        "",
        "| round | smoother | before (s) | after (s) | after / before |",
        "|---|---|---:|---:|---:|",
    ]
    for r, row in enumerate(walls):
        for lag in LAGS:
            b, a = row[(lag, "before")], row[(lag, "after, pad_frames")]
            label = "full" if lag is None else f"fixed lag {lag}"
            lines.append(f"| {r + 1} | {label} | {b:.2f} | {a:.2f} | {a / b:.2f}x |")
    lines += [
        "",
        f"Steady state, a warm full `smooth` of the sequence tiled to T = {t_steady} frames "
        f"(run as {frame_bucket(t_steady)}), µs per frame, median of {reps} alternating "
        f"repetitions: before {us['before']:.1f}, after {us['after, pad_frames']:.1f} "
        f"(the median per-repetition ratio {ratio:.2f}x).",
        "",
        f"The commit before against `pad_frames=True`, T = {', '.join(map(str, checked))} "
        "(each padded), every field of the `SmoothResult` compared with `np.array_equal`: "
        + "; ".join(
            f"{'full' if k == 'None' else f'lag {k}'} "
            f"{'equal, bit for bit' if v else '**not equal**'}"
            for k, v in same.items()
        )
        + ".",
    ]
    payload = {
        "command": command,
        "machine": harness.machine_info(),
        "before": BEFORE,
        "lengths": lengths,
        "buckets": buckets,
        "loop_s": [{f"{lag}/{n}": v for (lag, n), v in row.items()} for row in walls],
        "steady_us_per_frame": us,
        "steady_ratio": ratio,
        "checked_lengths": checked,
        "same_outputs": same,
    }
    harness.write_results(harness.result_name(__file__, args.quick), payload, "\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
