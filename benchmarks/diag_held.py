"""Where the single target goes wrong: how often a context object holds it (issue 22, a diagnosis).

`mhekf_jax.track(dets, Params.default(size, fps), capacity=16, context=16)` from the init box
on every case of `robust.sequences()` (the split of `eval_robust.py`: real, sim-real and
synthetic), and per frame with ground truth:

- **off**: the target's MAP box overlaps the ground truth by IoU < 0.3;
- **held**: off, and some context object's box overlaps the ground truth by IoU > 0.5 (the
  filter follows the queried object, but as one of the *other* instances);
- **held, coasting**: held while the target's MAP slot took no detection;
- the holding object's **age** on those coasting frames: *young* where it was born after the
  target's last update (it may be the target come back), *old* where it existed before (an
  occluder, a neighbour, or a second track on the target).

Nothing is chosen here: it says which failure the single-target filter has, so that a change
aimed at it (a hand-over from context object to target, more or fewer BP iterations) can be
judged by what it could gain. Rates are fractions of the frames with ground truth.

    python benchmarks/diag_held.py        # about 5 minutes on 2 cores
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import harness as hz  # noqa: E402
import numpy as np  # noqa: E402
import protocol  # noqa: E402
import robust  # noqa: E402

import mhekf_jax as mk  # noqa: E402
from mhekf_jax.eval import metrics  # noqa: E402

OFF_IOU = 0.3
HELD_IOU = 0.5


def _ages(alive):
    """Frames since each context slot's object appeared [T, K] (0 where empty): a slot that
    stays occupied counts up; one that empties and fills again starts over."""
    age = np.zeros(alive.shape, int)
    for t in range(alive.shape[0]):
        age[t] = np.where(alive[t], (age[t - 1] + 1) if t else 1, 0)
    return age


def _misses_run(miss):
    """Consecutive frames without an update of the MAP slot, up to and including each frame."""
    run = np.zeros(miss.shape, int)
    for t in range(miss.shape[0]):
        run[t] = ((run[t - 1] + 1) if t else 1) if miss[t] else 0
    return run


def case_counts(case) -> dict:
    """The counts of the module docstring for one case."""
    n = case.dets.num_frames
    dets = protocol.padded(
        case.dets, robust.bucket_t(n), robust.bucket_m(case.dets.max_detections)
    )  # one compile per bucket
    p = mk.Params.default(case.dets.image_size, fps=case.dets.fps)
    out = mk.track(dets, p, capacity=16, init_box=case.init_box, context=16)
    box = np.nan_to_num(np.asarray(out.map_box, np.float64)[:n])
    cbox = np.nan_to_num(np.asarray(out.context_box, np.float64)[:n])
    gt = np.asarray(case.gt, np.float64)
    has = np.isfinite(gt).all(1)
    g = np.nan_to_num(gt)
    t_iou = np.asarray(metrics.iou(box, g))
    c_iou = np.asarray(metrics.iou(cbox, g[:, None]))  # [T, K]
    miss = np.asarray(out.det_index)[:n, 0] < 0
    off = has & (t_iou < OFF_IOU)
    held = off & (c_iou.max(1) > HELD_IOU)
    coast = held & miss
    holder = c_iou.argmax(1)
    age = _ages(np.asarray(out.context_exist)[:n] > 0)[np.arange(n), holder]
    young = coast & (age <= _misses_run(miss))
    return dict(
        frames=int(has.sum()),
        off=int(off.sum()),
        held=int(held.sum()),
        coast=int(coast.sum()),
        young=int(young.sum()),
        old=int((coast & ~young).sum()),
        mean_iou=float(np.where(has, t_iou, 0).sum() / max(has.sum(), 1)),
    )


def main() -> int:
    args, command, start = hz.cli(__doc__.splitlines()[0])
    seqs = robust.sequences(quick=args.quick)
    res = {}
    for s, cases in seqs.items():
        per = [case_counts(c) for c in cases]
        tot = {k: sum(r[k] for r in per) for k in per[0] if k != "mean_iou"}
        tot["mean_iou"] = float(np.mean([r["mean_iou"] for r in per]))
        tot["group"], tot["cases"] = robust.group_of(s), len(cases)
        res[s] = tot
        hz.log(f"{s}: {tot}")
    lines = [
        hz.header_md(
            "Where the single target goes wrong: a context object holds it (diagnosis)",
            "How often the filter follows the queried object as one of the other instances.",
            command,
            hz.machine_info(),
            time.perf_counter() - start,
            [hz.load_avg()],
        ),  # fmt: skip
        "`track(dets, Params.default(size, fps), capacity=16, init_box, context=16)` on every "
        "case of the fixed split (`benchmarks/robust.py`). Rates are fractions of the frames "
        f"with ground truth: off = target IoU < {OFF_IOU}; held = off and a context object at "
        f"IoU > {HELD_IOU}; coasting = held while the MAP slot took no detection; young / old: "
        "the holder was born after / before the target's last update (counts of coasting "
        "frames). Mean IoU: per case, then over the sequence's cases (as `eval_robust.py`, "
        "unbatched here, so its third digit can differ).",
        "",
        "| sequence | group | cases | frames | mean IoU | off | held | held, coasting "
        "| young / old holder |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for s, r in res.items():
        f = max(r["frames"], 1)
        lines.append(
            f"| {s} | {r['group']} | {r['cases']} | {r['frames']} | {r['mean_iou']:.3f} "
            f"| {r['off'] / f:.3f} | {r['held'] / f:.3f} | {r['coast'] / f:.3f} "
            f"| {r['young']} / {r['old']} |"
        )
    hz.write_results(
        hz.result_name(__file__, args.quick),
        {"command": command, "sequences": res},
        "\n".join(lines),
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
