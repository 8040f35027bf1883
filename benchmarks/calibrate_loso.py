"""Fields of `mhekf_jax.Params.default`, chosen on every shared sequence by cross-validation.

Issue 22, item 5: the defaults of `benchmarks/calibrate_defaults.py` were searched on TUD-Campus,
PETS09-S2L1 and three synthetic presets only. This script scores a fixed grid of the four
box-relative noise fields on all 22 sequences of the fixed split of `benchmarks/robust.py`
(five real MOT15 sequences with public detections, nine real trajectories through the
simulated detector, eight synthetic motion classes; every real target started at three points
of its span) and reports leave-one-sequence-out numbers.

Fixed before any result was seen (2026-12-24):

- **grid** (`GRID`, 180 settings): ``accel_rel_pos`` 2, 4, 8, 16; ``accel_rel_size`` 0.5, 1,
  2, 4, 8; ``meas_rel_pos`` 0.035, 0.05, 0.07; ``meas_rel_size`` 0.1, 0.15, 0.22; every other
  field at `Params.default`'s value (the grid holds today's values: 8, 0.5, 0.05, 0.15).
  `mhekf_jax.track` at capacity 16, 16 context objects, the default motion regimes.
- **score** of a sequence: the mean over its cases of the mean IoU (frames with ground truth;
  no box or not tracking is 0), as `benchmarks/eval_robust.py`.
- **objective** over a set of sequences: the mean over the three groups of the mean over that
  group's sequences in the set (each group one vote: the hidden sets this project is scored on
  are real sequences and real trajectories, not our synthetic worlds).
- **choice**: the setting whose objective, weighted 2 and averaged with its neighbours along
  each axis of the grid (weight 1 each), is best: a broad optimum, not a spike. Ties go to the
  earlier setting in the grid's order.
- **leave one sequence out**: for each sequence, the setting chosen on the other 21 and its
  score on the one left out ("held out"). The shipped default is the choice on all 22.

Later grids (``--grid``, `GRIDS`), each fixed before it ran, in this order, with the same
score, objective, choice and folds: ``hypotheses`` (``max_hypotheses`` 4 to 64 at capacity 64;
adopted: 16), ``target`` (``max_coast``, ``prune_threshold``), ``detection`` (``detect_prob``,
``clutter_rel``), ``context`` (``context_birth_threshold``, ``context_survival``), ``gate``
(the Mahalanobis gate) and ``motion`` (``regime_switch``, ``init_vel_rel``), the last four to
be adopted only where no group's held-out mean falls. None but ``hypotheses`` was adopted
(docs/DESIGN.md, "Defaults from data").

Writes ``benchmarks/results/calibrate_loso.md`` and ``.json`` (``calibrate_loso_GRID.*`` for
the later grids: every setting's score on every sequence, the held-out choices, the command,
the machine); with ``--write`` also the grid's fields of ``mhekf_jax/core/default_params.json``.

Run from the repository root::

    python benchmarks/calibrate_loso.py            # about 6 min on 2 cores
    python benchmarks/calibrate_loso.py --grid hypotheses   # another grid (about 1 min)
    python benchmarks/calibrate_loso.py --quick    # smoke run: 4 settings, writes nothing
    python benchmarks/calibrate_loso.py --report   # the .md again from the .json
"""

from __future__ import annotations

import argparse
import datetime
import itertools
import json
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
import robust  # noqa: E402

