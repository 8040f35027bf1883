"""The sim-real group under a simulated detector whose error persists or is larger (issue 22,
by hand; `benchmarks/results/sim_detector_noise.md`).

For each variant of the detector's error (white at today's size; AR(1) along the frames with
τ = 0.1 s at today's size; the same at twice the size), `synthetic._noisy_boxes` is wrapped
for this process: it draws its unit normals as that AR(1) (ρ = exp(−1 / (fps · τ)), the same
marginal variance) and takes ``pos_noise`` and ``size_noise`` multiplied by the scale;
the nine sim-real sequences of `robust.py` are drawn again and scored with
`robust.run_candidate` (capacity 16, context 16) at four noise settings of `Params.default`.
Prints one line per (variant, setting): the mean IoU over the nine and per sequence.

    python benchmarks/sim_detector_noise.py      # about 3 minutes on 2 cores
"""

from __future__ import annotations

import dataclasses
import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402
import robust  # noqa: E402

import mhekf_jax as mk  # noqa: E402
from mhekf_jax.data import synthetic  # noqa: E402

VARIANTS = {
    "white, today's size": (0.0, 1.0),
    "persistent": (0.1, 1.0),
    "persistent, x2": (0.1, 2.0),
}
SETTINGS = {
    "default": {},
    "agile (16, 8, .07, .1)": dict(
        accel_rel_pos=16.0, accel_rel_size=8.0, meas_rel_pos=0.07, meas_rel_size=0.1
    ),
    "slow (2, .5, .05, .15)": dict(accel_rel_pos=2.0),
    "meas x2 (8, .5, .1, .3)": dict(meas_rel_pos=0.1, meas_rel_size=0.3),
}


class _ARNormals:
    """The one draw `synthetic._noisy_boxes` takes from its generator, made AR(1) along
    axis 0 with coefficient ``rho`` (the same marginal variance; 0: white)."""

    def __init__(self, rng, rho: float):
        self.rng, self.rho = rng, rho

    def standard_normal(self, shape):
        eps = self.rng.standard_normal(shape)
        for t in range(1, eps.shape[0]):
            eps[t] = self.rho * eps[t - 1] + math.sqrt(1 - self.rho * self.rho) * eps[t]
        return eps


def noisy_boxes(tau: float, scale: float, original=synthetic._noisy_boxes):
    """`synthetic._noisy_boxes` itself, on AR(1) normals of time constant ``tau`` (0: white)
    along the frames (axis 0), with its ``pos_noise`` and ``size_noise`` times ``scale``."""

    def noisy(rng, boxes, cfg):
        rho = math.exp(-1.0 / cfg.fps / tau) if tau > 0 else 0.0
        scaled = dataclasses.replace(
            cfg, pos_noise=scale * cfg.pos_noise, size_noise=scale * cfg.size_noise
        )
        return original(_ARNormals(rng, rho) if tau > 0 else rng, boxes, scaled)

    return noisy


def main() -> int:
    original = synthetic._noisy_boxes
    try:
        for variant, (tau, scale) in VARIANTS.items():
            synthetic._noisy_boxes = noisy_boxes(tau, scale)
            cases = {s: robust._sim_real(s, False) for s in robust.SIM_REAL}
            for name, changes in SETTINGS.items():

                def params(size, fps, changes=changes):
                    return mk.Params.default(size, fps=fps).replace(**changes)

                res = robust.run_candidate(cases, params, {"capacity": 16, "context": 16})
                seqs = [s for s in res if not s.startswith("_")]
                per = " ".join(f"{s} {res[s]['mean_iou']:.3f}" for s in seqs)
                mean = np.mean([res[s]["mean_iou"] for s in seqs])
                print(f"{variant} | {name} | {mean:.4f} | {per}", flush=True)
    finally:
        synthetic._noisy_boxes = original
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
