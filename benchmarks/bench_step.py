"""How fast is one step, before vs after the one-step change?

Single-sequence `mhekf_jax.track` (T = 300, float32, every slot valid and used, whole `Track`)
at capacity x M in {1x1, 16x16, 64x16, 256x16}, for four variants run in alternating fresh
processes (each round runs every variant once, in a rotated order):

- ``new_xla``: this tree, ``track(..., topk="xla")`` (``lax.top_k``);
- ``new_native``: this tree, ``track(..., topk="native")`` (the optional native top-k kernel);
- ``old_xla``: the commit ``before-one-step`` (a worktree at /tmp/before on ``PYTHONPATH``)
  with ``MHEKF_STEP=xla``: its JAX step, its native top-k and its XLA options;
- ``old_native``: the same commit with ``MHEKF_STEP=auto``: its native C++ step.

Per cell: the first call in the process (trace + lower + compile + run), the ahead-of-time
``lower`` / ``compile`` of the library's inner jitted function after ``jax.clear_caches()``,
and the steady state (µs per frame). Ratios are taken per round (both processes of a ratio ran
back to back) and the median over rounds is reported.

Also, in this tree: the same `track` under ``jax.jit`` with
``compiler_options={"xla_cpu_use_fusion_emitters": False}`` against plain ``jax.jit``, repeats
interleaved in one process (the library dropped that option unless it buys >= 1.3x).

    python benchmarks/bench_step.py [--quick] [--out DIR]
"""

from __future__ import annotations

import hashlib
import time

import harness as hz
import numpy as np

FULL = dict(
    cells=[[1, 1], [16, 16], [64, 16], [256, 16]],
    num_frames=300,
    rounds=3,
    budget_s=1.2,
    min_repeats=7,
)
QUICK = dict(cells=[[16, 16]], num_frames=100, rounds=1, budget_s=0.2, min_repeats=3)

VARIANTS = {  # name: (old tree?, env, topk argument)
    "new_xla": (False, {}, "xla"),
    "new_native": (False, {}, "native"),
    "old_xla": (True, hz.old_env("xla"), None),
    "old_native": (True, hz.old_env("auto"), None),
}
FUSION_OPTION = {"xla_cpu_use_fusion_emitters": False}


def _inner_lower_compile(dets, params, capacity, topk):
    """AOT lower and compile times of the library's inner jitted function (either tree)."""
    import importlib
    import inspect

    import jax

    import mhekf_jax as mk

    if "topk" in inspect.signature(mk.make_config).parameters:  # this tree
        f = importlib.import_module("mhekf_jax.core.filter")
        config = mk.make_config(capacity, "pda", topk=topk or "auto")
    else:  # the old, flat tree
        f = importlib.import_module("mhekf_jax.filter")
        config = mk.make_config(capacity, "pda")
    jax.clear_caches()
    args = (dets.boxes, dets.scores, dets.valid, params, np.zeros(4))
    t0 = time.perf_counter()
    lowered = f._track_arrays.lower(*args, config=config, has_init=False)
    t1 = time.perf_counter()
    lowered.compile()
    return t1 - t0, time.perf_counter() - t1


def digest(out) -> str:
    """Hash of the hypotheses chosen (parents, detections, counts), not of the floats."""
    h = hashlib.sha256()
    for leaf in (out.parent, out.det_index, out.n_active):
        h.update(np.ascontiguousarray(np.asarray(leaf)).tobytes())
    return h.hexdigest()[:16]