import mhekf_jax as mk  # noqa: E402
from mhekf_jax.core.params import DEFAULTS_FILE  # noqa: E402
from mhekf_jax.io import atomic_write_text  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results"
GRID = {
    "accel_rel_pos": (2.0, 4.0, 8.0, 16.0),
    "accel_rel_size": (0.5, 1.0, 2.0, 4.0, 8.0),
    "meas_rel_pos": (0.035, 0.05, 0.07),
    "meas_rel_size": (0.1, 0.15, 0.22),
}
#: name -> (grid, `mhekf_jax.track` keywords, quick grid); "noise" is the module docstring's
#: grid, "hypotheses" the count the top-k keeps (``max_hypotheses``, inf = the capacity) at
#: `mhekf track`'s capacity 64 (a second run, fixed before it: 4, 8, 16, 32, 64), "target"
#: the seconds a target may coast before it is lost and the weight below which a child is
#: pruned
GRIDS = {
    "noise": (
        GRID,
        {"capacity": 16, "context": 16},
        {"accel_rel_pos": (4.0, 8.0), "accel_rel_size": (0.5, 2.0)},
    ),
    "hypotheses": (
        {"max_hypotheses": (4.0, 8.0, 16.0, 32.0, 64.0)},
        {"capacity": 64, "context": 16},
        {"max_hypotheses": (16.0, 64.0)},
    ),
    # a third run, fixed before it: the target's own rules (no context object uses them)
    "target": (
        {"max_coast": (1.0, 2.0, 4.0), "prune_threshold": (1e-5, 1e-4, 1e-3, 1e-2)},
        {"capacity": 16, "context": 16},
        {"max_coast": (2.0,), "prune_threshold": (1e-4, 1e-3)},
    ),
    # a fourth run, fixed before it: the detector's model, shared by the target and the
    # context objects (adopted only where no group's held-out mean falls)
    "detection": (
        {"detect_prob": (0.6, 0.7, 0.8, 0.9), "clutter_rel": (0.003, 0.01, 0.03)},
        {"capacity": 16, "context": 16},
        {"detect_prob": (0.8,), "clutter_rel": (0.01, 0.03)},
    ),
    # a fifth run, fixed before it: the context objects' birth and survival (adopted only
    # where no group's held-out mean falls)
    "context": (
        {"context_birth_threshold": (0.8, 0.9, 0.95, 0.99), "context_survival": (0.95, 0.97, 0.99)},
        {"capacity": 16, "context": 16},
        {"context_birth_threshold": (0.95,), "context_survival": (0.97, 0.99)},
    ),
    # a sixth run, fixed before it: the Mahalanobis gate (d² of 4 coordinates: chi-square
    # 95 %, 99 %, 99.9 % and 30; inf = none, today's), the same adoption rule
    "gate": (
        {"gate": (9.49, 13.28, 18.47, 30.0, float("inf"))},
        {"capacity": 16, "context": 16},
        {"gate": (13.28, float("inf"))},
    ),
    # a seventh run, fixed before it: how often a hypothesis changes its motion regime and
    # the spread of a newborn's velocity, the same adoption rule
    "motion": (
        {"regime_switch": (0.05, 0.2, 1.0), "init_vel_rel": (0.02, 0.05, 0.2, 0.5)},
        {"capacity": 16, "context": 16},
        {"regime_switch": (0.2,), "init_vel_rel": (0.05, 0.2)},
    ),
}


def settings_of(grid: dict) -> list[dict]:
    """The grid's settings in its order (the last field varies fastest)."""
    names = list(grid)
    return [dict(zip(names, combo, strict=True)) for combo in itertools.product(*grid.values())]


def neighbours(grid: dict) -> list[list[int]]:
    """For each setting, the indices of the settings one step away along one axis."""
    shape = [len(v) for v in grid.values()]
    out = []
    for idx in itertools.product(*(range(n) for n in shape)):
        near = []
        for ax, n in enumerate(shape):
            for step in (-1, 1):
                j = idx[ax] + step
                if 0 <= j < n:
                    other = list(idx)
                    other[ax] = j
                    near.append(int(np.ravel_multi_index(other, shape)))
        out.append(near)
    return out


def group_columns(seqs: list[str], keep=None) -> dict[str, list[int]]:
    """{group: the columns (indices into ``seqs``) of its sequences in ``keep`` (default all)},
    for the groups that have any."""
    cols = {s: i for i, s in enumerate(seqs)}
    out = {}
    for grp, members in robust.GROUPS.items():
        idx = [cols[s] for s in members if s in cols and (keep is None or s in keep)]
        if idx:
            out[grp] = idx
    return out


def objective(scores: np.ndarray, seqs: list[str], keep: list[str]) -> np.ndarray:
    """[G] the mean over groups of the mean over each group's sequences in ``keep``, of
    ``scores`` [G, len(seqs)]."""
    groups = [scores[:, idx].mean(1) for idx in group_columns(seqs, keep).values()]
    return np.mean(groups, axis=0)


def choose(scores: np.ndarray, seqs: list[str], keep: list[str], near: list[list[int]]) -> int:
    """The setting of the best neighbour-smoothed `objective` on the sequences ``keep``."""
    obj = objective(scores, seqs, keep)
    smooth = np.array([(2 * obj[g] + obj[n].sum()) / (2 + len(n)) for g, n in enumerate(near)])
    return int(np.argmax(smooth))  # the first of equals


