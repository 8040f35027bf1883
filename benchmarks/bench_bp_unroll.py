"""Is the belief propagation's loop cheaper unrolled? (issue 24: "context_iters unrolled or not")

The library's inner jit for the defaults (capacity 16, M = 16, T = 300, default regimes) with
K = 0, K = 16 as it is (``lax.fori_loop`` over `FilterConfig.context_iters`), and K = 16 with
the loop unrolled (``unroll=True``, by re-executing `context.messages`' source with that
change in the module, this process only). Compiled ahead of time with the elemental emitters;
run interleaved, median µs per frame. Run with the command's thread setting::

    PJRT_NPROC=1 python benchmarks/bench_bp_unroll.py
"""

from __future__ import annotations

import inspect
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import harness as hz  # noqa: E402
import jax  # noqa: E402
import numpy as np  # noqa: E402

import mhekf_jax as mk  # noqa: E402
from mhekf_jax.core import context as context_module  # noqa: E402
from mhekf_jax.core import filter as filter_module  # noqa: E402

FRAMES = 300
LOOP = "(nu, rest)\n    )"  # the end of `context.messages`' fori_loop call


def main() -> int:
    dets, target = hz.make_detections(FRAMES, 16)
    p = mk.Params.default(dets.image_size)
    args = (dets.boxes, dets.scores, dets.valid, p, np.asarray(target[0], np.float32))

    def compiled(k):
        cfg = filter_module.make_config(16, "pda", None, 0, "auto", k, regimes=mk.DEFAULT_REGIMES)
        jax.clear_caches()
        t = time.perf_counter()
        lowered = filter_module._track_arrays.plain.lower(
            *args, config=cfg, has_init=True, outputs=("map_box",)
        )
        exe = lowered.compile(compiler_options={"xla_cpu_use_fusion_emitters": False})
        return exe, time.perf_counter() - t

    fns = {"K=0": compiled(0), "K=16 loop": compiled(16)}
    src = inspect.getsource(context_module.messages)
    assert LOOP in src, "messages' loop changed: update this benchmark"
    exec(src.replace(LOOP, "(nu, rest), unroll=True\n    )"), context_module.__dict__)
    fns["K=16 unrolled"] = compiled(16)
    times = {k: [] for k in fns}
    for _ in range(11):
        for k, (f, _) in fns.items():
            t = time.perf_counter()
            jax.block_until_ready(f(*args))
            times[k].append(time.perf_counter() - t)
    for k, (_, c) in fns.items():
        print(f"{k}: compile {c:.2f} s, {np.median(times[k]) / FRAMES * 1e6:.1f} µs/frame")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
