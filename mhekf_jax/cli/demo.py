"""``mhekf demo``: the offline demo, a synthetic scene detected (simulated), tracked and drawn.

::

    mhekf demo [-o DIR] [--frames T] [--size WxH] [--seed S] [--scenario NAME] [--capacity N]
               [--spread N]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from mhekf_jax.cli.common import (
    Formatter,
    Progress,
    example,
    metrics_table,
    non_negative_int,
    positive_int,
    size_wxh,
)

__all__ = ["add_parser", "run"]


def add_parser(subparsers, common: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add ``demo`` to ``subparsers`` (``common``: the options every command has)."""
    from mhekf_jax.data.synthetic import PRESETS
    from mhekf_jax.viz.demo import DEMO_SEED, DEMO_SPREAD

    p = subparsers.add_parser(
        "demo",
        parents=[common],
        formatter_class=Formatter,
        help="offline demo: render a synthetic scene, detect (simulated), track, draw",
        description="Simulate a synthetic world (a target, look-alike distractors, an occluder, "
        "clutter) and render it as a video; the detections are sampled from the simulated world "
        "(true boxes plus noise, misses, look-alikes, clutter), not computed from the pixels. "
        "Track them and write overlay.mp4 (raw | filtered), scene.mp4, track.json, "
        "trajectory.png, detections.npz and metrics.json. Needs no network and no model "
        "weights. Prints the accuracy of the raw detector (its top-scoring box per frame) and "
        "of the filter, and the filter's success AUC beside its spread over the worlds of "
        "seeds 0..N-1 at the same settings (--spread N).",
        epilog=example(
            "mhekf demo -o demo/\nmhekf demo -o small/ --frames 60 --size 320x240 --seed 3"
        ),
    )
    p.add_argument(
        "-o",
        "--output",
        default="mhekf-demo",
        metavar="DIR",
        help="output folder (default: mhekf-demo)",
    )
    p.add_argument(
        "--frames",
        type=positive_int,
        default=None,
        metavar="T",
        help="number of frames (default 150)",
    )
    p.add_argument(
        "--size", type=size_wxh, default=None, metavar="WxH", help="frame size (default 640x480)"
    )
    p.add_argument("--seed", type=int, default=DEMO_SEED, help=f"world seed (default {DEMO_SEED})")
    p.add_argument(
        "--scenario",
        choices=("demo", *PRESETS),
        default="demo",
        help="world: the demo's, or a synthetic preset (default demo)",
    )
    p.add_argument(
        "--capacity",
        type=positive_int,
        default=64,
        help="hypothesis slots (64; the default parameters keep 16 of them live)",
    )
    p.add_argument(
        "--spread",
        type=non_negative_int,
        default=DEMO_SPREAD,
        metavar="N",
        help=f"also score seeds 0..N-1 at these settings, 0: off (default {DEMO_SPREAD})",
    )
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    """Run ``mhekf demo`` for parsed ``args``; returns the exit status."""
    from mhekf_jax.data.synthetic import PRESETS
    from mhekf_jax.viz.demo import DEMO_SCENARIO, run_demo

    scenario = DEMO_SCENARIO if args.scenario == "demo" else PRESETS[args.scenario]
    prog = Progress("mhekf demo", quiet=args.quiet)
    result = run_demo(
        args.output,
        num_frames=args.frames,
        image_size=args.size,
        seed=args.seed,
        scenario=scenario,
        capacity=args.capacity,
        spread=args.spread,
        progress=prog.bars,
        log=prog.note,
    )
    m = result["metrics"]
    print(metrics_table({"raw detector (top score)": m["raw"], "MHEKF (MAP track)": m["mhekf"]}))
    if result["spread_line"]:
        print(result["spread_line"])
    files = result["files"]
    out = Path(args.output)
    print(
        f"wrote {out}/: overlay.mp4 (raw | filtered), scene.mp4, track.json, trajectory.png, "
        f"detections.npz, groundtruth_rect.txt, metrics.json"
    )
    print(f"done in {result['seconds']:.1f} s; watch: {files['overlay']}")
    return 0
