"""How fast is a vmapped parameter sweep, before vs after the one-step change?

``jax.jit(jax.vmap(lambda p: mk.track(dets, p, capacity=64, outputs="map_box").map_box))`` over
n in {256, 1024} settings (``meas_std_pos`` swept from 2 to 20 px), capacity 64, M = 16,
T = 100 frames, float32; µs per frame per setting. The same four variants as `bench_step`
(this tree with ``topk="xla"`` / ``"native"``; ``before-one-step`` with ``MHEKF_STEP=xla`` /
``auto``), plus ``old_xla_tuned``: the old tree's JAX step under its own
``mhekf_jax.compile.jit`` (its XLA options; a plain ``jax.jit`` around `track` compiles with
XLA's defaults, the options of the inner jit do not apply), as its `mhekf_jax.sweep` ran it,
and ``new_native_tuned``: this tree's step, ``topk="native"``, under
``jax.jit(..., compiler_options={"xla_cpu_use_fusion_emitters": False})`` (public API).
Alternating fresh processes, rounds rotated; ratios per round, median over rounds.

Also ``mhekf_jax.sweep`` (filter + metrics) of 1024 settings in each variant's process (its
own ``timing["run_s"]``). In this tree `mhekf_jax.sweep` compiles with that option
(``mhekf_jax.analysis.sweep.CPU_COMPILER_OPTIONS``); the *new_xla* and *new_native* processes
switch it off, *new_native_tuned* keeps it, so the sweep rows compare the two.

    python benchmarks/bench_sweep.py [--quick] [--out DIR]
"""

from __future__ import annotations

import time

import harness as hz
import numpy as np

FULL = dict(
    capacity=64,
    num_dets=16,
    num_frames=100,
    sizes=[256, 1024],
    rounds=2,
    min_repeats=3,
    budget_s=3.0,
    with_sweep=True,
    sweep_n=1024,
)
QUICK = dict(
    capacity=16,
    num_dets=16,
    num_frames=50,
    sizes=[64],
    rounds=1,
    min_repeats=2,
    budget_s=0.2,
    with_sweep=False,
    sweep_n=64,
)

VARIANTS = {  # name: (old tree?, env, topk argument, old compile.jit?)
    "new_xla": (False, {}, "xla", False),
    "new_native": (False, {}, "native", False),
    "old_xla": (True, hz.old_env("xla"), None, False),
    "old_native": (True, hz.old_env("auto"), None, False),
    "old_xla_tuned": (True, hz.old_env("xla"), None, True),
    "new_native_tuned": (False, {}, "native", True),
}
MAIN4 = ("new_xla", "new_native", "old_xla", "old_native")


def sweep_case(spec: dict) -> dict:
    """Each n of ``spec["sizes"]``: first call and repeats of the jitted vmapped sweep."""
    import jax
    import jax.numpy as jnp

    import mhekf_jax as mk

    hz.warm_jax()
    cap, t = spec["capacity"], spec["num_frames"]
    dets, gt = hz.make_detections(t, spec["num_dets"], seed=0)
    base = mk.Params.default(dets.image_size)
    kw = dict(capacity=cap, outputs="map_box")
    if spec.get("topk"):
        kw["topk"] = spec["topk"]
    jit = jax.jit
    new_tree = not spec.get("old")
    if new_tree:
        from mhekf_jax.analysis import sweep as sweep_module

        if not spec.get("tuned"):
            sweep_module.CPU_COMPILER_OPTIONS = {}  # mk.sweep with XLA's defaults
        else:

            def jit(f):
                return jax.jit(f, compiler_options={"xla_cpu_use_fusion_emitters": False})
    elif spec.get("tuned"):
        from mhekf_jax.compile import jit  # the old tree's jit with its XLA options
    fn = jit(jax.vmap(lambda p: mk.track(dets, p, **kw).map_box))
    cases = []
    for n in spec["sizes"]:
        grid = base.stack(n).replace(meas_std_pos=jnp.linspace(2.0, 20.0, n))
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn(grid))
        first = time.perf_counter() - t0
        times = hz.repeat_timed(
            lambda grid=grid: jax.block_until_ready(fn(grid)),
            min_repeats=spec["min_repeats"],
            budget_s=spec["budget_s"],
        )
        cases.append(
            dict(
                n=n,
                first_call_s=first,
                per_setting=hz.summarize(times, t * n),
                map_box_sum=float(np.nansum(np.asarray(out, np.float64))),
            )
        )
    res = dict(spec, cases=cases)
    if spec.get("with_sweep"):
        n = spec["sweep_n"]
        grid = base.stack(n).replace(meas_std_pos=jnp.linspace(2.0, 20.0, n))
        skw = dict(capacity=cap, init_box=gt[0])
        runs = [mk.sweep(dets, gt, grid, **skw) for _ in range(3)]
        res["sweep"] = dict(
            n=n,
            compile_s=runs[0].timing.get("compile_s"),
            per_setting=hz.summarize([r.timing["run_s"] for r in runs[1:]], t * n),
        )
    return res


