"""`sweep(..., pad_frames=True)`: sweeps of many sequence lengths in one process (issue 24).

`mhekf_jax.sweep` compiles its vmapped program for the frames it runs: the longest sequence's.
A loop of sweeps over sequences of other lengths (an evaluation over targets and starting
frames, a notebook) compiles once per distinct length. With ``pad_frames=True`` the frame axis
runs at `mhekf_jax.core.detections.frame_bucket` of it, and lengths of one bucket share one
program. In one process:

- **many lengths**: TUD-Campus's first target of at least 56 frames (`benchmarks/protocol.py`),
  cut to its first T frames for T = 40 ... 55 (16 lengths, 5 buckets), one sweep of 64
  settings (``accel_rel_pos`` x ``meas_rel_pos`` x ``meas_rel_size``, 4 x 4 x 4, over
  ``Params.default``; capacity 16, context 16) per length: the loop's wall time, compiles
  included, with and without the padding; two rounds, the order swapped, JAX's caches and the
  sweep's executables cleared before each loop;
- **steady state**: what the padding costs a sweep once compiled: ``timing["run_s"]`` per
  setting-frame (frames of the sequence, not of the bucket) of 256 settings at T = 129 (run
  as 144, the most a bucket adds) and T = 160 (a bucket's own length), median of alternating
  repetitions;
- **same metrics**: the largest difference of every metric between the two loops.

Run from the repository root::

    python benchmarks/bench_sweep_frames.py          # about 5 minutes on 2 cores

Writes ``benchmarks/results/bench_sweep_frames.md`` and ``.json``.
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import jax  # noqa: E402
import numpy as np  # noqa: E402
import protocol  # noqa: E402

import mhekf_jax as mk  # noqa: E402
from mhekf_jax.analysis import sweep as sweep_module  # noqa: E402
from mhekf_jax.analysis.sweep import METRICS, SweepCase  # noqa: E402
from mhekf_jax.core.detections import frame_bucket  # noqa: E402

LENGTHS = range(40, 56)
GRID = {
    "accel_rel_pos": [2.0, 4.0, 8.0, 16.0],
    "meas_rel_pos": [0.03, 0.05, 0.07, 0.1],
    "meas_rel_size": [0.1, 0.15, 0.2, 0.3],
}
BIG_GRID = {**GRID, "accel_rel_size": [0.25, 0.5, 1.0, 2.0]}  # 256 settings
KW = dict(capacity=16, context=16, progress=False)


def cut(case: SweepCase, t: int) -> SweepCase:
    d = case.dets
    dets = mk.Detections(
        d.boxes[:t], d.scores[:t], d.valid[:t], d.image_size, fps=d.fps,
        embeddings=None if d.embeddings is None else d.embeddings[:t],
    )  # fmt: skip
    return SweepCase(dets, case.gt[:t], case.init_box)


def tiled(case: SweepCase, t: int) -> SweepCase:
    """The case repeated along time to t frames (a longer real-looking sequence)."""
    reps = -(-t // case.dets.num_frames)
    d = case.dets
    dets = mk.Detections(
        np.concatenate([d.boxes] * reps)[:t], np.concatenate([d.scores] * reps)[:t],
        np.concatenate([d.valid] * reps)[:t], d.image_size, fps=d.fps,
    )  # fmt: skip
    return SweepCase(dets, np.concatenate([case.gt] * reps)[:t], case.init_box)


def clear() -> None:
    jax.clear_caches()
    sweep_module._EXECUTABLES.clear()


def loop(case: SweepCase, pad: bool):
    clear()
    t0 = time.perf_counter()
    results = [mk.sweep([cut(case, t)], grid=GRID, pad_frames=pad, **KW) for t in LENGTHS]
    wall = time.perf_counter() - t0
    compiles = sum(not r.timing["cached_executable"] for r in results)
    return wall, compiles, results


def steady(case: SweepCase, t: int, reps: int):
    long = tiled(case, t)
    for pad in (False, True):  # compile both first
        mk.sweep([long], grid=BIG_GRID, pad_frames=pad, **KW)
    per = {False: [], True: []}
    for _ in range(reps):
        for pad in (False, True):
            r = mk.sweep([long], grid=BIG_GRID, pad_frames=pad, **KW)
            per[pad].append(r.timing["run_s"] / (r.timing["num_settings"] * t) * 1e6)
    ratios = [b / a for a, b in zip(per[False], per[True], strict=True)]
    return {
        "T": t,
        "run_frames": frame_bucket(t),
        "unpadded_us": statistics.median(per[False]),
        "padded_us": statistics.median(per[True]),
        "ratio": statistics.median(ratios),
    }


def main() -> int:
    started = time.strftime("%Y-%m-%dT%H:%M:%S")
    case = next(c for c in protocol.cases("TUD-Campus") if c.dets.num_frames >= LENGTHS.stop)
    rounds = []
    diffs = {}
    for order in ((False, True), (True, False)):
        walls = {}
        for pad in order:
            wall, compiles, res = loop(case, pad)
            walls[pad] = (wall, compiles, res)
            print(f"pad_frames={pad}: {wall:.1f} s, {compiles} compiles", flush=True)
        for m in (*METRICS, "log_evidence"):
            d = max(
                float(np.max(np.abs(getattr(a, m) - getattr(b, m))))
                for a, b in zip(walls[False][2], walls[True][2], strict=True)
            )
            diffs[m] = max(diffs.get(m, 0.0), d)
        rounds.append({str(k): v[:2] for k, v in walls.items()})
    states = [steady(case, t, 7) for t in (129, 160)]
    rep = {"started": started, "rounds": rounds, "max_metric_difference": diffs, "steady": states}
    lines = [
        "# Sweeps of many sequence lengths in one process: `sweep(..., pad_frames=True)`",
        "",
        f"Command: `python benchmarks/bench_sweep_frames.py`; started {started}; "
        f"{platform.machine()}, {os.cpu_count()} CPUs (shared), JAX {jax.__version__}. "
        "The protocol is the script's docstring.",
        "",
        f"**Many lengths** (T = {LENGTHS.start} … {LENGTHS.stop - 1}, "
        f"{len({frame_bucket(t) for t in LENGTHS})} buckets; 64 settings, capacity 16, "
        "context 16; compiles included):",
        "",
        "| round | no padding | `pad_frames=True` | ratio |",
        "|---|---:|---:|---:|",
    ]
    for i, r in enumerate(rounds, 1):
        (a, ca), (b, cb) = r["False"], r["True"]
        lines.append(
            f"| {i} | {a:.1f} s ({ca} compiles) | {b:.1f} s ({cb} compiles) | {b / a:.2f}x |"
        )
    lines += [
        "",
        "**Steady state** (256 settings, µs per setting-frame of the sequence, median of 7 "
        "alternating repetitions; ratio: median of the per-repetition ratios):",
        "",
        "| T | frames run | no padding | `pad_frames=True` | ratio |",
        "|---:|---:|---:|---:|---:|",
    ]
    for s in states:
        lines.append(
            f"| {s['T']} | {s['run_frames']} | {s['unpadded_us']:.2f} | {s['padded_us']:.2f} "
            f"| {s['ratio']:.2f}x |"
        )
    lines += [
        "",
        "**Same metrics**: the largest difference between the two loops, over every length "
        "and setting: " + ", ".join(f"{m} {v:.2g}" for m, v in diffs.items()) + ".",
        "",
    ]
    res = ROOT / "benchmarks" / "results"
    (res / "bench_sweep_frames.json").write_text(json.dumps(rep, indent=1))
    tmp = res / "bench_sweep_frames.md.tmp"
    tmp.write_text("\n".join(lines))
    os.replace(tmp, res / "bench_sweep_frames.md")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
