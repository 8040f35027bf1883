"""Appearance in every object's association (issue 23 item 1): identities on TUD, with peers.

Protocol
--------
Sequences: TUD-Campus and TUD-Stadtmitte (``shared/data/mot15-tud``), the only shared
multi-object sequences with a video. Input: every row of ``det/det.txt`` (the public Faster
R-CNN detections), as in `benchmarks/eval_mot.py`; embeddings: 8x8x8 HSV colour histograms of
every detection's crop in ``video.mp4`` (video frame t is MOT frame t + 1), the default of
`mhekf_jax.appearance.color_histograms`, computed once per sequence.

Ours: `mhekf_jax.track_objects(dets, params, objects=32)` with ``Params.default(image_size,
fps)`` and the appearance settings of the grid below, then `refine` (offline, as ``mhekf track
--all`` does by default); the "online" rows skip `refine`. Scored by TrackEval (MOT15 rules,
`mhekf_jax.eval.mot.evaluate_mot`): HOTA, IDF1, IDSW.

Grid (fixed before the run): ``appearance_weight`` in {0, 2, 5, 10, 20, 40} x ``template_rate``
in {0.05, 0.2}, each with `refine`'s colour rule off (motion only) or on (``appearance`` =
`mhekf_jax.analysis.objects.tracklet_appearance` of the run) with ``min_cos`` in {0.6, 0.7,
0.8} x ``appearance_max_dist`` in {0.5, 1, 2} box heights (`LINKS`). The colour rule was
added in a second round (issue 23), after an exploration of it on both sequences, so its
held-out numbers are leave-one-out among candidates chosen with both in view. Choice rule
(fixed before the run): the setting with the largest mean of (HOTA + IDF1) / 2 with refine
over the training sequences; ties to the smaller weight, then the smaller rate, then the
earlier entry of `LINKS` (motion only first). Leave-one-sequence-out: for each sequence, the
setting chosen on the other one is scored on it ("held out"); "chosen on both" is the setting
the rule picks on both sequences (what the library's defaults for detections with embeddings
are set to: `mhekf_jax.analysis.objects.APPEARANCE`, ``DEFAULT_MIN_COS`` and
``DEFAULT_APPEARANCE_MAX_DIST``).

Also in the same run, outside the grid and its choice: what ``mhekf track --all --video``
writes, `mhekf_jax.track_objects_adaptive(dets, objects=32)` with the library's defaults for
embeddings (the noise scaling of the largest frame evidence among the 18 of
`mhekf_jax.analysis.adapt.settings_grid`) and `refine` with the default colour rule (added
with issue 22's choice for every instance); online, what ``--online`` writes: the ids
re-identified causally by `mhekf_jax.analysis.objects.link_online` with the same colour rule
(its defaults, ``min_cos`` 0.7 and 1 box height, are `refine`'s, chosen above: no new choice),
beside the filter's own ids and a motion-only re-identification (added in a third round, after
both were seen on both sequences).

Peers in the same run (from `benchmarks/eval_mot.py`, library defaults, no appearance: none
of them takes embeddings through its public API): trackers SORT / ByteTrack / OC-SORT /
BoT-SORT (no CMC), supervision ByteTrack, motpy, norfair; BoT-SORT also through our `refine`.
A peer whose package is missing is skipped.

Cost, in the same run: `track_objects` at K = 32 objects on the synthetic frames of
`benchmarks.harness.make_detections` (T = 300, M = 32), without embeddings and with D = 512
embeddings (the histogram size) and a nonzero weight: median µs per frame of repeated calls
after a compiling one.

Run from the repository root (peers need `requirements-peers.txt`)::

    /tmp/peers-venv/bin/python benchmarks/eval_identity.py      # ~4 min on 2 cores
    python benchmarks/eval_identity.py --no-peers --out /tmp/x  # ours only

Writes ``benchmarks/results/eval_identity.md`` and ``.json`` (atomically; ``--out DIR``
elsewhere).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import sys
import time
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import eval_mot  # noqa: E402
import protocol  # noqa: E402

import mhekf_jax as mk  # noqa: E402
from mhekf_jax.analysis import appearance  # noqa: E402
from mhekf_jax.analysis.objects import (  # noqa: E402
    link_online,
    refine,
    relabel,
    tracklet_appearance,
)
from mhekf_jax.io.atomic import atomic_write_text  # noqa: E402

WEIGHTS = (0.0, 2.0, 5.0, 10.0, 20.0, 40.0)
RATES = (0.05, 0.2)
LINKS = (None, *((c, d) for c in (0.6, 0.7, 0.8) for d in (0.5, 1.0, 2.0)))
"""`refine`'s colour rule: None = motion only, else (``min_cos``, ``appearance_max_dist``)."""
OBJECTS = 32
RESULTS = Path(__file__).resolve().parent / "results"


