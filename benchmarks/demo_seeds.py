"""How typical is the demo's world? The filter's score on the worlds of many seeds.

`mhekf demo` tracks one synthetic world (`mhekf_jax.viz.demo.DEMO_SCENARIO`, seed
`DEMO_SEED`). This script simulates the worlds of seeds 0..N-1 at the demo's settings (by
default its own: 150 frames, 640 x 480, capacity 64, `Params.default(image_size)`, the first
true box as ``init_box``), tracks each exactly as `run_demo` does, and scores it with the
metrics the demo prints (`mhekf_jax.eval.metrics.evaluate`): success AUC, precision at 20 px,
mean IoU and frames lost for the filter's MAP box, and the AUC of the raw detector (the
top-scoring detection of every frame). It writes one row per seed, the spread of the filter's
AUC, the seed nearest its median, and where `DEMO_SEED` lies, to
``results/demo_seeds.{md,json}``.

    python benchmarks/demo_seeds.py [--seeds 50] [--frames T] [--size WxH] [--capacity 64]
                                    [--quick] [--out DIR]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import harness as hz
import numpy as np

FORMER_SEED = 6
"""The demo's default before issue 16, picked for a clean track."""


def parse_args():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=50, help="seeds 0..N-1 (default 50)")
    ap.add_argument("--frames", type=int, default=None, help="T (default the demo's, 150)")
    ap.add_argument("--size", default=None, help="WxH (default the demo's, 640x480)")
    ap.add_argument("--capacity", type=int, default=64, help="hypothesis slots (the demo's, 64)")
    ap.add_argument("--quick", action="store_true", help="8 seeds, 40 frames, 320x240, 16 slots")
    ap.add_argument("--out", default=str(hz.RESULTS), help="results folder")
    args = ap.parse_args()
    if args.quick:
        args.seeds, args.frames, args.size, args.capacity = 8, 40, "320x240", 16
    command = "python " + " ".join([os.path.relpath(sys.argv[0], hz.ROOT)] + sys.argv[1:])
    return args, command


def score_seed(seed: int, scenario, *, frames, size, capacity) -> dict:
    """The demo's scores on the world of ``seed``: filter metrics and the raw detector's AUC."""
    import mhekf_jax as mk
    from mhekf_jax.eval import metrics
    from mhekf_jax.viz.render import top_detection_boxes

    dets, gt = mk.synthetic.make_scenario(scenario, seed, num_frames=frames, image_size=size)
    params = mk.Params.default(dets.image_size)
    out = mk.track(dets, params, capacity=capacity, init_box=gt[0])
    m = metrics.evaluate(out.map_box, gt, tracking=out.tracking)
    raw = metrics.evaluate(top_detection_boxes(dets), gt)
    return {"seed": seed, **m, "raw_auc": raw["auc"]}


def summary(aucs: np.ndarray) -> dict:
    p10, p30, median, p70, p90 = np.percentile(aucs, [10, 30, 50, 70, 90])
    return dict(median=median, p10=p10, p30=p30, p70=p70, p90=p90)


def rank(aucs: np.ndarray, i: int) -> int:
    """1 + the number of other seeds with a strictly higher AUC (1 = best)."""
    return 1 + int((np.delete(aucs, i) > aucs[i]).sum())


