"""How do time and memory scale with capacity and sequence length (this tree)?

1. Capacity H in {1, 4, 16, 64, 256, 1024} at M = 16, T = 300, whole `Track`: µs per frame and
   ns per child (H x (M + 1) children per frame).
2. Length T in {100, 1,000, 10,000, 100,000} at 64 x 16 with ``outputs="map_box"``, and the
   whole `Track` at T = 100,000.

Every case runs in its own fresh process (default ``topk="auto"``); its peak RSS (VmHWM at
exit, including the Python/JAX baseline of the process) is recorded beside the input and output
sizes.

    python benchmarks/bench_scaling.py [--quick] [--out DIR]
"""

from __future__ import annotations

import time

import harness as hz

FULL = dict(
    capacity_cells=[[1, 16], [4, 16], [16, 16], [64, 16], [256, 16], [1024, 16]],
    capacity_frames=300,
    length_cell=[64, 16],
    lengths=[
        [100, "map_box"],
        [1000, "map_box"],
        [10_000, "map_box"],
        [100_000, "map_box"],
        [100_000, None],
    ],
    budget_s=2.0,
    min_repeats=3,
)
QUICK = dict(
    capacity_cells=[[16, 16]],
    capacity_frames=100,
    length_cell=[16, 4],
    lengths=[[100, "map_box"], [1000, None]],
    budget_s=0.2,
    min_repeats=2,
)


def scale_case(spec: dict) -> dict:
    import jax

    import mhekf_jax as mk

    hz.warm_jax()
    base_rss = hz.peak_rss_mib()
    cap, m, t = spec["capacity"], spec["num_dets"], spec["num_frames"]
    dets, _ = hz.make_detections(t, m, seed=0)
    params = mk.Params.default(dets.image_size)

    def run():
        return jax.block_until_ready(mk.track(dets, params, capacity=cap, outputs=spec["outputs"]))

    t0 = time.perf_counter()
    out = run()
    first = time.perf_counter() - t0
    times = hz.repeat_timed(run, min_repeats=spec["min_repeats"], budget_s=spec["budget_s"])
    out_bytes = sum(x.nbytes for x in jax.tree.leaves(out))
    in_bytes = dets.boxes.nbytes + dets.scores.nbytes + dets.valid.nbytes
    return dict(
        spec,
        first_call_s=first,
        steady=hz.summarize(times, t),
        rss_after_start_mib=base_rss,
        output_bytes=int(out_bytes),
        input_bytes=int(in_bytes),
    )


def main():
    args, command, t_start = hz.cli(__doc__.splitlines()[0])
    spec0 = QUICK if args.quick else FULL
    machine = hz.machine_info()
    common = dict(budget_s=spec0["budget_s"], min_repeats=spec0["min_repeats"])
    cap_res, len_res = [], []
    for cap, m in spec0["capacity_cells"]:
        hz.log(f"capacity {cap} x {m}")
        cap_res.append(
            hz.run_case(
                __file__,
                "scale_case",
                dict(
                    common,
                    capacity=cap,
                    num_dets=m,
                    num_frames=spec0["capacity_frames"],
                    outputs=None,
                ),
            )
        )
    cap, m = spec0["length_cell"]
    for t, outputs in spec0["lengths"]:
        hz.log(f"T = {t} ({outputs or 'whole Track'})")
        len_res.append(
            hz.run_case(
                __file__,
                "scale_case",
                dict(common, capacity=cap, num_dets=m, num_frames=t, outputs=outputs),
            )
        )
    wall = time.perf_counter() - t_start
    payload = dict(
        command=command, machine=machine, spec=spec0, capacity=cap_res, length=len_res, wall_s=wall
    )
    loads = hz.loads_of(cap_res + len_res)
    lines = [
        hz.header_md(
            "bench_scaling: capacity and length",
            "how do time and memory scale with capacity H and sequence length T?",
            command,
            machine,
            wall,
            loads,
        )
    ]
    lines += [
        f"## Capacity (M = 16, T = {spec0['capacity_frames']}, whole `Track`)",
        "",
        "Fresh process per case. µs/frame median (min); ns per child = µs/frame ÷ "
        "(H·(M+1)) · 1000; *first*: first call incl. compile; *peak RSS*: the process's "
        "VmHWM at exit (JAX itself takes the *baseline*).",
        "",
        "| H | M | µs/frame | ns/child | first call (s) | peak RSS (MiB) | baseline (MiB) "
        "| output |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in cap_res:
        if "error" in r:
            lines.append(f"| {r.get('capacity', '?')} | | failed: {r['error'][-120:]} |")
            continue
        us = r["steady"]["median_us"]
        lines.append(
            f"| {r['capacity']} | {r['num_dets']} | {hz.fmt_us(us)} "
            f"({hz.fmt_us(r['steady']['min_us'])}) | "
            f"{us / (r['capacity'] * (r['num_dets'] + 1)) * 1000:.0f} | "
            f"{r['first_call_s']:.2f} | {r['peak_rss_mib']:.0f} | "
            f"{r['rss_after_start_mib']:.0f} | {r['output_bytes'] / hz.MIB:.2f} MiB |"
        )
    lines += [
        "",
        f"## Length ({cap} x {m})",
        "",
        "| T | outputs | µs/frame | repeats | first call (s) | peak RSS (MiB) | input | output |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in len_res:
        if "error" in r:
            lines.append(f"| {r.get('num_frames', '?')} | | failed: {r['error'][-120:]} |")
            continue
        lines.append(
            f"| {r['num_frames']:,} | {r['outputs'] or 'whole Track'} | "
            f"{hz.fmt_us(r['steady']['median_us'])} "
            f"({hz.fmt_us(r['steady']['min_us'])}) | {r['steady']['repeats']} | "
            f"{r['first_call_s']:.2f} | {r['peak_rss_mib']:.0f} | "
            f"{r['input_bytes'] / hz.MIB:.2f} MiB | "
            f"{r['output_bytes'] / hz.MIB:.2f} MiB |"
        )
    hz.write_results(hz.result_name(__file__, args.quick), payload, "\n".join(lines), args.out)


if __name__ == "__main__":
    main()
