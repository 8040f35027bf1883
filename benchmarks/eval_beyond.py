"""Beyond the paper (issue 6): hindsight smoothing, fixed lag, N-scan and gradient tuning, measured.

Writes ``benchmarks/results/eval_beyond.md`` (tables, the command, timings, machine load) and
``eval_beyond.json`` (every number); ``--quick`` writes ``eval_beyond_quick.*`` instead.

Sections:

1. MOT15 TUD-Campus / TUD-Stadtmitte, the single-target protocol of ``eval_real.py``: every
   ground-truth id present in >= 40 frames, started from its first ground-truth box on the
   frames it spans, every detection of the frame a measurement. Variants of the MHEKF ("pda",
   capacity 16), each scored on its MAP-type box:

   - ``filtered``: the filter's MAP box (`mhekf_jax.track`), the baseline;
   - ``smoothed``: backtrace of the final MAP hypothesis + RTS (`mhekf_jax.analysis.smooth.smooth`);
   - ``lag5``: fixed-lag smoother, online with delay 5 frames (``smooth(..., lag=5)``);
   - ``nscan3``: the filter with N-scan pruning, N = 3 (``track(..., n_scan=3)``);
   - ``nscan3+smoothed``: both.

   With `Params.default` and with the Campus-tuned setting of ``eval_real.py``'s sweep (read
   from ``eval_real.json`` when present, else the setting it reported).
2. The synthetic presets (`mhekf_jax.data.synthetic`), default parameters, init at the first box.
3. Gradient tuning (`mhekf_jax.analysis.fit.fit`) of the six fields the sweep tuned, from
   `Params.default`: (a) log-evidence fit on Campus (no labels), (b) log-evidence fit on
   Stadtmitte (no labels, so fitting on it is legitimate), (c) ground-truth loss fit on Campus
   only, then Stadtmitte untouched. Each fit's pick is its lowest training loss. The Campus AUC
   of every iterate (scored with `mhekf_jax.analysis.sweep.sweep`, outside the fit) shows after how
   many filter evaluations the path first reaches the sweep's pick.

Sequences of a group are padded to one (T, M) (empty frames appended, padding slots): the
filter is causal and a smoother sees nothing in frames without detections, so the first T
outputs are those of the unpadded run, and one compilation serves the group.

Run from the repository root::

    python benchmarks/eval_beyond.py            # everything (about 2 to 5 min on 2 shared cores)
    python benchmarks/eval_beyond.py --quick    # smoke run
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import jax  # noqa: E402

import mhekf_jax as mk  # noqa: E402
from mhekf_jax import metrics  # noqa: E402
from mhekf_jax.analysis.fit import fit  # noqa: E402
from mhekf_jax.analysis.multi import stack_detections, track_many  # noqa: E402
from mhekf_jax.analysis.smooth import smooth  # noqa: E402
from mhekf_jax.analysis.sweep import single_target, sweep  # noqa: E402
from mhekf_jax.data.groundtruth import load_groundtruth, mot_track_lengths  # noqa: E402
from mhekf_jax.io import atomic_write_text, load_detections  # noqa: E402

DATA = ROOT.parent / "shared" / "data"
if not DATA.exists():
    DATA = Path("/work/shared/data")
RESULTS = ROOT / "benchmarks" / "results"
CAPACITY = 16
MIN_FRAMES = 40
LAG = 5
N_SCAN = 3
VARIANTS = ("filtered", "smoothed", f"lag{LAG}", f"nscan{N_SCAN}", f"nscan{N_SCAN}+smoothed")
METRIC_NAMES = ("auc", "precision20", "mean_iou")
FIT_FIELDS = (
    "meas_std_pos",
    "meas_std_size",
    "accel_std_pos",
    "accel_std_size",
    "clutter_density",
    "init_vel_std",
)
# What eval_real.py's 10,000-setting Campus sweep picked (used if its json is absent).
SWEEP_FALLBACK = {
    "robust": {
        "setting": {
            "meas_std_pos": 6.0,
            "meas_std_size": 64.0,
            "accel_std_pos": 0.2,
            "accel_std_size": 0.1,
            "clutter_density": 1e-6,
            "init_vel_std": 4.0,
        },
        "auc": 0.667,
    },
    "argmax": {"auc": 0.675},
    "num_settings": 10_000,
    "total_s": None,
}
PRESETS = ("easy", "clutter", "occlusion", "distractors", "hard")


def log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def load_avg() -> list[float]:
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except OSError:
        return []


# -- data --------------------------------------------------------------------------------------


def tud_cases(seq: str):
    root = DATA / "mot15-tud" / seq
    dets = load_detections(root / "det" / "det.txt", image_size=(640, 480), fps=25)
    gt_path = root / "gt" / "gt.txt"
    ids = [i for i, n in mot_track_lengths(gt_path).items() if n >= MIN_FRAMES]
    cases = [
        single_target(dets, load_groundtruth(gt_path, target_id=i, num_frames=dets.num_frames))
        for i in ids
    ]
    return cases, ids


def sweep_reference() -> dict:
    """The Campus sweep of eval_real.py (its pick, its AUC, its size and time)."""
    path = RESULTS / "eval_real.json"
    if not path.exists():
        return {**SWEEP_FALLBACK, "source": "fallback (eval_real.json absent)"}
    d = json.loads(path.read_text())
    tun = d["tuning"]
    return {
        "robust": {"setting": tun["robust"]["setting"], "auc": tun["robust"]["auc"]},
        "argmax": {"setting": tun["argmax"]["setting"], "auc": tun["argmax"]["auc"]},
        "num_settings": tun["timing"].get("num_settings"),
        "num_sequences": tun["timing"].get("num_sequences"),
        "total_s": tun["timing"].get("total_s"),
        "source": str(path.relative_to(ROOT)),
    }


# -- variants ----------------------------------------------------------------------------------


def run_variants(cases, params: mk.Params) -> dict:
    """Per variant: per-case metrics, their mean, and the mean number of live hypotheses."""
    stacked = stack_detections([c.dets for c in cases], queries=[str(i) for i in range(len(cases))])
    inits = np.stack([c.init_box for c in cases])
    padded = [stacked.detections(i) for i in range(len(cases))]
    full = [
        d.replace(boxes=stacked.boxes[i], scores=stacked.scores[i], valid=stacked.valid[i])
        for i, d in enumerate(padded)
    ]
    out = {v: {"per_case": [], "n_active": []} for v in VARIANTS}
    for n_scan in (0, N_SCAN):
        tracks = track_many(stacked, params, capacity=CAPACITY, init_boxes=inits, n_scan=n_scan)
        per = [jax.tree.map(lambda a, i=i: a[i], tracks) for i in range(len(cases))]
        for i, case in enumerate(cases):
            t = case.dets.num_frames
            tr = per[i]
            res = {}
            if n_scan == 0:
                res["filtered"] = (tr.map_box, tr.tracking)
                sm = smooth(tr, full[i], params, init_box=inits[i])
                res["smoothed"] = (sm.box, sm.tracking)
                fl = smooth(tr, full[i], params, init_box=inits[i], lag=LAG)
                res[f"lag{LAG}"] = (fl.box, fl.tracking)
            else:
                res[f"nscan{N_SCAN}"] = (tr.map_box, tr.tracking)
                sm = smooth(tr, full[i], params, init_box=inits[i])
                res[f"nscan{N_SCAN}+smoothed"] = (sm.box, sm.tracking)
            for name, (box, tracking) in res.items():
                m = metrics.evaluate(
                    np.asarray(box, np.float64)[:t], case.gt, tracking=np.asarray(tracking)[:t]
                )
                out[name]["per_case"].append(m)
                out[name]["n_active"].append(float(np.mean(np.asarray(tr.n_active)[:t])))
    for v in VARIANTS:
        out[v]["mean"] = {
            k: float(np.mean([p[k] for p in out[v]["per_case"]])) for k in METRIC_NAMES
        }
        out[v]["mean_hypotheses"] = float(np.mean(out[v]["n_active"]))
    return out


def synthetic_section(seeds: int, presets) -> dict:
    res = {}
    for preset in presets:
        cases = []
        for seed in range(seeds):
            d, g = mk.synthetic.make_scenario(preset, seed=seed)
            cases.append(single_target(d, g, crop=False))
        p = mk.Params.default(cases[0].dets.image_size)
        t0 = time.perf_counter()
        res[preset] = run_variants(cases, p)
        log(f"synthetic {preset}: {seeds} seeds in {time.perf_counter() - t0:.1f} s")
    return res


# -- fits --------------------------------------------------------------------------------------


def score_params(cases, params: mk.Params) -> dict:
    """Filtered and smoothed mean metrics of one setting on a list of cases."""
    r = run_variants(cases, params)
    return {v: r[v]["mean"] for v in ("filtered", "smoothed")}


def history_params(res) -> mk.Params:
    """The fit's iterates as one batched Params [steps + 1]."""
    n = len(res.loss)
    base = res.params.stack(n)
    return base.replace(**{k: np.asarray(v) for k, v in res.history.items()})


