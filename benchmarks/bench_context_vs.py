"""The context path against the commit before it (issue 24): K = 16 over K = 0, before and after.

`bench_context.py` measures one process of one tree; on this shared machine a whole process
can run 1.5–2x slower than the next (K = 0 as well), so a change of 10–20 % is only seen in
alternating fresh processes of both trees. Each round runs one process of the commit before
(a worktree at /tmp/mhekf_before_<commit>; ``BEFORE``, from the environment's
``BENCH_BEFORE``, default a9d1a58) and one of this tree, the order rotated, and each process
times, side by side:

- **sweep**: `mhekf_jax.sweep` of 256 settings of ``meas_rel_pos`` (capacity 16, M = 16,
  T = 100; `harness.make_detections`), K = 0 and K = 16 alternating, 3 repeats each after one
  warm-up: µs per setting-frame (median) and the ratio K16 / K0;
- **single**: one sequence, `mhekf_jax.track` with the defaults at capacity 16 (T = 300,
  M = 8, 16, 32): 7 alternating rounds of K = 0 and K = 16, the ratio per round (median).

The figures are medians over the rounds (processes) of each process's figure.

    python benchmarks/bench_context_vs.py [--quick] [--out DIR]
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import harness as hz
import numpy as np

DEFAULT_BEFORE = "a9d1a58"
BEFORE = os.environ.get("BENCH_BEFORE", DEFAULT_BEFORE)
BEFORE_TREE = Path(f"/tmp/mhekf_before_{BEFORE}")
FULL = dict(rounds=5, settings=256, sweep_repeats=3, single=[8, 16, 32], single_rounds=7)
QUICK = dict(rounds=1, settings=8, sweep_repeats=1, single=[8], single_rounds=1)
CAPACITY = 16


def case(spec: dict) -> dict:
    """One process: the sweep and the single sequences, K = 0 and K = 16 side by side."""
    import jax

    import mhekf_jax as mk

    hz.warm_jax()
    dets, gt = hz.make_detections(100, 16, seed=1)
    base = mk.Params.default(dets.image_size, fps=dets.fps)
    grid = {"meas_rel_pos": list(np.linspace(0.02, 0.2, spec["settings"]))}

    def sweep(k):
        res = mk.sweep(dets, gt, grid, capacity=CAPACITY, init_box=gt[0], base=base, context=k)
        return res.timing["run_s"] / (100 * spec["settings"]) * 1e6

    sweep(0), sweep(16)  # compile both
    times = {0: [], 16: []}
    for _ in range(spec["sweep_repeats"]):
        for k in times:
            times[k].append(sweep(k))
    out = dict(sweep={k: float(np.median(v)) for k, v in times.items()})
    out["sweep"]["ratio"] = out["sweep"][16] / out["sweep"][0]
    for m in spec["single"]:
        d, target = hz.make_detections(300, m, seed=0)
        p = mk.Params.default(d.image_size, fps=d.fps)

        def run(k, d=d, p=p, box=target[0]):
            return jax.block_until_ready(mk.track(d, p, capacity=CAPACITY, init_box=box, context=k))

        run(0), run(16)
        per = {0: [], 16: []}
        for _ in range(spec["single_rounds"]):
            for k in per:
                per[k].append(min(hz.repeat_timed(lambda k=k: run(k), min_repeats=3, budget_s=0.3)))
        out[f"single M={m}"] = {
            0: float(np.median(per[0])) / 300 * 1e6,
            16: float(np.median(per[16])) / 300 * 1e6,
            "ratio": float(np.median(np.array(per[16]) / np.array(per[0]))),
        }
    return out


def main() -> int:
    args, command, start = hz.cli(__doc__.splitlines()[0])
    stem = hz.result_name(__file__, args.quick)
    if BEFORE != DEFAULT_BEFORE:
        command, stem = f"BENCH_BEFORE={BEFORE} {command}", f"{stem}_{BEFORE}"
    spec = QUICK if args.quick else FULL
    old = hz.before_tree(BEFORE)
    variants = {"before": (True, {}, {}), "after": (False, {}, {})}
    if old is None:
        variants.pop("before")
    rounds = hz.run_rounds(__file__, "case", spec, variants, old)
    cells = ["sweep"] + [f"single M={m}" for m in spec["single"]]

    def med(name, cell, key):
        vals = [r[name][cell][str(key)] for r in rounds if cell in r[name]]
        return float(np.median(vals)) if vals else float("nan")

    summary = {n: {c: {k: med(n, c, k) for k in (0, 16, "ratio")} for c in cells} for n in variants}
    lines = [
        hz.header_md(
            "Context objects against the commit before",
            "What does K = 16 cost over K = 0, before and after this change, in alternating "
            "processes?",
            command,
            hz.machine_info(),
            time.perf_counter() - start,
            hz.loads_of(r[n] for r in rounds for n in variants),
        ),
        f"Before: `{BEFORE}` (worktree at {BEFORE_TREE}); {spec['rounds']} rounds of one "
        "process per tree. µs per setting-frame (sweep) or per frame (single), median over "
        "the processes; the ratio is K = 16 over K = 0 within each process, median over them.",
        "",
        "| cell | before K = 0 | before K = 16 | before ratio | after K = 0 | after K = 16 "
        "| after ratio |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for c in cells:
        row = [c]
        for n in ("before", "after"):
            s = summary.get(n, {}).get(c)
            row += ["–"] * 3 if s is None else [f"{s[0]:.2f}", f"{s[16]:.2f}", f"{s['ratio']:.2f}x"]
        lines.append("| " + " | ".join(row) + " |")
    lines += ["", "Per process (sweep ratio, single ratios):", ""]
    for i, r in enumerate(rounds):
        for n in variants:
            res = r[n]
            if "error" in res:
                lines.append(f"- round {i + 1} {n}: {res['error'][-200:]}")
                continue
            parts = [f"{c} {res[c]['ratio']:.2f}x (K16 {res[c]['16']:.2f})" for c in cells]
            lines.append(f"- round {i + 1} {n}: " + ", ".join(parts))
    lines += hz.errors_md(rounds)
    payload = dict(spec=spec, command=command, before=BEFORE, rounds=rounds, summary=summary)
    hz.write_results(stem, payload, "\n".join(lines), args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
