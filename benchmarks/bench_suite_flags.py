"""What the test suite's XLA settings (tests/conftest.py) buy: compile and run time of `track`.

The suite is compile-bound: hundreds of small distinct configurations, each compiled once and
run on a few dozen frames. Each setting below runs in a fresh subprocess (XLA_FLAGS is read
when JAX starts): the first call of `mhekf_jax.track` (compile + run) with the defaults on a
50-frame synthetic sequence, and the median of 5 runs on 1,000 frames, alternating the
settings over 3 rounds (the machine is shared and noisy).

Writes ``benchmarks/results/bench_suite.md`` and ``.json``.

Run from the repository root::

    python benchmarks/bench_suite_flags.py      # about 2 minutes on 2 cores
"""

from __future__ import annotations

import datetime
import json
import os
import platform
import statistics
import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"

SETTINGS = {
    "JAX defaults": "",
    "elemental emitters": "--xla_cpu_use_fusion_emitters=false",
    "tests/conftest.py (emitters + LLVM -O0)": (
        "--xla_cpu_use_fusion_emitters=false --xla_backend_optimization_level=0"
    ),
}

CODE = textwrap.dedent(
    """
    import json, statistics, time, jax, mhekf_jax as mk
    short, gt = mk.synthetic.make_scenario("clutter", seed=0, num_frames=50)
    t = time.perf_counter()
    jax.block_until_ready(mk.track(short, capacity=16, init_box=gt[0]).map_box)
    first = time.perf_counter() - t
    long, gt2 = mk.synthetic.make_scenario("clutter", seed=0, num_frames=1000)
    jax.block_until_ready(mk.track(long, capacity=16, init_box=gt2[0]).map_box)
    runs = []
    for _ in range(5):
        t = time.perf_counter()
        jax.block_until_ready(mk.track(long, capacity=16, init_box=gt2[0]).map_box)
        runs.append(time.perf_counter() - t)
    print(json.dumps({"first_call_s": first, "run_1000_frames_s": statistics.median(runs)}))
    """
)


def one(flags: str) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "PJRT_NPROC")}
    if flags:
        env["XLA_FLAGS"] = flags
    out = subprocess.run(
        [sys.executable, "-c", CODE], env=env, capture_output=True, text=True, check=True, cwd=ROOT
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> int:
    rounds = {k: [] for k in SETTINGS}
    for _ in range(3):
        for name, flags in SETTINGS.items():
            rounds[name].append(one(flags))
            print(name, rounds[name][-1], flush=True)
    rows = {
        name: {
            m: statistics.median(r[m] for r in res) for m in ("first_call_s", "run_1000_frames_s")
        }
        for name, res in rounds.items()
    }
    base = rows["JAX defaults"]
    info = {
        "command": "python benchmarks/bench_suite_flags.py",
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cpus",
        "date": datetime.datetime.now().isoformat(timespec="seconds"),
        "settings": SETTINGS,
        "rows": rows,
    }
    lines = [
        "# The test suite's XLA settings (benchmarks/bench_suite_flags.py)",
        "",
        f"Command: `{info['command']}`; {info['machine']}, CPU, {info['date']}. Medians of 3 "
        "alternating rounds, each in a fresh process: the first `track` call (compile + run, "
        "defaults, capacity 16, 50 frames) and one run on 1,000 frames once compiled.",
        "",
        "| XLA_FLAGS | first call (s) | vs defaults | run, 1,000 frames (s) | vs defaults |",
        "|---|---|---|---|---|",
    ]
    for name, r in rows.items():
        lines.append(
            f"| {name} | {r['first_call_s']:.2f} | {r['first_call_s'] / base['first_call_s']:.2f}x "
            f"| {r['run_1000_frames_s']:.3f} | "
            f"{r['run_1000_frames_s'] / base['run_1000_frames_s']:.2f}x |"
        )
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "bench_suite.md").write_text("\n".join(lines) + "\n")
    (RESULTS / "bench_suite.json").write_text(json.dumps(info, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
