"""What do the context objects cost? `track` with context K in {0, 4, 16, 32}, side by side.

Single-sequence `mhekf_jax.track` (T = 300, float32, whole `Track`, `Params.default`, every
slot valid and used) at capacity 16 and M in {8, 16, 32} detections per frame, and a vmapped
`mhekf_jax.sweep` of 256 settings (capacity 16, M = 16, T = 100). For every cell the variants
K run in one process, their repeats interleaved round by round (the machine is shared and
noisy), and the ratio to K = 0 is taken per round; the first call (trace + compile + run) is
reported beside the steady state.

    python benchmarks/bench_context.py [--quick] [--out DIR]
"""

from __future__ import annotations

import time

import harness as hz
import numpy as np

FULL = dict(cells=[8, 16, 32], contexts=[0, 4, 16, 32], num_frames=300, rounds=7, sweep=256)
QUICK = dict(cells=[8], contexts=[0, 16], num_frames=50, rounds=2, sweep=16)
CAPACITY = 16


def main():
    args, command, t0 = hz.cli(__doc__.split("\n")[0])
    spec = QUICK if args.quick else FULL
    import jax

    import mhekf_jax as mk

    hz.warm_jax()
    loads = [hz.load_avg()]
    cells = []
    for m in spec["cells"]:
        dets, target = hz.make_detections(spec["num_frames"], m, seed=0)
        params = mk.Params.default(dets.image_size, fps=dets.fps)
        runs, first = {}, {}
        for k in spec["contexts"]:

            def run(k=k, dets=dets, params=params, box=target[0]):
                return jax.block_until_ready(
                    mk.track(dets, params, capacity=CAPACITY, init_box=box, context=k)
                )

            t = time.perf_counter()
            run()
            first[k] = time.perf_counter() - t
            runs[k] = run
        times = {k: [] for k in runs}
        for _ in range(spec["rounds"]):
            for k, run in runs.items():
                times[k].append(min(hz.repeat_timed(run, min_repeats=3, budget_s=0.3)))
        base = times[spec["contexts"][0]]
        cells.append(
            dict(
                num_dets=m,
                first_call_s=first,
                steady={k: hz.summarize(v, spec["num_frames"]) for k, v in times.items()},
                ratio={k: hz.median_ratio(v, base) for k, v in times.items()},
            )
        )
        hz.log(
            f"M={m}: " + ", ".join(f"K={k} {cells[-1]['ratio'][k]['median']:.2f}x" for k in runs)
        )
        loads.append(hz.load_avg())

    # a vmapped sweep: settings x frames
    dets, target = hz.make_detections(100, 16, seed=1)
    gt = target
    base_p = mk.Params.default(dets.image_size, fps=dets.fps)
    grid = {"meas_rel_pos": list(np.linspace(0.02, 0.2, spec["sweep"]))}
    sweeps = {}
    for k in (0, 16):
        res = mk.sweep(dets, gt, grid, capacity=CAPACITY, init_box=gt[0], base=base_p, context=k)
        sweeps[k] = dict(
            total_s=res.timing["total_s"],
            compile_s=res.timing["compile_s"],
            run_s=res.timing["run_s"],
            us_per_frame_setting=res.timing["run_s"] / (100 * spec["sweep"]) * 1e6,
        )
    loads.append(hz.load_avg())

    machine = hz.machine_info()
    payload = dict(spec=spec, command=command, machine=machine, cells=cells, sweep=sweeps)
    lines = [
        hz.header_md(
            "Context objects: cost",
            "What do K context objects add to a frame, against K = 0 in the same process?",
            command,
            machine,
            time.perf_counter() - t0,
            loads,
        ),
        f"Single sequence, capacity {CAPACITY}, T = {spec['num_frames']}: steady µs per frame "
        "(median of rounds) and the per-round ratio to K = 0; first call in seconds.",
        "",
        "| M | " + " | ".join(f"K = {k}" for k in spec["contexts"]) + " |",
        "|---|" + "---|" * len(spec["contexts"]),
    ]
    for c in cells:
        row = [
            f"{hz.fmt_us(c['steady'][k]['median_us'])} ({c['ratio'][k]['median']:.2f}x; "
            f"first {c['first_call_s'][k]:.1f} s)"
            for k in spec["contexts"]
        ]
        lines.append(f"| {c['num_dets']} | " + " | ".join(row) + " |")
    lines += [
        "",
        f"`mhekf_jax.sweep`, {spec['sweep']} settings, capacity {CAPACITY}, M = 16, T = 100:",
        "",
        "| K | µs / frame / setting | compile s | total s |",
        "|---|---|---|---|",
        *[
            f"| {k} | {v['us_per_frame_setting']:.2f} | {v['compile_s']:.1f} | {v['total_s']:.1f} |"
            for k, v in sweeps.items()
        ],
    ]
    hz.write_results(hz.result_name(__file__, args.quick), payload, "\n".join(lines), args.out)


if __name__ == "__main__":
    main()
