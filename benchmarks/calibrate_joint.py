"""One default for both uses? A joint calibration, single-target AUC + multi-object HOTA.

The same `Params.default` serves `mhekf_jax.track` (one target) and `mhekf_jax.track_objects`
(every instance). This script asks whether a default chosen for both does better than the
shipped one (`benchmarks/calibrate_defaults.py`, run 4, single-target objective): the same
coordinate ascent, candidates and smoothing (imported from that script), from the shipped
values, with the objective

    mean single-target AUC over its training groups (TUD-Campus, PETS09-S2L1, synthetic)
    + `MOT_WEIGHT` x mean multi-object HOTA over `MOT_TRAIN` (TUD-Campus, PETS09-S2L1)

(HOTA: TrackEval, MOT15 rules, `mhekf_jax.eval.mot.evaluate_mot` of the online
`track_objects(dets, objects=32)` table, nothing else tuned), and ``context_death`` given
smaller candidates (run 4 found the single-target AUC flat in it from 0.01 to 0.4).
Validation, for both tasks: TUD-Stadtmitte, ADL-Rundle-6, ETH-Sunnyday.

It writes only ``benchmarks/results/calibrate_joint.md`` and ``.json``; it never changes
``default_params.json``. Outcome (2026-12-16): the joint values raised training HOTA (Campus
49.0 -> 52.2, PETS09 31.4 -> 34.5) but not validation HOTA (53.9 / 34.9 / 54.3 -> 53.9 / 35.3
/ 54.3) and cost single-target validation AUC (0.434 -> 0.422 mean; Stadtmitte 0.487 ->
0.443), so the shipped default stayed run 4's.

    python benchmarks/calibrate_joint.py     # about 4 min on 2 cores
"""

from __future__ import annotations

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
sys.path.insert(0, str(ROOT / "benchmarks"))

import calibrate_defaults as cal  # noqa: E402
import jax  # noqa: E402
import protocol  # noqa: E402

import mhekf_jax as mk  # noqa: E402
from mhekf_jax.analysis.objects import track_objects  # noqa: E402
from mhekf_jax.core.params import DEFAULTS_FILE, spec_values  # noqa: E402
from mhekf_jax.eval.mot import evaluate_mot  # noqa: E402
from mhekf_jax.io import atomic_write_text  # noqa: E402
from mhekf_jax.progress import Bar  # noqa: E402

MOT_TRAIN = ("TUD-Campus", "PETS09-S2L1")
MOT_WEIGHT = 1.0
OBJECTS = 32
CANDIDATES = {**cal.CANDIDATES, "context_death": [1e-6, 1e-4, 1e-3, 0.01, 0.02, 0.05, 0.1]}


def _values(name: str, values: dict) -> dict:
    d = protocol.detections(name)
    return {**spec_values(d.image_size), **values, "dt": 1.0 / float(protocol.seqinfo(name)["fps"])}


def mot_hota(name: str, values: dict, field: str, cands) -> np.ndarray:
    """HOTA of one sequence per candidate of ``field``: `track_objects` vmapped over them."""
    d = protocol.detections(name)
    v = _values(name, values)
    batch = jax.tree.map(
        lambda *x: np.stack(x), *[mk.Params.from_dict({**v, field: c}) for c in cands]
    )
    objs = jax.tree.map(np.asarray, jax.vmap(lambda p: track_objects(d, p, objects=OBJECTS))(batch))
    out = []
    for i in range(len(cands)):
        rows = mk.io.mot_rows(mk.Objects(*[x[i] for x in objs]))
        r = evaluate_mot(protocol.gt_path(name), rows, seq_name=name, num_frames=d.num_frames)
        out.append(r["HOTA"])
    return np.asarray(out)


def mot_scores(names, values: dict) -> dict:
    out = {}
    bar = Bar(len(names), "multi-object scores", unit="sequences")  # a terminal only
    for name in names:
        d = protocol.detections(name)
        p = mk.Params.from_dict(_values(name, values))
        rows = mk.io.mot_rows(track_objects(d, p, objects=OBJECTS))
        r = evaluate_mot(protocol.gt_path(name), rows, seq_name=name, num_frames=d.num_frames)
        out[name] = {k: float(r[k]) for k in ("HOTA", "IDF1", "MOTA", "IDSW")}
        bar.update()
    bar.close()
    return out


