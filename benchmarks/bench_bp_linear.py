"""Belief propagation in linear space against the log-space messages it replaced (issue 24).

`mhekf_jax.core.context.propagate` and `bethe_log_evidence` as they are (linear space,
`loo_sum`), against the log-space versions of commit 444c9cd (`loo_lse`, four exponentials or
logarithms per edge and iteration), re-executed from ``git show`` into the context module of
this process only. Both variants run `mhekf_jax.track` (capacity 16, T = 300, defaults,
`Params.default`) at M in {8, 16, 32} and context K in {0, 16, 32}, and `track_objects`
(K = 32 objects) at M = 32; the variants of a cell are compiled ahead of time and run
interleaved, 9 rounds, median µs per frame and the per-round ratio linear / log. K = 0 has no
belief propagation: its ratio shows the noise. Last, `mhekf_jax.sweep` of 256 settings
(capacity 16, M = 16, T = 100, K = 16), three runs of each variant alternating, median run
time per setting-frame (its compile excluded; the sweep row's µs are per setting-frame and
its ratio is of the medians). ::

    python benchmarks/bench_bp_linear.py            # ~1.5 min on 2 cores
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import harness as hz  # noqa: E402
import jax  # noqa: E402
import numpy as np  # noqa: E402

import mhekf_jax as mk  # noqa: E402
from mhekf_jax.analysis import objects as objects_module  # noqa: E402
from mhekf_jax.core import context as context_module  # noqa: E402
from mhekf_jax.core import filter as filter_module  # noqa: E402

OLD = "444c9cd"
FRAMES = 300
ROUNDS = 9
ROOT = Path(__file__).resolve().parents[1]


def old_functions() -> dict:
    """propagate, bethe_log_evidence and loo_lse of the old commit, as functions of a copy of
    the context module's namespace."""
    src = subprocess.run(
        ["git", "show", f"{OLD}:mhekf_jax/core/context.py"],
        cwd=ROOT, capture_output=True, text=True, check=True,
    ).stdout  # fmt: skip
    ns: dict = {"__name__": "old_context"}
    exec(compile(src, "old_context.py", "exec"), ns)
    return {k: ns[k] for k in ("propagate", "bethe_log_evidence")}


NEW = {k: getattr(context_module, k) for k in ("propagate", "bethe_log_evidence")}


def use(fns: dict) -> None:
    for k, f in fns.items():
        setattr(context_module, k, f)


def compiled_track(dets, box, k: int):
    p = mk.Params.default(dets.image_size, fps=30.0)
    cfg = filter_module.make_config(16, "pda", None, 0, "auto", k, regimes=mk.DEFAULT_REGIMES)
    args = (dets.boxes, dets.scores, dets.valid, p, np.asarray(box, np.float32))
    lowered = filter_module._track_arrays.plain.lower(*args, config=cfg, has_init=True)
    exe = lowered.compile(compiler_options={"xla_cpu_use_fusion_emitters": False})
    return lambda: exe(*args)


def compiled_objects(dets, k: int):
    p = mk.Params.default(dets.image_size, fps=30.0)
    cfg = objects_module._objects_config(k, 16, False, "pda", None, "auto")
    args = (dets.boxes, dets.scores, dets.valid, p, objects_module._NO_BOX, np.float32(0.5))
    lowered = objects_module._objects_arrays.plain.lower(
        *args, None, None, config=cfg, has_init=False
    )
    exe = lowered.compile(compiler_options={"xla_cpu_use_fusion_emitters": False})
    return lambda: exe(*args, None, None)


def main() -> int:
    t0 = time.perf_counter()
    old = old_functions()
    cells = [("track", m, k) for m in (8, 16, 32) for k in (0, 16, 32)]
    cells.append(("track_objects", 32, 32))
    rows = []
    loads = [hz.load_avg()]
    for what, m, k in cells:
        dets, target = hz.make_detections(FRAMES, m, seed=0)
        fns = {}
        for label, impl in (("log", old), ("linear", NEW)):
            use(impl)
            jax.clear_caches()
            fns[label] = (
                compiled_track(dets, target[0], k)
                if what == "track"
                else (compiled_objects(dets, k))
            )
            jax.block_until_ready(fns[label]())
        use(NEW)
        times = {label: [] for label in fns}
        for _ in range(ROUNDS):
            for label, f in fns.items():
                t = time.perf_counter()
                jax.block_until_ready(f())
                times[label].append(time.perf_counter() - t)
        ratio = float(np.median(np.array(times["linear"]) / np.array(times["log"])))
        us = {label: 1e6 * float(np.median(v)) / FRAMES for label, v in times.items()}
        rows.append((what, m, k, us["log"], us["linear"], ratio))
        loads.append(hz.load_avg())
        print(f"{what} M={m} K={k}: log {us['log']:.1f} µs, linear {us['linear']:.1f} µs, "
              f"ratio {ratio:.2f}", flush=True)  # fmt: skip
    # a vmapped sweep: 256 settings, capacity 16, M = 16, T = 100, K = 16, three runs each
    dets, target = hz.make_detections(100, 16, seed=1)
    base = mk.Params.default(dets.image_size, fps=30.0)
    grid = {"meas_rel_pos": list(np.linspace(0.02, 0.2, 256))}
    sweep_us = {"log": [], "linear": []}
    for _ in range(3):
        for label, impl in (("log", old), ("linear", NEW)):
            use(impl)
            jax.clear_caches()
            res = mk.sweep(
                dets, target, grid, capacity=16, init_box=target[0], base=base, context=16
            )
            sweep_us[label].append(res.timing["run_s"] / (100 * 256) * 1e6)
    use(NEW)
    sw = {label: float(np.median(v)) for label, v in sweep_us.items()}
    rows.append(("sweep, 256 settings", 16, 16, sw["log"], sw["linear"], sw["linear"] / sw["log"]))
    print(f"sweep: log {sw['log']:.2f}, linear {sw['linear']:.2f} µs per setting-frame", flush=True)
    info = hz.machine_info()
    lines = [
        "# Belief propagation in linear space against log space (issue 24)",
        "",
        f"Command: `python benchmarks/bench_bp_linear.py` ({time.perf_counter() - t0:.0f} s); "
        f"machine: {info.get('cpu', '?')}, {info.get('cores', '?')} cores; jax "
        f"{jax.__version__}; 1-min load {min(loads):.1f}–{max(loads):.1f}; "
        f"git {hz.git_commit().get('commit', '?')[:10]}.",
        "",
        __doc__.split("\n\n")[1].replace("\n", " ").replace(" ::", ""),
        "",
        "| call | M | K | log space µs/frame | linear µs/frame | linear / log (per round) |",
        "|---|---|---|---|---|---|",
        *[f"| `{w}` | {m} | {k} | {a:.1f} | {b:.1f} | {r:.2f}x |" for w, m, k, a, b, r in rows],
        "",
    ]
    out = ROOT / "benchmarks" / "results" / "bench_bp_linear.md"
    hz._atomic_write(out, "\n".join(lines))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
