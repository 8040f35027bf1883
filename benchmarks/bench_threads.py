"""Can a per-computation XLA option replace ``PJRT_NPROC=1``? (issue 24)

SPEC mode (``Params.spec_default``, context 0), capacity 64, M = 16, T = 300: the library's
inner jit lowered once and compiled with three option sets (the elemental emitters alone, plus
``xla_cpu_enable_concurrency_optimized_scheduler=False``, plus
``xla_cpu_multi_thread_eigen=False``), repetitions interleaved in one process; run once plain
and once with ``PJRT_NPROC=1`` in the environment::

    python benchmarks/bench_threads.py
    PJRT_NPROC=1 python benchmarks/bench_threads.py
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import harness as hz  # noqa: E402
import jax  # noqa: E402
import numpy as np  # noqa: E402

import mhekf_jax as mk  # noqa: E402
from mhekf_jax.core import filter as filter_module  # noqa: E402

EMIT = {"xla_cpu_use_fusion_emitters": False}
OPTIONS = {
    "emitters": EMIT,
    "emitters + no concurrency scheduler": {
        **EMIT, "xla_cpu_enable_concurrency_optimized_scheduler": False},
    "emitters + single-threaded Eigen": {**EMIT, "xla_cpu_multi_thread_eigen": False},
}  # fmt: skip


def main() -> int:
    frames = 300
    dets, target = hz.make_detections(frames, 16)
    p = mk.Params.spec_default(dets.image_size)
    cfg = filter_module.make_config(64, "pda", None, 0, "auto", 0, regimes=mk.DEFAULT_REGIMES)
    args = (dets.boxes, dets.scores, dets.valid, p, np.asarray(target[0], np.float32))
    lowered = filter_module._track_arrays.plain.lower(*args, config=cfg, has_init=True)
    fns = {k: lowered.compile(compiler_options=o) for k, o in OPTIONS.items()}
    times = {k: [] for k in fns}
    for _ in range(15):
        for k, f in fns.items():
            t = time.perf_counter()
            jax.block_until_ready(f(*args))
            times[k].append(time.perf_counter() - t)
    print(f"PJRT_NPROC={os.environ.get('PJRT_NPROC', '(unset)')}")
    for k, v in times.items():
        print(f"{k}: {np.median(v) / frames * 1e6:.1f} µs/frame")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
