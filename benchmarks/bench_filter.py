"""Benchmark harness of the jitted MHEKF (`mhekf_jax.track`): speed, compile time and memory.

Run from the repository root::

    python benchmarks/bench_filter.py            # full grid (about 15 minutes on 2 cores)
    python benchmarks/bench_filter.py --quick    # small grid (under a minute)

and read ``benchmarks/results/bench_filter.md`` (``bench_filter_quick.md`` for ``--quick``);
the same numbers, with every repeat, are in the ``.json`` next to it.

What is measured (see ``benchmarks/README.md``):

1. **Single sequence.** For each capacity H x detection slots M (T = 300 frames, float32,
   every slot valid and above the score threshold): the first call of `track` in a fresh
   process (trace + lower + compile + run), the ahead-of-time ``lower`` and ``compile`` times
   of the jitted inner function ``_track_arrays`` after ``jax.clear_caches()``, and the
   steady-state time per frame (median, IQR, min/max over repeats).
2. **Baselines, side by side on the same input.** `mhekf_jax.reference.track` (NumPy float64
   loops) and a naive multi-hypothesis filter built from one ``filterpy`` ``KalmanFilter`` per
   hypothesis, both on the first few frames of the same sequence, against `track` on exactly
   those frames.
3. **vmap throughput.** ``jax.vmap(lambda p: track(dets, p, capacity=H).map_box)`` over 64
   and 1024 parameter settings (``meas_std_pos`` swept), as written (eager) and wrapped in
   ``jax.jit``: time per frame per setting.
4. **What each speed change bought.** Four builds of `track` side by side in one process
   (native top-k on/off, tuned XLA options on/off), with all cores and pinned to one.
5. **Scaling.** Capacity up to 1024 (M = 16) and sequence length up to T = 100,000.
6. **Memory.** Every case runs in its own subprocess; the peak RSS growth over the case
   (``VmHWM`` after resetting it through ``/proc/self/clear_refs``) and the output size are
   recorded. A watchdog kills a case above the memory or time limit and records why.
"""

from __future__ import annotations

import argparse
import datetime
import inspect
import json
import math
import os
import platform
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

IMAGE_SIZE = (640, 480)
MIB = 1024 * 1024

FULL = dict(
    num_frames=300,
    capacities=(1, 16, 64, 256),
    num_dets=(1, 4, 16),
    paper_cells=((16, 16), (64, 16), (256, 16)),
    reference_cells=(("pda", 1, 1), ("pda", 16, 16), ("pda", 64, 16), ("pda", 256, 16),
                     ("paper", 64, 16)),
    filterpy_cells=((1, 1), (16, 16), (64, 16)),
    ref_frames=100,
    ref_limit_s=60.0,
    ref_budget_s=8.0,
    vmap_cells=((1, 1), (16, 16), (64, 16)),
    vmap_sizes=(64, 1024),
    vmap_variants=("eager", "eager_outputs", "jit", "tuned_jit"),
    vmap_full_cells=((64, 16, 1024),),
    scale_cells=((4, 16), (1024, 16)),
    ablation_cells=((1, 1), (16, 16), (64, 16), (256, 16)),
    ablation_pinned=(False, True),
    ablation_repeats=15,
    scale_frames=(100, 1000, 10_000, 100_000),
    scale_frames_cell=(64, 16),
    hoist_cells=((1, 1), (4, 4), (16, 4), (16, 16), (32, 16), (64, 8), (64, 16)),
    hoist_pairs=3,
    cpu_cells=((1, 1), (16, 16), (64, 16), (256, 16)),
    cpu_sweep=(64, 16, 1024, 100),  # capacity, M, settings, T
    cpu_rounds=2,
    steady_budget_s=3.0,
    vmap_budget_s=8.0,
    case_limit_s=120.0,
    worker_timeout_s=300.0,
    mem_limit_mib=8192.0,
)

QUICK = dict(
    num_frames=300,
    capacities=(1, 16),
    num_dets=(1, 4),
    paper_cells=(),
    reference_cells=(("pda", 16, 4),),
    filterpy_cells=((16, 4),),
    ref_frames=10,
    ref_limit_s=10.0,
    ref_budget_s=0.5,
    vmap_cells=((16, 4),),
    vmap_sizes=(64,),
    vmap_variants=("eager",),
    vmap_full_cells=(),
    scale_cells=(),
    ablation_cells=((16, 4),),
    ablation_pinned=(False,),
    ablation_repeats=3,
    scale_frames=(100, 1000),
    scale_frames_cell=(16, 4),
    hoist_cells=((1, 1), (16, 4)),
    hoist_pairs=1,
    cpu_cells=((16, 4),),
    cpu_sweep=(16, 4, 64, 50),
    cpu_rounds=1,
    steady_budget_s=0.3,
    vmap_budget_s=1.0,
    case_limit_s=20.0,
    worker_timeout_s=60.0,
    mem_limit_mib=8192.0,
)


# =============================================================================================
# Inputs
# =============================================================================================


def make_detections(num_frames: int, num_dets: int, seed: int = 0, image_size=IMAGE_SIZE):
    """Detections with every slot valid and used: noisy boxes around one moving target.

    The target follows a smooth Lissajous path with slowly breathing size; slot 0 is a close
    detection of it (a few px of noise), the other M - 1 slots are scattered around it
    (std 60 px in the centre). Scores are uniform in [0.3, 1], so every slot passes the
    default score threshold of 0.3.

    Returns:
        (`Detections` [T, M], target boxes [T, 4] cxcywh).
    """
    from mhekf_jax.core.detections import Detections

    rng = np.random.default_rng(seed)
    w_img, h_img = image_size
    t = np.arange(num_frames)
    period = max(num_frames, 1)
    target = np.stack(
        [
            w_img / 2 + 0.35 * w_img * np.sin(2 * np.pi * t / period),
            h_img / 2 + 0.30 * h_img * np.sin(4 * np.pi * t / period + 0.5),
            40 + 5 * np.sin(2 * np.pi * t / 90),
            80 + 8 * np.cos(2 * np.pi * t / 70),
        ],
        axis=-1,
    )
    boxes = target[:, None, :] + rng.normal(size=(num_frames, num_dets, 4)) * [60, 60, 10, 20]
    if num_dets:
        boxes[:, 0] = target + rng.normal(size=(num_frames, 4)) * [3, 3, 2, 3]
    boxes[..., 2:] = np.abs(boxes[..., 2:]) + 1.0
    scores = rng.uniform(0.3, 1.0, size=(num_frames, num_dets))
    dets = Detections.from_arrays(boxes, scores, image_size=image_size, query="bench")
    return dets, target


# =============================================================================================
# Measurement helpers
# =============================================================================================