def run_grid(
    seqs_cases: dict, settings: list[dict], track_kwargs: dict
) -> tuple[np.ndarray, np.ndarray, float]:
    """Mean IoU and AUC [G, S] of every setting on every sequence, and the seconds it took."""
    t0 = time.perf_counter()
    names = list(seqs_cases)
    iou = np.full((len(settings), len(names)), np.nan)
    auc = np.full_like(iou, np.nan)
    for g, change in enumerate(settings):
        res = robust.run_candidate(
            seqs_cases,
            lambda size, fps, c=change: mk.Params.default(size, fps=fps).replace(**c),
            track_kwargs,
        )
        iou[g] = [res[s]["mean_iou"] for s in names]
        auc[g] = [res[s]["auc"] for s in names]
        if g % 10 == 0:
            print(
                f"  setting {g + 1}/{len(settings)} ({time.perf_counter() - t0:.0f} s)", flush=True
            )
    return iou, auc, time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="smoke run; writes nothing")
    ap.add_argument("--write", action="store_true", help="also write default_params.json")
    ap.add_argument(
        "--report", action="store_true", help="rewrite the .md from the .json; run nothing"
    )
    ap.add_argument("--grid", choices=sorted(GRIDS), default="noise", help="which grid")
    args = ap.parse_args(argv)
    stem = "calibrate_loso" + ("" if args.grid == "noise" else f"_{args.grid}")
    if args.report:
        rep = json.loads((RESULTS / f"{stem}.json").read_text())
        md = markdown(rep, settings_of(rep["grid"]), np.asarray(rep["mean_iou"]))
        atomic_write_text(RESULTS / f"{stem}.md", md)
        print(md)
        return 0
    t_start = time.perf_counter()
    seqs_cases = robust.sequences(quick=args.quick)
    seqs = [s for s in seqs_cases if seqs_cases[s]]
    seqs_cases = {s: seqs_cases[s] for s in seqs}
    full, track_kwargs, quick = GRIDS[args.grid]
    grid = quick if args.quick else full
    settings = settings_of(grid)
    near = neighbours(grid)
    today = {  # max_hypotheses = inf keeps the capacity's worth
        k: min(float(getattr(mk.Params.default(), k)), float(track_kwargs["capacity"]))
        if k == "max_hypotheses"
        else float(getattr(mk.Params.default(), k))
        for k in grid
    }
    today_idx = next(
        (g for g, s in enumerate(settings) if all(np.isclose(s[k], today[k]) for k in grid)), None
    )
    print(
        f"{len(settings)} settings x {sum(len(c) for c in seqs_cases.values())} cases", flush=True
    )
    iou, auc, seconds = run_grid(seqs_cases, settings, track_kwargs)

    held = {}
    for s in seqs:
        g = choose(iou, seqs, [r for r in seqs if r != s], near)
        held[s] = {"setting": g, "values": settings[g], "mean_iou": float(iou[g, seqs.index(s)])}
    final = choose(iou, seqs, seqs, near)
    rep = {
        "command": "python benchmarks/calibrate_loso.py"
        + ("" if args.grid == "noise" else f" --grid {args.grid}")
        + (" --quick" if args.quick else ""),
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "machine": {
            "platform": platform.platform(),
            "cpus": os.cpu_count(),
            "jax": jax.__version__,
            "backend": jax.default_backend(),
        },
        "seconds": {"grid": round(seconds, 1), "total": round(time.perf_counter() - t_start, 1)},
        "split": robust.split(),
        "track_kwargs": track_kwargs,
        "grid": {k: list(v) for k, v in grid.items()},
        "sequences": seqs,
        "groups": {s: robust.group_of(s) for s in seqs},
        "today": {"values": today, "setting": today_idx},
        "mean_iou": iou.tolist(),
        "auc": auc.tolist(),
        "held_out": held,
        "chosen": {"setting": final, "values": settings[final]},
    }
    md = markdown(rep, settings, iou)
    print(md)
    if args.quick:
        return 0
    atomic_write_text(RESULTS / f"{stem}.json", json.dumps(rep, indent=1) + "\n")
    atomic_write_text(RESULTS / f"{stem}.md", md)
    if args.write:
        data = json.loads(DEFAULTS_FILE.read_text())
        data["values"].update(settings[final])
        data["source"] = (
            "benchmarks/calibrate_defaults.py (see benchmarks/results/calibrate_defaults.md); "
            + ", ".join(grid)
            + ": benchmarks/calibrate_loso.py (leave-one-sequence-out over every shared "
            f"sequence, benchmarks/results/{stem}.md); regimes and regime_switch: "
            "benchmarks/eval_robust.py (benchmarks/results/eval_robust.md)"
        )
        atomic_write_text(DEFAULTS_FILE, json.dumps(data, indent=2) + "\n")
    return 0