def main():
    args, command, t_start = hz.cli(__doc__.splitlines()[0])
    spec0 = QUICK if args.quick else FULL
    machine = hz.machine_info()
    old = hz.ensure_old_tree()
    variants = {k: v for k, v in VARIANTS.items() if old or not v[0]}
    if args.quick:
        variants.pop("old_xla_tuned", None)
    if old:
        for step in ("auto", "xla"):
            hz.run_case(
                hz.ROOT / "benchmarks" / "bench_step.py",
                "warm_old",
                {},
                pythonpath=str(old),
                env=hz.old_env(step),
            )
    rounds = run_rounds(__file__, "sweep_case", spec0, variants, old)
    wall = time.perf_counter() - t_start
    payload = dict(
        command=command,
        machine=machine,
        spec=spec0,
        rounds=rounds,
        wall_s=wall,
        summary=summarize_rounds(rounds, list(variants), spec0),
    )
    loads = hz.loads_of(c for rnd in rounds for c in rnd.values())
    hz.write_results(
        hz.result_name(__file__, args.quick), payload, report(payload, loads), args.out
    )


def run_rounds(script, func, spec0, variants, old) -> list[dict]:
    """`harness.run_rounds` over this script's variant tuples (name -> old?, env, topk, tuned)."""
    entries = {n: (o, e, dict(topk=k, tuned=tu, old=o)) for n, (o, e, k, tu) in variants.items()}
    return hz.run_rounds(script, func, spec0, entries, old)


def summarize_rounds(rounds, names, spec, pairs=None) -> dict:
    pairs = pairs or (
        ("new_xla", "old_xla"),
        ("new_native", "old_xla"),
        ("new_xla", "old_xla_tuned"),
        ("new_native", "old_xla_tuned"),
        ("new_xla", "old_native"),
        ("new_native", "old_native"),
        ("new_xla", "new_native"),
        ("old_xla", "old_native"),
        ("new_native", "new_native_tuned"),
        ("new_native_tuned", "old_xla"),
        ("new_native_tuned", "old_xla_tuned"),
    )
    out = {}
    for n in spec["sizes"]:
        cell, per_round = dict(variants={}, ratios={}), {}
        for v in names:
            cs = [
                next((c for c in rnd[v].get("cases", []) if c["n"] == n), None)
                for rnd in rounds
                if v in rnd
            ]
            cs = [c for c in cs if c]
            if not cs:
                continue
            per_round[v] = [c["per_setting"]["median_us"] for c in cs]
            all_t = [x for c in cs for x in c["per_setting"]["times_s"]]
            cell["variants"][v] = dict(
                per_setting=hz.summarize(all_t, spec["num_frames"] * n, keep_times=False),
                round_medians_us=per_round[v],
                first_call_s=float(np.median([c["first_call_s"] for c in cs])),
                map_box_sum=cs[0]["map_box_sum"],
            )
        for a, b in pairs:
            if a in per_round and b in per_round and len(per_round[a]) == len(per_round[b]):
                cell["ratios"][f"{a}/{b}"] = hz.median_ratio(per_round[a], per_round[b])
        out[str(n)] = cell
    sw = {}
    for v in names:
        runs = [rnd[v]["sweep"] for rnd in rounds if v in rnd and "sweep" in rnd[v]]
        if runs:
            sw[v] = dict(
                per_setting_us=float(np.median([r["per_setting"]["median_us"] for r in runs])),
                compile_s=float(np.median([r["compile_s"] or np.nan for r in runs])),
                n=runs[0]["n"],
            )
    out["mk_sweep"] = sw
    return out