def main():
    args, command = parse_args()
    t0 = time.perf_counter()
    from mhekf_jax.viz.demo import DEMO_SCENARIO, DEMO_SEED

    size = tuple(int(v) for v in args.size.lower().split("x")) if args.size else None
    machine = hz.machine_info()
    loads = [hz.load_avg()]
    rows = []
    for seed in range(args.seeds):
        rows.append(
            score_seed(seed, DEMO_SCENARIO, frames=args.frames, size=size, capacity=args.capacity)
        )
        hz.log(f"seed {seed}: filter AUC {rows[-1]['auc']:.3f}")
    loads.append(hz.load_avg())
    aucs = np.array([r["auc"] for r in rows])
    every = summary(aucs)
    nearest = int(np.argmin(np.abs(aucs - every["median"])))
    first30 = aucs[: min(30, len(aucs))]
    demo = None
    if DEMO_SEED < len(rows):
        demo = dict(
            seed=DEMO_SEED,
            auc=float(aucs[DEMO_SEED]),
            rank=rank(aucs, DEMO_SEED),
            below_in_first30=float((first30 < aucs[DEMO_SEED]).mean()),
        )
    payload = dict(
        command=command,
        machine=machine,
        settings=dict(
            scenario=DEMO_SCENARIO.name,
            seeds=args.seeds,
            frames=args.frames or DEMO_SCENARIO.num_frames,
            size=list(size or DEMO_SCENARIO.image_size),
            capacity=args.capacity,
        ),
        rows=rows,
        summary=every,
        summary_first30=summary(first30),
        nearest_median=nearest,
        demo_seed=demo,
    )
    s = payload["settings"]
    lines = [
        hz.header_md(
            "The demo's world among its seeds",
            "How does the filter do on the demo's world against the worlds of other seeds at "
            "the same settings?",
            command,
            machine,
            time.perf_counter() - t0,
            loads,
        ),
        f"Scenario `{s['scenario']}` (`mhekf_jax.viz.demo.DEMO_SCENARIO`), seeds 0-"
        f"{args.seeds - 1}, {s['frames']} frames, {s['size'][0]}x{s['size'][1]}, capacity "
        f"{s['capacity']}, `Params.default(image_size)`, init at the first true box, float32: "
        "each world tracked as `mhekf demo` tracks its own, scored with the metrics it prints.",
        "",
        f"- filter success AUC over the {args.seeds} seeds: median {every['median']:.3f}, "
        f"10-90 % {every['p10']:.3f}-{every['p90']:.3f}, 30-70 % "
        f"{every['p30']:.3f}-{every['p70']:.3f}",
        f"- seeds 0-{len(first30) - 1}: median {payload['summary_first30']['median']:.3f}, "
        f"10-90 % {payload['summary_first30']['p10']:.3f}-"
        f"{payload['summary_first30']['p90']:.3f}",
        f"- worlds where the filter loses the target (AUC < 0.6): "
        f"{int((aucs < 0.6).sum())} of {args.seeds} "
        f"(seeds {', '.join(str(i) for i in np.flatnonzero(aucs < 0.6)) or 'none'})",
        f"- seed nearest the median: {nearest} (AUC {aucs[nearest]:.3f}); within 0.002 of it: "
        + ", ".join(
            f"{i} ({aucs[i]:.4f})" for i in np.flatnonzero(np.abs(aucs - every["median"]) < 0.002)
        ),
    ]
    if demo:
        lines.append(
            f"- `DEMO_SEED` = {DEMO_SEED}: AUC {demo['auc']:.3f}, rank {demo['rank']} of "
            f"{args.seeds} (1 = best); {demo['below_in_first30']:.0%} of seeds 0-"
            f"{len(first30) - 1} score lower"
        )
    if FORMER_SEED < len(rows):
        lines.append(
            f"- seed {FORMER_SEED}, the default before issue 16 (picked for a clean track): AUC "
            f"{aucs[FORMER_SEED]:.3f}, rank {rank(aucs, FORMER_SEED)} of {args.seeds}"
        )
    lines += [
        "",
        "The demo's seed 11 was chosen (issue 16) as a seed within 0.002 of the median of "
        "that day's defaults, whose occlusion (frames 80-91) falls in the middle of the "
        "sequence; the lines above say where it stands at today's. `mhekf demo` prints its "
        "world's rank among seeds 0-29 on every run (`--spread N`).",
        "",
        "| seed | filter AUC | precision@20px | mean IoU | frames lost | raw AUC (top score) |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        mark = " (demo)" if r["seed"] == DEMO_SEED else ""
        lines.append(
            f"| {r['seed']}{mark} | {r['auc']:.3f} | {r['precision20']:.3f} | "
            f"{r['mean_iou']:.3f} | {int(r['frames_lost'])} | {r['raw_auc']:.3f} |"
        )
    name = "demo_seeds_quick" if args.quick else "demo_seeds"
    hz.write_results(name, payload, "\n".join(lines), args.out)


if __name__ == "__main__":
    main()
