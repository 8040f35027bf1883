"""Where does the JAX step's time go (single sequence, 64 x 16, this tree)?

Ablated builds of the same scan over T = 300 frames, repeats interleaved in one process
(µs per frame):

- ``full_xla`` / ``full_native``: `mhekf_jax.track` (whole `Track`), ``topk="xla"`` / ``"native"``;
- ``map_box_only``: the same with ``outputs="map_box"`` (what writing the outputs costs);
- ``no_topk``: `track` with the pruning's top-k replaced by a slice (the first H children; in
  this process only, by patching ``mhekf_jax.core.hypotheses.top_k``): the step minus top-k;
- ``front``: a scan of the model's predict + innovate + log-likelihood only
  (``config.model.predict/innovate/log_likelihood``), state carried through;
- ``front_prune``: front + branch, births, normalise and prune (the library's
  ``_branch_and_prune``, top-k ``xla``), no gathers or state assembly;
- ``loop``: a scan with the same carry and inputs and an (almost) empty body: the per-iteration
  cost of XLA's while loop.

Plus, from the compiled HLO of ``full_xla``: instructions of the loop body by kind (fusions,
custom calls, sorts, gathers, ...), and ``cost_analysis()`` flops and bytes. A second process
runs ``full_xla`` with ``XLA_FLAGS=--xla_backend_extra_options=
xla_cpu_small_while_loop_byte_threshold=4194304`` (XLA compiles the small loop into one native
function instead of one runtime task per operation), against plain in a third process.

    python benchmarks/bench_profile.py [--quick] [--out DIR]
"""

from __future__ import annotations

import re
import time

import harness as hz

FULL = dict(
    capacity=64, num_dets=16, num_frames=300, budget_s=8.0, min_repeats=10, rounds=2, hoisted=True
)
QUICK = dict(
    capacity=16, num_dets=16, num_frames=100, budget_s=0.3, min_repeats=3, rounds=1, hoisted=False
)
HOIST_FLAGS = "--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=4194304"


FREE_OPS = ("parameter", "get-tuple-element", "tuple", "constant", "bitcast")


def _opcode(line: str) -> str | None:
    """The opcode of one HLO instruction line (``%x = <shape> opcode(...)``)."""
    if " = " not in line:
        return None
    rest = line.split(" = ", 1)[1]
    if rest.startswith("("):  # a tuple shape: skip its balanced parentheses
        depth = 0
        for i, ch in enumerate(rest):
            depth += ch == "("
            depth -= ch == ")"
            if depth == 0:
                rest = rest[i + 1 :]
                break
    else:
        rest = rest.split(" ", 1)[1] if " " in rest else ""
    m = re.match(r"\s*([a-z][a-z0-9\-]*)\(", rest)
    return m.group(1) if m else None


def _hlo_stats(compiled) -> dict:
    """Instruction counts of the compiled module: the largest while body, by opcode."""
    comps, name = {}, None
    for line in compiled.as_text().splitlines():
        if line.endswith("{") and not line.startswith(" "):
            name = line.split(" ", 2)[1] if line.startswith("ENTRY") else line.split(" ", 1)[0]
            comps[name.lstrip("%")] = []
        elif name and line.startswith("  "):
            comps[name.lstrip("%")].append(line)
    bodies = set()
    for lines in comps.values():
        for line in lines:
            if _opcode(line) == "while":
                m = re.search(r"body=%?([\w.\-]+)", line)
                if m:
                    bodies.add(m.group(1))

    def count(comp):
        c = {}
        for line in comps.get(comp, []):
            op = _opcode(line)
            if op and op not in FREE_OPS:
                c[op] = c.get(op, 0) + 1
        return c

    body = max((count(b) for b in bodies), key=lambda c: sum(c.values()), default={})
    out = dict(loop_body=body, loops=len(bodies), computations=len(comps))
    try:
        ca = compiled.cost_analysis()
        ca = ca[0] if isinstance(ca, (list, tuple)) else ca
        out["cost"] = {
            k: float(v)
            for k, v in ca.items()
            if k in ("flops", "bytes accessed", "transcendentals")
        }
    except Exception as e:  # cost_analysis is best-effort on the CPU
        out["cost"] = dict(error=str(e)[:200])
    return out