def _proc_status_kib(field: str, pid: int | str = "self") -> int | None:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith(field + ":"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


class PeakRSS:
    """Peak resident-set growth of this process from `start` to `stop`, in bytes.

    Resets the kernel's high-water mark (``echo 5 > /proc/self/clear_refs``) at `start`, so
    the peak is the case's own; where that is not allowed it falls back to ``ru_maxrss``
    (peak since process start, flagged by ``exact=False``).
    """

    def start(self) -> None:
        try:
            with open("/proc/self/clear_refs", "w") as f:
                f.write("5")
            self.exact = True
        except OSError:
            self.exact = False
        self.rss0 = (_proc_status_kib("VmRSS") or 0) * 1024

    def stop(self) -> dict:
        hwm = _proc_status_kib("VmHWM")
        if not self.exact or hwm is None:
            hwm = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        peak = hwm * 1024
        return dict(
            rss_before_bytes=self.rss0,
            peak_rss_bytes=peak,
            peak_rss_growth_bytes=max(peak - self.rss0, 0),
            peak_exact=self.exact,
        )


def repeat_timed(fn, *, min_repeats: int, max_repeats: int, budget_s: float) -> list[float]:
    """Wall times (s) of ``fn()``: at least `min_repeats`, then more until `budget_s` is spent."""
    times: list[float] = []
    start = time.perf_counter()
    while len(times) < max_repeats and (
        len(times) < min_repeats or time.perf_counter() - start < budget_s
    ):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return times


def summarize(times_s: list[float], per: float) -> dict:
    """Median, quartiles and range of ``times_s / per`` in µs (per = frames, or frames x n)."""
    a = np.asarray(times_s, dtype=np.float64) / per * 1e6
    q1, med, q3 = np.percentile(a, [25, 50, 75])
    return dict(
        median_us=float(med), q1_us=float(q1), q3_us=float(q3), min_us=float(a.min()),
        max_us=float(a.max()), repeats=len(a), times_s=[float(t) for t in times_s],
    )


def tree_nbytes(tree) -> int:
    import jax

    return int(sum(np.asarray(x).nbytes for x in jax.tree.leaves(tree)))


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


# =============================================================================================
# The naive filterpy baseline
# =============================================================================================


def _cv_matrices(p: dict):
    """F, H, Q, R, P0 of the constant-velocity model of SPEC §2 (state cx, cy, w, h, v x4)."""
    dt = p["dt"]
    i4, z4 = np.eye(4), np.zeros((4, 4))
    f = np.block([[i4, dt * i4], [z4, i4]])
    h = np.hstack([i4, z4])
    var_a = np.array([p["accel_std_pos"]] * 2 + [p["accel_std_size"]] * 2) ** 2
    q = np.block(
        [
            [np.diag(var_a * dt**4 / 4), np.diag(var_a * dt**3 / 2)],
            [np.diag(var_a * dt**3 / 2), np.diag(var_a * dt**2)],
        ]
    )
    var_r = np.array([p["meas_std_pos"]] * 2 + [p["meas_std_size"]] * 2) ** 2
    p0 = np.diag(np.concatenate([var_r, np.full(4, p["init_vel_std"] ** 2)]))
    return f, h, q, np.diag(var_r), p0


def _logsumexp(c) -> float:
    c = np.asarray(c, dtype=np.float64)
    m = np.max(c, initial=-np.inf)
    if not np.isfinite(m):
        return -np.inf
    return float(m + np.log(np.sum(np.exp(c - m))))


def filterpy_mhkf(dets, params, capacity: int) -> np.ndarray:
    """A naive pda MHKF from one ``filterpy.kalman.KalmanFilter`` per hypothesis slot.

    Per frame: each live hypothesis's filter predicts, then for every used detection it is
    reset to the prediction and updated (``KalmanFilter.update``, Joseph form) and its
    ``log_likelihood`` read; the predict-only child is kept too. Children are weighted as
    in SPEC §3 (pda), normalised, pruned (stable top-k, threshold), and the survivors are
    written back into the slot filters. Birth while no slot is live. No gating, no reset:
    only for the default parameters (gate = max_misses = inf).

    Returns:
        The MAP box [T, 4] (NaN where no track).
    """
    from filterpy.kalman import KalmanFilter

    p = {k: float(v) for k, v in params._asdict().items()}
    if math.isfinite(p["gate"]) or math.isfinite(p["max_misses"]):
        raise ValueError("filterpy_mhkf implements gate = max_misses = inf only")
    f, h, q, r, p0 = _cv_matrices(p)
    kfs = []
    for _ in range(capacity):
        kf = KalmanFilter(dim_x=8, dim_z=4)
        kf.F, kf.H, kf.Q, kf.R = f, h, q, r
        kfs.append(kf)
    log_w = np.full(capacity, -np.inf)
    log_kappa = math.log(p["clutter_density"])
    log_pt = math.log(p["prune_threshold"]) if p["prune_threshold"] > 0 else -np.inf
    k_max = int(min(max(p["max_hypotheses"], 1.0), capacity))
    map_box = np.full((dets.num_frames, 4), np.nan)
    for t in range(dets.num_frames):
        boxes, scores = dets.frame(t)
        keep = scores >= p["score_threshold"]
        boxes, scores = boxes[keep], scores[keep]
        gamma = np.clip(scores, 1e-6, 1 - 1e-6)
        log_g, log_1mg = np.log(gamma), np.log1p(-gamma)
        if not np.isfinite(log_w).any():  # birth
            c = log_g - _logsumexp(log_g)
            xs = [np.concatenate([y, np.zeros(4)])[:, None] for y in boxes]
            covs = [p0.copy() for _ in boxes]
        else:
            c, xs, covs = [], [], []
            for k in np.flatnonzero(np.isfinite(log_w)):
                kf = kfs[k]
                kf.predict()
                x_bar, p_bar = kf.x, kf.P
                for i in range(len(boxes)):
                    kf.x, kf.P = x_bar, p_bar
                    kf.update(boxes[i])
                    c.append(log_w[k] + log_g[i] - log_1mg[i] + kf.log_likelihood - log_kappa)
                    xs.append(kf.x)
                    covs.append(kf.P)
                c.append(log_w[k])
                xs.append(x_bar)
                covs.append(p_bar)
            c = np.asarray(c)
            c = c - _logsumexp(c)
        order = np.argsort(-np.asarray(c), kind="stable")[:k_max]
        kept = [j for rank, j in enumerate(order)
                if np.isfinite(c[j]) and (rank == 0 or c[j] >= log_pt)]
        log_w[:] = -np.inf
        if kept:
            log_z = _logsumexp(c[kept])
            for slot, j in enumerate(kept):
                kfs[slot].x, kfs[slot].P = xs[j], covs[j]
                log_w[slot] = c[j] - log_z
            map_box[t] = kfs[0].x[:4, 0]
    return map_box


# =============================================================================================
# Workers (each case runs in a fresh subprocess)
# =============================================================================================


def _map_diff(a, b) -> float | None:
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    both = np.isfinite(a).all(-1) & np.isfinite(b).all(-1)
    if not both.any():
        return None
    return float(np.max(np.abs(a[both] - b[both])))


def _time_baseline(fn, jax_fn, short, spec: dict, name: str) -> dict:
    """Time a slow baseline against `track`, interleaved so both see the same machine load.

    A pilot on the first 5 frames estimates the cost; over ``ref_limit_s`` the baseline is
    skipped. Otherwise each of 1–5 repeats runs the baseline once, then `track` 5 times on
    the same frames; the speed-up is the ratio of the two medians.
    """
    n_ref = short.num_frames
    pilot_frames = min(5, n_ref)
    t0 = time.perf_counter()
    fn(short.slice_frames(0, pilot_frames))
    pilot = time.perf_counter() - t0
    estimate = pilot / pilot_frames * n_ref
    if estimate > spec["ref_limit_s"]:
        return dict(skipped=f"{name}: estimated {estimate:.0f} s for {n_ref} frames "
                            f"> limit {spec['ref_limit_s']:.0f} s")
    holder: dict = {}
    jax_times: list[float] = []

    def call():
        holder["out"] = fn(short)
        t_end = time.perf_counter()
        jax_times.extend(repeat_timed(jax_fn, min_repeats=5, max_repeats=5, budget_s=0.0))
        return t_end

    times = []
    start = time.perf_counter()
    while len(times) < 5 and (not times or time.perf_counter() - start < spec["ref_budget_s"]):
        t0 = time.perf_counter()
        times.append(call() - t0)
    r = dict(per_frame=summarize(times, n_ref), jax_per_frame=summarize(jax_times, n_ref),
             out=holder["out"])
    r["speedup"] = r["per_frame"]["median_us"] / r["jax_per_frame"]["median_us"]
    return r


def bench_track(spec: dict) -> dict:
    """One single-sequence cell: first call, AOT lower/compile, steady state, baselines."""
    import jax
    import jax.numpy as jnp

    import mhekf_jax as mk
    from mhekf_jax import reference
    from mhekf_jax.core import filter as mk_filter

    code_sha = package_hash()[1]
    cap, m, assoc, n_frames = spec["capacity"], spec["num_dets"], spec["assoc"], spec["num_frames"]
    dets, _ = make_detections(n_frames, m, seed=spec["seed"])
    params = mk.Params.default(dets.image_size)
    jax.block_until_ready(jnp.zeros(4) + 1.0)  # backend initialised before any timing

    def run(d):
        return jax.block_until_ready(mk.track(d, params, capacity=cap, assoc=assoc))

    res = dict(spec, package_sha256=code_sha)
    mem = PeakRSS()
    mem.start()
    t0 = time.perf_counter()
    out = run(dets)
    res["first_call_s"] = time.perf_counter() - t0
    res["steady"] = summarize(
        repeat_timed(lambda: run(dets), min_repeats=spec["min_repeats"], max_repeats=200,
                     budget_s=spec["steady_budget_s"]),
        n_frames,
    )
    res["memory"] = mem.stop()
    res["output_bytes"] = tree_nbytes(out)
    res["n_active_mean"] = float(np.mean(out.n_active))
    res["dtype"] = str(out.map_box.dtype)
    steady_call_s = res["steady"]["median_us"] * n_frames * 1e-6
    res["first_minus_steady_s"] = res["first_call_s"] - steady_call_s

    # Ahead-of-time lowering and compilation of the jitted inner function, caches cleared.
    jax.clear_caches()
    config = mk.make_config(cap, assoc)
    args = (dets.boxes, dets.scores, dets.valid, params, jnp.zeros(4))
    t0 = time.perf_counter()
    lowered = mk_filter._track_arrays.lower(*args, config=config, has_init=False)
    t1 = time.perf_counter()
    lowered.compile()
    t2 = time.perf_counter()
    res["lower_s"], res["compile_s"] = t1 - t0, t2 - t1

    if spec["with_reference"] or spec["with_filterpy"]:
        short = dets.slice_frames(0, spec["ref_frames"])
        n_ref = short.num_frames
        jax_out = run(short)  # compiles for this T
        res["short_frames"] = n_ref
        res["jax_short"] = summarize(
            repeat_timed(lambda: run(short), min_repeats=5, max_repeats=200, budget_s=1.0), n_ref
        )
        res["jax_short_n_active_mean"] = float(np.mean(jax_out.n_active))
        one = dets.slice_frames(0, 1)
        run(one)  # compiles for T = 1
        res["call_t1"] = summarize(
            repeat_timed(lambda: run(one), min_repeats=20, max_repeats=200, budget_s=0.5), 1
        )
        ref_map = None
        if spec["with_reference"]:
            r = _time_baseline(
                lambda d: reference.track(d, params, capacity=cap, assoc=assoc),
                lambda: run(short), short, spec, "reference.track",
            )
            if "out" in r:
                ref_out = r.pop("out")
                ref_map = ref_out.map_box
                r["n_active_mean"] = float(np.mean(ref_out.n_active))
                r["max_abs_map_diff_vs_jax"] = _map_diff(ref_map, jax_out.map_box)
                r["speedup_vs_steady"] = r["per_frame"]["median_us"] / res["steady"]["median_us"]
            res["reference"] = r
        if spec["with_filterpy"]:
            fp = _time_baseline(lambda d: filterpy_mhkf(d, params, cap), lambda: run(short),
                                short, spec, "filterpy")
            if "out" in fp:
                fp_map = fp.pop("out")
                fp["max_abs_map_diff_vs_jax"] = _map_diff(fp_map, jax_out.map_box)
                if ref_map is not None:
                    fp["max_abs_map_diff_vs_reference"] = _map_diff(fp_map, ref_map)
                fp["speedup_vs_steady"] = fp["per_frame"]["median_us"] / res["steady"]["median_us"]
            res["filterpy"] = fp
    return res


def bench_vmap(spec: dict) -> dict:
    """One vmap case: n parameter settings of one sequence, map_box only."""
    import jax
    import jax.numpy as jnp

    import mhekf_jax as mk

    code_sha = package_hash()[1]
    cap, m, n, n_frames = spec["capacity"], spec["num_dets"], spec["n"], spec["num_frames"]
    dets, _ = make_detections(n_frames, m, seed=spec["seed"])
    base = mk.Params.default(dets.image_size)
    batched = base.stack(n).replace(meas_std_pos=jnp.linspace(2.0, 20.0, n))
    if spec["variant"] == "jit_full":  # the whole Track of every setting, jitted
        fn = jax.jit(jax.vmap(lambda p: mk.track(dets, p, capacity=cap)))
    elif spec["variant"] == "tuned_jit":  # the library's own jit (as `sweep` uses), map_box only
        from mhekf_jax.compile import jit

        fn = jit(jax.vmap(lambda p: mk.track(dets, p, capacity=cap, outputs=("map_box",)).map_box))
    elif spec["variant"] == "eager_outputs":  # only map_box computed and stored
        if "outputs" not in inspect.signature(mk.track).parameters:
            return dict(spec, skipped="this version of track has no outputs= argument")
        fn = jax.vmap(lambda p: mk.track(dets, p, capacity=cap, outputs=("map_box",)).map_box)
    else:
        fn = jax.vmap(lambda p: mk.track(dets, p, capacity=cap).map_box)
        if spec["variant"] == "jit":
            fn = jax.jit(fn)
    full_shapes = jax.eval_shape(jax.vmap(lambda p: mk.track(dets, p, capacity=cap)), batched)
    full_bytes = int(sum(math.prod(x.shape) * x.dtype.itemsize
                         for x in jax.tree.leaves(full_shapes)))
    jax.block_until_ready(jnp.zeros(4) + 1.0)

    res = dict(spec, package_sha256=code_sha)
    mem = PeakRSS()
    mem.start()
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(batched))
    res["first_call_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    jax.block_until_ready(fn(batched))
    second = time.perf_counter() - t0
    # Slow cases: at least 3 repeats instead of 5 (recorded in "repeats").
    min_rep = 5 if second * 5 <= spec["vmap_budget_s"] else 3
    times = [second] + repeat_timed(
        lambda: jax.block_until_ready(fn(batched)), min_repeats=min_rep - 1, max_repeats=100,
        budget_s=spec["vmap_budget_s"] - second,
    )
    res["memory"] = mem.stop()
    res["per_setting"] = summarize(times, n_frames * n)
    res["call"] = summarize(times, 1)
    res["output_bytes"] = tree_nbytes(out)
    res["full_track_bytes"] = full_bytes
    return res


ABLATION_VARIANTS = (  # (name, MHEKF_STEP, MHEKF_TOPK, tuned XLA options)
    ("now", "auto", "native", True),  # what `track` runs: the native step kernel
    ("jax_step", "xla", "native", True),  # the JAX step: native top-k, tuned XLA options
    ("xla_top_k", "xla", "xla", True),  # ... with lax.top_k instead of the native top-k
    ("xla_options", "xla", "native", False),  # ... with XLA's default options
    ("neither", "xla", "xla", False),  # the JAX step, lax.top_k, XLA's defaults: the start
)


def bench_ablation(spec: dict) -> dict:
    """One cell, five builds of `track` side by side in one process, repeats interleaved.

    Each variant is a fresh ``jax.jit`` of the same inner function, traced with the step and
    the top-k forced through ``MHEKF_STEP`` and ``MHEKF_TOPK`` and compiled with or without
    the tuned XLA options, so the only differences are those switches. Whole `Track`
    outputs, T frames.
    """
    import jax

    import mhekf_jax as mk
    from mhekf_jax import compile as mk_compile
    from mhekf_jax.core import filter as mk_filter

    cap, m, n_frames = spec["capacity"], spec["num_dets"], spec["num_frames"]
    dets, _ = make_detections(n_frames, m, seed=spec["seed"])
    params = mk.Params.default(dets.image_size)
    config = mk.make_config(cap)
    inner = mk_filter._track_arrays.__wrapped__
    args = (dets.boxes, dets.scores, dets.valid, params, np.zeros(4))
    options = dict(mk_compile.compiler_options())
    fns, outs = {}, {}
    for name, step, topk, tuned in ABLATION_VARIANTS:
        os.environ["MHEKF_STEP"], os.environ["MHEKF_TOPK"] = step, topk
        kw = dict(compiler_options=options) if tuned and options else {}
        fn = jax.jit(lambda *a: inner(*a, config, False), **kw)
        t0 = time.perf_counter()
        outs[name] = jax.block_until_ready(fn(*args))  # traced now, with these switches
        fns[name] = (fn, time.perf_counter() - t0)
    os.environ.pop("MHEKF_TOPK", None)
    os.environ.pop("MHEKF_STEP", None)
    times: dict = {name: [] for name in fns}
    for _ in range(spec["repeats"]):
        for name, (fn, _) in fns.items():
            t0 = time.perf_counter()
            jax.block_until_ready(fn(*args))
            times[name].append(time.perf_counter() - t0)
    ref = outs["neither"]
    res = dict(spec, package_sha256=package_hash()[1], options=options,
               affinity=sorted(os.sched_getaffinity(0)))
    res["variants"] = {
        name: dict(per_frame=summarize(times[name], n_frames), first_call_s=fns[name][1],
                   same_parent_as_neither=bool(np.array_equal(outs[name].parent, ref.parent)),
                   frames_other_parents=int((np.asarray(outs[name].parent)
                                             != np.asarray(ref.parent)).any(-1).sum()),
                   max_abs_map_diff_vs_neither=_map_diff(outs[name].map_box, ref.map_box))
        for name in fns
    }
    return res


def bench_scale_t(spec: dict) -> dict:
    """One sequence length T at a fixed cell: µs/frame and peak memory, map_box or all."""
    import jax

    import mhekf_jax as mk

    cap, m, n_frames = spec["capacity"], spec["num_dets"], spec["num_frames"]
    dets, _ = make_detections(n_frames, m, seed=spec["seed"])
    params = mk.Params.default(dets.image_size)
    outputs = tuple(spec["outputs"]) if spec["outputs"] else None
    jax.block_until_ready(jax.numpy.zeros(4) + 1.0)

    def run():
        return jax.block_until_ready(mk.track(dets, params, capacity=cap, outputs=outputs))

    res = dict(spec, package_sha256=package_hash()[1])
    mem = PeakRSS()
    mem.start()
    t0 = time.perf_counter()
    out = run()
    res["first_call_s"] = time.perf_counter() - t0
    res["steady"] = summarize(repeat_timed(run, min_repeats=3, max_repeats=50,
                                           budget_s=spec["budget_s"]), n_frames)
    res["memory"] = mem.stop()
    res["output_bytes"] = tree_nbytes(out)
    res["input_bytes"] = int(dets.boxes.nbytes + dets.scores.nbytes + dets.valid.nbytes)
    return res


def bench_hoist(spec: dict) -> dict:
    """Whole-Track µs/frame of several cells in one process, with or without hoisted loops.

    `worker_main` calls `mhekf_jax.compile.hoist_small_loops` before JAX starts when
    ``spec["hoist"]``; that XLA setting is per process, so the orchestrator alternates processes
    with and without it. A digest of the hypotheses chosen checks that both choose the same.
    """
    from mhekf_jax import compile as mk_compile

    return dict(spec, package_sha256=package_hash()[1], hoisted=mk_compile.loops_hoisted(),
                cells=_time_cells(spec))


def _time_cells(spec: dict) -> list[dict]:
    """Whole-Track µs/frame of ``spec["cells"]`` in this process, and what each chose.

    The digest covers the hypotheses chosen (parents, detections, counts, tracking flags), not
    the floats, which the native and the JAX step round differently.
    """
    import hashlib

    import jax

    import mhekf_jax as mk

    cells = []
    for cap, m in spec["cells"]:
        dets, _ = make_detections(spec["num_frames"], m, seed=spec["seed"])
        params = mk.Params.default(dets.image_size)

        def run(dets=dets, params=params, cap=cap):
            return jax.block_until_ready(mk.track(dets, params, capacity=cap))

        t0 = time.perf_counter()
        out = run()
        first = time.perf_counter() - t0
        digest = hashlib.sha256()
        for leaf in (out.parent, out.det_index, out.n_active, out.tracking):
            digest.update(np.ascontiguousarray(np.asarray(leaf)).tobytes())
        steady = summarize(repeat_timed(run, min_repeats=5, max_repeats=400,
                                        budget_s=spec["budget_s"]), spec["num_frames"])
        cells.append(dict(capacity=cap, num_dets=m, first_call_s=first, steady=steady,
                          digest=digest.hexdigest()))
    return cells


def bench_cpu(spec: dict) -> dict:
    """`track` cells and one `sweep` in a process set up by `configure_cpu` (or not).

    ``spec["cpu_mode"]``: "default" (nothing set), "single" (``configure_cpu()``: one XLA
    thread, one device) or "sweep" (``configure_cpu(devices=cores)``); `worker_main` applies
    it before JAX starts, so the orchestrator alternates processes of the three modes.
    """
    import hashlib

    import jax
    import jax.numpy as jnp

    import mhekf_jax as mk

    res = dict(spec, package_sha256=package_hash()[1], devices=len(jax.devices()),
               threads=os.environ.get("PJRT_NPROC"), cells=_time_cells(spec))
    cap, m, n, t = spec["sweep"]
    dets, gt = make_detections(t, m, seed=spec["seed"])
    grid = mk.Params.default(dets.image_size).stack(n).replace(
        meas_std_pos=jnp.linspace(2.0, 20.0, n))
    runs = [mk.sweep(dets, gt, grid, capacity=cap, init_box=gt[0]) for _ in range(4)]
    res["sweep"] = dict(capacity=cap, num_dets=m, n=n, num_frames=t,
                        compile_s=runs[0].timing["compile_s"],
                        per_setting=summarize([r.timing["run_s"] for r in runs[1:]], t * n),
                        auc_digest=hashlib.sha256(runs[-1].auc.tobytes()).hexdigest())
    return res


def worker_main(spec: dict) -> None:
    if spec.get("pin_cpu") is not None:  # before JAX starts: its thread pool sees one core
        os.sched_setaffinity(0, {spec["pin_cpu"]})
    if spec.get("hoist"):  # before JAX starts, too: XLA reads its flags once
        from mhekf_jax import compile as mk_compile

        assert mk_compile.hoist_small_loops()
    if spec.get("cpu_mode") in ("single", "sweep"):  # before JAX starts: see bench_cpu
        from mhekf_jax import compile as mk_compile

        cores = mk_compile.usable_cores() if spec["cpu_mode"] == "sweep" else 1
        mk_compile.configure_cpu(hoist=False, devices=cores)
    run = dict(track=bench_track, vmap=bench_vmap, ablation=bench_ablation,
               scale_t=bench_scale_t, hoist=bench_hoist, cpu=bench_cpu)[spec["kind"]]
    res = run(spec)
    res["load1_at_end"] = os.getloadavg()[0]
    # To a file, not stdout: a result line of over 64 KiB (many repeats) came back cut
    path = Path(spec["result_path"])
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(res))
    os.replace(tmp, path)