def markdown(rep: dict, settings: list[dict], iou: np.ndarray) -> str:
    seqs = rep["sequences"]
    t = rep["today"]["setting"]
    final = rep["chosen"]["setting"]

    def name(g):
        return ", ".join(f"{k} {v:g}" for k, v in settings[g].items())

    lines = [
        f"# {', '.join(rep['grid'])} of the defaults by leave-one-sequence-out calibration "
        "(benchmarks/calibrate_loso.py)",
        "",
        f"Command: `{rep['command']}` ({rep['date']}; {rep['machine']['cpus']} CPUs, "
        f"{rep['machine']['platform']}, JAX {rep['machine']['jax']}; "
        f"grid {rep['seconds']['grid']} s, "
        f"total {rep['seconds']['total']} s). The protocol, fixed before any result was seen, "
        "is the script's docstring: the split of `benchmarks/robust.py`, mean IoU per case, "
        "one vote per group, the neighbour-smoothed best of "
        f"{len(settings)} settings; `track` with {rep['track_kwargs']}.",
        "",
        "## Held out",
        "",
        "For each sequence, the setting chosen on the others (held out), against today's "
        "default and the choice on all of them (in-sample: the shipped setting).",
        "",
        "| sequence | group | held out | chosen without it | today's default | chosen on all |",
        "|---|---|---:|---|---:|---:|",
    ]
    for j, s in enumerate(seqs):
        h = rep["held_out"][s]
        today = f"{iou[t, j]:.3f}" if t is not None else "–"
        lines.append(
            f"| {s} | {rep['groups'][s]} | {h['mean_iou']:.3f} | {name(h['setting'])} | "
            f"{today} | {iou[final, j]:.3f} |"
        )
    columns = group_columns(seqs)
    for grp, idx in columns.items():
        ho = np.mean([rep["held_out"][seqs[j]]["mean_iou"] for j in idx])
        today = f"{iou[t, idx].mean():.3f}" if t is not None else "–"
        lines.append(
            f"| **{grp} mean** | | **{ho:.3f}** | | {today} | {iou[final, idx].mean():.3f} |"
        )
    lines += [
        "",
        f"Chosen on all {len(seqs)}: **{name(final)}** (today: "
        f"{name(t) if t is not None else rep['today']['values']}).",
        "",
        f"## The ten best settings on all {len(seqs)} (objective, unsmoothed)",
        "",
        "| setting | objective | real | sim-real | synthetic |",
        "|---|---:|---:|---:|---:|",
    ]
    obj = objective(iou, seqs, seqs)
    for g in np.argsort(-obj, kind="stable")[:10]:
        parts = [
            f"{iou[g, columns[grp]].mean():.3f}" if grp in columns else "–" for grp in robust.GROUPS
        ]
        lines.append(f"| {name(g)} | {obj[g]:.3f} | " + " | ".join(parts) + " |")
    lines += [
        "",
        "## Each group's own best (in-sample, unsmoothed)",
        "",
        "| group | best setting | its mean | today's |",
        "|---|---|---:|---:|",
    ]
    for grp, idx in columns.items():
        m = iou[:, idx].mean(1)
        b = int(np.argmax(m))
        today = f"{m[t]:.3f}" if t is not None else "–"
        lines.append(f"| {grp} | {name(b)} | {m[b]:.3f} | {today} |")
    real = [s for s in robust.GROUPS["real"] if s in seqs]
    if len(real) > 1:
        lines += [
            "",
            "## The real sequences alone, leave one out (unsmoothed best of the other real ones)",
            "",
            "| sequence | held out | chosen without it | today's default |",
            "|---|---:|---|---:|",
        ]
        for s in real:
            rest = [seqs.index(r) for r in real if r != s]
            b = int(np.argmax(iou[:, rest].mean(1)))
            j = seqs.index(s)
            today = f"{iou[t, j]:.3f}" if t is not None else "–"
            lines.append(f"| {s} | {iou[b, j]:.3f} | {name(b)} | {today} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