def with_video_histograms(name: str):
    """The sequence's detections carrying colour histograms from its video."""
    dets = protocol.detections(name)
    video = mk.video.open_video(protocol.SEQUENCES[name] / "video.mp4")
    if video.num_frames != dets.num_frames:
        raise SystemExit(f"{name}: video has {video.num_frames} frames, dets {dets.num_frames}")
    frames = (np.ascontiguousarray(rgb[..., ::-1]) for rgb in video)  # RGB -> BGR
    return appearance.attach_color_histograms(dets, frames)


METRICS = ("HOTA", "IDF1", "IDSW", "MOTA", "AssA", "DetA")


def scores(name: str, rows) -> dict:
    return picked(eval_mot.score(name, rows))


def picked(scored: dict) -> dict:
    """The reported TrackEval metrics of `eval_mot.score`'s (or `run_sequence`'s) result."""
    return {k: scored["trackeval"][k] for k in METRICS}


def run_ours(name: str, dets, fps: float) -> dict:
    base = mk.Params.default(dets.image_size, fps=fps)
    out = {}
    for w in WEIGHTS:
        for rho in RATES:
            if w == 0.0 and rho != RATES[0]:
                continue  # the rate does nothing without a weight
            p = base.replace(appearance_weight=w, template_rate=rho)
            objs = mk.track_objects(dets, p, objects=OBJECTS)
            rows = mk.io.mot_rows(objs)
            online = scores(name, rows)
            app = tracklet_appearance(objs, dets)
            for li, link in enumerate(LINKS):
                kw = (
                    {}
                    if link is None
                    else dict(appearance=app, min_cos=link[0], appearance_max_dist=link[1])
                )
                refined, _ = refine(rows, fps, **kw)
                out[(w, rho, li)] = {"online": online, "refine": scores(name, refined)}
    return out


def run_adaptive(name: str, dets, fps: float) -> dict:
    """``mhekf track --all --video``'s tables: `track_objects_adaptive` at the defaults for
    embeddings, online (the filter's own ids, ``--no-link``; re-identified causally by
    `link_online` with motion only; and with its colour rule as well, what ``--online``
    writes) and through `refine` with the default colour rule."""
    res = mk.track_objects_adaptive(dets, objects=OBJECTS)
    objs = jax.tree.map(np.asarray, res.objects)
    rows = mk.io.mot_rows(objs)
    app = tracklet_appearance(objs, dets)
    refined, _ = refine(rows, fps, appearance=app)
    motion = mk.io.mot_rows(relabel(objs, link_online(objs, fps)))
    colour = mk.io.mot_rows(relabel(objs, link_online(objs, fps, dets=dets)))
    return {
        "setting": res.setting,
        "online_raw": scores(name, rows),
        "online_motion": scores(name, motion),
        "online": scores(name, colour),
        "refine": scores(name, refined),
    }


def link_label(li: int) -> str:
    link = LINKS[li]
    return "motion only" if link is None else f"colour: cos >= {link[0]:g}, cost < {link[1]:g}"


def objective(res: dict) -> float:
    r = res["refine"]
    return (r["HOTA"] + r["IDF1"]) / 2


def choose(per_seq: dict, train: list[str]):
    keys = sorted(per_seq[train[0]])  # weight ascending, then rate ascending
    best = max(keys, key=lambda k: np.mean([objective(per_seq[s][k]) for s in train]))
    # max keeps the first of equal values: the smaller weight, rate, then link index
    return best