# =============================================================================================
# Orchestration
# =============================================================================================


def run_worker(spec: dict, timeout_s: float, mem_limit_mib: float) -> dict:
    """Run one case in a subprocess with a time and RSS watchdog; return its result dict."""
    import tempfile

    out_dir = tempfile.mkdtemp(prefix="bench_filter_")
    result_path = Path(out_dir) / "result.json"
    spec = dict(spec, load1_at_start=os.getloadavg()[0], result_path=str(result_path))
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", json.dumps(spec)]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL)
    peak_kib, reason = 0, None
    while proc.poll() is None:
        rss = _proc_status_kib("VmRSS", proc.pid) or 0
        peak_kib = max(peak_kib, rss)
        if rss / 1024 > mem_limit_mib:
            reason = f"killed: RSS {rss / 1024:.0f} MiB > limit {mem_limit_mib:.0f} MiB"
        elif time.perf_counter() - t0 > timeout_s:
            reason = f"killed: ran over {timeout_s:.0f} s (hang or too slow)"
        if reason:
            proc.kill()
            break
        time.sleep(0.05)
    proc.wait()
    wall = time.perf_counter() - t0
    result = None
    if result_path.exists():
        result = json.loads(result_path.read_text())
        result.pop("result_path", None)
        result_path.unlink()
    shutil.rmtree(out_dir, ignore_errors=True)
    if result is None:
        result = dict(spec, skipped=reason or f"worker failed (exit code {proc.returncode})")
    result["worker_wall_s"] = wall
    result["worker_peak_rss_bytes"] = peak_kib * 1024
    return result


