"""The frame axis padded to its bucket (issue 24, item 3): many lengths in one process.

A user who tracks many sequences in one process (a notebook, an evaluation over sequences and
starting frames) or one ``mhekf track`` after another (the persistent compilation cache)
compiles the filter once per distinct length T. With ``pad_frames=True`` (what the ``mhekf``
command passes) host calls run T as `mhekf_jax.core.detections.frame_bucket` of it and cut the
outputs back. This benchmark, in one process, side by side with the commit before
(``BENCH_BEFORE``, default 5ba859a, imported as a renamed copy by `harness.renamed_package`):

- **many lengths**: TUD-Campus's first T frames for T = 56 ... 71 (16 lengths, 4 buckets),
  `track` (the defaults, capacity 16, ``init_box`` the first frame's first detection) and
  `track_adaptive` (its default grid of 18 settings, capacity 16), every length once: the
  loop's wall time, compiles included, the commit before against ``pad_frames=True``; two
  rounds, the order swapped, JAX's caches cleared before each loop;
- **steady state**: what the padding costs a warm `track` call (µs per frame, median of
  alternating repetitions) at T = 129 (run as 144, the most padding a bucket adds) and
  T = 300 (run as 320): the commit before, this tree's default (no padding) and
  ``pad_frames=True``;
- **same outputs**: every output of the commit before's `track`, `track_objects` and
  `track_adaptive` and of ``pad_frames=True``'s, at lengths that are padded, compared with
  `np.array_equal`.

Run from the repository root::

    python benchmarks/bench_frame_buckets.py            # about 4 minutes on 2 cores
    python benchmarks/bench_frame_buckets.py --quick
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

DEFAULT_BEFORE = "5ba859a"  # main before the frame buckets
BEFORE = os.environ.get("BENCH_BEFORE", DEFAULT_BEFORE)
SEQUENCE = ROOT.parent / "shared" / "data" / "mot15-tud" / "TUD-Campus" / "det" / "det.txt"


def loop(variant, lengths, which):
    """Wall seconds of one call per length (compiles included)."""
    pkg, dets, kw = variant
    start = time.perf_counter()
    for t in lengths:
        d = dets.slice_frames(0, t)
        box = np.asarray(d.boxes[0][0])
        if which == "track":
            out = pkg.track(d, capacity=16, init_box=box, **kw)
        else:
            out = pkg.track_adaptive(d, capacity=16, init_box=box, **kw).track
        jax.block_until_ready(out.map_box)
    return time.perf_counter() - start


def steady(variants, t, reps):
    """Median µs per frame of a warm `track` of the sequence tiled to t frames, per variant
    (each package with its own `Detections`), and the median over repetitions of each
    variant's time over the first variant's in the same repetition."""
    reps_of = {name: [] for name in variants}
    calls = {}
    for name, (pkg, dets, kw) in variants.items():
        d = harness.tiled(dets, t)
        box = np.asarray(d.boxes[0][0])
        calls[name] = lambda pkg=pkg, d=d, box=box, kw=kw: jax.block_until_ready(
            pkg.track(d, capacity=16, init_box=box, **kw)
        )
        calls[name]()  # compile
    for _ in range(reps):
        for name, call in calls.items():
            s = time.perf_counter()
            call()
            reps_of[name].append(time.perf_counter() - s)
    first = next(iter(variants))
    us = {name: 1e6 * statistics.median(v) / t for name, v in reps_of.items()}
    ratio = {
        name: statistics.median(a / b for a, b in zip(v, reps_of[first], strict=True))
        for name, v in reps_of.items()
    }
    return us, ratio


def same_outputs(variants, lengths):
    """For each call, whether every output field of two variants is equal, bit for bit, at
    every length: `track`, `track_objects` (K = 16) and `track_adaptive` (its track and its
    chosen setting)."""

    def calls(pkg, d, kw):
        box = np.asarray(d.boxes[0][0])
        adaptive = pkg.track_adaptive(d, capacity=16, init_box=box, **kw)
        return {
            "track": tuple(pkg.track(d, capacity=16, init_box=box, **kw)),
            "track_objects": tuple(pkg.track_objects(d, objects=16, **kw)),
            "track_adaptive": (*adaptive.track, np.asarray(adaptive.index)),
        }

    same = {"track": True, "track_objects": True, "track_adaptive": True}
    for t in lengths:
        a, b = (calls(pkg, harness.tiled(dets, t), kw) for pkg, dets, kw in variants)
        for name in same:
            same[name] = same[name] and harness.same_outputs(a[name], b[name])
    return same


def main() -> int:
    args, command, start = harness.cli(__doc__.splitlines()[0])
    if BEFORE != DEFAULT_BEFORE:
        command = f"BENCH_BEFORE={BEFORE} {command}"
    old = harness.before_package(BEFORE)
    dets = mk.io.load_detections(SEQUENCE)
    old_dets = old.io.load_detections(SEQUENCE)
    lengths = list(range(57, 61)) if args.quick else list(range(56, 72))
    buckets = sorted({frame_bucket(t) for t in lengths})
    variants = {
        "before": (old, old_dets, {}),
        "after": (mk, dets, {}),
        "after, pad_frames": (mk, dets, {"pad_frames": True}),
    }
    loads, walls = [], []
    for r, order in enumerate((("before", "after, pad_frames"), ("after, pad_frames", "before"))):
        row = {}
        for which in ("track", "track_adaptive"):
            for name in order:
                jax.clear_caches()
                row[(which, name)] = loop(variants[name], lengths, which)
                harness.log(f"round {r + 1} {which} {name}: {row[(which, name)]:.1f} s")
        walls.append(row)
        loads.append(harness.load_avg())
    reps = 3 if args.quick else 21
    cells = (129,) if args.quick else (129, 300)
    per_frame, ratios = {}, {}
    for t in cells:
        per_frame[t], ratios[t] = steady(variants, t, reps)
        harness.log(f"T={t}: " + ", ".join(f"{k} {v:.1f}" for k, v in per_frame[t].items()))
    loads.append(harness.load_avg())
    checked = [t for t in lengths if frame_bucket(t) != t][:3] + [129]  # each padded
    same = same_outputs([variants["before"], variants["after, pad_frames"]], checked)
    wall = time.perf_counter() - start
    lines = [
        harness.header_md(
            "The frame axis padded to its bucket: many lengths in one process",
            "What does a loop over sequences of many lengths cost with T padded to "
            "`frame_bucket(T)`, against the commit before, and what do the empty frames cost "
            "per frame?",
            command,
            harness.machine_info(),
            wall,
            loads,
        ),
        f"Before: `{BEFORE}` (a renamed copy in the same process). TUD-Campus's first T frames, "
        f"T = {lengths[0]} ... {lengths[-1]} ({len(lengths)} lengths, buckets "
        f"{', '.join(map(str, buckets))}), one call per length, JAX's caches cleared before "
        "each loop; capacity 16, the defaults (context 16, the motion regimes), `init_box` the "
        "first frame's first detection; `track_adaptive` with its default grid (18 settings). "
        "*After* is this tree with `pad_frames=True`.",
        "",
        "| round | call | before (s) | after (s) | after / before |",
        "|---|---|---:|---:|---:|",
    ]
    for r, row in enumerate(walls):
        for which in ("track", "track_adaptive"):
            b, a = row[(which, "before")], row[(which, "after, pad_frames")]
            lines.append(f"| {r + 1} | `{which}` | {b:.1f} | {a:.1f} | {a / b:.2f}x |")
    lines += [
        "",
        f"Steady state, a warm `track` (capacity 16, the defaults, every output), the sequence "
        f"tiled to T frames, µs per frame, median of {reps} alternating repetitions; the ratios "
        "are the medians of the per-repetition ratios:",
        "",
        "| T | runs as | before | after, default | after, `pad_frames=True` | default / before "
        "| padded / default |",
        "|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for t, v in per_frame.items():
        b, a, p = v["before"], v["after"], v["after, pad_frames"]
        r = ratios[t]
        lines.append(
            f"| {t} | {frame_bucket(t)} | {b:.1f} | {a:.1f} | {p:.1f} | {r['after']:.2f}x "
            f"| {r['after, pad_frames'] / r['after']:.2f}x |"
        )
    lines += [
        "",
        f"The commit before against `pad_frames=True`, T = {', '.join(map(str, checked))} "
        "(each padded), every output field compared with `np.array_equal`: "
        + "; ".join(
            f"`{k}` {'equal, bit for bit' if v else '**not equal**'}" for k, v in same.items()
        )
        + " (`track_adaptive`: its track and the index of its chosen setting; `track_objects` "
        "with 16 objects).",
    ]
    payload = {
        "command": command,
        "machine": harness.machine_info(),
        "before": BEFORE,
        "lengths": lengths,
        "checked_lengths": checked,
        "buckets": buckets,
        "loop_s": [{f"{w}/{n}": v for (w, n), v in row.items()} for row in walls],
        "us_per_frame": {str(t): v for t, v in per_frame.items()},
        "ratio_to_before": {str(t): v for t, v in ratios.items()},
        "same_outputs": same,
    }
    harness.write_results(harness.result_name(__file__, args.quick), payload, "\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
