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

On the real sequences, where every other person has ground truth too, each **loss** (a run
of at least `MIN_LOSS` frames with ground truth where the target is off, counted from its
first frame) is classed by what the MAP slot did when it began:

- **coasting**: it took no detection on that frame nor on the two before;
- **took another person, no object on them**: it took a detection that overlaps another
  ground-truth person (IoU > `OFF_IOU`) on whom no context object sat the frame before
  (IoU > `HELD_IOU`); *seen* counts those of them whose person was detected (IoU >
  `HELD_IOU`) by a detection the target did not take on at least 3 of the 10 frames before,
  with fewer than K objects alive, so an object could have been born on them (the others:
  the target took the only detection of both, two people in one box, or the person was not
  detected);
- **took another person, held by an object**: the same, but an object sat on that person;
- **took a box of no other person**: clutter, or the target's own detection badly placed;
- **no track**: the filter was not tracking.

The first frame of a loss is where the target's overlap with its own ground truth first falls
below `OFF_IOU`; it may have slid onto the other person over the frames before.

Nothing is chosen here: it says which failure the single-target filter has, so that a change
aimed at it (a hand-over from context object to target, more or fewer BP iterations, a lower
birth threshold) can be judged by what it could gain. Rates are fractions of the frames with
ground truth.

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
CONTEXT = 16  # context objects of the runs (and the most that can be alive)
MIN_LOSS = 5  # frames with ground truth in a loss
KINDS = (
    "coasting",
    "took another person, no object on them",
    "took another person, held by an object",
    "took a box of no other person",
    "no track",
)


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


def _detected(boxes, valid, gt_box) -> bool:
    """Some valid detection overlaps ``gt_box`` by IoU > `HELD_IOU`."""
    d = boxes[valid]
    return bool(d.size) and float(np.max(np.asarray(metrics.iou(d, gt_box[None])))) > HELD_IOU


def loss_onsets(case, out, others: np.ndarray, num_k: int) -> dict:
    """The losses of one case classed as in the module docstring: ``{kind: [count, frames
    off]}`` plus ``"seen"`` (the no-object ones whose person was detected and could have had an
    object). ``others`` [N, T, 4] is every other person's ground truth over the case's frames
    (NaN where absent)."""
    n = case.dets.num_frames
    box = np.nan_to_num(np.asarray(out.map_box, np.float64)[:n])
    gt = np.asarray(case.gt, np.float64)
    has = np.isfinite(gt).all(1)
    off = has & (np.asarray(metrics.iou(box, np.nan_to_num(gt))) < OFF_IOU)
    det = np.asarray(out.det_index)[:n, 0]
    tracking = np.asarray(out.tracking)[:n]
    cbox = np.nan_to_num(np.asarray(out.context_box, np.float64)[:n])
    alive = np.asarray(out.context_exist)[:n] > 0
    raw = np.asarray(case.dets.boxes, np.float64)[:n]
    valid = np.asarray(case.dets.valid)[:n]
    res = {k: [0, 0] for k in KINDS} | {"seen": 0}
    t = 0
    while t < n:
        if not off[t]:
            t += 1
            continue
        end = t
        while end < n and (off[end] or not has[end]):
            end += 1
        frames = int(has[t:end].sum())
        if frames >= MIN_LOSS:
            kind, seen = _onset_kind(t, det, tracking, raw, valid, cbox, alive, others, num_k)
            res[kind][0] += 1
            res[kind][1] += frames
            res["seen"] += int(seen)
        t = end
    return res