def machine_info() -> dict:
    import jax
    import jax.numpy as jnp
    import jaxlib

    cpu = "unknown"
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    try:
        with open("/proc/meminfo") as f:
            mem_total = int(f.readline().split()[1]) * 1024
    except OSError:
        mem_total = None
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count()
    return dict(
        cpu_model=cpu,
        cpu_count=os.cpu_count(),
        cpus_usable=usable,
        mem_total_bytes=mem_total,
        platform=platform.platform(),
        python=platform.python_version(),
        numpy=np.__version__,
        jax=jax.__version__,
        jaxlib=jaxlib.__version__,
        backend=jax.default_backend(),
        devices=[str(d) for d in jax.devices()],
        dtype=str(jnp.result_type(float)),
        x64=bool(jax.config.jax_enable_x64),
        persistent_compilation_cache=jax.config.jax_compilation_cache_dir,
        xla_flags=os.environ.get("XLA_FLAGS", ""),
        date=datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        load_avg_start=list(os.getloadavg()),
    )


def package_hash() -> tuple[list[str], str]:
    """The package modules this benchmark loads (and the native kernels' sources), and a
    sha256 of their sources."""
    import hashlib

    import mhekf_jax
    import mhekf_jax.reference  # noqa: F401  (the baselines import it)

    files = {Path(mod.__file__).resolve() for name, mod in list(sys.modules.items())
             if name.split(".")[0] == "mhekf_jax" and getattr(mod, "__file__", None)}
    native = Path(mhekf_jax.__file__).resolve().parent / "native"
    files = sorted(files | {f for f in native.glob("*") if f.suffix in (".cc", ".h")})
    h = hashlib.sha256()
    for f in files:
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return [f.name for f in files], h.hexdigest()


