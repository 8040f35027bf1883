"""Calibrate `mhekf_jax.Params.default` on a fixed training set; validate on what it never saw.

The split is fixed before any tuning (issue 14, "Defaults from data, reproducibly"):

- **train**: three groups, TUD-Campus (25 fps, 640x480, 5 targets), PETS09-S2L1 (7 fps,
  768x576, 19 targets) under the single-target protocol (`benchmarks/protocol.py`: every
  ground-truth id present in >= 40 frames, started from its first box, every detection a
  measurement), and the synthetic presets "clutter", "occlusion" and "distractors" (seeds 0–3
  each, 30 fps);
- **validation** (never used to choose anything): TUD-Stadtmitte, ADL-Rundle-6 (30 fps,
  1920x1080), ETH-Sunnyday (14 fps, moving camera).

Search: coordinate ascent from a fixed start over a fixed list of candidate values per field
(below), `mhekf_jax.sweep` of each field's values on every training group with the current
values of the others, `context=16`, capacity 16. The objective is the mean over the three
training groups of their mean success AUC: each group counts once, so no single sequence's
motion (PETS09 at 7 fps is far smoother per second than Campus or the synthetic worlds)
decides the noise for all. (Earlier runs: the first used this objective with 6 candidates
per field, the second pooled the 24 real targets and left the synthetic worlds out, which let
PETS09 pull the acceleration noise down 16x; both are kept in ``benchmarks/results/``
(``calibrate_defaults_first_run.json``, ``_second_run.json``). A third, this script with 10
belief-propagation iterations and an older leave-one-out sum, gave validation AUC 0.387 /
0.351 / 0.460; the code then changed to 3 iterations, and this file is the rerun.)
A field moves to the value whose objective, weighted 2 and averaged with its neighbours in
the list (weight 1 each), is best (a broad optimum rather than a spike), and only when that
beats the current value's by more than `MIN_GAIN`; passes repeat until a pass changes nothing
(at most `MAX_PASSES`). Everything is deterministic, so rerunning the script reproduces the
values.

Writes ``mhekf_jax/core/default_params.json`` (the values `Params.default` loads),
``benchmarks/results/calibrate_defaults.md`` and ``.json`` (the path of the search, the
training and validation tables, the command, the machine).

Run from the repository root::

    python benchmarks/calibrate_defaults.py            # about 10 min on 2 cores
    python benchmarks/calibrate_defaults.py --quick    # smoke run: one pass, writes nothing
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import jax  # noqa: E402
import protocol  # noqa: E402

import mhekf_jax as mk  # noqa: E402
from mhekf_jax.analysis.sweep import single_target, sweep  # noqa: E402
from mhekf_jax.core.params import DEFAULTS_FILE, spec_values  # noqa: E402
from mhekf_jax.io import atomic_write_text  # noqa: E402
from mhekf_jax.progress import Bar  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results"
CAPACITY = 16
CONTEXT = 16
TRAIN = ("TUD-Campus", "PETS09-S2L1", "synthetic")  # the objective: one vote per group
VALID_REAL = ("TUD-Stadtmitte", "ADL-Rundle-6", "ETH-Sunnyday")
SYNTHETIC = ("clutter", "occlusion", "distractors")
SEEDS = (0, 1, 2, 3)
MIN_GAIN = 0.002
MAX_PASSES = 4

# The start of the search: noise relative to the box (fractions of w or h; per second for the
# motion terms), small absolute floors, scale-free clutter, middling context rules.
START = {
    "meas_std_pos": 1.0,
    "meas_std_size": 1.0,
    "accel_std_pos": 0.0,
    "accel_std_size": 0.0,
    "init_vel_std": 0.0,
    "clutter_density": 0.0,
    "meas_rel_pos": 0.05,
    "meas_rel_size": 0.1,
    "accel_rel_pos": 2.0,
    "accel_rel_size": 1.0,
    "init_vel_rel": 0.5,
    "clutter_rel": 1e-3,
    "detect_prob": 0.8,
    "context_survival": 0.95,
    "context_birth": 0.5,
    "context_birth_threshold": 0.5,
    "context_death": 0.05,
    "gate": math.inf,
}

# Candidate values per field, in search order (each list sorted, same length: one compiled
# sweep per training group serves every field).
CANDIDATES = {
    "meas_rel_pos": [0.02, 0.03, 0.05, 0.07, 0.1, 0.15, 0.2],
    "meas_rel_size": [0.05, 0.1, 0.15, 0.2, 0.3, 0.45, 0.6],
    "accel_rel_pos": [0.125, 0.25, 0.5, 1.0, 2.0, 4.0, 8.0],
    "accel_rel_size": [0.05, 0.1, 0.25, 0.5, 1.0, 2.0, 4.0],
    "init_vel_rel": [0.05, 0.1, 0.25, 0.5, 1.0, 2.0, 4.0],
    "clutter_rel": [1e-7, 1e-6, 1e-5, 1e-4, 1e-3, 1e-2, 1e-1],
    "detect_prob": [0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9],
    "context_survival": [0.8, 0.9, 0.95, 0.97, 0.98, 0.99, 0.995],
    "context_birth": [0.02, 0.05, 0.1, 0.2, 0.35, 0.5, 0.7],
    "context_birth_threshold": [0.2, 0.35, 0.5, 0.7, 0.8, 0.9, 0.95],
    "context_death": [0.01, 0.02, 0.05, 0.1, 0.2, 0.3, 0.4],
    "meas_std_pos": [0.0, 0.25, 0.5, 1.0, 2.0, 3.0, 4.0],
    "meas_std_size": [0.0, 0.25, 0.5, 1.0, 2.0, 3.0, 4.0],
    "gate": [9.5, 13.3, 18.5, 25.0, 50.0, 100.0, math.inf],
}


def log(msg: str, bar: Bar | None = None) -> None:
    """A time-stamped line on stderr (through ``bar``, which stays below it on a terminal)."""
    line = f"[{time.strftime('%H:%M:%S')}] {msg}"
    if bar is not None:
        bar.write(line)
    else:
        print(line, file=sys.stderr, flush=True)


def synthetic_cases(preset: str):
    out = []
    for seed in SEEDS:
        dets, gt = mk.synthetic.make_scenario(preset, seed=seed)
        out.append(single_target(dets, gt))
    return out


def groups(names) -> dict[str, list]:
    """name -> cases (a real sequence, or "synthetic" for the three presets)."""
    out = {}
    for n in names:
        if n == "synthetic":
            out[n] = [c for p in SYNTHETIC for c in synthetic_cases(p)]
        else:
            out[n] = protocol.cases(n)
    return out


def base_params(values: dict, cases) -> mk.Params:
    """Every field: the SPEC values, then ``values``, dt = 1 / fps of the group."""
    d = cases[0].dets
    v = {**spec_values(d.image_size), **values, "dt": 1.0 / float(d.fps)}
    return mk.Params.from_dict(v)


def group_auc(cases, values: dict, grid: dict) -> np.ndarray:
    """Mean AUC over the group's targets, per setting of ``grid``."""
    res = sweep(
        cases,
        None,
        grid,
        capacity=CAPACITY,
        context=CONTEXT,
        base=base_params(values, cases),
        progress=False,
    )
    return res.auc


