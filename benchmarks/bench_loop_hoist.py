"""XLA:CPU's small-while-loop hoisting for the filter's scan: a process setting (issue 24, item 2).

XLA:CPU (jaxlib 0.10) runs a while loop as one compiled kernel when its body moves less than
``xla_cpu_small_while_loop_byte_threshold`` bytes per iteration, and otherwise as a sequence
of thunks, one per fused operation, dispatched by its runtime. The filter's scan body is far
above the default threshold. The option lives in ``xla_backend_extra_options``, a map that
``jax.jit(..., compiler_options=...)`` refuses ("is not a valid message value"), so only a
process can set it, through ``XLA_FLAGS``; the library sets nothing.

This script measures `mhekf_jax.track` (the library's own per-computation options, the
defaults of each mode) in fresh processes under four environments, alternating, in rounds:
plain; ``XLA_FLAGS=--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=1e9``;
``PJRT_NPROC=1`` (what ``mhekf track`` sets); and both. Configurations: SPEC mode
(``Params.spec_default``, context 0) at capacity x M = 1 x 1, 64 x 16 and 256 x 16, and the
defaults (context 16) at 16 x 16 and 64 x 16; T = 300, random detections (80 % valid).
Per configuration: the first call (compile and run) and the median of 7 runs once compiled,
in µs per frame; every environment's boxes must equal the plain one's bit for bit.

    python benchmarks/bench_loop_hoist.py            # ~3 min on 2 cores

Writes ``benchmarks/results/bench_loop_hoist.md`` and ``.json``.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import harness  # noqa: E402

HOIST = "--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=1000000000"
ENVS = {
    "plain": {},
    "hoist": {"XLA_FLAGS": HOIST},
    "PJRT_NPROC=1": {"PJRT_NPROC": "1"},
    "PJRT_NPROC=1 + hoist": {"PJRT_NPROC": "1", "XLA_FLAGS": HOIST},
}
CONFIGS = [  # (label, capacity, M, context)
    ("SPEC 1x1", 1, 1, 0),
    ("SPEC 64x16", 64, 16, 0),
    ("SPEC 256x16", 256, 16, 0),
    ("defaults 16x16 (K = 16)", 16, 16, 16),
    ("defaults 64x16 (K = 16)", 64, 16, 16),
]
FRAMES = 300
REPEATS = 7
ROUNDS = 3


def child() -> None:
    """One process: every configuration's first call and steady time; JSON on stdout."""
    import jax

    import mhekf_jax as mk

    out = {}
    for label, cap, m, ctx in CONFIGS:
        rng = np.random.default_rng(cap + m)
        b = np.zeros((FRAMES, m, 4), np.float32)
        b[..., :2] = rng.uniform(50, 500, (FRAMES, m, 2))
        b[..., 2:] = rng.uniform(20, 80, (FRAMES, m, 2))
        dets = mk.Detections.from_arrays(
            b, rng.uniform(0.2, 1, (FRAMES, m)), rng.uniform(size=(FRAMES, m)) < 0.8,
            image_size=(640, 480), fps=25.0,
        )  # fmt: skip
        params = mk.Params.spec_default((640, 480)) if ctx == 0 else None
        kw = dict(capacity=cap, context=ctx, model="cv" if ctx == 0 else None)
        t0 = time.perf_counter()
        first = jax.block_until_ready(mk.track(dets, params, **kw))
        first_s = time.perf_counter() - t0
        times = []
        for _ in range(REPEATS):
            t0 = time.perf_counter()
            jax.block_until_ready(mk.track(dets, params, **kw))
            times.append(time.perf_counter() - t0)
        box = np.asarray(first.map_box)
        out[label] = {
            "first_s": first_s,
            "us_per_frame": float(np.median(times)) / FRAMES * 1e6,
            "box_sum": float(np.nansum(box.astype(np.float64))),
            "box_sha256": hashlib.sha256(box.tobytes()).hexdigest(),
        }
    print(json.dumps(out))


def run_env(extra: dict) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "PJRT_NPROC")}
    env.update(extra)
    r = subprocess.run(
        [sys.executable, __file__, "--child"], env=env, capture_output=True, text=True,
        timeout=900,
    )  # fmt: skip
    if r.returncode != 0:
        raise RuntimeError(r.stderr[-2000:])
    return json.loads(r.stdout.strip().splitlines()[-1])


def main() -> int:
    started = time.strftime("%Y-%m-%dT%H:%M:%S")
    runs = {name: [] for name in ENVS}
    for _ in range(ROUNDS):
        for name, extra in ENVS.items():
            runs[name].append(run_env(extra))
            print(name, "done", flush=True)
    rows = []
    same = True
    for label, *_ in CONFIGS:
        ref = runs["plain"][0][label]["box_sha256"]
        cells = []
        for name in ENVS:
            firsts = [r[label]["first_s"] for r in runs[name]]
            steady = [r[label]["us_per_frame"] for r in runs[name]]
            same &= all(r[label]["box_sha256"] == ref for r in runs[name])
            cells.append((float(np.median(firsts)), float(np.median(steady))))
        rows.append((label, cells))
    base = {label: cells[0] for label, cells in rows}
    lines = [
        "# XLA:CPU's small-while-loop hoisting for the filter's scan (a process setting)",
        "",
        f"Command: `python benchmarks/bench_loop_hoist.py`; started {started}; "
        f"{platform.machine()}, {os.cpu_count()} CPUs (shared), JAX "
        f"{__import__('jax').__version__}. Fresh processes, the four environments alternating, "
        f"{ROUNDS} rounds; medians over the rounds. T = {FRAMES}; steady = median of "
        f"{REPEATS} runs once compiled. The protocol is the script's docstring.",
        "",
        "| configuration | "
        + " | ".join(f"{n}: first call (s) / µs per frame" for n in ENVS)
        + " |",
        "|---|" + "---:|" * len(ENVS),
    ]
    for label, cells in rows:
        b = base[label][1]
        txt = [f"{f:.2f} / {s:.1f} ({s / b:.2f}x)" for f, s in cells]
        lines.append(f"| {label} | " + " | ".join(txt) + " |")
    lines += [
        "",
        "Boxes bit for bit the same in every environment: " + ("yes" if same else "**no**"),
        "",
    ]
    harness.write_results("bench_loop_hoist", {"started": started, "runs": runs}, "\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    if "--child" in sys.argv:
        child()
    else:
        raise SystemExit(main())