def report(
    p: dict,
    loads,
    title="bench_sweep: vmapped sweeps, before vs after",
    question="how fast is a jitted, vmapped sweep of `track` over parameter settings, "
    "before vs after the one-step change?",
) -> str:
    s, spec = p["summary"], p["spec"]
    names = [
        v for v in VARIANTS if any(v in c["variants"] for k, c in s.items() if k != "mk_sweep")
    ]
    lines = [hz.header_md(title, question, p["command"], p["machine"], p["wall_s"], loads)]
    lines += [
        f"`jax.jit(jax.vmap(lambda p: track(dets, p, capacity={spec['capacity']}, "
        f'outputs="map_box").map_box))(grid)`, M = {spec["num_dets"]}, T = '
        f"{spec['num_frames']}, `meas_std_pos` swept; {spec['rounds']} rounds of alternating "
        "fresh processes. µs per frame per setting = call time ÷ (T · n); median over all "
        "repeats of all rounds (minimum in parentheses). *first*: first call (trace + compile "
        "+ run), s.",
        "",
        "| n | " + " | ".join(names) + " |",
        "|---" * (len(names) + 1) + "|",
    ]
    for n in spec["sizes"]:
        v = s[str(n)]["variants"]
        lines.append(
            f"| {n} | "
            + " | ".join(
                f"{hz.fmt_us(v[x]['per_setting']['median_us'])} "
                f"({hz.fmt_us(v[x]['per_setting']['min_us'])}); first {v[x]['first_call_s']:.1f}"
                if x in v
                else "–"
                for x in names
            )
            + " |"
        )
    rk = sorted(
        {k for n in spec["sizes"] for k in s[str(n)]["ratios"]},
        key=lambda k: (
            list(s[str(spec["sizes"][0])]["ratios"]).index(k)
            if k in s[str(spec["sizes"][0])]["ratios"]
            else 99
        ),
    )
    lines += [
        "",
        "## Ratios (time / time, > 1 = the first is slower)",
        "",
        "Per round; median over rounds [min–max].",
        "",
        "| n | " + " | ".join(rk) + " |",
        "|---" * (len(rk) + 1) + "|",
    ]
    for n in spec["sizes"]:
        r = s[str(n)]["ratios"]
        lines.append(
            f"| {n} | "
            + " | ".join(
                f"{r[k]['median']:.2f} [{r[k]['min']:.2f}–{r[k]['max']:.2f}]" if k in r else "–"
                for k in rk
            )
            + " |"
        )
    sw = s.get("mk_sweep") or {}
    if sw:
        lines += [
            "",
            "## `mhekf_jax.sweep` (filter + metrics)",
            "",
            "`mk.sweep(dets, gt, grid, capacity=..., init_box=gt[0])`; µs per frame per "
            'setting from its `timing["run_s"]` (median of 2 calls after the first).',
            "",
            "| variant | n | µs/frame/setting | compile (s) |",
            "|---|---|---|---|",
        ]
        for v, x in sw.items():
            lines.append(
                f"| {v} | {x['n']} | {hz.fmt_us(x['per_setting_us'])} | {x['compile_s']:.2f} |"
            )
    lines += [
        "",
        "Checksums of the MAP boxes (sum over all settings and frames), first round: "
        + "; ".join(
            f"{v} n={n}: {s[str(n)]['variants'][v]['map_box_sum']:.6g}"
            for n in spec["sizes"]
            for v in names
            if v in s[str(n)]["variants"]
        ),
    ]
    lines += hz.errors_md(p["rounds"], 300)
    return "\n".join(lines)


if __name__ == "__main__":
    main()
