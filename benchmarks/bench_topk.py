"""Does the native top-k kernel pay for itself?

1. The vmapped sweep of `bench_sweep` (``jax.jit(jax.vmap(lambda p: track(dets, p,
   capacity=64, outputs="map_box").map_box))``, M = 16, T = 100, n in {256, 1024} settings)
   with ``topk="native"`` against ``topk="xla"``, this tree, alternating fresh processes.
   The kernel stays only if it buys >= 1.5x here.
2. The top-k op alone (`mhekf_jax.core.topk.top_k`, k = 64) on [n, 1104] float32 rows
   (1104 = 64 x (16 + 1) + 16: the children of one frame at 64 x 16), n in {1, 256, 1024},
   both backends jitted in one process, repeats interleaved.

(The single-sequence gain is `bench_step`'s ``new_xla/new_native`` column.)

    python benchmarks/bench_topk.py [--quick] [--out DIR]
"""

from __future__ import annotations

import time

import bench_sweep
import harness as hz
import numpy as np

# The vmapped sweep of bench_sweep, without its `mhekf_jax.sweep` part, plus the op alone.
FULL = dict(
    bench_sweep.FULL,
    rounds=3,
    with_sweep=False,
    sweep_n=0,
    op_rows=[1, 256, 1024],
    op_width=1104,
    op_k=64,
    op_budget_s=1.5,
)
QUICK = dict(
    bench_sweep.QUICK,
    sweep_n=0,
    op_rows=[1, 256],
    op_width=1104,
    op_k=64,
    op_budget_s=0.2,
)
VARIANTS = {
    "new_xla": bench_sweep.VARIANTS["new_xla"],
    "new_native": bench_sweep.VARIANTS["new_native"],
}


def op_case(spec: dict) -> dict:
    import jax
    import jax.numpy as jnp

    from mhekf_jax import native
    from mhekf_jax.core.topk import top_k

    hz.warm_jax()
    k, width = spec["op_k"], spec["op_width"]
    rng = np.random.default_rng(0)
    out = dict(spec, native_available=native.available(), rows={})
    for n in spec["op_rows"]:
        x = jnp.asarray(rng.normal(size=(n, width)).astype(np.float32))
        fns = {b: jax.jit(lambda v, b=b: top_k(v, k, b)[1]) for b in ("xla", "native")}
        idx = {b: np.asarray(jax.block_until_ready(f(x))) for b, f in fns.items()}
        times = {b: [] for b in fns}
        start = time.perf_counter()
        while len(times["xla"]) < 5 or (
            time.perf_counter() - start < spec["op_budget_s"] and len(times["xla"]) < 5000
        ):
            for b, f in fns.items():
                t0 = time.perf_counter()
                jax.block_until_ready(f(x))
                times[b].append(time.perf_counter() - t0)
        out["rows"][str(n)] = dict(
            same_indices=bool(np.array_equal(idx["xla"], idx["native"])),
            **{b: hz.summarize(t, n) for b, t in times.items()},
            gain=float(np.median(times["xla"]) / np.median(times["native"])),
        )
    return out


def main():
    args, command, t_start = hz.cli(__doc__.splitlines()[0])
    spec0 = QUICK if args.quick else FULL
    machine = hz.machine_info()
    rounds = bench_sweep.run_rounds(
        hz.ROOT / "benchmarks" / "bench_sweep.py", "sweep_case", spec0, VARIANTS, None
    )
    hz.log("top-k op alone")
    op = hz.run_case(__file__, "op_case", spec0)
    wall = time.perf_counter() - t_start
    summary = bench_sweep.summarize_rounds(
        rounds, list(VARIANTS), spec0, pairs=(("new_xla", "new_native"),)
    )
    payload = dict(
        command=command,
        machine=machine,
        spec=spec0,
        rounds=rounds,
        op=op,
        wall_s=wall,
        summary=summary,
    )
    loads = hz.loads_of([*(c for rnd in rounds for c in rnd.values()), op])
    md = bench_sweep.report(
        payload,
        loads,
        title="bench_topk: does the native top-k pay?",
        question="does the native top-k kernel buy >= 1.5x on vmapped "
        "sweeps (and what does it buy on the op alone)?",
    )
    lines = [md, "", "## Verdict on the sweep", ""]
    for n in spec0["sizes"]:
        r = summary[str(n)]["ratios"].get("new_xla/new_native")
        if r:
            lines.append(
                f"- n = {n}: native top-k gain {r['median']:.2f}x "
                f"[{r['min']:.2f}–{r['max']:.2f}] over {r['rounds']} rounds: "
                + ("meets" if r["median"] >= 1.5 else "below")
                + " the 1.5x bar."
            )
    lines += [
        "",
        f"## The top-k op alone (k = {spec0['op_k']}, rows of {spec0['op_width']})",
        "",
        "µs per row (call time ÷ rows), median (min); both backends in one process, "
        "repeats interleaved. *gain* = xla ÷ native.",
        "",
        "| rows | xla | native | gain | same indices |",
        "|---|---|---|---|---|",
    ]
    if "rows" in op:
        for n, r in op["rows"].items():
            lines.append(
                f"| {n} | {hz.fmt_us(r['xla']['median_us'])} "
                f"({hz.fmt_us(r['xla']['min_us'])}) | "
                f"{hz.fmt_us(r['native']['median_us'])} "
                f"({hz.fmt_us(r['native']['min_us'])}) | {r['gain']:.2f}x | "
                f"{'yes' if r['same_indices'] else 'NO'} |"
            )
    else:
        lines.append(f"(failed: {op.get('error', '')[-300:]})")
    hz.write_results(hz.result_name(__file__, args.quick), payload, "\n".join(lines), args.out)


if __name__ == "__main__":
    main()
