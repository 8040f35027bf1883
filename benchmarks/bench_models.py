"""The cost of the motion models: `log_size` in the blocks layout against its dense layout and cv.

One process, side by side, alternating repetitions (the machine is shared and noisy): the
default filter (`mhekf_jax.track`, capacity 16, context 16, the default regimes,
`Params.default`) on a synthetic 'zoom' sequence of T frames with M detection slots, with
``model=`` `constant_velocity()` (blocks), `log_size()` (blocks, the default layout since
issue 22) and ``log_size(separable=False)`` (full 8x8 matrices, the layout before). Reports
the median of the repetitions and the ratios to cv; compile times are the first call's wall
time minus the median run time, each model its own jit cache entry.

Writes ``benchmarks/results/bench_models.md`` and ``.json``.

Run from the repository root::

    python benchmarks/bench_models.py            # about two minutes on 2 cores
    python benchmarks/bench_models.py --quick
"""

from __future__ import annotations

import argparse
import datetime
import json
import platform
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
for _p in (str(ROOT), str(ROOT / "benchmarks")):
    if _p not in sys.path:
        sys.path.insert(0, _p)

import jax  # noqa: E402
from harness import first_and_median  # noqa: E402

import mhekf_jax as mk  # noqa: E402
from mhekf_jax.core import models  # noqa: E402
from mhekf_jax.io import atomic_write_text  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results"
MODELS = {
    "cv": models.constant_velocity(),
    "log_size": models.log_size(),
    "log_size dense": models.log_size(separable=False),
}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args(argv)
    frames, reps = (60, 3) if args.quick else (200, 7)
    rows = []
    for m in (8, 16, 32):
        cfg = mk.synthetic.get_config("zoom").replace(num_frames=frames, max_detections=m)
        world = mk.synthetic.simulate(cfg, seed=0)
        dets, gt = world.detections, world.gt_boxes
        p = mk.Params.default(dets.image_size, fps=dets.fps)

        def call(model, d=dets, params=p, box=gt[0]):
            return lambda: mk.track(
                d, params, capacity=16, context=16, init_box=box, model=model, outputs=("map_box",)
            )

        calls = {k: call(mod) for k, mod in MODELS.items()}
        first, med = first_and_median(calls, reps)
        rows.append(
            {
                "M": m,
                "T": frames,
                "us_per_frame": {k: 1e6 * med[k] / frames for k in calls},
                "compile_s": {k: first[k] - med[k] for k in calls},
                "ratio_to_cv": {k: med[k] / med["cv"] for k in calls},
            }
        )
        print(rows[-1], flush=True)
    info = {
        "command": "python benchmarks/bench_models.py" + (" --quick" if args.quick else ""),
        "machine": f"{platform.processor() or platform.machine()}, {jax.devices()[0].platform}",
        "jax": jax.__version__,
        "date": datetime.datetime.now().isoformat(timespec="seconds"),
        "rows": rows,
    }
    lines = [
        "# The cost of the motion models (benchmarks/bench_models.py)",
        "",
        f"Command: `{info['command']}`; {info['machine']}, JAX {info['jax']}, {info['date']}. "
        "Capacity 16, context 16, the default regimes, `Params.default`, the 'zoom' world, "
        f"T = {frames}, median of {reps} alternating repetitions.",
        "",
        "| M | model | µs/frame | ratio to cv | compile (s) |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        for k in MODELS:
            lines.append(
                f"| {r['M']} | {k} | {r['us_per_frame'][k]:.1f} | {r['ratio_to_cv'][k]:.2f} | "
                f"{r['compile_s'][k]:.2f} |"
            )
    suffix = "_quick" if args.quick else ""
    atomic_write_text(RESULTS / f"bench_models{suffix}.md", "\n".join(lines) + "\n")
    atomic_write_text(RESULTS / f"bench_models{suffix}.json", json.dumps(info, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
