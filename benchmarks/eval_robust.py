"""Candidate filter configurations and peers under leave-one-sequence-out cross-validation.

The split, the cases and the scores are those of `benchmarks/robust.py` (22 sequences in three
groups: real MOT15 detections, real trajectories through the simulated detector, synthetic
motion classes; every sequence one vote). Each candidate of `candidates()` runs on every case,
and so does each sequence-level choice of `adaptive_candidates()` (`robust.run_adaptive`);
the LOSO table picks, for each sequence, the candidate with the best mean over the other
sequences and reports its score on the one left out (the honest held-out number). The peers
of `benchmarks/eval_peers.py` that are installed run on the same cases (the others are listed
as skipped).

Writes ``benchmarks/results/eval_robust.md`` and ``.json`` (``_quick`` with ``--quick``):
the split, every number, the command, the machine and the timings.

Run from the repository root::

    python benchmarks/eval_robust.py            # everything
    python benchmarks/eval_robust.py --quick    # smoke run on a subset (writes *_quick files)

``--only default,spec`` runs some candidates, ``--no-peers`` leaves the peers out, ``--out DIR``
writes elsewhere.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

T_START = time.perf_counter()
HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
for _p in (str(ROOT), str(HERE)):
    if _p not in sys.path:
        sys.path.insert(0, _p)

import robust  # noqa: E402

import mhekf_jax as mk  # noqa: E402
from mhekf_jax.analysis.adapt import ACCEL, settings_grid  # noqa: E402

RESULTS = HERE / "results"
METRICS = ("mean_iou", "auc")


def _regimes(regimes, switch, coast=math.inf, **scale):
    """A candidate: `Params.default` with regime switching (per second), max_coast (s) and
    optional multipliers of its noise fields, run with ``regimes``."""

    def params_fn(size, fps):
        p = mk.Params.default(size, fps=fps)
        extra = {k: getattr(p, k) * v for k, v in scale.items()}
        return p.replace(regime_switch=switch, max_coast=coast, **extra)

    return params_fn, {"capacity": 16, "context": 16, "regimes": tuple(regimes)}


def candidates() -> dict:
    """name -> (params_fn(image_size, fps) -> Params, static keywords of `mhekf_jax.track`).

    Edit this list to add configurations; candidates that share static keywords share
    their compiled code (only the Params values differ). The list was fixed before the run
    that chose the defaults (issue 22): regime sets around the nominal noise, two switching
    rates, the lost rule, and the calibrated and SPEC defaults without regimes.
    """
    return {
        "default": (
            robust.library_defaults,
            {"capacity": 16, "context": 16},  # track's own default regimes
        ),
        "default cap64": (
            robust.library_defaults,
            {"capacity": 64, "context": 16},  # `mhekf_jax.track`'s own capacity
        ),
        "issue-14 default": (
            lambda size, fps: mk.Params.default(size, fps=fps).replace(
                regime_switch=0.0, max_coast=math.inf
            ),
            {"capacity": 16, "context": 16, "regimes": (1.0,)},
        ),
        "spec": (
            lambda size, fps: mk.Params.spec_default(size),
            {"capacity": 16, "context": 0, "regimes": (1.0,)},
        ),
        "r(.5 1 2)/1": _regimes((0.5, 1.0, 2.0), 1.0),
        "r(.33 1 3)/1": _regimes((1 / 3, 1.0, 3.0), 1.0),
        "r(.33 1 3)/.2": _regimes((1 / 3, 1.0, 3.0), 0.2),
        "r(.33 1 3)/5": _regimes((1 / 3, 1.0, 3.0), 5.0),
        "r(.25 1 4)/1": _regimes((0.25, 1.0, 4.0), 1.0),
        "r(1 3 9)/1": _regimes((1.0, 3.0, 9.0), 1.0),
        "r(.33 1 3 9)/1": _regimes((1 / 3, 1.0, 3.0, 9.0), 1.0),
        "r(1 4)/1": _regimes((1.0, 4.0), 1.0),
        "r(.33 1 3)/1 coast2": _regimes((1 / 3, 1.0, 3.0), 1.0, 2.0),
        "r(.33 1 3)/1 coast5": _regimes((1 / 3, 1.0, 3.0), 1.0, 5.0),
        "r(.33 1 3)/1 meas2": _regimes((1 / 3, 1.0, 3.0), 1.0, meas_rel_pos=2.0, meas_rel_size=2.0),
        "r(1 3 9)/1 meas2": _regimes((1.0, 3.0, 9.0), 1.0, meas_rel_pos=2.0, meas_rel_size=2.0),
        # second round (after the first table): the lost rule at the first round's best rate
        "r(.33 1 3)/.2 coast2": _regimes((1 / 3, 1.0, 3.0), 0.2, 2.0),
        "r(.33 1 3)/.2 coast5": _regimes((1 / 3, 1.0, 3.0), 0.2, 5.0),
        # sixth round (issue 22, after the fifth's table): the log-size model, whose box-
        # relative size noise is the same in log units at every size, in its blocks layout
        "default log_size": (
            robust.library_defaults,
            {"capacity": 16, "context": 16, "model": "log_size"},
        ),
    }


def adaptive_candidates() -> dict:
    """name -> (params_fn, static keywords, rule of `robust.run_adaptive`, measurement-noise
    multipliers[, size multipliers]): the sequence-level choice of `mhekf_jax.track_adaptive`
    over a grid of process noise x `ACCEL`, measurement noise x the given multipliers and
    (the "s(...)" ones) the size's process noise x the size multipliers as well (1 when
    absent), per case, by the
    target's evidence Σ log Z_t ("target"), by the evidence of every object Σ E_t ("frame") or
    by Σ log Z_t + 0.5 Σ E_t ("blend");
    "cap64" is at `mhekf track`'s capacity. The (0.5, 1, 2) ones were added in a third round,
    after the fixed candidates' table had been seen (the capacity-64 one in a fourth, after a
    review); the "m(1 2)" ones, a grid that never sharpens the measurement noise, in a fifth,
    after an exploration of grids on the per-case evidence of every sequence (issue 22: a
    sharper measurement noise is what lets the target's evidence prefer a hop onto another
    person); the "log_size" ones in a sixth, after the fifth's table and a scratch run of the
    log-size model (blocks layout) on every sequence (its size noise does not shrink with a
    shrinking box, the failure seen on "zoom"); the "s(...)" ones in a seventh, after a
    scratch run of size axes (1, 2, 4, 8, 16) on every sequence (the size of a dancer or of
    a zooming box lagged its detections: the grid scaled the size's process noise only with
    the position's); the "blend" ones in an eighth (issue 22, after the seventh's table and a
    scratch run of rules on the per-case evidence of every sequence at both capacities: the
    target's Σ log Z_t plus `mhekf_jax.analysis.adapt.FRAME_WEIGHT` times Σ E_t, weights 0
    to 1 explored, 0.5 kept). The hindsight lines (best setting per case by IoU) are
    ceilings, not candidates.
    """
    base = robust.library_defaults
    cap16, cap64 = {"capacity": 16, "context": 16}, {"capacity": 64, "context": 16}
    m3, m2 = (0.5, 1.0, 2.0), (1.0, 2.0)
    return {
        "adapt target": (base, cap16, "target", m3),
        "adapt frame": (base, cap16, "frame", m3),
        "adapt target cap64": (base, cap64, "target", m3),
        # fifth round
        "adapt target m(1 2)": (base, cap16, "target", m2),
        "adapt frame m(1 2)": (base, cap16, "frame", m2),
        "adapt target cap64 m(1 2)": (base, cap64, "target", m2),
        # sixth round: the same choice with the log-size model
        "adapt target m(1 2) log_size": (base, {**cap16, "model": "log_size"}, "target", m2),
        "adapt target cap64 m(1 2) log_size": (base, {**cap64, "model": "log_size"}, "target", m2),
        # seventh round: a size axis, the size's process noise x s on top of the process x a
        "adapt target m(1 2) s(1 4)": (base, cap16, "target", m2, (1.0, 4.0)),
        "adapt target m(1 2) s(1 8)": (base, cap16, "target", m2, (1.0, 8.0)),
        "adapt target m(1 2) s(1 4 16)": (base, cap16, "target", m2, (1.0, 4.0, 16.0)),
        "adapt target cap64 m(1 2) s(1 8)": (base, cap64, "target", m2, (1.0, 8.0)),
        "adapt target cap64 m(1 2) s(1 4 16)": (base, cap64, "target", m2, (1.0, 4.0, 16.0)),
        # eighth round: the blend rule on the seventh's grid (the same runs: no new settings)
        "adapt blend m(1 2) s(1 4 16)": (base, cap16, "blend", m2, (1.0, 4.0, 16.0)),
        "adapt frame m(1 2) s(1 4 16)": (base, cap16, "frame", m2, (1.0, 4.0, 16.0)),
        "adapt blend cap64 m(1 2) s(1 4 16)": (base, cap64, "blend", m2, (1.0, 4.0, 16.0)),
    }


def log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def fmt(v, nd=3) -> str:
    return "—" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{nd}f}"


def summarise(matrix: dict, seqs: list[str]) -> dict:
    """Per column: group means and the overall mean (each sequence one vote)."""
    out = {}
    for name, col in matrix.items():
        row = {
            g: robust.mean_over(col, [s for s in members if s in seqs])
            for g, members in robust.GROUPS.items()
        }
        row["overall"] = robust.mean_over(col, seqs)
        out[name] = row
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="smoke subset, writes *_quick files")
    ap.add_argument("--only", help="comma-separated candidate names to run")
    ap.add_argument("--no-peers", action="store_true", help="leave the peers out")
    ap.add_argument("--out", type=Path, default=RESULTS, help="results folder")
    args = ap.parse_args(argv)

    t0 = time.perf_counter()
    seq_cases = robust.sequences(quick=args.quick)
    seqs = list(seq_cases)
    build_s = time.perf_counter() - t0
    n_cases = sum(len(c) for c in seq_cases.values())
    log(f"{len(seqs)} sequences, {n_cases} cases, built in {build_s:.1f} s")

    cands = candidates()
    if args.only:
        keep = [c.strip() for c in args.only.split(",")]
        cands = {k: v for k, v in cands.items() if k in keep}
    results, timing = {}, {}
    for name, (params_fn, kwargs) in cands.items():
        res = robust.run_candidate(seq_cases, params_fn, kwargs, per_case=True)
        timing[name] = res.pop("_timing")
        results[name] = res
        log(
            f"{name}: overall mean IoU "
            f"{robust.mean_over({s: r['mean_iou'] for s, r in res.items()}, seqs):.3f} "
            f"({timing[name]['seconds']:.1f} s, {timing[name]['calls']} calls)"
        )
    adaptive = adaptive_candidates()
    if args.only:
        adaptive = {k: v for k, v in adaptive.items() if k in keep}
    ceilings = {}
    by_static: dict = {}
    for name, (params_fn, kwargs, rule, meas, *size) in adaptive.items():
        key = (params_fn, robust._static_key(kwargs), meas, tuple(size[0]) if size else (1.0,))
        by_static.setdefault(key, []).append((name, rule))
    for (params_fn, static, meas, size), members in by_static.items():
        grid = settings_grid(ACCEL, meas, size)
        res = robust.run_adaptive(seq_cases, params_fn, dict(static), grid, per_case=True)
        t = res["target"].pop("_timing")
        for name, rule in members:
            timing[name] = {**t, "note": f"all {len(grid)} settings, shared by the rules"}
            results[name] = {k: v for k, v in res[rule].items() if not k.startswith("_")}
            cands[name] = (params_fn, dict(static), res[rule]["_chosen"])
            overall = robust.mean_over({s: r["mean_iou"] for s, r in results[name].items()}, seqs)
            log(f"{name}: overall mean IoU {overall:.3f}")
        ceilings[f"hindsight of {members[0][0]}"] = res["hindsight"]
    peers, skipped = ({}, {}) if args.no_peers else robust.run_peers(seq_cases, log=log)
    for name, res in peers.items():
        timing[name] = res.pop("_timing")

    columns = {**results, **peers, **ceilings}  # ceilings: reported, never chosen
    matrices = {m: {c: {s: r[s][m] for s in seqs} for c, r in columns.items()} for m in METRICS}
    loso = {
        m: robust.loso({c: matrices[m][c] for c in results}) if results else {} for m in METRICS
    }
    held_out = {m: robust.mean_over({s: v[1] for s, v in loso[m].items()}, seqs) for m in METRICS}
    report = {
        "title": "LOSO evaluation of candidate configurations (benchmarks/eval_robust.py)",
        "command": "python "
        + " ".join(["benchmarks/eval_robust.py", *(argv if argv is not None else sys.argv[1:])]),
        "quick": args.quick,
        "split": robust.split(),
        "sequences": {
            s: {
                "group": robust.group_of(s),
                "cases": len(cs),
                "frames": int(sum(c.dets.num_frames for c in cs)),
                "image_size": list(cs[0].dets.image_size) if cs else None,
                "fps": float(cs[0].dets.fps) if cs else None,
                "labels": [c.label for c in cs],
            }
            for s, cs in seq_cases.items()
        },
        "candidates": {
            name: {
                "track_kwargs": c[1],
                "per_sequence": results[name],
                **({"adaptive_chosen": c[2]} if len(c) > 2 else {}),
            }
            for name, c in cands.items()
        },
        "peers": {name: {"per_sequence": res} for name, res in peers.items()},
        "ceilings": {name: {"per_sequence": res} for name, res in ceilings.items()},
        "peers_skipped": skipped,
        "matrix": matrices,
        "summary": {m: summarise(matrices[m], seqs) for m in METRICS},
        "loso": {
            m: {s: {"chosen": c, "held_out": v} for s, (c, v) in loso[m].items()} for m in METRICS
        },
        "loso_overall": held_out,
        "timing": {
            "build_cases_s": build_s,
            "per_column": timing,
            "total_s": time.perf_counter() - T_START,
        },
        "machine": _machine(),
    }
    suffix = "_quick" if args.quick else ""
    args.out.mkdir(parents=True, exist_ok=True)
    from mhekf_jax.io import atomic_write_text

    atomic_write_text(args.out / f"eval_robust{suffix}.json", json.dumps(report, indent=1))
    atomic_write_text(args.out / f"eval_robust{suffix}.md", markdown(report, seqs))
    log(f"wrote {args.out / f'eval_robust{suffix}.md'} in {report['timing']['total_s']:.1f} s")
    return 0


def _machine() -> dict:
    try:
        from harness import machine_info

        info = machine_info()
    except Exception as e:  # noqa: BLE001 - the report still says what it can
        import os
        import platform

        info = {"platform": platform.platform(), "cores": os.cpu_count(), "error": str(e)}
    try:
        import jax

        info["backend"] = jax.default_backend()
        info["devices"] = [str(d) for d in jax.devices()]
    except Exception:  # noqa: BLE001
        pass
    return info


def markdown(rep: dict, seqs: list[str]) -> str:
    cols = list(rep["matrix"]["mean_iou"])
    cands = list(rep["candidates"])
    lines = [f"# {rep['title']}", "", f"Command: `{rep['command']}`", ""]
    m = rep["machine"]
    lines += [
        f"Machine: {m.get('cpu', '?')}, {m.get('cores', '?')} cores "
        f"(affinity {m.get('affinity', '?')}), backend {m.get('backend', '?')}, "
        f"JAX {m.get('jax', '?')}, {m.get('date', '')}; "
        f"total wall time {rep['timing']['total_s']:.1f} s.",
        "",
        "## Split (fixed)",
        "",
    ]
    sp = rep["split"]
    for g, members in sp["groups"].items():
        lines.append(f"- **{g}**: {', '.join(members)}")
    det = sp["sim_detector"]
    later = ", ".join(f"{f:.2f}" for f in sp["start_fractions"][1:])
    lines += [
        "",
        f"Starts: first ground-truth frame, and {later} "
        f"of the span when >= {sp['min_frames']} frames remain (real and sim-real); synthetic: "
        f"seeds {sp['synthetic_seeds']}, one case each from frame 0. OTB fps assumed "
        f"{sp['otb_fps_assumed']:g}, DAVIS fps assumed {sp['davis_fps_assumed']:g}. "
        f"Simulated detector of sim-real: pos_noise {det['pos_noise']}, size_noise "
        f"{det['size_noise']}, miss_prob {det['miss_prob']}, target score mean "
        f"{det['target_score_mean']}, clutter {det['clutter_rate']}/frame (score mean "
        f"{det['clutter_score_mean']}), seed {sp['sim_seed']} (+ target index on MOT).",
        "",
        "Score of a case: mean IoU over frames with ground truth (no box / not tracking = 0); "
        "success AUC alongside. Sequence = mean over its cases; overall = mean over sequences.",
        "",
    ]
    cand_desc = ", ".join(f"**{c}** `{rep['candidates'][c]['track_kwargs']}`" for c in cands)
    lines += [
        f"Candidates: {cand_desc}. Not every number of `Params.default` is held out: its values "
        "were calibrated (benchmarks/calibrate_defaults.py) on TUD-Campus, PETS09-S2L1 and the "
        "synthetic presets clutter, occlusion and distractors (seeds 0-3; the seeds here differ).",
        "",
        "Peers: those of benchmarks/eval_peers.py that import here, run as it runs them. "
        "**oracle** is a ceiling, not a tracker: each frame the detection of best IoU with the "
        "ground truth (it holds the last box when none overlaps), so a filter that smooths "
        "noisy boxes can beat it.",
        "",
    ]
    chosen = {c: v["adaptive_chosen"] for c, v in rep["candidates"].items()
              if "adaptive_chosen" in v}  # fmt: skip
    if chosen:
        lines += [
            "Adaptive candidates (`mhekf_jax.track_adaptive`'s sequence-level choice, per case, "
            "over scalings of the default's noise, process x `ACCEL` (0.25, 1, 4) x meas (0.5, "
            "1, 2), 9 settings, or, the **m(1 2)** ones, x meas (1, 2), 6 settings, and the "
            "**s(...)** ones x the size's process noise x s on top of the process x a, 12 or "
            "18 settings): **adapt "
            "target** keeps the setting with the largest Σ log Z_t (the target's evidence), "
            "**adapt frame** the largest Σ E_t (every object's evidence), **adapt blend** the "
            "largest Σ log Z_t + 0.5 Σ E_t, **cap64** ones run at "
            "capacity 64 (`mhekf track`'s). The 9-setting ones were added in a third round "
            "(cap64 in a fourth), after the fixed candidates' table had been seen, the m(1 2) "
            "ones in a fifth, after an exploration of grids on every sequence's per-case "
            "evidence, the **log_size** ones (and the fixed **default log_size**: the log-size "
            "model, `mhekf_jax.models.log_size`) in a sixth, after a scratch run of that model "
            "on every sequence, the s(...) ones in a seventh, after a scratch run of size axes "
            "on every sequence, the blend ones (and adapt frame on the 18-setting grid) in an "
            "eighth, after a scratch run of rules on every sequence's per-case evidence, "
            "so their held-out numbers are leave-one-out among candidates "
            "chosen with those tables in view. **hindsight of ...** is the best setting of "
            "that grid per case by IoU: a ceiling, not a tracker (never chosen). "
            "How often each setting was kept: "
            + "; ".join(
                f"{c}: " + ", ".join(f"{k} {n}" for k, n in v.items() if n)
                for c, v in chosen.items()
            )
            + " (each case's choice is in the JSON, `per_case_setting`).",
            "",
        ]
    if rep["peers_skipped"]:
        lines.append(
            "Peers skipped: "
            + "; ".join(f"{k} ({v})" for k, v in rep["peers_skipped"].items())
            + "."
        )
        lines.append("")
    for metric, label in (("mean_iou", "Mean IoU"), ("auc", "Success AUC")):
        mat = rep["matrix"][metric]
        lo = rep["loso"][metric]
        lines += [f"## {label}", ""]
        head = ["sequence", "group", "cases", *cols]
        if lo:
            head += ["LOSO choice", "held-out"]
        lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for s in seqs:
            info = rep["sequences"][s]
            row = [s, info["group"], str(info["cases"]), *(fmt(mat[c][s]) for c in cols)]
            if lo:
                row += [lo[s]["chosen"], fmt(lo[s]["held_out"])]
            lines.append("| " + " | ".join(row) + " |")
        summ = rep["summary"][metric]
        for g in (*robust.GROUPS, "overall"):
            row = [f"**{g} mean**", "", "", *(fmt(summ[c][g]) for c in cols)]
            if lo:
                members = seqs if g == "overall" else [s for s in robust.GROUPS[g] if s in seqs]
                held = robust.mean_over({s: lo[s]["held_out"] for s in lo}, members)
                row += ["", fmt(held)]
            lines.append("| " + " | ".join(row) + " |")
        lines.append("")
    tim = rep["timing"]["per_column"]
    lines += ["## Timing", "", f"Building the cases: {rep['timing']['build_cases_s']:.1f} s.", ""]
    for c, t in tim.items():
        extra = (
            f" including compiles, {t['calls']} compiled calls, buckets (T, M) {t['buckets']}"
            if "calls" in t
            else ""
        )
        lines.append(f"- {c}: {t['seconds']:.1f} s{extra}")
    lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