def _onset_kind(t, det, tracking, raw, valid, cbox, alive, others, num_k):
    """(kind, seen) of a loss that begins on frame t (`loss_onsets`)."""
    if not tracking[t]:
        return "no track", False
    if (det[max(t - 2, 0) : t + 1] < 0).all():
        return "coasting", False
    u = max(v for v in range(max(t - 2, 0), t + 1) if det[v] >= 0)  # its last detection
    ov = np.asarray(metrics.iou(raw[u, det[u]][None], np.nan_to_num(others[:, u])))
    if others.shape[0] == 0 or float(ov.max()) <= OFF_IOU:
        return "took a box of no other person", False
    j, prev = int(ov.argmax()), max(u - 1, 0)
    held = float(np.max(np.asarray(metrics.iou(cbox[prev], np.nan_to_num(others[j, prev])[None]))))
    if held > HELD_IOU:
        return "took another person, held by an object", False
    before = range(max(u - 10, 0), u)
    # the target's own detection of a frame is no chance for an object to be born
    free = valid & (np.arange(valid.shape[1])[None, :] != det[:, None])
    hits = sum(_detected(raw[v], free[v], np.nan_to_num(others[j, v])) for v in before)
    return "took another person, no object on them", hits >= 3 and alive[prev].sum() < num_k


def _others(case, seq: str) -> np.ndarray | None:
    """Every other ground-truth person of a real MOT sequence over the case's frames [N, T, 4],
    or None for the other groups (their other objects have no ground truth)."""
    if robust.group_of(seq) != "real":
        return None
    me, start = case.label.split()[1], int(case.label.split("@")[1])
    tracks = robust._mot_tracks(seq)
    n = case.dets.num_frames
    rows = [v[start : start + n] for i, v in tracks.items() if str(i) != me]
    return np.stack(rows) if rows else np.zeros((0, n, 4))


def case_counts(case, seq: str = "") -> dict:
    """The counts of the module docstring for one case (and its losses' onsets on a real
    sequence)."""
    n = case.dets.num_frames
    dets = protocol.padded(
        case.dets, robust.bucket_t(n), robust.bucket_m(case.dets.max_detections)
    )  # one compile per bucket
    p = mk.Params.default(case.dets.image_size, fps=case.dets.fps)
    out = mk.track(dets, p, capacity=16, init_box=case.init_box, context=CONTEXT)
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
    others = _others(case, seq)
    onsets = None if others is None else loss_onsets(case, out, others, num_k=CONTEXT)
    return dict(
        onsets=onsets,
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
        per = [case_counts(c, s) for c in cases]
        tot = {k: sum(r[k] for r in per) for k in per[0] if k not in ("mean_iou", "onsets")}
        tot["mean_iou"] = float(np.mean([r["mean_iou"] for r in per]))
        if per[0]["onsets"] is not None:
            tot["onsets"] = {
                k: (np.sum([r["onsets"][k] for r in per], 0).tolist()) for k in per[0]["onsets"]
            }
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
    lines += [
        "",
        "## How the losses begin (real sequences)",
        "",
        f"A loss: at least {MIN_LOSS} frames with ground truth where the target is off, from "
        "its first frame; classed by what the MAP slot did when it began (module docstring). "
        "Cells: losses (frames off in them).",
        "",
        "| sequence | " + " | ".join(KINDS) + " | of the no-object ones, seen |",
        "|---|" + "---:|" * (len(KINDS) + 1),
    ]
    total = {k: [0, 0] for k in KINDS} | {"seen": 0}
    for s, r in res.items():
        if "onsets" not in r:
            continue
        o = r["onsets"]
        cells = " | ".join(f"{o[k][0]} ({o[k][1]})" for k in KINDS)
        lines.append(f"| {s} | {cells} | {o['seen']} |")
        for k in KINDS:
            total[k] = [total[k][0] + o[k][0], total[k][1] + o[k][1]]
        total["seen"] += o["seen"]
    cells = " | ".join(f"{total[k][0]} ({total[k][1]})" for k in KINDS)
    lines.append(f"| **all five** | {cells} | {total['seen']} |")
    hz.write_results(
        hz.result_name(__file__, args.quick),
        {"command": command, "sequences": res},
        "\n".join(lines),
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
