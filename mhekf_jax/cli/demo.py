"""``mhekf demo``: the offline demo, a synthetic scene detected (simulated), tracked and drawn.

::

    mhekf demo [-o DIR] [--frames T] [--size WxH] [--seed S] [--scenario NAME] [--capacity N]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from mhekf_jax.cli.common import (
    Formatter,
    Progress,
    example,
    metrics_table,
    positive_int,
    size_wxh,
)

__all__ = ["add_parser", "run"]


def add_parser(subparsers, common: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add ``demo`` to ``subparsers`` (``common``: the options every command has)."""
    from mhekf_jax.data.synthetic import PRESETS
    from mhekf_jax.viz.demo import DEMO_SEED

    p = subparsers.add_parser(
        "demo",
        parents=[common],
        formatter_class=Formatter,
        help="offline demo: render a synthetic scene, detect (simulated), track, draw",
        description="Render a synthetic scene (a target, look-alike distractors, an occluder, "
        "clutter), take the simulated noisy detector's output on it, track it, and write "
        "overlay.mp4 (raw | filtered), scene.mp4, track.json, trajectory.png, detections.npz "
        "and metrics.json. Needs no network and no model weights. Prints the accuracy of the "
        "raw detector (its top-scoring box per frame) and of the filter.",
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
    p.add_argument("--capacity", type=positive_int, default=64, help="hypothesis slots (64)")
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    """Run ``mhekf demo`` for parsed ``args``; returns the exit status."""
    from mhekf_jax.data.synthetic import PRESETS
    from mhekf_jax.viz.demo import DEMO_SCENARIO, run_demo

    scenario = DEMO_SCENARIO if args.scenario == "demo" else PRESETS[args.scenario]
    prog = Progress("mhekf demo", what="rendering", quiet=args.quiet)
    result = run_demo(
        args.output,
        num_frames=args.frames,
        image_size=args.size,
        seed=args.seed,
        scenario=scenario,
        capacity=args.capacity,
        progress=prog,
        log=prog.note,
    )
    m = result["metrics"]
    print(metrics_table({"raw detector (top score)": m["raw"], "MHEKF (MAP track)": m["mhekf"]}))
    files = result["files"]
    out = Path(args.output)
    print(
        f"wrote {out}/: overlay.mp4 (raw | filtered), scene.mp4, track.json, trajectory.png, "
        f"detections.npz, groundtruth_rect.txt, metrics.json"
    )
    print(f"done in {result['seconds']:.1f} s; watch: {files['overlay']}")
    return 0
