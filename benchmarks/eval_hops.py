"""When the target hops onto another person: what the filter knew just before (issue 22).

`eval_adapt_failures.py` found that on the real sequences the gap between the fixed default
and the best setting in hindsight is frames on *another* ground-truth person. This script
looks at each such hop. A **hop** is a frame t where the target's MAP box overlaps another
ground-truth person j (IoU ≥ 0.5, the best-overlapping person) while, on the last frame it
overlapped anyone, it overlapped the target. For every hop it records:

- whether the target and j each have a detection at t (IoU ≥ 0.5 with their ground truth);
- whether the two people overlap at t (their ground-truth IoU > 0.3), or the target is absent;
- j's **context object** before t: a context object with existence > 0.5 overlapping j's ground
  truth (IoU ≥ 0.5) on frame t − 1 ("covered at t − 1"), last on an earlier frame of the 25
  before ("last there k frames before", k = 2–5 or 6–25; frames without j's ground truth are
  skipped, so a j unannotated on t − 1 but covered on t − 2 counts as k = 2), or on none of
  the frames where j was annotated ("never", which also takes a hop in a case's first 25
  frames, whose look-back is shorter);
- for one last there 2–25 frames before, the share of the frames between its last coverage
  and t on which j had a detection: an object that died while its person was detected lost
  the association, one that died while it was not was occluded.

Then, for the fixed default and for `context_patience` = 1 s (objects that wait), where the
target's frames go (on the target, on another person, on nobody) and who holds the target's
person while the target's MAP box is off it: the share of those frames with a context object
on the target's person, and where each such object was born (on the target's person, on
another person, on none) and whether the target was on its person then. An object born on
another person that holds the target's person later is a swap between the target and it.

The split is `robust.py`'s real group (5 MOT15 sequences, every target from 3 starts);
`track` with `Params.default(image_size, fps=fps)`, capacity 16, context 16, as
`eval_adapt_failures.py` runs the fixed default. Nothing is tuned here. The hops of a target's
three starts are runs over overlapping frames, so they are not independent events.

Run from the repository root::

    python benchmarks/eval_hops.py           # about 2 minutes on 2 cores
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
from eval_adapt_failures import ON, frame_kinds, iou, other_people  # noqa: E402

import mhekf_jax as mk  # noqa: E402

LOOK_BACK = 25  # frames before a hop searched for j's context object
MATCH = ON  # IoU of "on a person" (`eval_adapt_failures.ON`, 0.5)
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


def run_case(case: robust.Case, overrides: dict):
    """`track` of one case with `Params.default` (and ``overrides``): its MAP boxes [T, 4],
    context boxes [T, K, 4], existences [T, K] and ages [T, K], as NumPy arrays."""
    p = mk.Params.default(case.dets.image_size, fps=case.dets.fps).replace(**overrides)
    out = mk.track(
        case.dets, p, capacity=CAPACITY, context=CONTEXT, init_box=case.init_box, pad_frames=True
    )
    return tuple(
        np.asarray(x) for x in (out.map_box, out.context_box, out.context_exist, out.context_age)
    )


def hops_of(case: robust.Case, run, everyone: np.ndarray, me: int) -> list[dict]:
    """The hops of one case (one dict each). ``run``: `run_case`'s arrays; ``everyone``
    [N, T, 4] the ground truth of every person over the case's frames; ``me`` the target's
    row."""
    mb, cb, ce, _ = run
    boxes, valid = np.asarray(case.dets.boxes), np.asarray(case.dets.valid)
    hops, last_on = [], None
    for t in range(len(mb)):
        if not np.isfinite(mb[t]).all():
            continue
        io = _iou(mb[t], everyone[:, t])
        j = int(np.argmax(io))
        on = j if io[j] >= MATCH else None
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
                history = HISTORIES[1] if gap <= 5 else HISTORIES[2]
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
    return hops


def frames_of(run, everyone: np.ndarray, me: int) -> collections.Counter:
    """Where the target's frames go (those with its ground truth): ``on target``, ``on
    another`` person, ``nowhere`` (no person at IoU ≥ 0.5); the mean IoU's sum (``iou``);
    and of the frames off the target, those with a context object (existence > 0.5) on the
    target's person (``held by an object``)."""
    mb, cb, ce, _ = run
    present = np.isfinite(everyone[me]).all(-1)
    io_me = iou(mb, everyone[me])  # [T]
    on_me = io_me >= MATCH
    kinds = frame_kinds(mb, on_me, other_people(everyone, me), present)
    held = ((iou(cb, everyone[me][:, None]) >= MATCH) & (ce > 0.5)).any(1)
    return collections.Counter(
        {
            "frames": int(present.sum()),
            "iou": float(io_me[present].sum()),
            "on target": int(kinds[0]),
            "on another": int(kinds[1]),
            "nowhere": int(kinds[2] + kinds[3]),  # not reported, or on no person
            "held by an object": int((present & ~on_me & held).sum()),
        }
    )


