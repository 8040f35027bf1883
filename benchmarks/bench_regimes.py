"""The cost of the motion regimes (issue 22): time per frame and compile time, R = 3 against R = 1.

One process, side by side, alternating repetitions (the machine is shared and noisy): the
default filter (`mhekf_jax.track`, capacity 16, context 16, `Params.default`) on a synthetic
sequence of T frames with M detection slots, with ``regimes=(1.0,)`` and with the default
regimes. Reports the median of the repetitions and the ratio; compile times are the first
call's wall time minus the median run time, each in a fresh jit cache (one per setting).

Writes ``benchmarks/results/bench_regimes.md`` and ``.json``.

Run from the repository root::

    python benchmarks/bench_regimes.py            # about a minute on 2 cores
    python benchmarks/bench_regimes.py --quick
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
from mhekf_jax.io import atomic_write_text  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args(argv)
    frames, reps = (100, 3) if args.quick else (400, 9)
    rows = []
    for m in (8, 16, 32):
        cfg = mk.synthetic.get_config("clutter").replace(num_frames=frames, max_detections=m)
        world = mk.synthetic.simulate(cfg, seed=0)
        dets, gt = world.detections, world.gt_boxes
        p = mk.Params.default(dets.image_size, fps=dets.fps)
        settings = {"R=1": (1.0,), f"R={len(mk.DEFAULT_REGIMES)}": mk.DEFAULT_REGIMES}

        def call(r, d=dets, params=p, box=gt[0]):
            return lambda: mk.track(
                d, params, capacity=16, context=16, init_box=box, regimes=r, outputs=("map_box",)
            )

        calls = {k: call(r) for k, r in settings.items()}
        first, med = first_and_median(calls, reps)
        keys = list(calls)
        rows.append(
            {
                "M": m,
                "T": frames,
                "us_per_frame": {k: 1e6 * med[k] / frames for k in keys},
                "compile_s": {k: first[k] - med[k] for k in keys},
                "ratio_per_frame": med[keys[1]] / med[keys[0]],
                "ratio_compile": (first[keys[1]] - med[keys[1]]) / (first[keys[0]] - med[keys[0]]),
            }
        )
        print(rows[-1], flush=True)
    info = {
        "command": "python benchmarks/bench_regimes.py" + (" --quick" if args.quick else ""),
        "machine": f"{platform.processor() or platform.machine()}, {jax.devices()[0].platform}",
        "jax": jax.__version__,
        "date": datetime.datetime.now().isoformat(timespec="seconds"),
        "regimes": list(mk.DEFAULT_REGIMES),
        "rows": rows,
    }
    lines = [
        "# The cost of the motion regimes (benchmarks/bench_regimes.py)",
        "",
        f"Command: `{info['command']}`; {info['machine']}, JAX {info['jax']}, {info['date']}. "
        f"Default regimes {info['regimes']}; capacity 16, context 16, `Params.default`, "
        f"the 'clutter' world, median of {reps} alternating repetitions.",
        "",
        "| M | µs/frame R=1 | µs/frame R=3 | ratio | compile R=1 (s) | compile R=3 (s) | ratio |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        a, b = list(r["us_per_frame"].values()), list(r["compile_s"].values())
        lines.append(
            f"| {r['M']} | {a[0]:.1f} | {a[1]:.1f} | {r['ratio_per_frame']:.2f} | "
            f"{b[0]:.2f} | {b[1]:.2f} | {r['ratio_compile']:.2f} |"
        )
    suffix = "_quick" if args.quick else ""
    atomic_write_text(RESULTS / f"bench_regimes{suffix}.md", "\n".join(lines) + "\n")
    atomic_write_text(RESULTS / f"bench_regimes{suffix}.json", json.dumps(info, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
