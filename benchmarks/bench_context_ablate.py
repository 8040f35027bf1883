"""What in the context path costs the time (issue 24, item 1)? Ablations of K = 16 against K = 0.

Each variant runs in a fresh process (`harness.run_case`: the library's internal functions
are replaced before anything is traced, and `track`'s inner jit caches its first trace, so
two variants can never share one process), and times, in that process, K = 0 and K = 16
side by side (alternating repeats): the ratio is the figure, not the absolute time.

- ``full``: `mhekf_jax.track` with 16 context objects, as the library is;
- ``no BP``: `mhekf_jax.core.context.messages` (which the filter calls) replaced by its
  start, ν = 0 and l = 1 (no iterations: every object's beliefs as if alone, one softmax per
  row, the target's message λ = 0): the cost of the belief propagation's iterations and of
  its leave-one-out sums;
- ``no update``: `mhekf_jax.core.context.update` returns the predicted objects (no hard
  update, existence, deletion or birth);
- ``no Bethe``: `mhekf_jax.core.context.bethe_log_evidence` and `bethe_of_messages` return
  Σ_j b_j (the frame's evidence not computed);
- ``nothing``: `mhekf_jax.core.filter._context_frame` returns the objects unchanged and no
  message (the state still carries the K objects): what carrying them costs.

Two shapes: **sweep**, ``jax.vmap`` of `track` over S = 256 settings of ``meas_rel_pos``
(capacity 16, M = 16, T = 100; what `mhekf_jax.sweep` runs), µs per setting-frame; and
**single**, one sequence (capacity 16, M = 16, T = 300), µs per frame. Synthetic frames of
`harness.make_detections`; outputs `OUTPUTS` (with the boxes alone, XLA drops whatever
no longer reaches them: an ablation that cuts the objects off the target would remove the
whole context path and time nothing); the library's default regimes. The ablated filters are
wrong filters: they are timed, never used.

    python benchmarks/bench_context_ablate.py [--quick] [--out DIR]
"""

from __future__ import annotations

import time

import harness as hz

FULL = dict(settings=256, sweep_frames=100, single_frames=300, num_dets=16, repeats=7)
QUICK = dict(settings=16, sweep_frames=20, single_frames=50, num_dets=8, repeats=2)
VARIANTS = ("full", "no BP", "no update", "no Bethe", "nothing")
CAPACITY, CONTEXT = 16, 16
OUTPUTS = ("map_box", "frame_log_evidence", "context_exist")
"""What every variant outputs: the boxes, the frame's evidence (what `track_adaptive` compares)
and the objects' existence, so that no part of the context path is dead code that XLA drops."""


def _ablate(variant: str) -> None:
    """Replace the library function ``variant`` names (in this process only)."""
    import jax.numpy as jnp

    from mhekf_jax.core import context as ctx_lib
    from mhekf_jax.core import filter as filt

    def predicted(ctx_bar, innov, y, starts, choice, log_q, model, params, births=True, emb=None):
        return ctx_bar

    def no_bethe(a, b, *rest):
        return jnp.sum(b)

    def no_iterations(a, b, iters):
        big_a, big_b, m = ctx_lib._scaled_rows(a, b)
        return ctx_lib.Messages(big_a, big_b, m, jnp.zeros_like(a), jnp.zeros_like(a))

    def unchanged(log_w, ctx, used, starts, y, *rest):
        return None, ctx, jnp.zeros((), y.dtype), None  # no λ, no target row

    if variant == "no BP":
        ctx_lib.messages = no_iterations
    elif variant == "no update":
        ctx_lib.update = predicted
    elif variant == "no Bethe":
        ctx_lib.bethe_log_evidence = ctx_lib.bethe_of_messages = no_bethe
    elif variant == "nothing":
        filt._context_frame = unchanged
    elif variant != "full":
        raise ValueError(f"unknown variant {variant!r}")