def holders_of(run, everyone: np.ndarray, me: int) -> collections.Counter:
    """The context objects that hold the target's person (existence > 0.5, IoU ≥ 0.5) on a
    frame where the target's MAP box is not on it, each counted once, by where it was born
    (on the target's person, on another person, on none) and whether the target's MAP box
    was on its person on that birth frame."""
    mb, cb, ce, age = run
    on_me = iou(mb[None], everyone)[me] >= MATCH
    seen, out = set(), collections.Counter()
    for t in np.flatnonzero(np.isfinite(everyone[me]).all(-1) & ~on_me):
        for k in np.flatnonzero((ce[t] > 0.5) & (_iou(everyone[me, t], cb[t]) >= MATCH)):
            born = t - int(age[t, k])
            if (k, born) in seen:
                continue
            seen.add((k, born))
            at_birth = _iou(cb[born, k], everyone[:, born])
            j = int(np.argmax(at_birth))
            where = "none" if at_birth[j] < MATCH else ("target" if j == me else "another")
            out[(where, bool(on_me[born]))] += 1
    return out


VARIANTS = {"fixed default": {}, "context_patience 1 s": {"context_patience": 1.0}}
HISTORIES = (
    "covered at t - 1",
    "last there 2-5 frames before",
    "last there 6-25 frames before",
    "never",
)


def evaluate(seqs, names, overrides):
    """Per sequence of ``names``: its hops, frame counts and holders under ``overrides``."""
    out = {}
    for name in names:
        hops, frames, holders = [], collections.Counter(), collections.Counter()
        for case in seqs[name]:
            everyone, me = robust.people(name, case)
            run = run_case(case, overrides)
            hops += [{**h, "sequence": name} for h in hops_of(case, run, everyone, me)]
            frames += frames_of(run, everyone, me)
            holders += holders_of(run, everyone, me)
        out[name] = {"cases": len(seqs[name]), "hops": hops, "frames": frames,
                     "holders": holders}  # fmt: skip
        harness.log(f"{name} {overrides}: {len(hops)} hops, {dict(frames)}")
    return out


def hop_table(hops: list[dict]) -> list[str]:
    lines = [
        "| at the hop | " + " | ".join(HISTORIES) + " | all |",
        "|---|" + "---:|" * (len(HISTORIES) + 1),
    ]
    rows = collections.Counter(
        (h["target_detected"], h["other_detected"], h["overlap"], h["history"]) for h in hops
    )
    keys = sorted({k[:3] for k in rows}, key=lambda k: -sum(rows[(*k, c)] for c in HISTORIES))
    for k in keys:
        other = f"other {'detected' if k[1] else 'missed'}"
        if k[2] == "target absent":
            label = f"target absent, {other}"
        else:
            label = f"target {'detected' if k[0] else 'missed'}, {other}, {k[2]}"
        counts = [rows[(*k, c)] for c in HISTORIES]
        lines.append(f"| {label} | " + " | ".join(map(str, counts)) + f" | {sum(counts)} |")
    totals = [sum(h["history"] == c for h in hops) for c in HISTORIES]
    lines.append("| all | " + " | ".join(map(str, totals)) + f" | {len(hops)} |")
    lost = [
        h["detected_share_since_lost"] for h in hops if h["detected_share_since_lost"] is not None
    ]
    if lost:
        shares = np.array(lost)
        lines += [
            "",
            f"The {len(lost)} hops whose other person's context object was last there 2-25 "
            "frames before: the share of the frames since then on which that person had a "
            "detection, "
            f"median {np.median(shares):.2f}; all of them detected in {int((shares == 1).sum())}"
            f", none in {int((shares == 0).sum())}.",
        ]
    return lines