def fit_section(campus, stadt, steps: int, lrs, ref: dict) -> dict:
    """Each objective over a small learning-rate grid; the pick is the lowest training loss."""
    base = mk.Params.spec_default((640, 480))
    evidence_fields = tuple(f for f in FIT_FIELDS if f != "clutter_density")
    runs = {
        "evidence on Campus": dict(cases=campus, gt=False, fields=evidence_fields),
        "evidence on Stadtmitte": dict(cases=stadt, gt=False, fields=evidence_fields),
        "GT loss on Campus": dict(cases=campus, gt=True, fields=FIT_FIELDS),
    }
    out = {}
    target = ref["robust"]["auc"]
    for name, spec in runs.items():
        cases = spec["cases"]
        load0 = load_avg()
        t0 = time.perf_counter()
        per_lr = []
        for lr in lrs:
            res = fit(
                [c.dets for c in cases],
                base,
                steps=steps,
                learning_rate=lr,
                capacity=CAPACITY,
                init_box=[c.init_box for c in cases],
                gt=[c.gt for c in cases] if spec["gt"] else None,
                fields=spec["fields"],
                schedule="cosine",
            )
            per_lr.append(res)
            log(f"fit {name}, lr {lr}: best loss {res.loss[res.best_step]:.4g} at {res.best_step}")
        fit_s = time.perf_counter() - t0
        k = int(np.argmin([r.loss[r.best_step] for r in per_lr]))
        res = per_lr[k]
        # Campus AUC of every iterate of every run (diagnostic, outside the fit)
        paths = [sweep(campus, None, history_params(r), capacity=CAPACITY).auc for r in per_lr]
        n_eval = [r.num_evaluations for r in per_lr]
        first, seen = None, 0
        for r_i, path in enumerate(paths):
            hit = np.flatnonzero(path >= target)
            if hit.size:
                first = seen + int(hit[0]) + 1
                break
            seen += n_eval[r_i]
        out[name] = {
            "fitted_on": "Campus" if cases is campus else "Stadtmitte",
            "uses_ground_truth": spec["gt"],
            "fields": list(spec["fields"]),
            "learning_rates": list(lrs),
            "picked_learning_rate": lrs[k],
            "params": {f: float(getattr(res.params, f)) for f in FIT_FIELDS},
            "best_step": res.best_step,
            "loss_start": float(res.loss[0]),
            "loss_best": float(res.loss[res.best_step]),
            "per_lr": [
                {
                    "learning_rate": lr,
                    "loss_best": float(r.loss[r.best_step]),
                    "best_step": r.best_step,
                    "campus_auc_at_pick": float(p[r.best_step]),
                    "campus_auc_path_max": float(p.max()),
                }
                for lr, r, p in zip(lrs, per_lr, paths, strict=True)
            ],
            "num_evaluations": int(sum(n_eval)),
            "filter_runs": int(sum(r.filter_runs for r in per_lr)),
            "fit_s": fit_s,
            "compile_s": per_lr[0].timing["compile_s"],
            "load": [load0, load_avg()],
            "campus": score_params(campus, res.params),
            "stadtmitte": score_params(stadt, res.params),
            "campus_auc_path": paths[k].tolist(),
            "evaluations_until_campus_auc_reaches_sweep_pick": first,
            "loss_path": res.loss.tolist(),
        }
    return out


