"""How much faster is the jitted filter than its NumPy oracle on the same frames?

`mhekf_jax.track` (float32, default ``topk``) against `mhekf_jax.reference.track` (NumPy
float64 loops, the tests' oracle) on the same T = 100 frames of the harness's input, at
capacity x M in {(1, 1), (16, 16), (64, 16)}, in one process with the repeats interleaved;
µs per frame and the ratio reference ÷ track. The two must pick the same hypotheses (their
detection indices are compared).

    python benchmarks/bench_reference.py [--quick] [--out DIR]
"""

from __future__ import annotations

import time

import harness as hz
import numpy as np

FULL = dict(num_frames=100, cells=[(1, 1), (16, 16), (64, 16)], budget_s=6.0, min_repeats=3)
QUICK = dict(num_frames=20, cells=[(1, 1), (16, 16)], budget_s=0.5, min_repeats=2)


def reference_case(spec: dict) -> dict:
    import jax

    import mhekf_jax as mk

    hz.warm_jax()
    rows = []
    for cap, m in spec["cells"]:
        dets = hz.make_detections(spec["num_frames"], m, seed=0)[0]
        params = mk.Params.default(dets.image_size)
        fast = jax.block_until_ready(mk.track(dets, params, capacity=cap))
        slow = mk.reference.track(dets, params, capacity=cap)
        same = bool(np.array_equal(np.asarray(fast.det_index), np.asarray(slow.det_index)))
        times = {"track": [], "reference": []}
        start = time.perf_counter()
        while len(times["reference"]) < spec["min_repeats"] or (
            time.perf_counter() - start < spec["budget_s"]
        ):
            t0 = time.perf_counter()
            jax.block_until_ready(mk.track(dets, params, capacity=cap))
            times["track"].append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            mk.reference.track(dets, params, capacity=cap)
            times["reference"].append(time.perf_counter() - t0)
        t = spec["num_frames"]
        rows.append(
            dict(
                capacity=cap,
                num_dets=m,
                same_det_index=same,
                track=hz.summarize(times["track"], t),
                reference=hz.summarize(times["reference"], t),
                ratio=float(np.median(times["reference"]) / np.median(times["track"])),
            )
        )
    return dict(spec, rows=rows)


def report(p: dict) -> str:
    loads = hz.loads_of([p["result"]])
    lines = [
        hz.header_md(
            "bench_reference: the jitted filter against its NumPy oracle",
            "how much faster is `mhekf_jax.track` than `mhekf_jax.reference.track` "
            "on the same frames?",
            p["command"],
            p["machine"],
            p["wall_s"],
            loads,
        )
    ]
    lines += [
        f"T = {p['spec']['num_frames']} frames, whole `Track`; one process, repeats "
        "interleaved; µs per frame, median (min).",
        "",
        "| H x M | track | reference | reference ÷ track | same det_index |",
        "|---|---|---|---|---|",
    ]
    for r in p["result"].get("rows", []):
        lines.append(
            f"| {r['capacity']}x{r['num_dets']} | {hz.fmt_us(r['track']['median_us'])}"
            f" ({hz.fmt_us(r['track']['min_us'])}) | "
            f"{hz.fmt_us(r['reference']['median_us'])} | {r['ratio']:,.0f}x | "
            f"{'yes' if r['same_det_index'] else 'no'} |"
        )
    return "\n".join(lines)


def main():
    args, command, t_start = hz.cli(__doc__.splitlines()[0])
    spec = QUICK if args.quick else FULL
    machine = hz.machine_info()
    result = hz.run_case(__file__, "reference_case", spec)
    payload = dict(
        command=command,
        machine=machine,
        spec=spec,
        result=result,
        wall_s=time.perf_counter() - t_start,
    )
    hz.write_results(hz.result_name(__file__, args.quick), payload, report(payload), args.out)


if __name__ == "__main__":
    main()
