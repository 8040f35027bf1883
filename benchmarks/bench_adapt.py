"""What does the sequence-level choice cost per frame? `track_adaptive` against one `track`.

`mhekf track` runs `mhekf_jax.track_adaptive` for one target by default: the filter under the
noise scalings of `mhekf_jax.analysis.adapt.settings_grid` in one `jax.vmap`. This script
times it against one `mhekf_jax.track` call at the same static settings (capacity 64,
context 16, the default regimes: `mhekf track`'s) on a synthetic clutter world of T frames,
both compiled first (the compile time is reported apart), then timed in interleaved rounds;
the ratio is taken per round. A second table does the same for every instance:
`mhekf_jax.track_objects_adaptive` (what ``mhekf track --all`` runs) against one
`mhekf_jax.track_objects` (K = 32 objects) on the public detections of three MOT15 sequences
(`benchmarks/protocol.py`). Run from the repository root::

    python benchmarks/bench_adapt.py            # ~2 min on 2 cores

Writes ``benchmarks/results/bench_adapt.md`` (atomically).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
for _p in (str(ROOT), str(HERE)):
    if _p not in sys.path:
        sys.path.insert(0, _p)

import jax  # noqa: E402
import protocol  # noqa: E402

import mhekf_jax as mk  # noqa: E402
from mhekf_jax.analysis.adapt import settings_grid, track_adaptive  # noqa: E402

FRAMES = (100, 400, 1600)
ROUNDS = 7
KW = {"capacity": 64, "context": 16}
SEQUENCES = ("TUD-Campus", "ETH-Sunnyday", "PETS09-S2L1")  # 71 / 354 / 795 frames
OBJECTS = 32


def timed(call) -> float:
    t0 = time.perf_counter()
    jax.block_until_ready(call())
    return time.perf_counter() - t0


def main() -> int:
    from harness import machine_info

    rows = []
    for t_len in FRAMES:
        dets, gt = mk.synthetic.make_scenario("clutter", seed=0, num_frames=t_len)

        def one(dets=dets, gt=gt):
            return mk.track(dets, init_box=gt[0], **KW).map_box

        def adapt(dets=dets, gt=gt):
            return track_adaptive(dets, init_box=gt[0], **KW).track.map_box

        first_one, first_adapt = timed(one), timed(adapt)  # compiles
        a, b = [], []
        for _ in range(ROUNDS):
            a.append(timed(one))
            b.append(timed(adapt))
        a, b = np.array(a), np.array(b)
        rows.append((t_len, first_one, first_adapt, np.median(a), np.median(b), np.median(b / a)))
        print(f"T={t_len}: {rows[-1]}", file=sys.stderr, flush=True)
    obj_rows = []
    for name in SEQUENCES:
        dets = protocol.detections(name)

        def one(dets=dets):
            return mk.track_objects(dets, objects=OBJECTS).box

        def adapt(dets=dets):
            return mk.track_objects_adaptive(dets, objects=OBJECTS).objects.box

        first_one, first_adapt = timed(one), timed(adapt)
        a, b = [], []
        for _ in range(ROUNDS):
            a.append(timed(one))
            b.append(timed(adapt))
        a, b = np.array(a), np.array(b)
        t_len = dets.num_frames
        obj_rows.append((name, t_len, dets.max_detections, first_one, first_adapt,
                         np.median(a), np.median(b), np.median(b / a)))  # fmt: skip
        print(f"{name}: {obj_rows[-1]}", file=sys.stderr, flush=True)
    m = machine_info()
    lines = [
        "# The sequence-level choice against one `track` call (benchmarks/bench_adapt.py)",
        "",
        f"Command: `python benchmarks/bench_adapt.py`; {m.get('cpu', '?')}, "
        f"{m.get('cores', '?')} cores, JAX {m.get('jax', '?')}, {m.get('date', '')}.",
        "",
        f"Synthetic clutter world, `track(dets, init_box=gt[0], capacity=64, context=16)` "
        f"against `track_adaptive` with the same keywords ({len(settings_grid())} settings in "
        "one vmap); first "
        f"call (compile included) once each, then {ROUNDS} interleaved rounds, medians, the "
        "ratio per round.",
        "",
        "| T | first call, track (s) | first call, track_adaptive (s) | track µs/frame "
        "| track_adaptive µs/frame | adaptive / track (per round) |",
        "|---|---|---|---|---|---|",
    ]
    for t_len, f1, f9, r1, r9, ratio in rows:
        lines.append(
            f"| {t_len} | {f1:.2f} | {f9:.2f} | {1e6 * r1 / t_len:.0f} | "
            f"{1e6 * r9 / t_len:.0f} | {ratio:.2f}x |"
        )
    lines += [
        "",
        "## Every instance: `track_objects_adaptive` against one `track_objects`",
        "",
        f"The public detections of each sequence, K = {OBJECTS} objects, the defaults; "
        f"`track_objects_adaptive` runs the same {len(settings_grid())} settings and keeps the "
        "largest frame evidence. Same timing as above.",
        "",
        "| sequence | T | M | first call, track_objects (s) | first call, adaptive (s) "
        "| track_objects µs/frame | adaptive µs/frame | adaptive / track_objects (per round) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, t_len, m_det, f1, f9, r1, r9, ratio in obj_rows:
        lines.append(
            f"| {name} | {t_len} | {m_det} | {f1:.2f} | {f9:.2f} | {1e6 * r1 / t_len:.0f} | "
            f"{1e6 * r9 / t_len:.0f} | {ratio:.2f}x |"
        )
    lines.append("")
    from mhekf_jax.io import atomic_write_text

    out = HERE / "results" / "bench_adapt.md"
    atomic_write_text(out, "\n".join(lines))
    print(f"wrote {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
