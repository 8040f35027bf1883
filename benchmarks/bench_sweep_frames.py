"""`sweep(..., pad_frames=True)`: sweeps of many sequence lengths in one process (issue 24);
and `fit`'s default path against the commit before.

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
- **same metrics**: the largest difference of every metric between the two loops;
- **fit**: `fit` now pads M to its `bucket_size` on the host (its `track` pads to the same
  bucket inside the trace): on two synthetic scenarios (M = 6 and M = 13, T = 25 and 23), an
  evidence fit and a ground-truth fit of 3 steps each (capacity 4), the losses, evidences,
  tracking losses and gradient norms of this tree's default fit against the commit before's
  (``BENCH_BEFORE``, default f8b60ef, imported as a renamed copy by
  `harness.renamed_package`) with `np.array_equal`, and the largest difference of
  ``pad_frames=True`` from the default.

Run from the repository root::

    python benchmarks/bench_sweep_frames.py          # about 5 minutes on 2 cores

Writes ``benchmarks/results/bench_sweep_frames.md`` and ``.json``.
"""

from __future__ import annotations

import os
import platform
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import harness  # noqa: E402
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
BEFORE = os.environ.get("BENCH_BEFORE", "f8b60ef")  # main before sweep's and fit's padding
FIT_CASES = ((2, 25, 6), (3, 23, 13))  # (seed, T, M) of the "distractors" scenario
FIT_KW = dict(steps=3, capacity=4, fields=["meas_rel_pos", "accel_rel_pos"], progress=False)


def cut(case: SweepCase, t: int) -> SweepCase:
    return SweepCase(case.dets.slice_frames(0, t), case.gt[:t], case.init_box)


def tiled(case: SweepCase, t: int) -> SweepCase:
    """The case repeated along time to t frames (`harness.tiled`), its ground truth too."""
    reps = -(-t // case.dets.num_frames)
    return SweepCase(
        harness.tiled(case.dets, t), np.concatenate([case.gt] * reps)[:t], case.init_box
    )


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


def fit_runs(module, pad=None):
    """Every fit of `FIT_CASES` (evidence, then ground truth): (loss, log_evidence,
    tracking_loss, grad_norm) each."""
    out = []
    for seed, t, m in FIT_CASES:
        d, gt = mk.synthetic.make_scenario("distractors", seed=seed, num_frames=t, max_detections=m)
        dets = module.Detections(d.boxes, d.scores, d.valid, d.image_size, fps=d.fps)
        for extra in ({}, {"gt": gt}):
            kw = {**FIT_KW, **extra} if pad is None else {**FIT_KW, **extra, "pad_frames": pad}
            r = module.fit(dets, init_box=gt[0], **kw)
            out.append((r.loss, r.log_evidence, r.tracking_loss, r.grad_norm))
    return out


def fit_check() -> dict:
    before = harness.before_package(BEFORE)
    old, new, padded = fit_runs(before), fit_runs(mk), fit_runs(mk, pad=True)
    same = all(
        np.array_equal(a, b, equal_nan=True)
        for ra, rb in zip(old, new, strict=True)
        for a, b in zip(ra, rb, strict=True)
    )
    pad_diff = max(
        float(np.nanmax(np.abs(a - b))) if np.isfinite(a).any() else 0.0
        for ra, rb in zip(new, padded, strict=True)
        for a, b in zip(ra, rb, strict=True)
    )
    return {"before": BEFORE, "same_as_before": same, "pad_frames_max_difference": pad_diff}


def main() -> int:
    started = time.strftime("%Y-%m-%dT%H:%M:%S")
    fits = fit_check()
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
    rep = {
        "started": started, "rounds": rounds, "max_metric_difference": diffs, "steady": states,
        "fit": fits,
    }  # fmt: skip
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
        f"**fit** (the default path against {fits['before']}, every loss, evidence, tracking "
        "loss and gradient norm of four fits): "
        + ("equal bit for bit" if fits["same_as_before"] else "**not equal**")
        + "; `pad_frames=True` differs from the default by at most "
        + f"{fits['pad_frames_max_difference']:.2g}.",
        "",
    ]
    harness.write_results("bench_sweep_frames", rep, "\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