def code_state() -> dict:
    """Git commit, uncommitted package files, and the hash of the package modules it runs."""
    root = Path(__file__).resolve().parent.parent
    modules, digest = package_hash()

    def git(*a):
        try:
            return subprocess.run(["git", *a], cwd=root, capture_output=True, text=True,
                                  timeout=10).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            return None

    return dict(commit=git("rev-parse", "HEAD"),
                uncommitted=(git("status", "--porcelain", "--", "mhekf_jax") or "").splitlines(),
                modules=modules, package_sha256=digest)


def plan_cases(cfg: dict) -> list[dict]:
    common = dict(num_frames=cfg["num_frames"], seed=0, min_repeats=5,
                  steady_budget_s=cfg["steady_budget_s"], ref_frames=cfg["ref_frames"],
                  ref_limit_s=cfg["ref_limit_s"], ref_budget_s=cfg["ref_budget_s"])
    cells = [("pda", c, m) for c in cfg["capacities"] for m in cfg["num_dets"]]
    cells += [("pda", c, m) for c, m in cfg["scale_cells"]]
    cells += [("paper", c, m) for c, m in cfg["paper_cells"]]
    cases = []
    for assoc, c, m in cells:
        cases.append(dict(
            common, kind="track", capacity=c, num_dets=m, assoc=assoc,
            with_reference=(assoc, c, m) in cfg["reference_cells"],
            with_filterpy=assoc == "pda" and (c, m) in cfg["filterpy_cells"],
        ))
    vmap_cases = [(v, c, m, n) for v in cfg["vmap_variants"] for c, m in cfg["vmap_cells"]
                  for n in cfg["vmap_sizes"]]
    vmap_cases += [("jit_full", c, m, n) for c, m, n in cfg["vmap_full_cells"]]
    for variant, c, m, n in vmap_cases:
        cases.append(dict(kind="vmap", capacity=c, num_dets=m, n=n, variant=variant,
                          num_frames=cfg["num_frames"], seed=0,
                          vmap_budget_s=cfg["vmap_budget_s"]))
    for pinned in cfg["ablation_pinned"]:
        for c, m in cfg["ablation_cells"]:
            cases.append(dict(kind="ablation", capacity=c, num_dets=m, seed=0,
                              num_frames=cfg["num_frames"], repeats=cfg["ablation_repeats"],
                              pin_cpu=0 if pinned else None))
    c, m = cfg["scale_frames_cell"]
    for outputs in (("map_box",), None):
        for t in cfg["scale_frames"]:
            if outputs is None and t != cfg["scale_frames"][-1]:
                continue  # the whole Track only at the longest T: what the outputs cost
            cases.append(dict(kind="scale_t", capacity=c, num_dets=m, num_frames=t, seed=0,
                              outputs=outputs, budget_s=cfg["steady_budget_s"]))
    for pair in range(cfg["hoist_pairs"]):
        for hoist in (False, True):
            cases.append(dict(kind="hoist", hoist=hoist, pair=pair, cells=cfg["hoist_cells"],
                              num_frames=cfg["num_frames"], seed=0,
                              budget_s=cfg["steady_budget_s"] / 2))
    for rnd in range(cfg["cpu_rounds"]):
        for mode in ("default", "single", "sweep"):
            cases.append(dict(kind="cpu", cpu_mode=mode, round=rnd, cells=cfg["cpu_cells"],
                              sweep=cfg["cpu_sweep"], num_frames=cfg["num_frames"], seed=0,
                              budget_s=cfg["steady_budget_s"] / 2))
    return cases


def _predicted_vmap_call_s(case: dict, done: list[dict]) -> float | None:
    """Call time of a vmap case extrapolated linearly from the largest smaller n measured."""
    smaller = [r for r in done if r["kind"] == "vmap" and "per_setting" in r
               and r["variant"] == case["variant"] and r["capacity"] == case["capacity"]
               and r["num_dets"] == case["num_dets"] and r["n"] < case["n"]]
    if not smaller:
        return None
    best = max(smaller, key=lambda r: r["n"])
    return best["per_setting"]["median_us"] * 1e-6 * case["num_frames"] * case["n"]


def _describe(case: dict) -> str:
    if case["kind"] == "hoist":
        return f"hoist {'on ' if case['hoist'] else 'off'} (pair {case['pair'] + 1})"
    if case["kind"] == "cpu":
        return f"cpu {case['cpu_mode']:<7} (round {case['round'] + 1})"
    base = f"H={case['capacity']:<3} M={case['num_dets']:<2}"
    if case["kind"] == "ablation":
        return f"ablation {base}" + (" pinned to one core" if case.get("pin_cpu") is not None
                                     else "")
    if case["kind"] == "scale_t":
        return f"scale_t {base} T={case['num_frames']:<6} " + (
            "map_box" if case["outputs"] else "whole Track")
    if case["kind"] == "track":
        extra = " +reference" if case["with_reference"] else ""
        extra += " +filterpy" if case["with_filterpy"] else ""
        return f"track {base} {case['assoc']:<5}{extra}"
    return f"vmap  {base} n={case['n']:<4} {case['variant']}"


def _result_line(r: dict) -> str:
    if "skipped" in r:
        return f"SKIPPED ({r['skipped']})"
    if r["kind"] == "ablation":
        return ", ".join(f"{k} {v['per_frame']['median_us']:.1f}"
                         for k, v in r["variants"].items()) + " µs/frame"
    if r["kind"] == "hoist":
        return ", ".join(f"{c['capacity']}x{c['num_dets']} {c['steady']['median_us']:.1f}"
                         for c in r["cells"]) + f" µs/frame (hoisted: {r['hoisted']})"
    if r["kind"] == "cpu":
        return (", ".join(f"{c['capacity']}x{c['num_dets']} {c['steady']['median_us']:.1f}"
                          for c in r["cells"]) + " µs/frame, sweep "
                f"{r['sweep']['per_setting']['median_us']:.2f} µs/frame/setting "
                f"({r['devices']} devices)")
    if r["kind"] == "scale_t":
        return (f"{r['steady']['median_us']:.1f} µs/frame, peak RSS "
                f"+{r['memory']['peak_rss_growth_bytes'] / MIB:.0f} MiB")
    if r["kind"] == "track":
        s = (f"{r['steady']['median_us']:.1f} µs/frame, first call {r['first_call_s']:.2f} s, "
             f"compile {r['compile_s']:.2f} s")
        for name in ("reference", "filterpy"):
            b = r.get(name)
            if b and "speedup" in b:
                s += f", {name} x{b['speedup']:.0f}"
            elif b:
                s += f", {name} skipped"
        return s
    return (f"{r['per_setting']['median_us']:.2f} µs/frame/setting, "
            f"call {r['call']['median_us'] * 1e-6:.2f} s, "
            f"peak RSS +{r['memory']['peak_rss_growth_bytes'] / MIB:.0f} MiB")


