"""The cost of the motion regimes (issue 22): time per frame and compile time, R = 3 against R = 1.

One process, side by side, alternating repetitions (the machine is shared and noisy): the
default filter (`mhekf_jax.track`, capacity 16, context 16, `Params.default`) on a synthetic
sequence of T frames with M detection slots, with ``regimes=(1.0,)`` and with the default
regimes. Reports the median of the repetitions and the ratio; compile times are the first
call's wall time minus the median run time, each in a fresh jit cache (one per setting).

Writes ``benchmarks/results/bench_regimes.md`` and ``.json``.

Run from the repository root::

    python benchmarks/bench_regimes.py            # about a minute on 2 cores
    python benchmarks/bench_regimes.py --quick
"""

from __future__ import annotations

import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
for _p in (str(HERE.parent), str(HERE)):
    if _p not in sys.path:
        sys.path.insert(0, _p)

import harness as hz  # noqa: E402

import mhekf_jax as mk  # noqa: E402


def main() -> int:
    args, command, _ = hz.cli(__doc__.splitlines()[0])
    frames, reps = (100, 3) if args.quick else (400, 9)
    variants = {
        "R=1": {"regimes": (1.0,)},
        f"R={len(mk.DEFAULT_REGIMES)}": {"regimes": mk.DEFAULT_REGIMES},
    }
    rows = hz.track_variants("clutter", variants, frames=frames, reps=reps)
    for r in rows:
        (a, b), (c, d) = r["us_per_frame"].values(), r["compile_s"].values()
        r.update(ratio_per_frame=b / a, ratio_compile=d / c)
    machine = hz.machine_info()
    lines = [
        "# The cost of the motion regimes (benchmarks/bench_regimes.py)",
        "",
        f"{hz.run_line(command, machine)} Default regimes {list(mk.DEFAULT_REGIMES)}; "
        "capacity 16, context 16, `Params.default`, the 'clutter' world, median of "
        f"{reps} alternating repetitions.",
        "",
        "| M | µs/frame R=1 | µs/frame R=3 | ratio | compile R=1 (s) | compile R=3 (s) | ratio |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        a, b = list(r["us_per_frame"].values()), list(r["compile_s"].values())
        lines.append(
            f"| {r['M']} | {a[0]:.1f} | {a[1]:.1f} | {r['ratio_per_frame']:.2f} | "
            f"{b[0]:.2f} | {b[1]:.2f} | {r['ratio_compile']:.2f} |"
        )
    payload = dict(command=command, machine=machine, regimes=list(mk.DEFAULT_REGIMES), rows=rows)
    hz.write_results(hz.result_name(__file__, args.quick), payload, "\n".join(lines), args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