def smoothed(v: np.ndarray) -> np.ndarray:
    """Each entry weighted 2, its neighbours in the list 1 each (edges: one neighbour)."""
    out = np.empty_like(v)
    for i in range(len(v)):
        nb = v[max(i - 1, 0) : i + 2]
        out[i] = (v[i] + nb.sum()) / (len(nb) + 1)
    return out


def choose(cands, cur, objective) -> tuple[int, int, bool]:
    """(index of the current value, index of the best smoothed objective, whether to move
    there: it beats the current value's smoothed objective by more than `MIN_GAIN`)."""
    sm = smoothed(np.asarray(objective))
    j_cur = int(np.argmin([abs(c - cur) if math.isfinite(c) else 0 for c in cands]))
    if not math.isfinite(cur):
        j_cur = [i for i, c in enumerate(cands) if not math.isfinite(c)][0]
    j = int(np.argmax(sm))
    return j_cur, j, bool(sm[j] > sm[j_cur] + MIN_GAIN and cands[j] != cur)


def search(train: dict, passes: int) -> tuple[dict, list]:
    values = dict(START)
    path = []
    bar = Bar(passes * len(CANDIDATES), "search", unit="fields")  # a bar on a terminal only
    for p in range(passes):
        changed = False
        for field, cands in CANDIDATES.items():
            bar.set_description(f"search: pass {p + 1}, {field}")
            per_group = {g: group_auc(c, values, {field: cands}) for g, c in train.items()}
            objective = np.mean(list(per_group.values()), axis=0)
            cur = values[field]
            j_cur, j, move = choose(cands, cur, objective)
            if move:
                values[field] = cands[j]
                changed = True
            path.append(
                {
                    "pass": p + 1,
                    "field": field,
                    "candidates": cands,
                    "objective": objective.tolist(),
                    "per_group": {g: v.tolist() for g, v in per_group.items()},
                    "chosen": values[field],
                    "moved": bool(move),
                }
            )
            j_new = j if move else j_cur
            log(
                f"pass {p + 1} {field}: {cur} -> {values[field]} "
                f"(objective {objective[j_cur]:.4f} -> {objective[j_new]:.4f})",
                bar,
            )
            bar.update()
        if not changed:
            break
    bar.close()
    return values, path