# -- report ------------------------------------------------------------------------------------


def fmt(v, nd=3):
    return "n/a" if v is None else f"{v:.{nd}f}"


def variant_table(blocks: dict, metric: str) -> list[str]:
    """Rows: sequences x params; columns: variants; best of each row in bold."""
    lines = [
        "| sequence | n | " + " | ".join(VARIANTS) + " |",
        "|---|---|" + "---|" * len(VARIANTS),
    ]
    for label, r in blocks.items():
        vals = [r[v]["mean"][metric] for v in VARIANTS]
        best = max(vals)
        cells = [f"**{x:.3f}**" if x >= best - 1e-9 else f"{x:.3f}" for x in vals]
        lines.append(f"| {label} | {len(r['filtered']['per_case'])} | " + " | ".join(cells) + " |")
    return lines


def write_report(res: dict, path_md: Path, path_json: Path) -> None:
    L = ["# Beyond the paper: smoothing, fixed lag, N-scan, gradient tuning (issue 6)", ""]
    L.append(
        f"Made by `{res['command']}` on {res['started']} ({res['machine']}); load average "
        f"{res['load_start']} at start, {res['load_end']} at end (the machine is shared). "
        f"Total {res['elapsed_s']:.0f} s."
    )
    L += [
        "",
        "Metrics (`mhekf_jax.metrics`, OTB conventions): success AUC, precision at 20 px, "
        "mean IoU; frames without a track are failures. MHEKF `assoc='pda'`, capacity "
        f"{CAPACITY}, init at the first ground-truth box. Variants: `filtered` = the filter's "
        "MAP box; `smoothed` = backtrace of the final MAP hypothesis + RTS smoother; "
        f"`lag{LAG}` = fixed-lag smoother, online with delay {LAG} frames (the output at t "
        f"uses frames <= t + {LAG} only, the choice of hypothesis included); `nscan{N_SCAN}` = "
        f"N-scan pruning with N = {N_SCAN}; `nscan{N_SCAN}+smoothed` = both.",
        "",
        "## MOT15 TUD, single-target protocol",
        "",
        f"Targets: Campus ids {res['tud_ids']['TUD-Campus']}, Stadtmitte ids "
        f"{res['tud_ids']['TUD-Stadtmitte']} (present >= {MIN_FRAMES} frames). `default` = "
        "`Params.default((640, 480))`; `Campus-tuned` = the sweep pick of eval_real.py "
        f"({res['sweep_reference']['source']}): {res['sweep_reference']['robust']['setting']}.",
        "",
    ]
    for metric, title in (("auc", "AUC"), ("precision20", "P@20"), ("mean_iou", "mIoU")):
        L += [f"### {title}", ""] + variant_table(res["tud"], metric) + [""]
    L += ["Mean number of live hypotheses per frame:", ""]
    L += ["| sequence | " + " | ".join(VARIANTS[:1] + VARIANTS[3:4]) + " |", "|---|---|---|"]
    for label, r in res["tud"].items():
        L.append(
            f"| {label} | {r['filtered']['mean_hypotheses']:.2f} | "
            f"{r[f'nscan{N_SCAN}']['mean_hypotheses']:.2f} |"
        )
    L += ["", "Per-target AUC (columns: ground-truth ids):", ""]
    for label, r in res["tud"].items():
        ids = res["tud_ids"][label.split(",")[0]]
        n = len(ids)
        L += [f"| {label} | " + " | ".join(map(str, ids)) + " |", "|---|" + "---|" * n]
        for v in VARIANTS:
            L.append(f"| {v} | " + " | ".join(f"{m['auc']:.2f}" for m in r[v]["per_case"]) + " |")
        L.append("")
    L += ["## Synthetic presets (default parameters)", ""]
    syn = {f"{k} ({res['seeds']} seeds)": v for k, v in res["synthetic"].items()}
    L += ["### AUC", ""] + variant_table(syn, "auc") + [""]
    L += ["### P@20", ""] + variant_table(syn, "precision20") + [""]

    ref = res["sweep_reference"]
    n_sweep = (ref.get("num_settings") or 0) * (ref.get("num_sequences") or 5)
    L += [
        "## Gradient tuning (`mhekf_jax.fit`)",
        "",
        "Adam on the logs of the fields below, from `Params.default`, "
        f"{res['fit_steps']} steps with a cosine-decayed learning rate, once for each peak rate "
        f"in {res['fit_lr']}; all targets of the sequence jointly. One evaluation = the loss "
        "and its gradient (one forward and one backward pass of the filter per target). "
        "Evidence fits tune the five noise fields (`clutter_density` is the clutter "
        "distribution's normaliser and cannot be fitted by the evidence, see `mhekf_jax.fit`); "
        "the GT fit (smooth centre error + 1 − IoU of the mixture box, Campus labels only) "
        "tunes the sweep's six fields. Pick = the iterate of lowest training loss over all "
        "runs of the grid, so the counts below include every run. For comparison, the sweep of "
        f"eval_real.py ran {ref.get('num_settings')} settings x {ref.get('num_sequences', 5)} "
        f"Campus targets = {n_sweep:,} forward filter runs ({fmt(ref.get('total_s'), 1)} s) "
        f"for Campus AUC {ref['robust']['auc']:.3f} (its robust pick; argmax "
        f"{ref['argmax']['auc']:.3f}).",
        "",
        "| fit | GT used | evaluations | filter runs (fwd+bwd) | time s | picked lr "
        "| Campus AUC filtered | Campus AUC smoothed | Stadtmitte AUC filtered "
        "| Stadtmitte AUC smoothed | evaluations until some iterate's Campus AUC >= sweep pick |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, f in res["fits"].items():
        first = f["evaluations_until_campus_auc_reaches_sweep_pick"]
        L.append(
            f"| {name} | {'Campus' if f['uses_ground_truth'] else 'no'} | "
            f"{f['num_evaluations']} | {f['filter_runs']} | {f['fit_s']:.0f} | "
            f"{f['picked_learning_rate']} | "
            f"{f['campus']['filtered']['auc']:.3f} | {f['campus']['smoothed']['auc']:.3f} | "
            f"{f['stadtmitte']['filtered']['auc']:.3f} | "
            f"{f['stadtmitte']['smoothed']['auc']:.3f} | {'never' if first is None else first} |"
        )
    L += [
        "",
        "Per learning rate (Campus AUC of the run's lowest-loss iterate, and the best Campus AUC "
        "anywhere on its path, a diagnostic the fit does not see):",
        "",
        "| fit | lr | best loss | at step | Campus AUC there | max Campus AUC on the path |",
        "|---|---|---|---|---|---|",
    ]
    for name, f in res["fits"].items():
        for r in f["per_lr"]:
            L.append(
                f"| {name} | {r['learning_rate']} | {r['loss_best']:.4g} | {r['best_step']} | "
                f"{r['campus_auc_at_pick']:.3f} | {r['campus_auc_path_max']:.3f} |"
            )
    L += ["", "Fitted values:", "", "| fit | " + " | ".join(FIT_FIELDS) + " |"]
    L.append("|---|" + "---|" * len(FIT_FIELDS))
    for name, f in res["fits"].items():
        L.append(f"| {name} | " + " | ".join(f"{f['params'][k]:.3g}" for k in FIT_FIELDS) + " |")
    L += ["", "## Findings", ""] + res["findings"] + [""]
    atomic_write_text(path_md, "\n".join(L) + "\n")
    atomic_write_text(path_json, json.dumps(res, indent=1, default=float) + "\n")


def findings(res: dict) -> list[str]:
    """Plain statements of what the numbers say (computed, not hand-written)."""
    out = []
    for label, r in res["tud"].items():
        base = r["filtered"]["mean"]["auc"]
        diffs = ", ".join(f"{v} {r[v]['mean']['auc'] - base:+.3f}" for v in VARIANTS[1:])
        out.append(f"- {label}: AUC vs filtered: {diffs}.")
    syn = res["synthetic"]
    for v in VARIANTS[1:]:
        d = [syn[p][v]["mean"]["auc"] - syn[p]["filtered"]["mean"]["auc"] for p in syn]
        out.append(
            f"- synthetic, {v} vs filtered: mean AUC change {np.mean(d):+.3f} "
            f"(per preset {', '.join(f'{x:+.3f}' for x in d)})."
        )
    sref = res["sweep_reference"]
    ref = sref["robust"]["auc"]
    n_sweep = (sref.get("num_settings") or 0) * (sref.get("num_sequences") or 5)
    default = mk.Params.spec_default((640, 480))
    for name, f in res["fits"].items():
        moved = [
            f"{k} x{f['params'][k] / float(getattr(default, k)):.3g}"
            for k in FIT_FIELDS
            if not 0.01 <= f["params"][k] / float(getattr(default, k)) <= 100
        ]
        out.append(
            f"- fit {name}: Campus AUC {f['campus']['filtered']['auc']:.3f} (sweep pick {ref:.3f}),"
            f" Stadtmitte {f['stadtmitte']['filtered']['auc']:.3f} (sweep pick "
            f"{res['tud']['TUD-Stadtmitte, Campus-tuned']['filtered']['mean']['auc']:.3f}); "
            f"{f['num_evaluations']} evaluations = {f['filter_runs']:,} forward+backward filter "
            f"runs in {f['fit_s']:.0f} s, against the sweep's {n_sweep:,} forward runs in "
            f"{fmt(sref.get('total_s'), 0)} s"
            + (
                f"; fields moved more than 100x from the default: {', '.join(moved)}"
                if moved
                else ""
            )
            + "."
        )
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smoke run, *_quick files")
    ap.add_argument("--steps", type=int, default=None, help="Adam steps per fit (default 150)")
    ap.add_argument(
        "--lr", type=float, nargs="+", default=[0.1, 0.3, 0.5], help="Adam learning rates"
    )
    ap.add_argument("--seeds", type=int, default=None, help="seeds per preset (default 10)")
    args = ap.parse_args(argv)
    steps = args.steps or (5 if args.quick else 150)
    seeds = args.seeds or (2 if args.quick else 10)
    presets = PRESETS[:2] if args.quick else PRESETS
    t_start = time.perf_counter()
    res = {
        "command": "python benchmarks/eval_beyond.py " + " ".join(argv or sys.argv[1:]),
        "started": datetime.datetime.now().isoformat(timespec="seconds"),
        "machine": (
            f"{os.cpu_count()} CPUs, {platform.platform()}, JAX {jax.__version__}, "
            f"devices {[str(d) for d in jax.devices()]}"
        ),
        "load_start": load_avg(),
        "seeds": seeds,
        "fit_steps": steps,
        "fit_lr": args.lr,
    }
    res["command"] = res["command"].strip()
    ref = sweep_reference()
    res["sweep_reference"] = ref
    campus, campus_ids = tud_cases("TUD-Campus")
    stadt, stadt_ids = tud_cases("TUD-Stadtmitte")
    res["tud_ids"] = {"TUD-Campus": campus_ids, "TUD-Stadtmitte": stadt_ids}
    tuned = mk.Params.spec_default((640, 480)).replace(**ref["robust"]["setting"])
    res["tud"] = {}
    for pname, p in (("default", mk.Params.default((640, 480), fps=25.0)), ("Campus-tuned", tuned)):
        for seq, cases in (("TUD-Campus", campus), ("TUD-Stadtmitte", stadt)):
            t0 = time.perf_counter()
            res["tud"][f"{seq}, {pname}"] = run_variants(cases, p)
            log(f"{seq} {pname}: {time.perf_counter() - t0:.1f} s")
    res["synthetic"] = synthetic_section(seeds, presets)
    res["fits"] = fit_section(campus, stadt, steps, tuple(args.lr), ref)
    res["findings"] = findings(res)
    res["load_end"] = load_avg()
    res["elapsed_s"] = time.perf_counter() - t_start
    suffix = "_quick" if args.quick else ""
    write_report(res, RESULTS / f"eval_beyond{suffix}.md", RESULTS / f"eval_beyond{suffix}.json")
    log(f"wrote {RESULTS / f'eval_beyond{suffix}.md'} in {res['elapsed_s']:.0f} s")


if __name__ == "__main__":
    main()
