"""The cost of the motion models: `log_size` in the blocks layout against its dense layout and cv.

One process, side by side, alternating repetitions (the machine is shared and noisy): the
default filter (`mhekf_jax.track`, capacity 16, context 16, the default regimes,
`Params.default`) on a synthetic 'zoom' sequence of T frames with M detection slots, with
``model=`` `constant_velocity()` (blocks), `log_size()` (blocks, the default layout since
issue 22) and ``log_size(separable=False)`` (full 8x8 matrices, the layout before). Reports
the median of the repetitions and the ratios to cv; compile times are the first call's wall
time minus the median run time, each model its own jit cache entry.

Writes ``benchmarks/results/bench_models.md`` and ``.json``.

Run from the repository root::

    python benchmarks/bench_models.py            # about two minutes on 2 cores
    python benchmarks/bench_models.py --quick
"""

from __future__ import annotations

import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
for _p in (str(HERE.parent), str(HERE)):
    if _p not in sys.path:
        sys.path.insert(0, _p)

import harness as hz  # noqa: E402

from mhekf_jax.core import models  # noqa: E402

MODELS = {
    "cv": models.constant_velocity(),
    "log_size": models.log_size(),
    "log_size dense": models.log_size(separable=False),
}


def main() -> int:
    args, command, _ = hz.cli(__doc__.splitlines()[0])
    frames, reps = (60, 3) if args.quick else (200, 7)
    variants = {k: {"model": mod} for k, mod in MODELS.items()}
    rows = hz.track_variants("zoom", variants, frames=frames, reps=reps)
    for r in rows:
        r["ratio_to_cv"] = {k: v / r["us_per_frame"]["cv"] for k, v in r["us_per_frame"].items()}
    machine = hz.machine_info()
    lines = [
        "# The cost of the motion models (benchmarks/bench_models.py)",
        "",
        f"{hz.run_line(command, machine)} Capacity 16, context 16, the default regimes, "
        f"`Params.default`, the 'zoom' world, T = {frames}, median of {reps} alternating "
        "repetitions.",
        "",
        "| M | model | µs/frame | ratio to cv | compile (s) |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        for k in MODELS:
            lines.append(
                f"| {r['M']} | {k} | {r['us_per_frame'][k]:.1f} | {r['ratio_to_cv'][k]:.2f} | "
                f"{r['compile_s'][k]:.2f} |"
            )
    payload = dict(command=command, machine=machine, rows=rows)
    hz.write_results(hz.result_name(__file__, args.quick), payload, "\n".join(lines), args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
