"""How far is the sequence-level choice from what a fixed noise could give? (issue 22)

`mhekf_jax.track_adaptive` runs 18 scalings of the noise and keeps one per target by its
evidence. The per-case best of the 18, by the ground truth ("hindsight"), is far above it on
the real sequences (0.590 against 0.505, `eval_robust.md`). That ceiling picks, for every
target, the scaling that happened to score best against the truth. This script asks the
question a default has to answer. On the fixed split of `benchmarks/robust.py` (22
sequences, 386 cases; capacity 16, context 16, `Params.default` at each sequence's size and
frame rate, the library's default grid), it scores:

- every one of the 18 scalings as a fixed setting for every case;
- the fixed setting chosen leave-one-sequence-out (each group one vote,
  `calibrate_loso.objective`), scored on the held-out sequence;
- the best fixed setting of each group, chosen on that group's own ground truth (a ceiling
  for any fixed default: it is chosen on the sequences it is scored on), and of each sequence
  on its own ground truth (a ceiling for any rule that keeps one setting per sequence);
- the library's rules (`mhekf_jax.analysis.adapt.EVIDENCES`, "blend" the default), and the
  per-case hindsight (a ceiling, not a tracker).

Nothing here changes a default.

    python benchmarks/eval_adapt_ceiling.py      # about 2 minutes on 2 cores
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import calibrate_loso  # noqa: E402
import harness as hz  # noqa: E402
import numpy as np  # noqa: E402
import robust  # noqa: E402
from eval_detector_bias import GROUPS, group_means, objective  # noqa: E402

from mhekf_jax.analysis.adapt import EVIDENCES  # noqa: E402


def main() -> int:
    args, command, start = hz.cli(__doc__.splitlines()[0])
    seqs = robust.sequences(quick=args.quick)
    names = list(seqs)
    base = robust.library_defaults
    loads = [hz.load_avg()]
    res = robust.run_adaptive(seqs, base, {"capacity": 16, "context": 16}, fixed=True)
    loads.append(hz.load_avg())
    score = {rule: {s: res[rule][s]["mean_iou"] for s in names} for rule in res}
    fixed = [r for r in score if r.startswith("fixed ")]
    table = np.array([[score[r][s] for s in names] for r in fixed])  # [settings, sequences]

    held = {}  # sequence -> (the fixed setting chosen on the other 21, its score there)
    for s in names:
        rest = [r for r in names if r != s]
        if len(calibrate_loso.group_columns(names, rest)) == len(GROUPS):
            best = fixed[int(np.argmax(calibrate_loso.objective(table, names, rest)))]
            held[s] = (best, score[best][s])
    in_group = {}  # group -> the fixed setting best on its own sequences (hindsight)
    for g, cols in calibrate_loso.group_columns(names).items():
        in_group[g] = fixed[int(np.argmax(table[:, cols].mean(1)))]
    ceiling = {s: score[in_group[robust.group_of(s)]][s] for s in names}
    per_seq = {s: max(score[r][s] for r in fixed) for s in names}  # each sequence's own best

    rows = [(f"{r} (the library's rule)" if r == "blend" else r, score[r]) for r in EVIDENCES]
    if held:
        rows.append(
            ("fixed, chosen on the other sequences (held out)", {s: v[1] for s, v in held.items()})
        )
    rows += [
        ("fixed, best of each group on its own truth (a ceiling)", ceiling),
        ("fixed, best of each sequence on its own truth (a ceiling)", per_seq),
        ("hindsight per case (a ceiling)", score["hindsight"]),
    ]
    rows += [(r, score[r]) for r in fixed]
    real = [s for s in names if robust.group_of(s) == "real"]
    lines = [
        hz.header_md(
            "The sequence-level choice against fixed noise settings (issue 22)",
            "Mean IoU per group (each sequence one vote) of the library's evidence rules, of "
            "every fixed scaling of its grid, of the fixed one chosen leave-one-sequence-out, "
            "and of two ceilings chosen on the ground truth.",
            command,
            hz.machine_info(),
            time.perf_counter() - start,
            loads,
        ),
        "| rule or setting | " + " | ".join(GROUPS) + " | objective | " + " | ".join(real) + " |",
        "|---|" + "---:|" * (len(GROUPS) + 1 + len(real)),
    ]
    for label, sc in rows:
        have = [s for s in names if s in sc]
        g = group_means(sc, have)
        lines.append(
            f"| {label} | " + " | ".join(f"{g[k]:.4f}" for k in GROUPS)
            + (f" | {objective(sc, names):.4f} | " if len(have) == len(names) else " | – | ")
            + " | ".join(f"{sc[s]:.3f}" if s in sc else "–" for s in real) + " |"
        )  # fmt: skip
    lines += [
        "",
        "Each group's best fixed setting on its own truth: "
        + "; ".join(f"{g}: {r.removeprefix('fixed ')}" for g, r in in_group.items())
        + ". Settings: accel x meas, s the size's process-noise factor "
        "(`mhekf_jax.analysis.adapt.settings_grid`).",
        "",
        "Chosen on the other sequences (held out): "
        + ", ".join(f"{s} {v[0].removeprefix('fixed ')}" for s, v in held.items())
        + ".",
    ]
    hz.write_results(
        hz.result_name(__file__, args.quick),
        {"command": command, "scores": score, "held_out": held, "group_best_fixed": in_group},
        "\n".join(lines),
        args.out,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
