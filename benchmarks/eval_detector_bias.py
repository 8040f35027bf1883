"""Detector errors that persist: how correlated they are, and what modelling them buys (issue 22).

1. **The errors.** On every case of the fixed split (`benchmarks/robust.py`), each frame's
   detection that overlaps the target's ground truth best (IoU ≥ 0.5) gives a residual per
   coordinate: (cx − cx_gt) / w_gt, (cy − cy_gt) / h_gt, log(w / w_gt), log(h / h_gt). Per
   sequence: their standard deviation and their lag-1 correlation over consecutive frames,
   and the time constant τ = −dt / log ρ₁ that an AR(1) error of that correlation has.
2. **The filter.** `mhekf_jax.track` with `Params.default(size, fps)`, capacity 16, context
   16, the default regimes, under `model="cv"` (today's default) and
   `mhekf_jax.core.models.detector_bias(frac=c, time=τ)` for a grid fixed before this
   script ran (c 0.25 / 0.5, τ 0.05 / 0.1 / 0.2 s; a scratch run of a dense variant on the
   same split came first, with c up to 0.75 and τ up to 0.4 s), mean IoU per case as
   `eval_robust.py`. Leave one sequence out: for each sequence, the model with the best
   objective on the other 21 (each group, real / sim-real / synthetic, one vote), scored on
   it.
3. **The sequence-level choice.** `robust.run_adaptive` (the 18 noise scalings of
   `mhekf_jax.track_adaptive`, blend rule) under cv and under `detector_bias()` at its
   defaults (c = 0.5, τ = 0.1 s: the choice of step 2 in 21 of 22 folds, set after its
   first run, whose default was c = 0.25).

Nothing here changes a default: the results say whether one should change.

    python benchmarks/eval_detector_bias.py      # about 6 minutes on 2 cores
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import calibrate_loso  # noqa: E402
import harness as hz  # noqa: E402
import jax  # noqa: E402
import numpy as np  # noqa: E402
import robust  # noqa: E402

from mhekf_jax.analysis.adapt import settings_grid  # noqa: E402
from mhekf_jax.core.models import BIAS_FRAC, BIAS_TIME, detector_bias  # noqa: E402
from mhekf_jax.eval import metrics  # noqa: E402

GROUPS = ("real", "sim-real", "synthetic")
GRID = [(c, t) for c in (0.25, 0.5) for t in (0.05, 0.1, 0.2)]
MIN_IOU = 0.5
COORDS = ("cx", "cy", "w", "h")


def residuals(case) -> list:
    """Per frame, the best-overlapping detection's residual [4] (or None)."""
    out = []
    d, g = case.dets, case.gt
    with jax.enable_x64(True):  # the boxes' own float64 (`metrics.iou`, every frame at once)
        ious = np.asarray(metrics.iou(np.asarray(d.boxes, np.float64), g[:, None]))
    for t in range(d.num_frames):
        valid = np.asarray(d.valid[t])
        b = np.asarray(d.boxes[t])[valid]
        if not np.isfinite(g[t]).all() or len(b) == 0:
            out.append(None)
            continue
        iou = ious[t][valid]
        j = int(np.argmax(iou))
        if iou[j] < MIN_IOU:
            out.append(None)
            continue
        bj, gt = b[j], g[t]
        out.append(
            np.array(
                [(bj[0] - gt[0]) / gt[2], (bj[1] - gt[1]) / gt[3],
                 math.log(bj[2] / gt[2]), math.log(bj[3] / gt[3])]
            )
        )  # fmt: skip
    return out