def evaluate(groups_: dict, settings: dict) -> dict:
    """Mean AUC per group for each named setting (a full Params per group, and a context K)."""
    out = {}
    bar = Bar(len(settings) * len(groups_), "evaluate", unit="groups")  # a terminal only
    for name, (values, context, spec) in settings.items():
        row = {}
        for g, cases in groups_.items():
            if spec:
                d = cases[0].dets
                base = mk.Params.spec_default(d.image_size)
            else:
                base = base_params(values, cases)
            res = sweep(
                cases,
                None,
                {"dt": [float(base.dt)]},
                capacity=CAPACITY,
                context=context,
                base=base,
                progress=False,
            )
            row[g] = float(res.auc[0])
            bar.update()
        out[name] = row
    bar.close()
    return out


def table(rows: dict, cols) -> list[str]:
    lines = ["| setting | " + " | ".join(cols) + " | mean |", "|---|" + "---|" * (len(cols) + 1)]
    for name, row in rows.items():
        vals = [row[c] for c in cols]
        lines.append(
            f"| {name} | " + " | ".join(f"{v:.3f}" for v in vals) + f" | {np.mean(vals):.3f} |"
        )
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="one pass, writes nothing")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    train = groups(TRAIN)
    valid = groups(VALID_REAL)
    values, path = search(train, 1 if args.quick else MAX_PASSES)
    search_s = time.perf_counter() - t0
    log(f"search done in {search_s:.0f} s: {values}")
    settings = {
        "SPEC §5 defaults (pixels, frames), context 0 (before issue 14)": ({}, 0, True),
        "SPEC §5 defaults, context 16": ({}, CONTEXT, True),
        "calibrated, context 0": (values, 0, False),
        f"calibrated, context {CONTEXT} (the new default)": (values, CONTEXT, False),
    }
    train_rows = evaluate(train, settings)
    valid_rows = evaluate(valid, settings)
    report = {
        "command": "python benchmarks/calibrate_defaults.py" + (" --quick" if args.quick else ""),
        "date": datetime.datetime.now().isoformat(timespec="seconds"),
        "machine": {
            "cpus": os.cpu_count(),
            "platform": platform.platform(),
            "jax": jax.__version__,
            "load": list(os.getloadavg()),
        },
        "train": list(train),
        "validation": list(valid),
        "start": START,
        "candidates": CANDIDATES,
        "values": values,
        "path": path,
        "train_auc": train_rows,
        "validation_auc": valid_rows,
        "search_s": search_s,
        "total_s": time.perf_counter() - t0,
    }
    lines = [
        "# Calibrated defaults (`Params.default`)",
        "",
        f"Command: `{report['command']}` ({report['date']}, {report['machine']['cpus']} CPUs, "
        f"JAX {jax.__version__}; search {search_s:.0f} s, total {report['total_s']:.0f} s). "
        "Single-target protocol, mean success AUC per group, capacity 16. The split is fixed "
        "before tuning; validation sequences never enter the search (module docstring).",
        "",
        "## Training groups (the objective: their mean)",
        "",
        *table(train_rows, list(train)),
        "",
        "## Validation (never tuned on)",
        "",
        *table(valid_rows, list(valid)),
        "",
        "## Values",
        "",
        "| field | start | calibrated |",
        "|---|---|---|",
        *[f"| {k} | {START[k]} | {values[k]} |" for k in START],
        "",
        "## Search path",
        "",
        "| pass | field | candidates | objective | chosen |",
        "|---|---|---|---|---|",
        *[
            f"| {s['pass']} | {s['field']} | {s['candidates']} | "
            f"{[round(v, 3) for v in s['objective']]} | {s['chosen']} |"
            for s in path
        ],
        "",
    ]
    if args.quick:
        print("\n".join(lines))
        return 0
    payload = {
        "source": "benchmarks/calibrate_defaults.py (see benchmarks/results/calibrate_defaults.md)",
        "date": report["date"],
        "values": values,
    }
    atomic_write_text(DEFAULTS_FILE, json.dumps(payload, indent=2) + "\n")
    atomic_write_text(RESULTS / "calibrate_defaults.json", json.dumps(report, indent=1) + "\n")
    atomic_write_text(RESULTS / "calibrate_defaults.md", "\n".join(lines))
    log(f"wrote {DEFAULTS_FILE} and {RESULTS / 'calibrate_defaults.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