def step_case(spec: dict) -> dict:
    import jax

    import mhekf_jax as mk

    hz.warm_jax()
    cells = []
    for cap, m in spec["cells"]:
        dets, _ = hz.make_detections(spec["num_frames"], m, seed=0)
        params = mk.Params.default(dets.image_size)
        kw = dict(capacity=cap)
        if spec["topk"]:
            kw["topk"] = spec["topk"]

        def run(dets=dets, params=params, kw=kw):
            return jax.block_until_ready(mk.track(dets, params, **kw))

        t0 = time.perf_counter()
        out = run()
        first = time.perf_counter() - t0
        times = hz.repeat_timed(run, min_repeats=spec["min_repeats"], budget_s=spec["budget_s"])
        lower_s, compile_s = _inner_lower_compile(dets, params, cap, spec["topk"])
        cells.append(
            dict(
                capacity=cap,
                num_dets=m,
                first_call_s=first,
                lower_s=lower_s,
                compile_s=compile_s,
                steady=hz.summarize(times, spec["num_frames"]),
                digest=digest(out),
                map_box=np.asarray(out.map_box, np.float64).round(4).tolist(),
            )
        )
    return dict(spec, cells=cells)


def fusion_case(spec: dict) -> dict:
    """Plain ``jax.jit`` of `track` vs the same with the fusion-emitter option, interleaved."""
    import jax

    import mhekf_jax as mk

    hz.warm_jax()
    cells = []
    for cap, m in spec["cells"]:
        dets, _ = hz.make_detections(spec["num_frames"], m, seed=0)
        params = mk.Params.default(dets.image_size)

        def f(d, p, cap=cap):
            return mk.track(d, p, capacity=cap)

        fns, comp = {}, {}
        builds = (("plain", {}), ("no_fusion_emitters", dict(compiler_options=FUSION_OPTION)))
        for name, kw in builds:
            jitted = jax.jit(f, **kw)
            t0 = time.perf_counter()
            compiled = jitted.lower(dets, params).compile()
            comp[name] = time.perf_counter() - t0
            fns[name] = compiled
            jax.block_until_ready(compiled(dets, params))
        times = {name: [] for name in fns}
        start = time.perf_counter()
        while (
            len(times["plain"]) < spec["min_repeats"]
            or time.perf_counter() - start < 2 * spec["budget_s"]
        ) and len(times["plain"]) < 500:
            for name, fn in fns.items():
                t0 = time.perf_counter()
                jax.block_until_ready(fn(dets, params))
                times[name].append(time.perf_counter() - t0)
        cells.append(
            dict(
                capacity=cap,
                num_dets=m,
                compile_s=comp,
                steady={k: hz.summarize(v, spec["num_frames"]) for k, v in times.items()},
            )
        )
    return dict(spec, cells=cells)


def warm_old(spec: dict) -> dict:
    """One tiny call, so that the old tree's native kernels are compiled into its cache."""
    import jax

    import mhekf_jax as mk

    dets, _ = hz.make_detections(10, 4)
    jax.block_until_ready(mk.track(dets, mk.Params.default(dets.image_size), capacity=4))
    return {}


def main():
    args, command, t_start = hz.cli(__doc__.splitlines()[0])
    spec0 = QUICK if args.quick else FULL
    machine = hz.machine_info()
    old = hz.ensure_old_tree()
    variants = {k: v for k, v in VARIANTS.items() if old or not v[0]}
    if old:
        for step in ("auto", "xla"):
            hz.run_case(__file__, "warm_old", {}, pythonpath=str(old), env=hz.old_env(step))
    names = list(variants)

    def fusion_round(r):
        hz.log(f"round {r + 1}: fusion-emitter ablation")
        return {"fusion": hz.run_case(__file__, "fusion_case", dict(spec0, variant="fusion"))}

    entries = {n: (o, e, dict(topk=k)) for n, (o, e, k) in variants.items()}
    rounds = hz.run_rounds(__file__, "step_case", spec0, entries, old, after_round=fusion_round)
    wall = time.perf_counter() - t_start
    payload = dict(
        command=command,
        machine=machine,
        spec=spec0,
        rounds=rounds,
        wall_s=wall,
        summary=summarize_rounds(rounds, names, spec0),
    )
    name = hz.result_name(__file__, args.quick)
    loads = hz.loads_of(c for rnd in rounds for c in rnd.values())
    hz.write_results(name, payload, report(payload, loads), args.out)


def _cell(res: dict, cap: int, m: int) -> dict | None:
    for c in res.get("cells", []):
        if c["capacity"] == cap and c["num_dets"] == m:
            return c
    return None