def error_stats(cases) -> dict:
    """sd and lag-1 correlation of the residuals per coordinate, pooled over the cases; and
    the correlation with each case's mean residual removed first (``"rho1_demeaned"``: an
    offset that lasts the whole case, a detector's habit for that object, is not counted)."""
    pairs = [[] for _ in COORDS]
    centred = [[] for _ in COORDS]
    for c in cases:
        r = residuals(c)
        seen = [x for x in r if x is not None]
        mu = np.mean(seen, 0) if seen else np.zeros(4)
        for t in range(len(r) - 1):
            if r[t] is not None and r[t + 1] is not None:
                for q in range(4):
                    pairs[q].append((r[t][q], r[t + 1][q]))
                    centred[q].append((r[t][q] - mu[q], r[t + 1][q] - mu[q]))
    dt = 1.0 / float(cases[0].dets.fps)
    out = {"pairs": len(pairs[0])}
    for q, name in enumerate(COORDS):
        a = np.asarray(pairs[q])
        if len(a) < 10:
            out[name] = None
            continue
        rho = float(np.corrcoef(a[:, 0], a[:, 1])[0, 1])
        tau = -dt / math.log(rho) if 0 < rho < 1 else math.nan
        b = np.asarray(centred[q])
        rho_c = float(np.corrcoef(b[:, 0], b[:, 1])[0, 1])
        out[name] = {"sd": float(a[:, 0].std()), "rho1": rho, "tau_s": tau, "rho1_demeaned": rho_c}
    return out


def group_means(scores: dict, seqs) -> dict:
    """{group: the mean of ``scores`` over its sequences in ``seqs``} (NaN for a group with
    none, as in a ``--quick`` run)."""
    cols = calibrate_loso.group_columns(seqs)
    return {g: float(np.mean([scores[seqs[i]] for i in cols.get(g, [])])) for g in GROUPS}


def objective(scores: dict, seqs) -> float:
    """`calibrate_loso.objective` (each group one vote) of one model's scores."""
    return float(calibrate_loso.objective(np.array([[scores[s] for s in seqs]]), seqs, seqs)[0])