def main() -> int:
    args, command, start = harness.cli(__doc__.splitlines()[0])
    seqs = robust.sequences(quick=args.quick)
    names = robust.QUICK["real"] if args.quick else robust.REAL
    results = {v: evaluate(seqs, names, o) for v, o in VARIANTS.items()}
    wall = time.perf_counter() - start
    default = results["fixed default"]
    lines = [
        harness.header_md(
            "When the target hops onto another person",
            "On the real sequences, what did the filter know just before its MAP box moved "
            "from the target onto another person, and who holds the target's person after?",
            command,
            harness.machine_info(),
            wall,
            [harness.load_avg()],
        ),
        f"`robust.py`'s real group, `track` with `Params.default(image_size, fps=fps)`, "
        f"capacity {CAPACITY}, context {CONTEXT}. The script's docstring defines a hop and "
        "each column.",
        "",
        "## The fixed default's hops",
        "",
        "Every hop by the other person's context object before it (columns) and what was "
        "detected at the hop (rows):",
        "",
        *hop_table([h for r in default.values() for h in r["hops"]]),
        "",
        "## Where the target's frames go, and who holds its person",
        "",
        "Per sequence and variant: the mean IoU with the target (frames with its ground truth), "
        "the shares of those frames on the target, on another person and on nobody, the hops, "
        "and the share of the frames off the target on which a context object holds the "
        "target's person.",
        "",
        "| sequence | variant | mean IoU | on target | on another | nowhere | hops | held by an "
        "object |",
        "|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    for name in names:
        for v, res in results.items():
            f = res[name]["frames"]
            n, off = max(f["frames"], 1), max(f["frames"] - f["on target"], 1)
            lines.append(
                f"| {name} | {v} | {f['iou'] / n:.3f} | {f['on target'] / n:.3f} | "
                f"{f['on another'] / n:.3f} | {f['nowhere'] / n:.3f} | {len(res[name]['hops'])} "
                f"| {f['held by an object'] / off:.3f} |"
            )
    lines += [
        "",
        "The context objects that hold the target's person while the target's MAP box is off "
        "it (each counted once), by where each was born and where the target was then:",
        "",
        "| variant | born on the target's person, target off it | born on the target's "
        "person, target on it | born on another person, target on its own | born on another "
        "person, target off | born on no person |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for v, res in results.items():
        h = sum((r["holders"] for r in res.values()), collections.Counter())
        none = h[("none", True)] + h[("none", False)]
        lines.append(
            f"| {v} | {h[('target', False)]} | {h[('target', True)]} | {h[('another', True)]} "
            f"| {h[('another', False)]} | {none} |"
        )
    payload = {
        "command": command,
        "machine": harness.machine_info(),
        "variants": VARIANTS,
        "results": {
            v: {
                name: {
                    "cases": r["cases"],
                    "frames": dict(r["frames"]),
                    "holders": {f"{a}/{b}": c for (a, b), c in r["holders"].items()},
                    "hops": r["hops"],
                }
                for name, r in res.items()
            }
            for v, res in results.items()
        },
    }
    harness.write_results(harness.result_name(__file__, args.quick), payload, "\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