def summarize_rounds(rounds, names, spec) -> dict:
    out = {}
    for cap, m in spec["cells"]:
        key = f"{cap}x{m}"
        cell = dict(variants={}, ratios={}, fusion={})
        per_round = {n: [] for n in names}
        for n in names:
            cs = [_cell(rnd[n], cap, m) for rnd in rounds if n in rnd]
            cs = [c for c in cs if c]
            if not cs:
                continue
            all_t = [t for c in cs for t in c["steady"]["times_s"]]
            per_round[n] = [c["steady"]["median_us"] for c in cs]
            cell["variants"][n] = dict(
                steady=hz.summarize(all_t, spec["num_frames"], keep_times=False),
                round_medians_us=per_round[n],
                first_call_s=float(np.median([c["first_call_s"] for c in cs])),
                lower_s=float(np.median([c["lower_s"] for c in cs])),
                compile_s=float(np.median([c["compile_s"] for c in cs])),
                digest=cs[0]["digest"],
            )
        for a, b in (
            ("new_xla", "old_xla"),
            ("new_native", "old_xla"),
            ("new_xla", "old_native"),
            ("new_native", "old_native"),
            ("new_xla", "new_native"),
            ("old_xla", "old_native"),
        ):
            if per_round.get(a) and per_round.get(b) and len(per_round[a]) == len(per_round[b]):
                cell["ratios"][f"{a}/{b}"] = hz.median_ratio(per_round[a], per_round[b])
        # MAP-box agreement with new_xla (first round)
        ref = _cell(rounds[0].get("new_xla", {}), cap, m)
        if ref:
            for n in names:
                c = _cell(rounds[0].get(n, {}), cap, m)
                if c:
                    a, b = np.asarray(ref["map_box"]), np.asarray(c["map_box"])
                    ok = np.isfinite(a).all(-1) & np.isfinite(b).all(-1)
                    cell["variants"][n]["max_map_diff_vs_new_xla"] = (
                        float(np.abs(a[ok] - b[ok]).max()) if ok.any() else None
                    )
        fz = [_cell(rnd.get("fusion", {}), cap, m) for rnd in rounds]
        fz = [c for c in fz if c]
        if fz:
            plain = [c["steady"]["plain"]["median_us"] for c in fz]
            opt = [c["steady"]["no_fusion_emitters"]["median_us"] for c in fz]
            cell["fusion"] = dict(
                plain_us=float(np.median(plain)),
                no_fusion_emitters_us=float(np.median(opt)),
                gain=hz.median_ratio(plain, opt),
                compile_plain_s=float(np.median([c["compile_s"]["plain"] for c in fz])),
                compile_option_s=float(
                    np.median([c["compile_s"]["no_fusion_emitters"] for c in fz])
                ),
            )
        out[key] = cell
    return out