def profile_case(spec: dict) -> dict:
    import jax
    import jax.numpy as jnp

    import mhekf_jax as mk
    from mhekf_jax.core import filter as mf
    from mhekf_jax.core import hypotheses

    hz.warm_jax()
    cap, m, t = spec["capacity"], spec["num_dets"], spec["num_frames"]
    dets, _ = hz.make_detections(t, m, seed=0)
    params = mk.Params.default(dets.image_size)
    config = mk.make_config(cap, topk="xla")
    frames = mk.Frame(
        jnp.asarray(dets.boxes, jnp.float32),
        jnp.asarray(dets.scores, jnp.float32),
        jnp.asarray(dets.valid),
        None,
    )

    def track_fn(**kw):
        return jax.jit(lambda d, p: mk.track(d, p, capacity=cap, **kw))

    def front_scan(fr, p):
        s0 = mk.init(p, config)

        def body(s, f):
            used, _, y, scores = mf._frame_inputs(f, p, s.mean.dtype)
            mb, cb = config.model.predict(s.mean, s.cov, p)
            innov = config.model.innovate(mb, cb, p)
            ll, d2 = config.model.log_likelihood(innov, y)
            return s._replace(mean=mb, cov=cb), ll.sum() + d2.sum()

        return jax.lax.scan(body, s0, fr)[1]

    def front_prune_scan(fr, p):
        s0 = mk.init(p, config)

        def body(s, f):
            used, _, y, scores = mf._frame_inputs(f, p, s.mean.dtype)
            mb, cb = config.model.predict(s.mean, s.cov, p)
            innov = config.model.innovate(mb, cb, p)
            ll, d2 = config.model.log_likelihood(innov, y)
            sel, org, z = mf._branch_and_prune(s, used, scores, ll, d2, p, config)
            return s._replace(mean=mb, cov=cb, log_weight=sel.log_weight), (org.parent, z)

        return jax.lax.scan(body, s0, fr)[1]

    def loop_scan(fr, p):
        s0 = mk.init(p, config)

        def body(s, f):
            return s._replace(mean=s.mean + f.boxes[0, 0] * 0), f.scores[0]

        return jax.lax.scan(body, s0, fr)[1]

    builds = {
        "full_xla": (track_fn(topk="xla"), (dets, params)),
        "full_native": (track_fn(topk="native"), (dets, params)),
        "map_box_only": (track_fn(topk="xla", outputs="map_box"), (dets, params)),
        "front": (jax.jit(front_scan), (frames, params)),
        "front_prune": (jax.jit(front_prune_scan), (frames, params)),
        "loop": (jax.jit(loop_scan), (frames, params)),
    }
    compiled, comp_s, hlo = {}, {}, {}
    for name, (fn, a) in builds.items():
        t0 = time.perf_counter()
        compiled[name] = fn.lower(*a).compile()
        comp_s[name] = time.perf_counter() - t0
        hlo[name] = _hlo_stats(compiled[name])
    # The step without the top-k: patched in this process only, then compiled.
    real_top_k = hypotheses.top_k

    def sliced(x, k, backend="xla"):
        idx = jnp.broadcast_to(jnp.arange(k, dtype=jnp.int32), x.shape[:-1] + (k,))
        return x[..., :k], idx

    jax.clear_caches()  # else `track`'s inner jit reuses the trace made with the real top-k
    hypotheses.top_k = sliced
    try:
        t0 = time.perf_counter()
        compiled["no_topk"] = track_fn(topk="xla").lower(dets, params).compile()
        comp_s["no_topk"] = time.perf_counter() - t0
        hlo["no_topk"] = _hlo_stats(compiled["no_topk"])
    finally:
        hypotheses.top_k = real_top_k
        jax.clear_caches()
    builds["no_topk"] = (None, (dets, params))
    names = [n for n in spec.get("only", list(builds)) if n in compiled]
    times = {n: [] for n in names}
    for n in names:
        jax.block_until_ready(compiled[n](*builds[n][1]))
    start = time.perf_counter()
    while len(times[names[0]]) < spec["min_repeats"] or (
        time.perf_counter() - start < spec["budget_s"] and len(times[names[0]]) < 2000
    ):
        for n in names:
            t0 = time.perf_counter()
            jax.block_until_ready(compiled[n](*builds[n][1]))
            times[n].append(time.perf_counter() - t0)
    return dict(
        spec, compile_s=comp_s, hlo=hlo, steady={n: hz.summarize(v, t) for n, v in times.items()}
    )


