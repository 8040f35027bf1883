"""A plain library process against the ``mhekf`` command's process settings (issue 24).

`mhekf_jax.track` now compiles its top-level jit for the CPU with XLA options of its own
(`mhekf_jax.core.toplevel`), so that a notebook user, who sets no ``XLA_FLAGS`` and no
``PJRT_NPROC``, gets what the command's process settings give. Four variants in alternating
fresh processes (each round runs each once, the order rotated):

- ``before_plain``: the commit before (a worktree at /tmp/mhekf_before_<commit>; ``BEFORE``,
  from the environment's ``BENCH_BEFORE``, default 5afd1ec, the commit before the
  per-computation options; another commit writes ``bench_toplevel_vs_<commit>.md``), no
  process settings;
- ``before_cli``: the same commit under the ``mhekf`` command's settings
  (``XLA_FLAGS=--xla_cpu_use_fusion_emitters=false``, ``PJRT_NPROC=1``): the yardstick;
- ``after_plain``: this tree, no process settings;
- ``after_cli``: this tree under the command's settings.

Cells: SPEC mode (``Params.spec_default``, ``context=0``) at capacity x M = 1x1, 64x16 and
256x16, and the defaults (context 16, default regimes) at 16x16 and 64x16 (`track`'s own
capacity); T = 300 on the harness's
sequence (every slot valid and used). Per cell: the first call in the process (trace, lower,
compile and run) and the steady µs per frame (median). Ratios are per round, median over rounds.
The benchmark removes ``XLA_FLAGS``/``PJRT_NPROC`` from its children's environment unless a
variant sets them.

    python benchmarks/bench_toplevel.py [--quick] [--out DIR]
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import harness as hz
import numpy as np

DEFAULT_BEFORE = "5afd1ec"  # main before the per-computation options (bench_toplevel.md)
BEFORE = os.environ.get("BENCH_BEFORE", DEFAULT_BEFORE)  # the commit before the change measured
BEFORE_TREE = Path(f"/tmp/mhekf_before_{BEFORE}")
CLI_ENV = {"XLA_FLAGS": "--xla_cpu_use_fusion_emitters=false", "PJRT_NPROC": "1"}
FULL = dict(
    cells=[
        ["spec", 1, 1],
        ["spec", 64, 16],
        ["spec", 256, 16],
        ["default", 16, 16],
        ["default", 64, 16],
    ],  # fmt: skip
    num_frames=300,
    rounds=3,
    budget_s=1.0,
    min_repeats=5,
)
QUICK = dict(cells=[["spec", 64, 16], ["default", 16, 16]], num_frames=100, rounds=1,
             budget_s=0.2, min_repeats=3)  # fmt: skip
VARIANTS = {  # name: (before tree?, env)
    "before_plain": (True, {}),
    "before_cli": (True, CLI_ENV),
    "after_plain": (False, {}),
    "after_cli": (False, CLI_ENV),
}


def case(spec: dict) -> dict:
    """Every cell of ``spec`` in this process: first call (s) and steady µs per frame."""
    import jax

    import mhekf_jax as mk

    hz.warm_jax()
    out = {}
    for mode, h, m in spec["cells"]:
        dets, target = hz.make_detections(spec["num_frames"], m)
        if mode == "spec":
            p, kw = mk.Params.spec_default(dets.image_size), dict(context=0)
        else:
            p, kw = mk.Params.default(dets.image_size), {}

        def call(dets=dets, p=p, h=h, kw=kw, box=target[0]):
            return jax.block_until_ready(mk.track(dets, p, capacity=h, init_box=box, **kw))

        t0 = time.perf_counter()
        call()
        first = time.perf_counter() - t0
        times = hz.repeat_timed(call, min_repeats=spec["min_repeats"], budget_s=spec["budget_s"])
        out[f"{mode} {h}x{m}"] = dict(
            first_s=first, **hz.summarize(times, per=spec["num_frames"], keep_times=False)
        )
    return out


def main() -> int:
    args, command, start = hz.cli(__doc__.splitlines()[0])
    stem = hz.result_name(__file__, args.quick)
    if BEFORE != DEFAULT_BEFORE:  # another comparison: its own results file
        command, stem = f"BENCH_BEFORE={BEFORE} {command}", f"{stem}_vs_{BEFORE}"
    for k in CLI_ENV:
        os.environ.pop(k, None)  # the children get only what their variant sets
    spec = QUICK if args.quick else FULL
    old = hz.before_tree(BEFORE)
    variants = {k: (o, e, {}) for k, (o, e) in VARIANTS.items() if old is not None or not o}
    rounds = hz.run_rounds(__file__, "case", spec, variants, old)
    machine = hz.machine_info()
    cells = [f"{mode} {h}x{m}" for mode, h, m in spec["cells"]]
    names = list(variants)

    def per_round(name, cell, key):
        return [r[name][cell][key] if cell in r[name] else np.nan for r in rounds]

    lines = [
        hz.header_md(
            "A plain library process against the mhekf command's settings",
            "Is `mhekf_jax.track` in a process without settings as fast as the command's?",
            command,
            machine,
            time.perf_counter() - start,
            hz.loads_of([c for r in rounds for c in r.values()]),
        ),  # fmt: skip
        f"Before: `{BEFORE}` (worktree at {BEFORE_TREE}); T = {spec['num_frames']}, "
        f"{spec['rounds']} rounds. µs per frame, median over rounds of each process's median "
        "(first call in seconds).",
        "",
        "| cell | " + " | ".join(names) + " |",
        "|---|" + "---|" * len(names),
    ]
    for cell in cells:
        row = []
        for n in names:
            us = np.nanmedian(per_round(n, cell, "median_us"))
            first = np.nanmedian(per_round(n, cell, "first_s"))
            row.append(f"{hz.fmt_us(us)} (first {first:.2f} s)")
        lines.append(f"| {cell} | " + " | ".join(row) + " |")
    pairs = [("after_plain", "before_cli"), ("after_plain", "before_plain"),
             ("after_cli", "before_cli"), ("after_plain", "after_cli")]  # fmt: skip
    pairs = [(a, b) for a, b in pairs if a in names and b in names]
    lines += ["", "Ratios per round (time / time; < 1: the first is faster), median [min–max]:",
              "", "| cell | " + " | ".join(f"{a}/{b}" for a, b in pairs) + " |",
              "|---|" + "---|" * len(pairs)]  # fmt: skip
    ratios = {}
    for cell in cells:
        row = []
        for a, b in pairs:
            for key, tag in (("median_us", "run"), ("first_s", "first")):
                r = hz.median_ratio(per_round(a, cell, key), per_round(b, cell, key))
                ratios[f"{cell} {a}/{b} {tag}"] = r
            run = ratios[f"{cell} {a}/{b} run"]
            first = ratios[f"{cell} {a}/{b} first"]
            row.append(
                f"run {run['median']:.2f} [{run['min']:.2f}–{run['max']:.2f}]; "
                f"first {first['median']:.2f}"
            )
        lines.append(f"| {cell} | " + " | ".join(row) + " |")
    lines += hz.errors_md(rounds)
    payload = dict(command=command, machine=machine, spec=spec, rounds=rounds, ratios=ratios)
    hz.write_results(stem, payload, "\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