def cost_point(repeats: int = 5) -> dict:
    import jax
    from harness import make_detections

    dets, _ = make_detections(300, 32, seed=0)
    rng = np.random.default_rng(0)
    emb = rng.random((*dets.boxes.shape[:2], 512))
    dets_e = dets.with_embeddings(emb)
    p0 = mk.Params.default(dets.image_size, fps=30.0)
    out = {}
    for label, d, p in (
        ("no embeddings", dets, p0),
        ("embeddings D=512, weight 10", dets_e, p0.replace(appearance_weight=10.0)),
    ):
        jax.block_until_ready(mk.track_objects(d, p, objects=OBJECTS))
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            jax.block_until_ready(mk.track_objects(d, p, objects=OBJECTS))
            times.append(time.perf_counter() - t0)
        out[label] = 1e6 * float(np.median(times)) / dets.num_frames
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--no-peers", action="store_true")
    ap.add_argument("--out", type=Path, default=RESULTS)
    args = ap.parse_args(argv)
    started = datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
    t_start = time.perf_counter()
    seqs = list(protocol.TUD)
    per_seq, peer_res, adaptive = {}, {}, {}
    for name in seqs:
        fps = float(protocol.seqinfo(name)["fps"])
        dets = with_video_histograms(name)
        per_seq[name] = run_ours(name, dets, fps)
        adaptive[name] = run_adaptive(name, dets, fps)
        eval_mot.log(f"{name}: {len(per_seq[name])} settings")
        if not args.no_peers:
            for peer in eval_mot.peers():
                if eval_mot.is_ours(peer.name):
                    continue
                r = eval_mot.run_sequence(peer, name, repeats=1)
                if "error" not in r:
                    peer_res.setdefault(name, {})[peer.name] = picked(r)
    chosen_all = choose(per_seq, seqs)
    loso = {}
    for name in seqs:
        train = [s for s in seqs if s != name]
        k = choose(per_seq, train)
        loso[name] = {"setting": k, **per_seq[name][k]}
    rep = {
        "command": "benchmarks/eval_identity.py" + (" --no-peers" if args.no_peers else ""),
        "started": started,
        "wall_s": time.perf_counter() - t_start,
        "machine": eval_mot.machine(),
        "links": [None if link is None else list(link) for link in LINKS],
        "grid": {
            f"{w:g}/{r:g}/{li}": {s: per_seq[s][(w, r, li)] for s in seqs}
            for (w, r, li) in per_seq[seqs[0]]
        },
        "chosen_on_both": list(chosen_all),
        "loso": {s: {**v, "setting": list(v["setting"])} for s, v in loso.items()},
        "peers": peer_res,
        "adaptive": adaptive,
        "cost_us_per_frame": cost_point(),
    }
    args.out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out / "eval_identity.json", json.dumps(rep, indent=1, default=str))
    atomic_write_text(args.out / "eval_identity.md", markdown(rep, per_seq, seqs))
    print((args.out / "eval_identity.md").read_text())
    return 0


def _pct(r: dict, k: str) -> str:
    return f"{100 * r[k]:.1f}"


def _row(label: str, r: dict) -> str:
    cells = [_pct(r, "HOTA"), _pct(r, "IDF1"), _pct(r, "AssA"), str(int(r["IDSW"]))]
    return f"| {label} | " + " | ".join([*cells, _pct(r, "MOTA")]) + " |"


