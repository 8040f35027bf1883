"""Multi-object defaults under leave-one-sequence-out cross-validation (issue 23, item 5).

`benchmarks/eval_mot.py` scores `mhekf_jax.track_objects` at its defaults beside the peers;
those defaults were calibrated on the single-target protocol. This script asks which
multi-object settings the five MOT15 sequences with public detections support, and what a
setting chosen without a sequence scores on it:

* **Sequences**: TUD-Campus, TUD-Stadtmitte, ADL-Rundle-6, ETH-Sunnyday, PETS09-S2L1 (all of
  `benchmarks/protocol.py`), every row of ``det/det.txt``, frame rate and size from
  ``seqinfo.ini``; no video, so no appearance (`benchmarks/eval_identity.py` covers that on
  the two TUD sequences).
* **Candidates** (`candidates()`, fixed before the first run): the default, and one change
  each of the settings that decide an object's life and its report: ``confirm`` (0.3, 0.8),
  ``context_death`` (0.02, 0.1), ``detect_prob`` (0.6, 0.9), ``context_birth_threshold``
  (0.8), ``context_survival`` (0.99), and the offline step's ``max_gap`` (1 s, 4 s); added
  with issue 23's "objects that wait", before their first run: ``context_patience`` (0.3 s,
  1 s, 3 s; at 30 fps a 10 s old object then outlives 184, 49 and 18 missed frames, a 1 s old
  one 21, 8 and 5, against 3 at inf), and ``refine`` with the filter's coasting boxes in the
  gaps (``coasting=mot_rows(objs, coasting=True)``), alone and with patience 1 s (a 4th
  element True of the candidate).
  A second round, issue 22's sequence-level choice for every instance
  (`mhekf_jax.analysis.objects.track_objects_adaptive`: a grid of noise scalings in one
  vmapped scan, the setting with the largest frame evidence Σ_t E_t kept; a 5th element
  (accel, meas, size) of the candidate), added after a scratch run of a 5 x 3 x 3 grid on all
  five sequences had shown the frame evidence choosing well there except with a measurement
  noise below 1 (TUD-Stadtmitte): **adapt** (`track_adaptive`'s default grid, 18 settings),
  **adapt a(.25 1 4) m(1 2)** (6 settings, no size axis) and **adapt a(.25 .5 1 2 4) m(1 2)**
  (10 settings). Their LOSO numbers are therefore not blind: the scratch run saw every
  sequence.
  A third round, for the online table (issue 23's online identity): the ids of **default**
  and **adapt** re-identified causally by `mhekf_jax.analysis.objects.link_online` (a lost
  object found again within ``max_gap`` keeps its id, each decision made on the frame it is
  found), with ``max_dist`` 0.3, 0.5 (the offline step's, the default) and 0.7 box heights,
  added after a scratch run of 18 (gap, distance, velocity) variants of it on all five
  sequences: not blind either. Its LOSO chooses among every candidate's online table and
  these six, by mean online HOTA over the other four.
  A fourth round: the same six with ``order="recent"`` (**... recent-first**: among the
  pairs of one frame, the object lost most recently first, then the cheapest: DeepSORT's
  matching cascade; the third round's took the cheapest first), added after a scratch run of
  it and of a gap-growing likelihood order on all five sequences (on TUD-Campus a walker's
  reappearance took the id of an object lost 14 frames before, cost 0.08 heights, not the
  walker's own, lost 5 frames before, cost 0.20): not blind. The LOSO of the online tables
  chooses among all twelve.
  Every candidate runs `track_objects(dets, params, objects=32, confirm=...)` (the adaptive
  ones `track_objects_adaptive(...)`) and then
  `mhekf_jax.analysis.objects.refine(rows, fps, max_gap=...)`.
* **Score**: HOTA of the refined table (TrackEval, MOT15 rules, `eval_mot.score`); the
  online HOTA and IDF1 alongside. LOSO: for each sequence the candidate with the best mean
  HOTA over the other four, scored on it ("held out").
* **Peers**: the trackers of `eval_mot.py` that are installed, run as it runs them on the
  same detections in the same run (BoT-SORT also through our ``refine``).

Run from the repository root in the peers' virtual environment::

    /tmp/peers-venv/bin/python benchmarks/eval_mot_loso.py          # ~2 min on 2 cores
    /tmp/peers-venv/bin/python benchmarks/eval_mot_loso.py --no-peers --out /tmp/x

Writes ``benchmarks/results/eval_mot_loso.md`` and ``.json`` (atomically; ``--out DIR``
elsewhere).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import numpy as np

T_START = time.perf_counter()
HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
for _p in (str(ROOT), str(HERE)):
    if _p not in sys.path:
        sys.path.insert(0, _p)

import eval_mot  # noqa: E402
import protocol  # noqa: E402

import mhekf_jax as mk  # noqa: E402
from mhekf_jax.analysis.adapt import ACCEL, MEAS, SIZE  # noqa: E402
from mhekf_jax.analysis.objects import (  # noqa: E402
    DEFAULT_CONFIRM,
    DEFAULT_MAX_GAP,
    link_online,
    refine,
    relabel,
)

RESULTS = HERE / "results"
SEQUENCES = eval_mot.SEQ_ORDER
OBJECTS = eval_mot.OBJECTS
RELINK_OF = ("default", "adapt")  # third round: candidates whose online ids are relinked
RELINK_DIST = (0.3, 0.5, 0.7)  # `link_online`'s max_dist (box heights)
PEERS = ("trackers BoT-SORT (no CMC)", "trackers BoT-SORT (no CMC) + our offline refine",
         "trackers ByteTrack", "trackers OC-SORT", "trackers SORT", "motpy")  # fmt: skip


def candidates() -> dict:
    """name -> (Params changes, confirm, refine max_gap in seconds[, refine with coasting])."""
    base = ({}, DEFAULT_CONFIRM, DEFAULT_MAX_GAP)
    return {
        "default": base,
        "confirm 0.3": ({}, 0.3, DEFAULT_MAX_GAP),
        "confirm 0.8": ({}, 0.8, DEFAULT_MAX_GAP),
        "death 0.02": ({"context_death": 0.02}, DEFAULT_CONFIRM, DEFAULT_MAX_GAP),
        "death 0.1": ({"context_death": 0.1}, DEFAULT_CONFIRM, DEFAULT_MAX_GAP),
        "P_D 0.6": ({"detect_prob": 0.6}, DEFAULT_CONFIRM, DEFAULT_MAX_GAP),
        "P_D 0.9": ({"detect_prob": 0.9}, DEFAULT_CONFIRM, DEFAULT_MAX_GAP),
        "birth q 0.8": ({"context_birth_threshold": 0.8}, DEFAULT_CONFIRM, DEFAULT_MAX_GAP),
        "survival 0.99": ({"context_survival": 0.99}, DEFAULT_CONFIRM, DEFAULT_MAX_GAP),
        "gap 1 s": ({}, DEFAULT_CONFIRM, 1.0),
        "gap 4 s": ({}, DEFAULT_CONFIRM, 4.0),
        "patience 0.3 s": ({"context_patience": 0.3}, DEFAULT_CONFIRM, DEFAULT_MAX_GAP),
        "patience 1 s": ({"context_patience": 1.0}, DEFAULT_CONFIRM, DEFAULT_MAX_GAP),
        "patience 3 s": ({"context_patience": 3.0}, DEFAULT_CONFIRM, DEFAULT_MAX_GAP),
        "coast boxes": ({}, DEFAULT_CONFIRM, DEFAULT_MAX_GAP, True),
        "patience 1 s + coast boxes": (
            {"context_patience": 1.0},
            DEFAULT_CONFIRM,
            DEFAULT_MAX_GAP,
            True,
        ),
        "adapt": ({}, DEFAULT_CONFIRM, DEFAULT_MAX_GAP, False, (ACCEL, MEAS, SIZE)),
        "adapt a(.25 1 4) m(1 2)": (
            {}, DEFAULT_CONFIRM, DEFAULT_MAX_GAP, False, ((0.25, 1.0, 4.0), (1.0, 2.0), (1.0,)),
        ),
        "adapt a(.25 .5 1 2 4) m(1 2)": (
            {}, DEFAULT_CONFIRM, DEFAULT_MAX_GAP, False,
            ((0.25, 0.5, 1.0, 2.0, 4.0), (1.0, 2.0), (1.0,)),
        ),
    }  # fmt: skip


def log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def run_ours(name: str, cands: dict) -> dict:
    """Every candidate on one sequence: {candidate: {"online": scores, "refined": scores}}."""
    info = protocol.seqinfo(name)
    dets = protocol.detections(name)
    fps = float(info["fps"])
    out = {}
    for cname, (changes, confirm, gap, *rest) in cands.items():
        coast = bool(rest[0]) if rest else False
        grid = rest[1] if len(rest) > 1 else None
        params = mk.Params.default(dets.image_size, fps=dets.fps).replace(**changes)
        if grid is None:
            objs = mk.track_objects(dets, params, objects=OBJECTS, confirm=confirm)
            setting = None
        else:
            a, m, z = grid
            res = mk.track_objects_adaptive(
                dets, params, objects=OBJECTS, confirm=confirm, accel=a, meas=m, size=z
            )
            objs, setting = res.objects, res.setting
        rows = mk.io.mot_rows(objs)
        coasting = mk.io.mot_rows(objs, coasting=True) if coast else None
        refined, _ = refine(rows, fps, max_gap=gap, coasting=coasting)
        out[cname] = {
            "online": eval_mot.score(name, rows)["trackeval"],
            "refined": eval_mot.score(name, refined)["trackeval"],
            "setting": setting,
        }
        if cname in RELINK_OF:
            objs = jax.tree.map(np.asarray, objs)
            for order, suffix in (("cost", ""), ("recent", " recent-first")):
                for d in RELINK_DIST:
                    mapping = link_online(objs, fps, max_gap=gap, max_dist=d, order=order)
                    linked = relabel(objs, mapping)
                    out[f"{cname} relinked {d:g}{suffix}"] = {
                        "online": eval_mot.score(name, mk.io.mot_rows(linked))["trackeval"]
                    }
    return out


def loso(table: dict, seqs: list[str], kind: str = "refined") -> dict:
    """{sequence: (chosen candidate, its held-out HOTA)}: among the candidates with a
    ``kind`` table ("refined"; "online": every candidate's online table and the relinked
    ones), the best mean ``kind`` HOTA over the other sequences; ties go to the earlier."""
    first = next(iter(table.values()))
    cands = [c for c in first if kind in first[c]]
    res = {}
    for s in seqs:
        rest = [r for r in seqs if r != s]

        def mean(c, rest=rest):
            return float(np.mean([table[r][c][kind]["HOTA"] for r in rest]))

        best = max(cands, key=lambda c: (mean(c), -cands.index(c)))
        res[s] = (best, table[s][best][kind]["HOTA"])
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--no-peers", action="store_true", help="leave the peers out")
    ap.add_argument("--out", type=Path, default=RESULTS, help="results folder")
    args = ap.parse_args(argv)
    cands = candidates()
    table, peers = {}, {}
    for name in SEQUENCES:
        t0 = time.perf_counter()
        table[name] = run_ours(name, cands)
        log(f"{name}: {len(cands)} candidates in {time.perf_counter() - t0:.1f} s")
    if not args.no_peers:
        from peerlib import availability

        for peer in eval_mot.peers():
            if peer.name not in PEERS or availability(peer.packages, peer.modules):
                continue
            peers[peer.name] = {}
            for name in SEQUENCES:
                r = eval_mot.run_sequence(peer, name, repeats=1)
                peers[peer.name][name] = r.get("trackeval", {"error": r.get("error")})
            log(f"peer {peer.name} done")
    chosen = loso(table, list(SEQUENCES))
    chosen_online = loso(table, list(SEQUENCES), "online")
    report = {
        "title": "Multi-object defaults under leave-one-sequence-out (benchmarks/eval_mot_loso.py)",
        "command": "python benchmarks/eval_mot_loso.py " + " ".join(argv or sys.argv[1:]),
        "candidates": {
            k: {
                "params": v[0],
                "confirm": v[1],
                "max_gap_s": v[2],
                "coasting": bool(v[3:4] and v[3]),
                "adapt_grid": v[4] if len(v) > 4 else None,
            }
            for k, v in cands.items()
        },  # fmt: skip
        "ours": table,
        "peers": peers,
        "loso": {s: {"chosen": c, "held_out_hota": v} for s, (c, v) in chosen.items()},
        "online_loso": {
            s: {"chosen": c, "held_out_online_hota": v} for s, (c, v) in chosen_online.items()
        },
        "machine": eval_mot.machine(),
        "total_s": time.perf_counter() - T_START,
    }
    from mhekf_jax.io import atomic_write_text

    args.out.mkdir(parents=True, exist_ok=True)
    text = json.dumps(report, indent=1, default=eval_mot._json)
    atomic_write_text(args.out / "eval_mot_loso.json", text)
    atomic_write_text(args.out / "eval_mot_loso.md", markdown(report))
    log(f"wrote {args.out / 'eval_mot_loso.md'} in {report['total_s']:.0f} s")
    return 0


def markdown(rep: dict) -> str:
    seqs = list(SEQUENCES)
    cands = list(rep["candidates"])
    m = rep["machine"]
    relinked = [c for c in rep["ours"][seqs[0]] if c not in rep["candidates"]]
    lines = [
        f"# {rep['title']}",
        "",
        f"Command: `{rep['command'].strip()}`; {m.get('cpu', '?')}, {m.get('cores', '?')} "
        f"cores, JAX {m.get('jax', '?')}, {m.get('date', '')}; {rep['total_s']:.0f} s.",
        "",
        "The protocol is the docstring of `benchmarks/eval_mot_loso.py`: `track_objects` "
        f"(objects {OBJECTS}) on every public detection, then `refine`; TrackEval with MOT15 "
        "rules. Candidates (fixed before the first run): "
        + "; ".join(
            f"**{k}** params {v['params'] or '{}'}, confirm {v['confirm']:g}, "
            f"max_gap {v['max_gap_s']:g} s"
            + (", coasting boxes in gaps" if v.get("coasting") else "")
            + (
                f", adaptive over accel x {v['adapt_grid'][0]}, meas x {v['adapt_grid'][1]}, "
                f"size x {v['adapt_grid'][2]} (second round)"
                if v.get("adapt_grid")
                else ""
            )
            for k, v in rep["candidates"].items()
        )
        + ".",
        "",
        "## HOTA with refine (%), and the leave-one-sequence-out choice",
        "",
        "| candidate | " + " | ".join(seqs) + " | mean |",
        "|---|" + "---:|" * (len(seqs) + 1),
    ]
    for c in cands:
        vals = [100 * rep["ours"][s][c]["refined"]["HOTA"] for s in seqs]
        lines.append(f"| {c} | " + " | ".join(f"{v:.1f}" for v in vals)
                     + f" | {np.mean(vals):.1f} |")  # fmt: skip
    lo = rep["loso"]
    held = [100 * lo[s]["held_out_hota"] for s in seqs]
    cells = [f"**{v:.1f}** ({lo[s]['chosen']})" for s, v in zip(seqs, held, strict=True)]
    lines.append("| **held out** (chosen on the other four) | " + " | ".join(cells)
                 + f" | **{np.mean(held):.1f}** |")  # fmt: skip
    for p, res in rep["peers"].items():
        vals = [100 * res[s].get("HOTA", float("nan")) for s in seqs]
        lines.append(f"| {p} | " + " | ".join(f"{v:.1f}" for v in vals)
                     + f" | {np.mean(vals):.1f} |")  # fmt: skip
    head = ["| candidate | " + " | ".join(seqs) + " |", "|---|" + "---:|" * len(seqs)]
    lines += ["", "## Online HOTA / IDF1 (%), before refine", "", *head]
    for c in cands:
        cells = [
            f"{100 * rep['ours'][s][c]['online']['HOTA']:.1f} / "
            f"{100 * rep['ours'][s][c]['online']['IDF1']:.1f}"
            for s in seqs
        ]
        lines.append(f"| {c} | " + " | ".join(cells) + " |")
    for c in relinked:
        cells = [
            f"{100 * rep['ours'][s][c]['online']['HOTA']:.1f} / "
            f"{100 * rep['ours'][s][c]['online']['IDF1']:.1f}"
            for s in seqs
        ]
        rnd = "fourth" if c.endswith("recent-first") else "third"
        lines.append(f"| {c} ({rnd} round) | " + " | ".join(cells) + " |")
    if rep.get("online_loso"):
        lo = rep["online_loso"]
        cells = [f"**{100 * lo[s]['held_out_online_hota']:.1f}** ({lo[s]['chosen']})"
                 for s in seqs]  # fmt: skip
        mean = np.mean([100 * lo[s]["held_out_online_hota"] for s in seqs])
        lines.append("| **held out, online HOTA** (chosen on the other four) | "
                     + " | ".join(cells) + " |")  # fmt: skip
        lines.append("")
        lines.append(f"Mean held-out online HOTA: **{mean:.1f}**.")
    lines += ["", "## Online HOTA / IDF1 of the peers (%)", "", *head]
    for p, res in rep["peers"].items():
        cells = [f"{100 * res[s].get('HOTA', float('nan')):.1f} / "
                 f"{100 * res[s].get('IDF1', float('nan')):.1f}" for s in seqs]  # fmt: skip
        lines.append(f"| {p} | " + " | ".join(cells) + " |")
    lines += ["", "## IDF1 with refine (%)", "", *head]
    for c in cands:
        cells = [f"{100 * rep['ours'][s][c]['refined']['IDF1']:.1f}" for s in seqs]
        lines.append(f"| {c} | " + " | ".join(cells) + " |")
    for p, res in rep["peers"].items():
        cells = [f"{100 * res[s].get('IDF1', float('nan')):.1f}" for s in seqs]
        lines.append(f"| {p} | " + " | ".join(cells) + " |")
    adaptive = [c for c in cands if rep["candidates"][c].get("adapt_grid")]
    if adaptive:
        lines += ["", "## The setting each adaptive candidate chose (accel / meas / size)", "",
                  *head]  # fmt: skip
        for c in adaptive:
            cells = []
            for s in seqs:
                st = rep["ours"][s][c].get("setting") or {}
                cells.append(" / ".join(f"{st.get(k, float('nan')):g}"
                                        for k in ("accel", "meas", "size")))  # fmt: skip
            lines.append(f"| {c} | " + " | ".join(cells) + " |")
    lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
