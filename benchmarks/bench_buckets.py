"""The detection axis padded to its bucket (issues 23 and 24): time per frame against M.

One process, side by side, alternating repetitions (the machine is shared and noisy): the
default filter (capacity 16, context 16, `Params.default`, default regimes) on the 'clutter'
world with M detection slots, as `mhekf_jax.track` runs it today (M padded to
`mhekf_jax.core.detections.bucket_size`) and as it ran before (the same jitted core on the
unpadded arrays). Also `mhekf_jax.track_objects` (K = 32) the same two ways. Reports the median
µs per frame of each and the ratio padded / unpadded.

Run from the repository root::

    python benchmarks/bench_buckets.py            # about 4 minutes on 2 cores
    python benchmarks/bench_buckets.py --quick
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import jax  # noqa: E402
import numpy as np  # noqa: E402

import mhekf_jax as mk  # noqa: E402
from benchmarks import harness  # noqa: E402
from mhekf_jax.analysis import objects as objects_module  # noqa: E402
from mhekf_jax.core import filter as filter_module  # noqa: E402
from mhekf_jax.core.detections import bucket_size  # noqa: E402


def timed(fn):
    t = time.perf_counter()
    jax.block_until_ready(fn())
    return time.perf_counter() - t


def calls(m, frames):
    """{'padded': track as today, 'unpadded': the core on the raw arrays} for the target and
    for every instance."""
    world = mk.synthetic.simulate(
        mk.synthetic.get_config("clutter").replace(num_frames=frames, max_detections=m), seed=0
    )
    d, gt = world.detections, world.gt_boxes
    p = mk.Params.default(d.image_size, fps=d.fps)
    box = np.asarray(gt[0], np.float32)
    cfg = filter_module.make_config(16, "pda", None, 0, "auto", 16, regimes=mk.DEFAULT_REGIMES)
    ocfg = objects_module._objects_config(32, 1, False, "pda", None, "auto")
    confirm = np.float32(objects_module.DEFAULT_CONFIRM)
    return {
        "track padded": lambda: mk.track(
            d, p, capacity=16, context=16, init_box=box, outputs=("map_box",)
        ).map_box,
        "track unpadded": lambda: filter_module._track_arrays(
            d.boxes, d.scores, d.valid, p, box, config=cfg, has_init=True, outputs=("map_box",)
        ).map_box,
        "objects padded": lambda: mk.track_objects(d, p, objects=32, capacity=1).box,
        "objects unpadded": lambda: objects_module._objects_arrays(
            d.boxes, d.scores, d.valid, p, np.zeros(4, np.float32), confirm, None, None,
            config=ocfg, has_init=False,
        ).box,
    }  # fmt: skip


def main() -> int:
    args, command, start = harness.cli(__doc__.splitlines()[0])
    frames, reps = (60, 3) if args.quick else (300, 7)
    sizes = (5, 8, 13, 16) if args.quick else (3, 5, 8, 9, 11, 13, 16, 20, 24, 29, 32)
    rows, loads = [], []
    for m in sizes:
        fns = calls(m, frames)
        for f in fns.values():
            timed(f)  # compile
        runs = {k: [] for k in fns}
        for _ in range(reps):
            for k, f in fns.items():
                runs[k].append(timed(f))
        loads.append(harness.load_avg())
        us = {k: 1e6 * statistics.median(v) / frames for k, v in runs.items()}
        rows.append({"M": m, "bucket": bucket_size(m), "us_per_frame": us})
        harness.log(f"M={m}: " + ", ".join(f"{k} {v:.1f}" for k, v in us.items()))
    wall = time.perf_counter() - start
    lines = [
        harness.header_md(
            "The detection axis padded to its bucket: cost against M",
            "Does padding M to `bucket_size(M)` make the cost grow with M, and what does it "
            "save or cost against the unpadded arrays?",
            command,
            harness.machine_info(),
            wall,
            loads,
        ),  # fmt: skip
        f"µs per frame, median of {reps} alternating repetitions, T = {frames}, the 'clutter' "
        "world. Target: capacity 16, context 16, default regimes. Every instance: "
        "`track_objects`, K = 32. *padded* is today's call, *unpadded* the same jitted core "
        "on the raw M slots (the call before the change); ratio = padded / unpadded.",
        "",
        "| M | bucket | track padded | track unpadded | ratio | objects padded | objects "
        "unpadded | ratio |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        u = r["us_per_frame"]
        lines.append(
            f"| {r['M']} | {r['bucket']} | {u['track padded']:.1f} | {u['track unpadded']:.1f} "
            f"| {u['track padded'] / u['track unpadded']:.2f} | {u['objects padded']:.1f} | "
            f"{u['objects unpadded']:.1f} | {u['objects padded'] / u['objects unpadded']:.2f} |"
        )
    payload = {"command": command, "machine": harness.machine_info(), "rows": rows}
    harness.write_results(harness.result_name(__file__, args.quick), payload, "\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