def case(spec: dict) -> dict:
    """One variant: K = 0 and K = 16 timed side by side, in both shapes."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    import mhekf_jax as mk
    from mhekf_jax.core.filter import track

    _ablate(spec["variant"])
    out = {}
    m = spec["num_dets"]
    for shape in ("sweep", "single"):
        t_len = spec["sweep_frames" if shape == "sweep" else "single_frames"]
        dets, gt = hz.make_detections(t_len, m, seed=1)
        base = mk.Params.default(dets.image_size, fps=dets.fps)
        n_set = spec["settings"] if shape == "sweep" else 1
        batch = base.stack(n_set)._replace(meas_rel_pos=jnp.linspace(0.02, 0.2, n_set))
        fns = {}
        for k in (0, CONTEXT):

            def one(p, k=k, dets=dets, box=gt[0]):
                kw = dict(capacity=CAPACITY, init_box=box, outputs=OUTPUTS, context=k)
                out = track(dets, p, **kw)
                return out.map_box, out.frame_log_evidence, out.context_exist

            fns[k] = jax.jit(jax.vmap(one) if shape == "sweep" else one)
        arg = batch if shape == "sweep" else base
        first = {}
        for k, f in fns.items():
            t0 = time.perf_counter()
            jax.block_until_ready(f(arg))
            first[k] = time.perf_counter() - t0
        times = {k: [] for k in fns}
        for _ in range(spec["repeats"]):
            for k, f in fns.items():
                t0 = time.perf_counter()
                jax.block_until_ready(f(arg))
                times[k].append(time.perf_counter() - t0)
        per = 1e6 / (t_len * n_set)
        med = {k: float(np.median(v)) * per for k, v in times.items()}
        out[shape] = dict(
            us={str(k): v for k, v in med.items()},
            ratio=med[CONTEXT] / med[0],
            first_s={str(k): v for k, v in first.items()},
        )
    return out


def main():
    args, command, t0 = hz.cli(__doc__.splitlines()[0])
    spec = QUICK if args.quick else FULL
    results, loads = {}, []
    for v in VARIANTS:
        results[v] = hz.run_case(__file__, "case", dict(spec, variant=v))
        loads.append(hz.load_avg())
        if "error" not in results[v]:
            hz.log(f"{v}: sweep {results[v]['sweep']['ratio']:.2f}x, "
                   f"single {results[v]['single']['ratio']:.2f}x")  # fmt: skip
    machine = hz.machine_info()
    lines = [
        hz.header_md(
            "Context objects: what their cost is made of",
            "Which part of the context path makes K = 16 cost more than K = 0?",
            command,
            machine,
            time.perf_counter() - t0,
            loads,
        ),
        f"Capacity {CAPACITY}, M = {spec['num_dets']}; sweep: vmap over {spec['settings']} "
        f"settings, T = {spec['sweep_frames']}, µs per setting-frame; single: one sequence, "
        f"T = {spec['single_frames']}, µs per frame. Each row is its own process, K = 0 and "
        f"K = 16 timed side by side there (median of {spec['repeats']} alternating repeats); "
        "the docstring of the script says what each ablation removes.",
        "",
        "| variant | sweep K = 0 | sweep K = 16 | sweep ratio | single K = 0 | single K = 16 "
        "| single ratio |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for v, r in results.items():
        if "error" in r:
            lines.append(f"| {v} | error | | | | | |")
            continue
        s, g = r["sweep"], r["single"]
        lines.append(
            f"| {v} | {s['us']['0']:.2f} | {s['us'][str(CONTEXT)]:.2f} | {s['ratio']:.2f}x "
            f"| {g['us']['0']:.1f} | {g['us'][str(CONTEXT)]:.1f} | {g['ratio']:.2f}x |"
        )
    payload = dict(spec=spec, command=command, machine=machine, results=results)
    hz.write_results(hz.result_name(__file__, args.quick), payload, "\n".join(lines), args.out)


if __name__ == "__main__":
    main()