def markdown(rep: dict, per_seq: dict, seqs: list[str]) -> str:
    m = rep["machine"]
    cw, cr, cl = rep["chosen_on_both"]
    lines = [
        "# Appearance in every object's association: identities on TUD (issue 23)",
        "",
        f"Command: `{rep['command']}` (repository root), started {rep['started']}; "
        f"wall {rep['wall_s']:.0f} s. Machine: {m.get('lscpu', {}).get('Model name', '?')}, "
        f"{m.get('lscpu', {}).get('CPU(s)', '?')} CPUs, load at the end {os.getloadavg()}.",
        "",
        "Protocol and the choice rule: the docstring of `benchmarks/eval_identity.py` (fixed "
        "before the run; `refine`'s colour rule was added in a second round, after it had been "
        "explored on both sequences). HOTA, IDF1, AssA, MOTA in %, TrackEval MOT15 rules; ours "
        "= `track_objects(objects=32)` with `Params.default`, appearance from 8x8x8 HSV colour "
        "histograms of the sequence's video; `refine` = the offline step of `mhekf track --all` "
        "(with `--video`, its colour rule: `tracklet_appearance` of the run).",
        "",
        f"Chosen on both sequences (the library defaults with embeddings): appearance_weight "
        f"{cw:g}, template_rate {cr:g}, refine {link_label(cl)}.",
        "",
    ]
    for s in seqs:
        lo = rep["loso"][s]
        w, r, li = lo["setting"]
        held = f"w {w:g}, rate {r:g}"
        lines += [
            f"## {s}",
            "",
            "| tracker | HOTA | IDF1 | AssA | IDSW | MOTA |",
            "|---|---:|---:|---:|---:|---:|",
            _row(
                "ours, no appearance (weight 0), online", per_seq[s][(0.0, RATES[0], 0)]["online"]
            ),
            _row(
                "ours, no appearance (weight 0) + refine (motion only)",
                per_seq[s][(0.0, RATES[0], 0)]["refine"],
            ),
            _row(
                f"ours, held-out weight ({held}) + refine (motion only)",
                per_seq[s][(w, r, 0)]["refine"],
            ),
            _row(f"**ours, held out ({held}), online**", lo["online"]),
            _row(f"**ours, held out ({held}) + refine ({link_label(li)})**", lo["refine"]),
        ]
        ad = rep.get("adaptive", {}).get(s)
        if ad:
            st = ad["setting"]
            what = f"x{st['accel']:g} / x{st['meas']:g} / x{st['size']:g}"
            lines += [
                _row(f"`mhekf track --all --video --online --no-link` (adaptive: {what})",
                     ad["online_raw"]),
                _row("the same, ids re-identified by motion only (`link_online`)",
                     ad["online_motion"]),
                _row(f"`mhekf track --all --video --online` (adaptive: {what}; ids "
                     "re-identified by colour and motion)", ad["online"]),
                _row(f"`mhekf track --all --video` (adaptive: {what}, refine colour rule)",
                     ad["refine"]),
            ]  # fmt: skip
        for name, pr in rep["peers"].get(s, {}).items():
            lines.append(_row(name, pr))
        lines.append("")

    def cell(x):
        return f"{_pct(x, 'HOTA')} / {_pct(x, 'IDF1')} / {int(x['IDSW'])}"

    lines += [
        "## The grid, refine motion only (HOTA / IDF1 / IDSW)",
        "",
        "| weight | rate | " + " | ".join(seqs) + " |",
        "|---|---|" + "---|" * len(seqs),
    ]
    for w, r, li in per_seq[seqs[0]]:
        if li == 0:
            cells = [cell(per_seq[s][(w, r, 0)]["refine"]) for s in seqs]
            lines.append(f"| {w:g} | {r:g} | " + " | ".join(cells) + " |")
    lines += [
        "",
        f"## refine's colour rule (HOTA / IDF1 / IDSW), at weight 0 and at the chosen weight "
        f"{cw:g} (rate {cr:g})",
        "",
        "| refine | " + " | ".join(f"{s}, w {wt:g}" for wt in (0.0, cw) for s in seqs) + " |",
        "|---|" + "---|" * (2 * len(seqs)),
    ]
    for li in range(len(LINKS)):
        cells = [
            cell(per_seq[s][(wt, RATES[0] if wt == 0 else cr, li)]["refine"])
            for wt in (0.0, cw)
            for s in seqs
        ]
        lines.append(f"| {link_label(li)} | " + " | ".join(cells) + " |")
    lines += ["", "Every cell of the grid is in the JSON (`grid`, keyed weight/rate/link index)."]
    c = rep["cost_us_per_frame"]
    lines += [
        "",
        "## Cost (same run)",
        "",
        "`track_objects`, K = 32, T = 300, M = 32 synthetic frames, median µs per frame:",
        "",
        *[f"- {k}: {v:.0f} µs" for k, v in c.items()],
        f"- ratio with / without embeddings: {list(c.values())[1] / list(c.values())[0]:.2f}x",
        "",
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
