"""When the target hops onto another person: what the filter knew just before (issue 22).

`eval_adapt_failures.py` found that on the real sequences the gap between the fixed default
and the best setting in hindsight is frames on *another* ground-truth person. This script
looks at each such hop. A **hop** is a frame t where the target's MAP box overlaps another
ground-truth person j (IoU ≥ 0.5, the best-overlapping person) while, on the last frame it
overlapped anyone, it overlapped the target. For every hop it records:

- whether the target and j each have a detection at t (IoU ≥ 0.5 with their ground truth);
- whether the two people overlap at t (their ground-truth IoU > 0.3), or the target is absent;
- j's **context object** before t: a context object with existence > 0.5 overlapping j's ground
  truth (IoU ≥ 0.5) on frame t − 1 ("covered"), on an earlier frame of the 25 before
  ("lost k frames before", k = 2–5 or 6–25), or on none of them while j was visible ("never");
- for a lost one, the share of the frames between its last coverage and t on which j had a
  detection: an object that died while its person was detected lost the association, one
  that died while it was not was occluded.

The split is `robust.py`'s real group (5 MOT15 sequences, every target from 3 starts);
`track` with `Params.default(image_size, fps=fps)`, capacity 16, context 16, as
`eval_adapt_failures.py` runs the fixed default. Nothing is tuned here.

Run from the repository root::

    python benchmarks/eval_hops.py           # about 3 minutes on 2 cores
    python benchmarks/eval_hops.py --quick   # the quick subset of robust.py
"""

from __future__ import annotations

import collections
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
sys.path.insert(0, str(ROOT))

import harness  # noqa: E402
import numpy as np  # noqa: E402
import robust  # noqa: E402
from eval_adapt_failures import iou  # noqa: E402

import mhekf_jax as mk  # noqa: E402

LOOK_BACK = 25  # frames before a hop searched for j's context object
MATCH = 0.5  # IoU of "on a person"
OVERLAP = 0.3  # ground-truth IoU of two people "overlapping"
CAPACITY, CONTEXT = 16, 16


def _iou(box, boxes):
    """IoU of one (cx, cy, w, h) box with each of ``boxes`` [N, 4] (0 for a NaN row)."""
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    return iou(np.asarray(box, np.float64)[None], boxes)


def _covered(gt_box, ctx_box, ctx_exist) -> bool:
    alive = ctx_exist > 0.5
    return bool(alive.any()) and bool((_iou(gt_box, ctx_box[alive]) >= MATCH).any())


def _detected(gt_box, boxes, valid) -> bool:
    return bool(valid.any()) and bool((_iou(gt_box, boxes[valid]) >= MATCH).any())


def hops_of(case: robust.Case, everyone: np.ndarray, me: int) -> tuple[list[dict], int, int]:
    """The hops of one case: ([one dict per hop], frames with a MAP box, frames on another).
    ``everyone`` [N, T, 4] the ground truth of every person over the case's frames; ``me``
    the target's row."""
    p = mk.Params.default(case.dets.image_size, fps=case.dets.fps)
    out = mk.track(
        case.dets, p, capacity=CAPACITY, context=CONTEXT, init_box=case.init_box, pad_frames=True
    )
    mb, cb, ce = (np.asarray(x) for x in (out.map_box, out.context_box, out.context_exist))
    boxes, valid = np.asarray(case.dets.boxes), np.asarray(case.dets.valid)
    hops, shown, other, last_on = [], 0, 0, None
    for t in range(len(mb)):
        if not np.isfinite(mb[t]).all():
            continue
        io = _iou(mb[t], everyone[:, t])
        j = int(np.argmax(io))
        on = j if io[j] >= MATCH else None
        shown += 1
        other += on is not None and on != me
        if last_on == me and on is not None and on != me:
            g_me, g_j = everyone[me, t], everyone[j, t]
            history, gap = "never", None
            for s in range(t - 1, max(0, t - LOOK_BACK) - 1, -1):
                if np.isfinite(everyone[j, s]).all() and _covered(everyone[j, s], cb[s], ce[s]):
                    gap = t - s
                    break
            if gap == 1:
                history = "covered at t - 1"
            elif gap is not None:
                history = "lost 2-5 frames before" if gap <= 5 else "lost 6-25 frames before"
            seen = None
            if gap is not None and gap > 1:
                frames = [
                    s for s in range(t - gap + 1, t) if np.isfinite(everyone[j, s]).all()
                ]  # fmt: skip
                seen = float(
                    np.mean([_detected(everyone[j, s], boxes[s], valid[s]) for s in frames])
                ) if frames else None  # fmt: skip
            absent = not np.isfinite(g_me).all()
            hops.append(
                {
                    "frame": t,
                    "target_detected": (not absent) and _detected(g_me, boxes[t], valid[t]),
                    "other_detected": _detected(g_j, boxes[t], valid[t]),
                    "overlap": "target absent"
                    if absent
                    else ("overlapping" if _iou(g_me, g_j[None])[0] > OVERLAP else "apart"),
                    "history": history,
                    "detected_share_since_lost": seen,
                }
            )
        if on is not None:
            last_on = on
    return hops, shown, other