def run_all(cfg: dict) -> list[dict]:
    cases = plan_cases(cfg)
    done: list[dict] = []
    for i, case in enumerate(cases, 1):
        prefix = f"[{i:>2}/{len(cases)}] {_describe(case)}"
        if case["kind"] == "vmap":
            pred = _predicted_vmap_call_s(case, done)
            # first call + at least 3 repeats must fit the per-case limit
            if pred is not None and 4 * pred > cfg["case_limit_s"]:
                r = dict(case, skipped=f"predicted {4 * pred:.0f} s for the first call and 3 "
                                       f"repeats (> {cfg['case_limit_s']:.0f} s)")
                done.append(r)
                _log(f"{prefix}: {_result_line(r)}")
                continue
        _log(f"{prefix} ...")
        r = run_worker(case, cfg["worker_timeout_s"], cfg["mem_limit_mib"])
        done.append(r)
        _log(f"{prefix}: {_result_line(r)}  [{r['worker_wall_s']:.1f} s]")
    return done


# =============================================================================================
# Report
# =============================================================================================


def _us(x: float) -> str:
    if x >= 1000:
        return f"{x:,.0f}"
    if x >= 10:
        return f"{x:.1f}"
    return f"{x:.2f}"


def _mib(b) -> str:
    return "–" if b is None else f"{b / MIB:.1f}"


def _bytes(b) -> str:
    if b is None:
        return "–"
    for unit, f in (("GiB", 1024**3), ("MiB", MIB), ("KiB", 1024)):
        if b >= f:
            return f"{b / f:.1f} {unit}"
    return f"{b} B"


def _spread(s: dict) -> str:
    return f"{_us(s['q1_us'])}–{_us(s['q3_us'])}"