def search(train: dict, start: dict) -> tuple[dict, list]:
    values = dict(start)
    path = []
    bar = Bar(cal.MAX_PASSES * len(CANDIDATES), "search", unit="fields")  # a terminal only
    for p in range(cal.MAX_PASSES):
        changed = False
        for field, cands in CANDIDATES.items():
            bar.set_description(f"search: pass {p + 1}, {field}")
            auc = np.mean([cal.group_auc(c, values, {field: cands}) for c in train.values()], 0)
            hota = np.mean([mot_hota(n, values, field, cands) for n in MOT_TRAIN], 0)
            objective = auc + MOT_WEIGHT * hota
            cur = values[field]
            _, j, move = cal.choose(cands, cur, objective)
            if move:
                values[field] = cands[j]
                changed = True
            path.append(
                {
                    "pass": p + 1,
                    "field": field,
                    "candidates": cands,
                    "auc": auc.tolist(),
                    "hota": hota.tolist(),
                    "chosen": values[field],
                }
            )
            cal.log(f"pass {p + 1} {field}: {cur} -> {values[field]}", bar)
            bar.update()
        if not changed:
            break
    bar.close()
    return values, path


def main() -> int:
    t0 = time.perf_counter()
    start = {k: float(v) for k, v in json.loads(DEFAULTS_FILE.read_text())["values"].items()}
    train = cal.groups(cal.TRAIN)
    valid = cal.groups(cal.VALID_REAL)
    values, path = search(train, start)
    settings = {
        "shipped (run 4)": (start, cal.CONTEXT, False),
        "joint": (values, cal.CONTEXT, False),
    }
    report = {
        "command": "python benchmarks/calibrate_joint.py",
        "date": datetime.datetime.now().isoformat(timespec="seconds"),
        "machine": {
            "cpus": os.cpu_count(),
            "platform": platform.platform(),
            "jax": jax.__version__,
        },
        "start": start,
        "values": values,
        "path": path,
        "train_auc": cal.evaluate(train, settings),
        "validation_auc": cal.evaluate(valid, settings),
        "mot": {
            "shipped (run 4)": mot_scores(MOT_TRAIN + cal.VALID_REAL, start),
            "joint": mot_scores(MOT_TRAIN + cal.VALID_REAL, values),
        },
        "total_s": time.perf_counter() - t0,
    }
    names = list(MOT_TRAIN + cal.VALID_REAL)
    lines = [
        "# Joint calibration (single-target AUC + multi-object HOTA): not adopted",
        "",
        f"Command: `{report['command']}` ({report['date']}, {os.cpu_count()} CPUs, "
        f"{report['total_s']:.0f} s). See the script's docstring for the protocol.",
        "",
        "## Single-target success AUC (training groups, then validation)",
        "",
        *cal.table(report["train_auc"], list(train)),
        "",
        *cal.table(report["validation_auc"], list(valid)),
        "",
        "## Multi-object HOTA / IDF1 (%); training: TUD-Campus, PETS09-S2L1",
        "",
        "| setting | " + " | ".join(names) + " |",
        "|---|" + "---|" * len(names),
        *[
            f"| {s} | "
            + " | ".join(f"{100 * m[n]['HOTA']:.1f} / {100 * m[n]['IDF1']:.1f}" for n in names)
            + " |"
            for s, m in report["mot"].items()
        ],
        "",
        "## Values that moved",
        "",
        "| field | shipped | joint |",
        "|---|---|---|",
        *[f"| {k} | {start[k]} | {values[k]} |" for k in start if start[k] != values[k]],
        "",
    ]
    out = cal.RESULTS
    atomic_write_text(out / "calibrate_joint.json", json.dumps(report, indent=1) + "\n")
    atomic_write_text(out / "calibrate_joint.md", "\n".join(lines))
    cal.log(f"wrote {out / 'calibrate_joint.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
