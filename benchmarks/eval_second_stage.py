"""The second stage (issue 23): what does `Params.low_score_threshold` do to every instance?

`mhekf_jax.track_objects(dets, params, objects=32)` online on the five MOT15 sequences'
public detections (`benchmarks/protocol.py`; scores in [0.5, 1], so the second stage needs a
starting threshold above 0.5 to have a band), scored with TrackEval (`eval_mot.score`).
Settings: the defaults (τ = 0.3: every detection starts objects), τ = 0.7 alone (the weak half
is dropped), and τ = 0.7 with τ_ℓ = 0.5 (the weak half updates what exists and starts
nothing, ByteTrack's rule). Exploratory: nothing here is chosen as a default, and every
sequence is reported (no split, no tuning).

    python benchmarks/eval_second_stage.py        # about 3 minutes on 2 cores
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import eval_mot  # noqa: E402
import harness as hz  # noqa: E402
import numpy as np  # noqa: E402
import protocol  # noqa: E402

import mhekf_jax as mk  # noqa: E402

SETTINGS = {
    "defaults (τ 0.3)": {},
    "τ 0.7": {"score_threshold": 0.7},
    "τ 0.7, τ_ℓ 0.5": {"score_threshold": 0.7, "low_score_threshold": 0.5},
}
METRICS = ("HOTA", "IDF1", "MOTA", "IDSW")


def main() -> int:
    args, command, start = hz.cli(__doc__.splitlines()[0])
    seqs = list(eval_mot.SEQ_ORDER)
    res = {}
    for s in seqs:
        dets = protocol.detections(s)
        info = protocol.seqinfo(s)
        base = mk.Params.default(dets.image_size, fps=float(info["fps"]))
        for name, over in SETTINGS.items():
            objs = mk.track_objects(dets, base.replace(**over), objects=eval_mot.OBJECTS)
            te = eval_mot.score(s, mk.io.mot_rows(objs))["trackeval"]
            res[(s, name)] = {m: float(te[m]) for m in METRICS}
            hz.log(f"{s} {name}: {res[(s, name)]}")
    lines = [
        hz.header_md(
            "The second stage on MOT15 public detections (exploratory)",
            "What does a low-score band that updates but never starts do to every instance?",
            command,
            hz.machine_info(),
            time.perf_counter() - start,
            [hz.load_avg()],
        ),  # fmt: skip
        "`track_objects(dets, Params.default(size, fps).replace(...), objects=32)`, online, "
        "TrackEval (MOT15 rules). HOTA / IDF1 / MOTA / IDSW.",
        "",
        "| sequence | " + " | ".join(SETTINGS) + " |",
        "|---|" + "---|" * len(SETTINGS),
    ]
    for s in seqs:
        cells = []
        for name in SETTINGS:
            r = res[(s, name)]
            cells.append(f"{r['HOTA']:.3f} / {r['IDF1']:.3f} / {r['MOTA']:.3f} / {r['IDSW']:.0f}")
        lines.append(f"| {s} | " + " | ".join(cells) + " |")
    means = []
    for name in SETTINGS:
        h = np.mean([res[(s, name)]["HOTA"] for s in seqs])
        i = np.mean([res[(s, name)]["IDF1"] for s in seqs])
        means.append(f"{h:.3f} / {i:.3f}")
    lines.append("| mean of 5 (HOTA / IDF1) | " + " | ".join(means) + " |")
    payload = {"command": command, "rows": [dict(sequence=s, setting=n, **r)
                                            for (s, n), r in res.items()]}  # fmt: skip
    hz.write_results(hz.result_name(__file__, args.quick), payload, "\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