def render_markdown(report: dict) -> str:
    m = report["machine"]
    tracks = [r for r in report["results"] if r["kind"] == "track"]
    vmaps = [r for r in report["results"] if r["kind"] == "vmap"]
    ablations = [r for r in report["results"] if r["kind"] == "ablation"]
    scale_ts = [r for r in report["results"] if r["kind"] == "scale_t"]
    ok_tracks = [r for r in tracks if "skipped" not in r]
    flag = " --quick" if report["mode"] == "quick" else ""
    single = {(r["assoc"], r["capacity"], r["num_dets"]): r for r in ok_tracks}
    lines = [
        f"# MHEKF benchmark ({report['mode']} run)",
        "",
        f"Generated by `python benchmarks/bench_filter.py{flag}` "
        f"on {m['date']} in {report['wall_s']:.0f} s. Every case ran in its own subprocess, "
        "one after another. Times are wall-clock; µs/frame is a median over repeats, with the "
        "interquartile range (IQR) beside it.",
        "",
        "## Machine",
        "",
        "| | |",
        "|---|---|",
        f"| CPU | {m['cpu_model']} |",
        f"| cores | {m['cpu_count']} ({m['cpus_usable']} usable) |",
        f"| memory | {_bytes(m['mem_total_bytes'])} |",
        f"| JAX | jax {m['jax']}, jaxlib {m['jaxlib']}, backend `{m['backend']}`, "
        f"devices {', '.join(m['devices'])} |",
        f"| dtype | {m['dtype']} (x64 {'on' if m['x64'] else 'off'}); the reference is "
        "NumPy float64 |",
        f"| Python / NumPy | {m['python']} / {m['numpy']} |",
        f"| platform | {m['platform']} |",
        f"| code | commit `{(report['code']['commit'] or '?')[:12]}`"
        + (f", uncommitted: {', '.join(x.split()[-1] for x in report['code']['uncommitted'])}"
           if report["code"]["uncommitted"] else "")
        + f"; sha256 of the modules run `{report['code']['package_sha256'][:12]}` |",
        f"| load average (1 min) | {m['load_avg_start'][0]:.2f} at start, "
        f"{m['load_avg_end'][0]:.2f} at end |",
        "",
        "## 1. Single sequence, steady state (µs per frame)",
        "",
        f"T = {report['config']['num_frames']} frames, `assoc=\"pda\"`, every detection slot "
        "valid and used. Median over repeats, minimum in parentheses (IQR in section 1b); on a "
        "loaded machine the minimum is the steadier figure.",
        "",
    ]
    caps = sorted({r["capacity"] for r in tracks})
    ms = sorted({r["num_dets"] for r in tracks})
    lines.append("| capacity H \\ M | " + " | ".join(str(x) for x in ms) + " |")
    lines.append("|---|" + "---|" * len(ms))
    for c in caps:
        row = []
        for mm in ms:
            r = single.get(("pda", c, mm))
            row.append(f"{_us(r['steady']['median_us'])} ({_us(r['steady']['min_us'])})"
                       if r else "–")
        lines.append(f"| {c} | " + " | ".join(row) + " |")
    lines += [
        "",
        "### 1b. All single-sequence cells",
        "",
        "*first call*: first `track` call in a fresh process (trace + lower + compile + run). "
        "*lower* / *compile*: `_track_arrays.lower(...)` and `.compile()` after "
        "`jax.clear_caches()`. *first − steady*: first call minus one steady-state call. "
        "*calls per compile*: compile time / steady-state call time. *peak RSS*: growth of the "
        "process's peak RSS over the first call and all repeats. *output*: bytes of the "
        "returned `Track`.",
        "",
        "| H | M | assoc | µs/frame | IQR | min–max | repeats | first call (s) | lower (s) "
        "| compile (s) | first − steady (s) | calls per compile | mean n_active "
        "| peak RSS (MiB) | output |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in tracks:
        if "skipped" in r:
            lines.append(f"| {r['capacity']} | {r['num_dets']} | {r['assoc']} | skipped: "
                         f"{r['skipped']} |" + " |" * 11)
            continue
        s = r["steady"]
        call_s = s["median_us"] * r["num_frames"] * 1e-6
        lines.append(
            f"| {r['capacity']} | {r['num_dets']} | {r['assoc']} | {_us(s['median_us'])} "
            f"| {_spread(s)} | {_us(s['min_us'])}–{_us(s['max_us'])} | {s['repeats']} "
            f"| {r['first_call_s']:.2f} | {r['lower_s']:.2f} | {r['compile_s']:.2f} "
            f"| {r['first_minus_steady_s']:.2f} | {r['compile_s'] / call_s:,.0f} "
            f"| {r['n_active_mean']:.1f} | {_mib(r['memory']['peak_rss_growth_bytes'])} "
            f"| {_bytes(r['output_bytes'])} |"
        )
    lines += [
        "",
        "## 2. Speed-up over the baselines (same input, same run)",
        "",
        "Each baseline ran on the first T_ref frames of the cell's sequence; after each of its "
        "repeats (*rep*), `track` ran 5 times on exactly those frames, so both saw the same "
        "machine load. *speed-up* = baseline µs/frame ÷ `track` µs/frame on that input "
        "(medians); it includes `track`'s fixed per-call cost spread over only T_ref frames "
        "(*T = 1 call*: the time of a whole `track` call on one frame). *speed-up vs T = "
        f"{report['config']['num_frames']}* divides by the steady state of section 1 instead "
        "(a different, longer input and other moments of load: indicative only). Baselines: "
        "`reference.track` (plain NumPy float64 loops, the test oracle) and *filterpy*, a "
        "naive pda MHKF with one `filterpy.kalman.KalmanFilter` per hypothesis (predict per "
        "parent, `update` + `log_likelihood` per child, gain recomputed per child). "
        "*max |Δ map|*: the largest MAP-box difference (px) between baseline and `track` "
        "(float32), a check that they did the same work.",
        "",
        "| H | M | assoc | baseline | T_ref | baseline (µs/frame) | rep | `track` (µs/frame) "
        "| **speed-up** | T = 1 call (µs) | `track`, T = "
        f"{report['config']['num_frames']} (µs/frame) | speed-up vs T = "
        f"{report['config']['num_frames']} | max \\|Δ map\\| | mean n_active baseline / "
        "`track` |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in ok_tracks:
        if "short_frames" not in r:
            continue
        for name in ("reference", "filterpy"):
            b = r.get(name)
            if b is None:
                continue
            head = f"| {r['capacity']} | {r['num_dets']} | {r['assoc']} | {name} "
            if "skipped" in b:
                lines.append(head + f"| {r['short_frames']} | skipped: {b['skipped']} |"
                             + " |" * 8)
                continue
            d = b["max_abs_map_diff_vs_jax"]
            na = f"{b['n_active_mean']:.1f}" if "n_active_mean" in b else "–"
            lines.append(
                head + f"| {r['short_frames']} | {_us(b['per_frame']['median_us'])} "
                f"| {b['per_frame']['repeats']} | {_us(b['jax_per_frame']['median_us'])} "
                f"| **{b['speedup']:,.0f}×** | {r['call_t1']['median_us']:.0f} "
                f"| {_us(r['steady']['median_us'])} | {b['speedup_vs_steady']:,.0f}× "
                f"| {'–' if d is None else f'{d:.1e}'} "
                f"| {na} / {r['jax_short_n_active_mean']:.1f} |"
            )
    lines += [
        "",
        "## 3. vmap throughput over parameter settings",
        "",
        "`jax.vmap(lambda p: track(dets, p, capacity=H).map_box)(batched)` with "
        "`batched = Params.default(...).stack(n).replace(meas_std_pos=jnp.linspace(2, 20, n))`"
        f", T = {report['config']['num_frames']}. *eager*: exactly that; *jit*: wrapped in "
        "`jax.jit`; *eager_outputs*: eager, with `track(..., outputs=(\"map_box\",))` so the "
        "other fields are neither computed nor stored; *tuned_jit*: the same with `outputs`, "
        "wrapped in `mhekf_jax.compile.jit` (the library's jit, with its XLA options, as "
        "`sweep` runs it; a user's own `jax.jit` or eager `vmap` compiles with XLA's "
        "defaults); *jit_full*: "
        "`jax.jit(jax.vmap(lambda p: track(dets, p, capacity=H)))`, returning the whole "
        "`Track` (what the unused outputs cost). "
        "µs/frame/setting = call time ÷ (T · n). *vs single*: single-sequence "
        "µs/frame (section 1) ÷ µs/frame/setting, i.e. the gain over looping `track` over "
        "settings. *peak RSS*: growth over the first call and the repeats. *output*: the "
        "returned `map_box`; *full Track*: what the `Track` of all n settings would hold "
        "(weights, parent, det_index are [n, T, H]).",
        "",
        "| H | M | n | variant | µs/frame/setting | IQR | call (s) | repeats | first call (s) "
        "| vs single | peak RSS (MiB) | output | full Track |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in vmaps:
        head = f"| {r['capacity']} | {r['num_dets']} | {r['n']} | {r['variant']} "
        if "skipped" in r:
            lines.append(head + f"| skipped: {r['skipped']} |" + " |" * 8)
            continue
        s = r["per_setting"]
        one = single.get(("pda", r["capacity"], r["num_dets"]))
        gain = f"{one['steady']['median_us'] / s['median_us']:.1f}×" if one else "–"
        lines.append(
            head + f"| {_us(s['median_us'])} | {_spread(s)} | {r['call']['median_us'] * 1e-6:.2f} "
            f"| {s['repeats']} | {r['first_call_s']:.2f} | {gain} "
            f"| {_mib(r['memory']['peak_rss_growth_bytes'])} | {_bytes(r['output_bytes'])} "
            f"| {_bytes(r['full_track_bytes'])} |"
        )
    lines += render_scaling(single, ablations, scale_ts, report)
    lines += render_hoist([r for r in report["results"] if r["kind"] == "hoist"])
    lines += render_cpu([r for r in report["results"] if r["kind"] == "cpu"])
    notes = report["notes"]
    if notes:
        lines += ["", "## Notes", ""] + [f"- {n}" for n in notes]
    lines.append("")
    return "\n".join(lines)


def render_scaling(single: dict, ablations: list, scale_ts: list, report: dict) -> list[str]:
    """Sections 4 (what each speed change bought) and 5 (scaling in H·M and in T)."""
    lines = [
        "",
        "## 4. What each change bought (same cell, same process, repeats interleaved)",
        "",
        "Five builds of the same `track` computation, whole `Track` outputs, T = "
        f"{report['config']['num_frames']}: *now* (the native step kernel, "
        "`mhekf_jax.native_step`: what `track` runs), *jax_step* (the JAX step with the "
        "native top-k kernel and the tuned XLA options: the previous state), *xla_top_k* "
        "(the JAX step with `lax.top_k`), *xla_options* (the JAX step with XLA's default "
        "options: MLIR fusion emitters), *neither* (the JAX step, `lax.top_k`, XLA's "
        "defaults: where this started). Each variant's repeats alternate with the others', so "
        "all see the same load. Median µs/frame (minimum); *speed-up* = neither ÷ now. *frames "
        "with other parents*: per variant, the frames (of T) on which it kept other parents "
        "than *neither*. The top-k kernel is bit-identical to "
        "`lax.top_k`; the options and the step kernel change float32 rounding only, which can "
        "swap two slots whose weights agree to ~1e-6. *max |Δ map|*: the largest MAP-box "
        "difference to *neither*. *pinned*: the worker process restricted to one core "
        "(`os.sched_setaffinity`) before JAX started, so XLA's thread pool has one thread.",
        "",
        "| H | M | cores | now | jax_step | xla_top_k | xla_options | neither | speed-up "
        "| frames with other parents | max \\|Δ map\\| (px) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in ablations:
        cores = "1 (pinned)" if r.get("pin_cpu") is not None else "all"
        head = f"| {r['capacity']} | {r['num_dets']} | {cores} "
        if "skipped" in r:
            lines.append(head + f"| skipped: {r['skipped']} |" + " |" * 7)
            continue
        v = r["variants"]
        cells = [f"{_us(v[k]['per_frame']['median_us'])} ({_us(v[k]['per_frame']['min_us'])})"
                 for k in ("now", "jax_step", "xla_top_k", "xla_options", "neither")]
        gain = v["neither"]["per_frame"]["median_us"] / v["now"]["per_frame"]["median_us"]
        other = {k: x.get("frames_other_parents", 0) for k, x in v.items()}
        same = ", ".join(f"{k} {n}" for k, n in other.items() if n) or "none"
        diffs = [x["max_abs_map_diff_vs_neither"] or 0.0 for x in v.values()]
        lines.append(head + "| " + " | ".join(cells) + f" | {gain:.2f}× | "
                     f"{same} | {max(diffs):.1e} |")
    m16 = sorted((c, r) for (a, c, mm), r in single.items() if a == "pda" and mm == 16)
    lines += [
        "",
        "## 5. Scaling",
        "",
        "### 5a. In capacity (M = 16, T = "
        f"{report['config']['num_frames']}, whole `Track`)",
        "",
        "*per child*: µs/frame ÷ (H · (M + 1)), the H·(M+1) children branched, weighed and "
        "selected every frame. Linear cost in H·M shows as a flat column once the fixed "
        "per-frame cost is amortised.",
        "",
        "| H | children per frame | µs/frame | min | ns per child | peak RSS (MiB) | output |",
        "|---|---|---|---|---|---|---|",
    ]
    for c, r in m16:
        kids = c * 17
        lines.append(f"| {c} | {kids:,} | {_us(r['steady']['median_us'])} "
                     f"| {_us(r['steady']['min_us'])} "
                     f"| {r['steady']['median_us'] * 1000 / kids:.1f} "
                     f"| {_mib(r['memory']['peak_rss_growth_bytes'])} "
                     f"| {_bytes(r['output_bytes'])} |")
    lines += [
        "",
        "### 5b. In sequence length T",
        "",
        "One sequence of T frames at the cell below, `track(..., outputs=(\"map_box\",))` "
        "and, at the longest T, the whole `Track`. Per-frame time should not grow with T, "
        "and memory only by the inputs and the outputs asked for.",
        "",
        "| H | M | T | outputs | µs/frame | min | repeats | first call (s) | peak RSS (MiB) "
        "| inputs | output |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in scale_ts:
        outs = "map_box" if r["outputs"] else "whole Track"
        head = f"| {r['capacity']} | {r['num_dets']} | {r['num_frames']:,} | {outs} "
        if "skipped" in r:
            lines.append(head + f"| skipped: {r['skipped']} |" + " |" * 6)
            continue
        s = r["steady"]
        lines.append(head + f"| {_us(s['median_us'])} | {_us(s['min_us'])} | {s['repeats']} "
                     f"| {r['first_call_s']:.2f} "
                     f"| {_mib(r['memory']['peak_rss_growth_bytes'])} "
                     f"| {_bytes(r['input_bytes'])} | {_bytes(r['output_bytes'])} |")
    return lines


def _across(summaries: list[dict]) -> tuple[float, float]:
    """(median of the medians, min of the minima) of one case's summaries in several processes."""
    return (float(np.median([x["median_us"] for x in summaries])),
            float(np.min([x["min_us"] for x in summaries])))


def render_hoist(runs: list) -> list[str]:
    """Section 6: `track` with and without `hoist_small_loops`, processes alternating."""
    done = [r for r in runs if "skipped" not in r]
    if not done:
        return []
    lines = [
        "",
        "## 6. Hoisted loops (opt-in: `mhekf_jax.compile.hoist_small_loops()`)",
        "",
        "Whole `Track`, T = " + str(done[0]["num_frames"]) + ", one process per column run, "
        "processes without and with the setting alternating (" + str(len(done) // 2)
        + " of each). µs/frame: median over the processes of each one's median (min of the "
        "processes' minima). *same hypotheses*: parents, detections, counts and tracking flags "
        "identical in all processes (at capacity 1 the hoisted process runs the JAX step, the "
        "other the native step, whose floats round differently).",
        "",
        "| H | M | default µs/frame | hoisted µs/frame | speed-up | same hypotheses |",
        "|---|---|---|---|---|---|",
    ]
    off = [r for r in done if not r["hoist"]]
    on = [r for r in done if r["hoist"] and r["hoisted"]]
    if len(on) < len([r for r in done if r["hoist"]]):
        lines.insert(3, "**Warning: in some processes the setting did not take effect.**")
    for i, cell in enumerate(done[0]["cells"]):
        if not off or not on:
            continue
        a, amin = _across([r["cells"][i]["steady"] for r in off])
        b, bmin = _across([r["cells"][i]["steady"] for r in on])
        same = len({r["cells"][i]["digest"] for r in done}) == 1
        lines.append(f"| {cell['capacity']} | {cell['num_dets']} | {_us(a)} ({_us(amin)}) "
                     f"| {_us(b)} ({_us(bmin)}) | {a / b:.2f}× | {'yes' if same else 'NO'} |")
    return lines


def render_cpu(runs: list) -> list[str]:
    """Section 7: processes with and without `configure_cpu`, alternating."""
    done = [r for r in runs if "skipped" not in r]
    if not done:
        return []
    modes = ("default", "single", "sweep")
    by = {m: [r for r in done if r["cpu_mode"] == m] for m in modes}
    sw = done[0]["sweep"]
    lines = [
        "",
        "## 7. Process set-up (`mhekf_jax.compile.configure_cpu`)",
        "",
        "Processes of three kinds, alternating (" + str(len(done) // 3) + " of each): "
        "*default* (nothing set), *single* (`configure_cpu()`: one XLA:CPU thread, "
        "`PJRT_NPROC=1`, one device; what `mhekf track` and `mhekf demo` use), *sweep* "
        "(`configure_cpu(devices=cores)`: one CPU device per core, which XLA gives a thread "
        "each; what `mhekf sweep` uses). Loops not hoisted in any. Single sequences: whole "
        f"`Track`, T = {done[0]['num_frames']}, µs/frame median over the processes' medians "
        "(min of their minima). Sweep: `mhekf_jax.sweep` (filter + metrics) of "
        f"{sw['n']:,} settings at H = {sw['capacity']}, M = {sw['num_dets']}, "
        f"T = {sw['num_frames']}, µs per frame per setting (median of 3 calls after the "
        "first). *same*: identical parents (cells) and AUCs (sweep) in every process.",
        "",
        "| case | default | single | sweep | same |",
        "|---|---|---|---|---|",
    ]

    def cell(rs, get):
        if not rs:
            return "–"
        med, low = _across([get(r) for r in rs])
        return f"{_us(med)} ({_us(low)})"

    for i, c in enumerate(done[0]["cells"]):
        same = len({r["cells"][i]["digest"] for r in done}) == 1
        vals = [cell(by[m], lambda r, i=i: r["cells"][i]["steady"]) for m in modes]
        lines.append(f"| track {c['capacity']} x {c['num_dets']} | " + " | ".join(vals)
                     + f" | {'yes' if same else 'NO'} |")
    same = len({r["sweep"]["auc_digest"] for r in done}) == 1
    vals = [cell(by[m], lambda r: r["sweep"]["per_setting"]) for m in modes]
    lines.append(f"| sweep {sw['n']:,} x ({sw['capacity']} x {sw['num_dets']}) | "
                 + " | ".join(vals) + f" | {'yes' if same else 'NO'} |")
    devs = {m: sorted({r["devices"] for r in by[m]}) for m in modes}
    lines += ["", "Devices per kind: " + ", ".join(f"{m} {devs[m]}" for m in modes) + "."]
    return lines


def build_notes(report: dict) -> list[str]:
    notes = []
    m = report["machine"]
    code = report["code"]
    seen = {r["package_sha256"] for r in report["results"] if "package_sha256" in r}
    if len(seen) > 1:
        groups = {h: [_describe(r).strip() for r in report["results"]
                      if r.get("package_sha256") == h] for h in seen}
        notes.append("The package changed during the run, so the cases measured different "
                     "code: " + "; ".join(f"`{h[:12]}`: {', '.join(v)}"
                                          for h, v in groups.items()) + ".")
    elif code["package_sha256"] != code["package_sha256_end"]:
        notes.append("The package sources changed after the last case had loaded them (the "
                     "hash at the end differs); every case ran the same code.")
    cores = m["cpus_usable"] or 1
    loads = [r.get("load1_at_start", 0.0) for r in report["results"]]
    if max(loads + [m["load_avg_start"][0]]) > 0.5 * cores:
        notes.append(
            f"The machine was not idle: the 1-minute load average reached {max(loads):.1f} on "
            f"{cores} cores during the run (per-case values are in the JSON), so times are "
            "noisy; compare the IQRs."
        )
    for r in report["results"]:
        tag = _describe(r).strip()
        if "skipped" in r:
            notes.append(f"{tag}: skipped, {r['skipped']}.")
            continue
        for name in ("reference", "filterpy"):
            b = r.get(name)
            if b and "skipped" in b:
                notes.append(f"{tag}: {name} baseline skipped, {b['skipped']}.")
        s = r.get("per_setting") or r.get("steady")
        if s and s["repeats"] < 5:
            notes.append(f"{tag}: only {s['repeats']} repeats (slow case).")
        if not r.get("memory", {}).get("peak_exact", True):
            notes.append(f"{tag}: peak RSS is the process's peak since start (clear_refs "
                         "unavailable).")
    return notes


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="small grid, under a minute")
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results",
                    help="output folder (default benchmarks/results)")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        worker_main(json.loads(args.worker))
        return 0

    cfg = QUICK if args.quick else FULL
    mode = "quick" if args.quick else "full"
    t0 = time.perf_counter()
    machine = machine_info()
    code = code_state()
    _log(f"MHEKF benchmark ({mode}): {machine['cpu_model']}, {machine['cpus_usable']} cores, "
         f"jax {machine['jax']} {machine['backend']}, {machine['dtype']}")
    results = run_all(cfg)
    machine["load_avg_end"] = list(os.getloadavg())
    code["package_sha256_end"] = code_state()["package_sha256"]
    report = dict(mode=mode, machine=machine, code=code, config=cfg, results=results,
                  wall_s=time.perf_counter() - t0)
    report["notes"] = build_notes(report)
    args.out.mkdir(parents=True, exist_ok=True)
    stem = "bench_filter" if mode == "full" else "bench_filter_quick"
    (args.out / f"{stem}.json").write_text(json.dumps(report, indent=1) + "\n")
    (args.out / f"{stem}.md").write_text(render_markdown(report))
    _log(f"wrote {args.out / stem}.json and .md in {report['wall_s']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