def main():
    args, command, t_start = hz.cli(__doc__.splitlines()[0])
    spec0 = QUICK if args.quick else FULL
    machine = hz.machine_info()
    rounds = []
    for r in range(spec0["rounds"]):
        rnd = {}
        order = ["plain", "hoisted"] if r % 2 == 0 else ["hoisted", "plain"]
        if not spec0["hoisted"]:
            order = ["plain"]
        for kind in order:
            hz.log(f"round {r + 1}: {kind}")
            env = dict(XLA_FLAGS=HOIST_FLAGS) if kind == "hoisted" else {}
            spec = dict(spec0, variant=kind)
            if kind == "hoisted":
                spec.update(
                    only=["full_xla", "full_native", "map_box_only", "loop"],
                    budget_s=spec0["budget_s"] / 2,
                )
            rnd[kind] = hz.run_case(__file__, "profile_case", spec, env=env)
        rounds.append(rnd)
    wall = time.perf_counter() - t_start
    payload = dict(command=command, machine=machine, spec=spec0, rounds=rounds, wall_s=wall)
    loads = hz.loads_of(c for rnd in rounds for c in rnd.values())
    hz.write_results(
        hz.result_name(__file__, args.quick), payload, report(payload, loads), args.out
    )


def report(p, loads) -> str:
    spec = p["spec"]
    lines = [
        hz.header_md(
            "bench_profile: where the JAX step's time goes",
            "what does one frame of the JAX step spend its time on?",
            p["command"],
            p["machine"],
            p["wall_s"],
            loads,
        )
    ]
    lines += [
        f"{spec['capacity']} x {spec['num_dets']}, T = {spec['num_frames']}, float32; "
        "ablated builds in one process, repeats interleaved; µs per frame, median (min) "
        f"per round ({spec['rounds']} rounds). *hoisted*: a process with `XLA_FLAGS="
        f"{HOIST_FLAGS}`.",
        "",
    ]
    builds = ["full_xla", "full_native", "map_box_only", "no_topk", "front_prune", "front", "loop"]
    lines += [
        "| build | "
        + " | ".join(f"round {i + 1} {k}" for i, rnd in enumerate(p["rounds"]) for k in rnd)
        + " | compile (s) |",
        "|---" * (2 + sum(len(r) for r in p["rounds"])) + "|",
    ]
    for b in builds:
        cells, comp = [], None
        for rnd in p["rounds"]:
            for k, res in rnd.items():
                st = res.get("steady", {}).get(b)
                cells.append(
                    f"{hz.fmt_us(st['median_us'])} ({hz.fmt_us(st['min_us'])})" if st else "–"
                )
                if comp is None and k == "plain" and b in res.get("compile_s", {}):
                    comp = res["compile_s"][b]
        lines.append(
            f"| {b} | " + " | ".join(cells) + f" | {comp:.2f} |"
            if comp is not None
            else f"| {b} | " + " | ".join(cells) + " | – |"
        )
    plain = next((rnd["plain"] for rnd in p["rounds"] if "hlo" in rnd.get("plain", {})), None)
    if plain:
        lines += [
            "",
            "## Compiled HLO (plain process)",
            "",
            "Instructions in the largest loop body by kind (parameters, tuples, "
            "get-tuple-element, constants and bitcasts left out) (a *fusion* is one "
            "generated "
            "kernel; every instruction of a loop body that XLA does not compile natively is "
            "one runtime task per iteration), and `cost_analysis()` of the whole "
            "computation.",
            "",
            "| build | body instructions | fusions | custom-call | sort | gather | "
            "dynamic-slice/update | other | flops | bytes accessed |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        for b in builds:
            h = plain["hlo"].get(b)
            if not h:
                continue
            body = h["loop_body"]
            tot = sum(body.values())
            known = (
                "fusion",
                "custom-call",
                "sort",
                "gather",
                "dynamic-slice",
                "dynamic-update-slice",
            )
            other = {k: v for k, v in body.items() if k not in known}
            other_s = ", ".join(
                f"{k} {v}" for k, v in sorted(other.items(), key=lambda kv: -kv[1])[:5]
            )
            cost = h.get("cost", {})
            lines.append(
                f"| {b} | {tot} | {body.get('fusion', 0)} | {body.get('custom-call', 0)} | "
                f"{body.get('sort', 0)} | {body.get('gather', 0)} | "
                f"{body.get('dynamic-slice', 0)}/{body.get('dynamic-update-slice', 0)} | "
                f"{other_s} | {cost.get('flops', float('nan')):.3g} | "
                f"{cost.get('bytes accessed', float('nan')):.3g} |"
            )
    lines += hz.errors_md(p["rounds"], 400)
    return "\n".join(lines)


if __name__ == "__main__":
    main()
