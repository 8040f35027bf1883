"""Where does the sequence-level choice lose on real sequences, and could a label-free rule
other than the evidence do better? (issue 22)

`eval_adapt_ceiling.py` found the per-case hindsight choice among the 18 noise scalings far
above the library's evidence rule on the five real MOT15 sequences (mean IoU 0.590 against
0.505), while on the simulated groups the two are close. This script asks why, on the same
fixed split (`benchmarks/robust.py`: 22 sequences, 386 cases; capacity 16, context 16,
`Params.default` at each sequence's size and frame rate, the library's default grid), from
every case's frames under every setting:

- **where the frames go** (real group): for the fixed default (1x1), the library's rule
  ("blend") and the hindsight choice, the fraction of the target's ground-truth frames on
  which the reported box is on the target (IoU >= 0.5 with it), on *another* ground-truth
  person (IoU < 0.5 with the target and >= 0.5 with someone else), not reported, or
  elsewhere;
- **how informative the rule is**: per group, the rank of the rule's pick among the 18 by the
  case's own mean IoU (0 = the best; uniform over 0..17 = no information) and the mean
  Spearman correlation, over the cases whose 18 scores spread by more than 0.05, between each
  label-free score and the mean IoU;
- **two label-free rules that do not use the evidence**, scored like the library's: the
  setting whose track agrees most with the other settings' tracks ("consensus": the largest
  Σ_t Σ_{s' ≠ s} IoU(box_s(t), box_s'(t))), and the per-frame medoid of the 18 boxes
  ("medoid"). Every rule picks with `mhekf_jax.analysis.adapt.choose_setting` (ties to the
  setting nearest the base), and the evidence sums run over all of a case's frames, as the
  library's do: no rule looks at the ground truth.

Nothing here changes a default; the rows only say what the evidence can and cannot see.

    python benchmarks/eval_adapt_failures.py      # about 1 minute on 2 cores
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import harness as hz  # noqa: E402
import numpy as np  # noqa: E402
import robust  # noqa: E402
from eval_detector_bias import GROUPS, group_means  # noqa: E402
from scipy.stats import spearmanr  # noqa: E402

from mhekf_jax.analysis.adapt import choose_setting, rule_score  # noqa: E402

SPREAD = 0.05  # cases whose 18 mean IoUs spread by less are left out of the correlations
ON = 0.5  # IoU at which a box is on a person


def iou(a, b):
    """IoU of (cx, cy, w, h) boxes, broadcast; 0 where either is NaN."""
    lo = np.maximum(a[..., :2] - a[..., 2:] / 2, b[..., :2] - b[..., 2:] / 2)
    hi = np.minimum(a[..., :2] + a[..., 2:] / 2, b[..., :2] + b[..., 2:] / 2)
    inter = np.prod(np.clip(hi - lo, 0, None), -1)
    union = np.prod(a[..., 2:], -1) + np.prod(b[..., 2:], -1) - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        r = inter / union
    return np.where(np.isfinite(r), r, 0.0)


def case_arrays(case, frames) -> dict:
    """Per setting: the reported boxes (NaN where not tracking), the counted frames (those
    with ground truth), the frames' IoU with the truth, the case's mean IoU and the rules'
    scores (the evidence sums over every frame of the case, as `track_adaptive`'s)."""
    box = np.where(frames["tracking"][..., None], frames["box"], np.nan)  # [S, T, 4]
    counted = np.isfinite(case.gt).all(-1)
    gt = np.where(counted[:, None], case.gt, np.nan)
    on_gt = np.where(counted, iou(box, gt[None]), 0.0)  # [S, T]
    sums = {f: np.sum(frames[f], 1) for f in ("log_evidence", "frame_log_evidence")}
    pair = iou(box[:, None], box[None, :])  # [S, S, T]; a reported box has IoU 1 with itself
    others = pair.sum(1) - np.isfinite(box).all(-1)  # [S, T]: Σ over the other settings
    return {
        "box": box,
        "counted": counted,
        "on_gt": on_gt,
        "mean_iou": on_gt.sum(1) / max(counted.sum(), 1),
        "blend": rule_score(sums, "blend"),
        "consensus": others.sum(-1),
        "others": others,
    }


def medoid_iou(a: dict) -> float:
    """Mean IoU of the per-frame medoid of the settings' boxes."""
    pick = np.argmax(a["others"], 0)  # [T]
    on = a["on_gt"][pick, np.arange(pick.size)]
    return float(on.sum() / max(a["counted"].sum(), 1))


def other_people(everyone: np.ndarray, target: int) -> np.ndarray:
    """[O, T, 4] the ground-truth boxes of everyone but row ``target`` of `robust.people`'s
    [N, T, 4] (one NaN row where nobody else is)."""
    rest = np.delete(everyone, target, 0)
    return rest if len(rest) else np.full((1, *everyone.shape[1:]), np.nan)


def frame_kinds(box, on_target, others, counted) -> np.ndarray:
    """The counted frames (on the target, on another person, not reported, elsewhere) of the
    boxes [T, 4] (NaN: not reported), with ``on_target`` [T] the frames on the target and
    ``others`` [O, T, 4] the other people (`other_people`)."""
    on_other = iou(box[None], others).max(0) >= ON
    lost = ~np.isfinite(box).all(-1)
    kinds = [on_target, ~on_target & ~lost & on_other, lost, ~on_target & ~lost & ~on_other]
    return np.array([np.sum(k & counted) for k in kinds], float)


def where_frames(a: dict, s: int, others: np.ndarray) -> np.ndarray:
    """`frame_kinds` of setting ``s`` of a case's `case_arrays`."""
    return frame_kinds(a["box"][s], a["on_gt"][s] >= ON, others, a["counted"])


def main() -> int:
    args, command, start = hz.cli(__doc__.splitlines()[0])
    seqs = robust.sequences(quick=args.quick)
    names = list(seqs)
    base = robust.library_defaults
    loads = [hz.load_avg()]
    runs, settings = robust.run_settings_frames(seqs, base, {"capacity": 16, "context": 16})
    loads.append(hz.load_avg())
    labels = [f"{s['accel']:g}x{s['meas']:g}s{s['size']:g}" for s in settings]
    default = labels.index("1x1s1")

    rules = ("fixed 1x1", "blend (the library's rule)", "consensus", "medoid", "hindsight")
    per_seq = {r: {s: [] for s in names} for r in rules}
    ranks = {g: [] for g in GROUPS}
    rho = {g: {"blend": [], "consensus": []} for g in GROUPS}
    frames = {}  # (sequence, rule) -> counted-frame totals by kind
    for seq, _, case, fr in runs:
        a = case_arrays(case, fr)
        group = robust.group_of(seq)
        picks = {
            "fixed 1x1": default,
            "blend (the library's rule)": choose_setting(a["blend"], settings)[0],
            "consensus": choose_setting(a["consensus"], settings)[0],
            "hindsight": int(np.argmax(a["mean_iou"])),  # a ceiling: on the ground truth
        }
        for r, g in picks.items():
            per_seq[r][seq].append(float(a["mean_iou"][g]))
        per_seq["medoid"][seq].append(medoid_iou(a))
        b = picks["blend (the library's rule)"]
        ranks[group].append(int(np.sum(a["mean_iou"] > a["mean_iou"][b] + 1e-12)))
        if np.ptp(a["mean_iou"]) > SPREAD:
            for f in ("blend", "consensus"):
                rho[group][f].append(float(spearmanr(a[f], a["mean_iou"])[0]))
        if group == "real":
            others = other_people(*robust.people(seq, case))
            for r in ("fixed 1x1", "blend (the library's rule)", "hindsight"):
                key = (seq, r)
                frames[key] = frames.get(key, 0) + where_frames(a, picks[r], others)
    score = {r: {s: float(np.mean(v)) for s, v in d.items() if v} for r, d in per_seq.items()}
    loads.append(hz.load_avg())

    real = [s for s in names if robust.group_of(s) == "real"]
    lines = [
        hz.header_md(
            "Where the sequence-level choice loses on real sequences (issue 22)",
            "On the real sequences, where do the frames of the fixed default, the library's "
            "rule and the hindsight choice go, how much does the rule's score say about a "
            "setting's accuracy, and do two label-free rules without the evidence do better?",
            command,
            hz.machine_info(),
            time.perf_counter() - start,
            loads,
        ),
        "## Mean IoU per group (each sequence one vote)",
        "",
        "| rule | " + " | ".join(GROUPS) + " | " + " | ".join(real) + " |",
        "|---|" + "---:|" * (len(GROUPS) + len(real)),
    ]
    for r in rules:
        g = group_means(score[r], list(score[r]))
        lines.append(
            f"| {r} | " + " | ".join(f"{g[k]:.3f}" for k in GROUPS) + " | "
            + " | ".join(f"{score[r][s]:.3f}" for s in real) + " |"
        )  # fmt: skip
    lines += [
        "",
        "## Where the real sequences' frames go",
        "",
        f"Fractions of each sequence's counted target frames (all its cases): on the target "
        f"(IoU >= {ON}), on another ground-truth person, not reported, elsewhere.",
        "",
        "| sequence | rule | frames | on the target | on another person | not reported "
        "| elsewhere |",
        "|---|---|---:|---:|---:|---:|---:|",
    ]
    for (seq, r), tot in frames.items():
        n = tot.sum()
        lines.append(
            f"| {seq} | {r} | {int(n)} | " + " | ".join(f"{x / n:.3f}" for x in tot) + " |"
        )
    lines += [
        "",
        "## How much the label-free scores say",
        "",
        "Rank of the library's pick among the 18 settings by the case's own mean IoU (0 = the "
        f"best), and the mean Spearman correlation with the mean IoU over the cases whose 18 "
        f"scores spread by more than {SPREAD}.",
        "",
        "| group | cases | median rank | ranks 0-2 | ranks 9-17 | Spearman, blend | "
        "Spearman, consensus | cases correlated |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for g in GROUPS:
        rk = np.array(ranks[g])
        lines.append(
            f"| {g} | {rk.size} | {np.median(rk):.0f} | {np.mean(rk <= 2):.2f} | "
            f"{np.mean(rk >= 9):.2f} | {np.nanmean(rho[g]['blend']):.3f} | "
            f"{np.nanmean(rho[g]['consensus']):.3f} | {np.sum(np.isfinite(rho[g]['blend']))} |"
        )
    hz.write_results(
        hz.result_name(__file__, args.quick),
        {
            "command": command,
            "scores": score,
            "ranks": ranks,
            "spearman": rho,
            "frames": {f"{s} | {r}": v.tolist() for (s, r), v in frames.items()},
            "settings": labels,
        },
        "\n".join(lines),
        args.out,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