def main() -> int:
    args, command, start = harness.cli(__doc__.splitlines()[0])
    seqs = robust.sequences(quick=args.quick)
    per_seq, all_hops = {}, []
    for name in robust.REAL if not args.quick else robust.QUICK["real"]:
        tracks = robust._mot_tracks(name)
        ids = sorted(tracks)
        hops, shown, other = [], 0, 0
        for case in seqs[name]:
            gid, first = int(case.label.split()[1]), int(case.label.split("@")[1])
            t_len = case.dets.num_frames
            everyone = np.stack([tracks[i][first : first + t_len] for i in ids])
            h, s, o = hops_of(case, everyone, ids.index(gid))
            hops += h
            shown += s
            other += o
        per_seq[name] = {
            "cases": len(seqs[name]),
            "hops": len(hops),
            "frames_shown": shown,
            "frames_on_another": other,
        }
        all_hops += [{**h, "sequence": name} for h in hops]
        harness.log(f"{name}: {len(hops)} hops, {other}/{shown} frames on another person")
    wall = time.perf_counter() - start
    histories = ("covered at t - 1", "lost 2-5 frames before", "lost 6-25 frames before", "never")
    lines = [
        harness.header_md(
            "When the target hops onto another person",
            "On the real sequences, what did the filter know just before its MAP box moved "
            "from the target onto another person?",
            command,
            harness.machine_info(),
            wall,
            [harness.load_avg()],
        ),
        f"`robust.py`'s real group, `track` with `Params.default(image_size, fps=fps)`, "
        f"capacity {CAPACITY}, context {CONTEXT}. The script's docstring defines a hop and "
        "each column.",
        "",
        "| sequence | cases | hops | frames on another person / with a box |",
        "|---|---:|---:|---:|",
    ]
    for name, r in per_seq.items():
        lines.append(
            f"| {name} | {r['cases']} | {r['hops']} | {r['frames_on_another']} / "
            f"{r['frames_shown']} |"
        )
    lines += [
        "",
        "Every hop by the other person's context object before it (columns) and what was "
        "detected at the hop (rows):",
        "",
        "| at the hop | " + " | ".join(histories) + " | all |",
        "|---|" + "---:|" * (len(histories) + 1),
    ]
    rows = collections.Counter(
        (h["target_detected"], h["other_detected"], h["overlap"], h["history"]) for h in all_hops
    )
    keys = sorted({k[:3] for k in rows}, key=lambda k: -sum(rows[(*k, c)] for c in histories))
    for k in keys:
        label = (
            f"target {'detected' if k[0] else 'missed'}, other {'detected' if k[1] else 'missed'}"
            f", {k[2]}"
        )
        counts = [rows[(*k, c)] for c in histories]
        lines.append(f"| {label} | " + " | ".join(map(str, counts)) + f" | {sum(counts)} |")
    totals = [sum(h["history"] == c for h in all_hops) for c in histories]
    lines.append("| all | " + " | ".join(map(str, totals)) + f" | {len(all_hops)} |")
    lost = [h for h in all_hops if h["detected_share_since_lost"] is not None]
    if lost:
        shares = np.array([h["detected_share_since_lost"] for h in lost])
        lines += [
            "",
            f"The {len(lost)} hops whose other person had lost its context object 2-25 frames "
            "before: the share of the frames since then on which that person had a detection, "
            f"median {np.median(shares):.2f}; all of them detected in {int((shares == 1).sum())}"
            f", none in {int((shares == 0).sum())}.",
        ]
    payload = {"command": command, "machine": harness.machine_info(), "sequences": per_seq,
               "hops": all_hops}  # fmt: skip
    harness.write_results(harness.result_name(__file__, args.quick), payload, "\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