def report(p: dict, loads) -> str:
    s, spec = p["summary"], p["spec"]
    names = list(VARIANTS)
    lines = [
        hz.header_md(
            "bench_step: one step, before vs after",
            "how fast is one step of `track`, before vs after the one-step change?",
            p["command"],
            p["machine"],
            p["wall_s"],
            loads,
        )
    ]
    lines += [
        f"Single sequence, T = {spec['num_frames']}, float32, every slot valid and used, whole "
        f"`Track`; {spec['rounds']} rounds of alternating fresh processes (one per variant per "
        'round). *new_xla* / *new_native*: this tree, `track(..., topk="xla"|"native")`. '
        "*old_xla*: `before-one-step` with `MHEKF_STEP=xla` (its JAX step, native top-k, XLA "
        "options). *old_native*: `before-one-step`, `MHEKF_STEP=auto` (its native C++ step).",
        "",
        "## Steady state, µs per frame",
        "",
        "Median over all repeats of all rounds (minimum in parentheses).",
        "",
        "| H x M | " + " | ".join(names) + " |",
        "|---" * (len(names) + 1) + "|",
    ]
    for key, c in s.items():
        v = c["variants"]
        lines.append(
            f"| {key} | "
            + " | ".join(
                f"{hz.fmt_us(v[n]['steady']['median_us'])} ({hz.fmt_us(v[n]['steady']['min_us'])})"
                if n in v
                else "–"
                for n in names
            )
            + " |"
        )
    ratio_keys = [
        "new_xla/old_xla",
        "new_native/old_xla",
        "new_xla/old_native",
        "new_native/old_native",
        "new_xla/new_native",
        "old_xla/old_native",
    ]
    lines += [
        "",
        "## Ratios (time / time, > 1 = the first is slower)",
        "",
        "Per round, the two processes' medians; median over rounds [min–max].",
        "",
        "| H x M | " + " | ".join(ratio_keys) + " |",
        "|---" * (len(ratio_keys) + 1) + "|",
    ]
    for key, c in s.items():
        r = c["ratios"]
        lines.append(
            f"| {key} | "
            + " | ".join(
                f"{r[k]['median']:.2f} [{r[k]['min']:.2f}–{r[k]['max']:.2f}]" if k in r else "–"
                for k in ratio_keys
            )
            + " |"
        )
    lines += [
        "",
        "## First call and compile time (s)",
        "",
        "*first*: first `track` call of the cell in its process (trace + lower + compile + "
        "run; the backend was started before). *lower* / *compile*: the inner jitted "
        "function's `.lower(...)` and `.compile()` after `jax.clear_caches()`. Medians over "
        "rounds.",
        "",
        "| H x M | " + " | ".join(f"{n} first / lower / compile" for n in names) + " |",
        "|---" * (len(names) + 1) + "|",
    ]
    for key, c in s.items():
        v = c["variants"]
        lines.append(
            f"| {key} | "
            + " | ".join(
                f"{v[n]['first_call_s']:.2f} / {v[n]['lower_s']:.2f} / {v[n]['compile_s']:.2f}"
                if n in v
                else "–"
                for n in names
            )
            + " |"
        )
    lines += [
        "",
        "## Same hypotheses?",
        "",
        "Digest of parents, detection indices and counts per variant; largest MAP-box "
        "difference to *new_xla* (px, first round).",
        "",
        "| H x M | " + " | ".join(names) + " |",
        "|---" * (len(names) + 1) + "|",
    ]
    for key, c in s.items():
        v = c["variants"]
        ref = v.get("new_xla", {}).get("digest")
        lines.append(
            f"| {key} | "
            + " | ".join(
                ("same" if v[n]["digest"] == ref else "differs")
                + (
                    f", {v[n].get('max_map_diff_vs_new_xla', 0):.1e}"
                    if v[n].get("max_map_diff_vs_new_xla") is not None
                    else ""
                )
                if n in v
                else "–"
                for n in names
            )
            + " |"
        )
    lines += [
        "",
        "## Ablation: `xla_cpu_use_fusion_emitters=False` (this tree)",
        "",
        "`jax.jit(lambda d, p: track(d, p, capacity=H), compiler_options="
        '{"xla_cpu_use_fusion_emitters": False})` against plain `jax.jit`, both '
        "AOT-compiled in one process per round, repeats interleaved. *gain* = plain ÷ "
        "option (median over rounds [min–max]); the option would be kept only at >= 1.3x.",
        "",
        "| H x M | plain µs/frame | option µs/frame | gain | compile plain (s) | "
        "compile option (s) |",
        "|---|---|---|---|---|---|",
    ]
    for key, c in s.items():
        f = c.get("fusion")
        if f:
            g = f["gain"]
            lines.append(
                f"| {key} | {hz.fmt_us(f['plain_us'])} | "
                f"{hz.fmt_us(f['no_fusion_emitters_us'])} | {g['median']:.2f}x "
                f"[{g['min']:.2f}–{g['max']:.2f}] | {f['compile_plain_s']:.2f} | "
                f"{f['compile_option_s']:.2f} |"
            )
    lines += hz.errors_md(p["rounds"], 300)
    return "\n".join(lines)


if __name__ == "__main__":
    main()