def main() -> int:
    args, command, start = hz.cli(__doc__.splitlines()[0])
    seqs = robust.sequences(quick=args.quick)
    names = list(seqs)
    base = robust.library_defaults
    kw = {"capacity": 16, "context": 16}
    loads = [hz.load_avg()]

    errors = {s: error_stats(cs) for s, cs in seqs.items()}
    hz.log("errors done")

    models = {"cv": "cv"} | {
        f"bias c={c:g} τ={t:g}": detector_bias(frac=c, time=t) for c, t in GRID
    }
    fixed = {}
    for name, model in models.items():
        res = robust.run_candidate(seqs, base, {**kw, "model": model})
        fixed[name] = {s: res[s]["mean_iou"] for s in names}
        hz.log(f"{name}: {group_means(fixed[name], names)} ({res['_timing']['seconds']:.0f} s)")
        loads.append(hz.load_avg())
    held = {}
    table = np.array([[fixed[m][s] for s in names] for m in models])  # [models, sequences]
    for s in names:
        rest = [r for r in names if r != s]
        if len(calibrate_loso.group_columns(names, rest)) < len(GROUPS):
            continue
        best = list(models)[int(np.argmax(calibrate_loso.objective(table, names, rest)))]
        held[s] = (best, fixed[best][s])

    grid = settings_grid(meas=(1.0, 2.0), size=(1.0, 4.0, 16.0))
    adaptive = {}
    for name, model in (("cv", "cv"), ("detector_bias", detector_bias())):
        res = robust.run_adaptive(seqs, base, {**kw, "model": model}, grid)
        adaptive[name] = {
            rule: {s: res[rule][s]["mean_iou"] for s in names} for rule in ("blend", "hindsight")
        }
        hz.log(f"adaptive {name}: {group_means(adaptive[name]['blend'], names)}")
        loads.append(hz.load_avg())

    lines = [
        hz.header_md(
            "Detector errors that persist (issue 22)",
            "How correlated are a detector's box errors from frame to frame, and does a "
            'filter that models the persistent part (`model="detector_bias"`) track better?',
            command,
            hz.machine_info(),
            time.perf_counter() - start,
            loads,
        ),
        "## 1. The detections' errors",
        "",
        "Residual of the detection that overlaps the target's ground truth best (IoU ≥ "
        f"{MIN_IOU}), per coordinate: centre offsets in box sizes, log size ratios. sd, "
        "lag-1 correlation ρ₁ over consecutive frames, τ = −dt / log ρ₁ (s), and ρ₁ with each "
        "case's mean residual removed first (ρ₁ − mean; a case is one target from one start).",
        "",
        "| sequence | group | fps | pairs | "
        + " | ".join(f"{c}: sd / ρ₁ / τ / ρ₁ − mean" for c in COORDS)
        + " |",
        "|---|---|---:|---:|" + "---|" * 4,
    ]
    for s in names:
        e = errors[s]
        cells = []
        for c in COORDS:
            v = e[c]
            cells.append(
                "–"
                if v is None
                else f"{v['sd']:.3f} / {v['rho1']:.2f} / {v['tau_s']:.3f} / "
                f"{v['rho1_demeaned']:.2f}"
            )
        lines.append(
            f"| {s} | {robust.group_of(s)} | {float(seqs[s][0].dets.fps):g} | {e['pairs']} | "
            + " | ".join(cells) + " |"
        )  # fmt: skip
    lines += [
        "",
        "## 2. One filter, each model (mean IoU)",
        "",
        "| model | real | sim-real | synthetic | objective | "
        + " | ".join(s for s in names if robust.group_of(s) == "real")
        + " |",
        "|---|---:|---:|---:|---:|" + "---:|" * sum(robust.group_of(s) == "real" for s in names),
    ]
    for m, sc in fixed.items():
        g = group_means(sc, names)
        lines.append(
            f"| {m} | {g['real']:.4f} | {g['sim-real']:.4f} | {g['synthetic']:.4f} | "
            f"{objective(sc, names):.4f} | "
            + " | ".join(f"{sc[s]:.3f}" for s in names if robust.group_of(s) == "real") + " |"
        )  # fmt: skip
    lines += [
        "",
        f"Per sequence, cv against the default `detector_bias()` (c = {BIAS_FRAC:g}, τ = "
        f"{BIAS_TIME:g} s) and the model leave-one-sequence-out chooses on the other 21:",
        "",
        "| sequence | group | cv | detector_bias() | chosen on the other 21 | held out |",
        "|---|---|---:|---:|---|---:|",
    ]
    dflt = f"bias c={BIAS_FRAC:g} τ={BIAS_TIME:g}"
    for s in names:
        ch = held.get(s, ("–", math.nan))
        lines.append(
            f"| {s} | {robust.group_of(s)} | {fixed['cv'][s]:.3f} | {fixed[dflt][s]:.3f} | "
            f"{ch[0]} | {ch[1]:.3f} |"
        )
    if held:
        hs = {s: v[1] for s, v in held.items()}
        g = {k: np.mean([hs[s] for s in hs if robust.group_of(s) == k]) for k in GROUPS}
        lines.append(
            "| **held out, group means** | | | | | "
            + " / ".join(f"{k} {g[k]:.4f}" for k in GROUPS) + " |"
        )  # fmt: skip
    lines += [
        "",
        "## 3. The sequence-level choice under each model (blend rule, 18 settings)",
        "",
        "| model | rule | real | sim-real | synthetic | objective |",
        "|---|---|---:|---:|---:|---:|",
    ]
    for m, rules in adaptive.items():
        for rule, sc in rules.items():
            g = group_means(sc, names)
            lines.append(
                f"| {m} | {rule} | {g['real']:.4f} | {g['sim-real']:.4f} | "
                f"{g['synthetic']:.4f} | {objective(sc, names):.4f} |"
            )
    hz.write_results(
        hz.result_name(__file__, args.quick),
        {"command": command, "grid": GRID, "errors": errors, "fixed": fixed,
         "held_out": held, "adaptive": adaptive},
        "\n".join(lines),
        args.out,
    )  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
