# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 07 · Motion regimes and the evidence of every object
#
# One process noise cannot fit a walker at 7 fps and a car at 30 fps. The filter therefore
# carries motion *regimes*: every hypothesis is predicted once per regime (multipliers of the
# process-noise standard deviations, `mhekf_jax.DEFAULT_REGIMES`), weighted by a switching
# probability per second (`Params.regime_switch`), and one top-k keeps the best (slot, regime)
# histories. `Track.regime_prob` is the posterior of each regime per frame.
#
# Here, on ETH-Sunnyday (MOT15: a camera carried along a pavement, 14 fps, public Faster
# R-CNN detections), we (1) follow one person and watch the regime posterior rise when the
# person (or the camera) moves faster; (2) sweep the switching rate in one vmapped call and
# compare regime sets; (3) compare settings by their evidence without labels: the target's
# own $\sum_t Z_t$ against the frame's evidence $\sum_t E_t$, which counts the other people
# too. The data come from `$MHEKF_DATA` (default `../../shared/data`).

# %%
import os
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

import mhekf_jax as mk
from mhekf_jax.analysis.sweep import single_target
from mhekf_jax.data.groundtruth import load_groundtruth, mot_track_lengths
from mhekf_jax.io import read_seqinfo

plt.rcParams.update({"figure.dpi": 72, "axes.grid": True, "grid.alpha": 0.3, "font.size": 9})
DATA = Path(os.environ.get("MHEKF_DATA", "../../shared/data"))
SEQ = DATA / "mot15-more" / "ETH-Sunnyday"
SMOKE = os.environ.get("MHEKF_NB_SMOKE") == "1"  # the test suite's quick run

info = read_seqinfo(SEQ / "seqinfo.ini")
dets_all = mk.load_detections(
    SEQ / "det" / "det.txt", image_size=info["image_size"], fps=info["fps"],
    num_frames=info["num_frames"],
)  # fmt: skip
lengths = mot_track_lengths(SEQ / "gt" / "gt.txt")
target_id = max(lengths, key=lengths.get)  # the person annotated longest
gt_all = load_groundtruth(
    SEQ / "gt" / "gt.txt", target_id=target_id, num_frames=dets_all.num_frames
)
case = single_target(dets_all, gt_all)  # the frames the person spans, from its first box
dets, gt = case.dets, case.gt
if SMOKE:
    dets, gt = (
        dets.replace(boxes=dets.boxes[:60], scores=dets.scores[:60], valid=dets.valid[:60]),
        gt[:60],
    )
print(
    f"ETH-Sunnyday, {info['fps']} fps, {info['image_size']}: person {target_id}, "
    f"{dets.num_frames} frames, up to {dets.max_detections} detections a frame"
)
rate = float(mk.Params.default(dets.image_size, fps=dets.fps).regime_switch)
print("default regimes:", [round(m, 3) for m in mk.DEFAULT_REGIMES], f"| switching {rate:.3g} / s")

# %% [markdown]
# ## 1. The regime posterior over a real sequence
#
# The filter with its defaults (`context=16`: the other people compete for the detections),
# and the person's true speed from the ground truth (box heights per second, so that near and
# far people compare) beside the posterior of the fast regime.

# %%
params = mk.Params.default(dets.image_size, fps=dets.fps)
out = mk.track(dets, params, capacity=16, init_box=case.init_box)
score = mk.evaluate(out.map_box, gt, tracking=out.tracking)
print(f"success AUC {float(score['auc']):.3f}, mean IoU {float(score['mean_iou']):.3f}")

prob = np.asarray(out.regime_prob)
t = np.arange(dets.num_frames) / dets.fps
centre = np.asarray(gt[:, :2])
speed = np.linalg.norm(np.diff(centre, axis=0), axis=1) * dets.fps / np.asarray(gt[1:, 3])
fig, ax = plt.subplots(2, 1, figsize=(9, 4.5), sharex=True)
labels = [f"x{m:.2g}" for m in mk.DEFAULT_REGIMES]
ax[0].stackplot(t, prob.T, labels=labels, alpha=0.8)
ax[0].set_ylabel("regime posterior")
ax[0].legend(loc="upper right", ncol=len(labels), fontsize=8)
ax[1].plot(t[1:], speed, color="k", lw=1)
ax[1].set_ylabel("true speed (heights / s)")
ax[1].set_xlabel("time (s)")
plt.tight_layout()
plt.show()

# %% [markdown]
# ## 2. Sweeping the regimes
#
# `regime_switch` is a traced field, so many rates run in one vmapped call; the regime set is
# static (part of the jit cache key), so each set compiles once.

# %%
rates = np.array([0.0, 0.05, 0.2, 1.0, 5.0]) if not SMOKE else np.array([0.0, 1.0])
batch = params.stack(len(rates)).replace(regime_switch=jnp.asarray(rates, jnp.float32))
sets = [(1.0,), (0.5, 1.0, 2.0), mk.DEFAULT_REGIMES, (1.0, 3.0, 9.0)]
rows = []
for regimes in sets:
    t0 = time.perf_counter()
    outs = jax.vmap(
        lambda p, r=regimes: mk.track(
            dets,
            p,
            capacity=16,
            init_box=case.init_box,
            regimes=r,
            outputs=("map_box", "tracking", "log_evidence", "frame_log_evidence"),
        )  # fmt: skip
    )(batch)
    for i, rate in enumerate(rates):
        s = mk.evaluate(outs.map_box[i], gt, tracking=outs.tracking[i])
        rows.append((regimes, rate, float(s["mean_iou"]), float(jnp.sum(outs.log_evidence[i])),
                     float(jnp.sum(outs.frame_log_evidence[i]))))  # fmt: skip
    print(
        f"regimes {tuple(round(m, 2) for m in regimes)}: {len(rates)} rates in "
        f"{time.perf_counter() - t0:.1f} s (compile included)"
    )
print(f"\n{'regimes':>18} {'rate/s':>7} {'mean IoU':>9} {'Σ Z_t':>10} {'Σ E_t':>10}")
for regimes, rate, iou, z, e in rows:
    print(
        f"{str(tuple(round(m, 2) for m in regimes)):>18} {rate:7.2f} {iou:9.3f} {z:10.1f} {e:10.1f}"
    )

# %% [markdown]
# ## 3. Choosing without labels: the target's evidence or the frame's
#
# Which row would a user pick who has no ground truth? The target's own evidence $\sum Z_t$
# can reward a filter agile enough to jump to whichever detection fits best, another person
# included; the frame's evidence $\sum E_t$ also charges every other object's fit, but a
# setting scales every object's noise, so on a crowded frame the crowd's fit dominates it.
# Below, the row each score picks and its mean IoU, beside the best row in hindsight (on one
# person the three often agree; `benchmarks/eval_robust.py` compares the rules over 22
# sequences).

# %%
best = max(rows, key=lambda r: r[2])
by_z = max(rows, key=lambda r: r[3])
by_e = max(rows, key=lambda r: r[4])
for name, r in (("hindsight (labels)", best), ("by Σ Z_t", by_z), ("by Σ E_t", by_e)):
    print(
        f"{name:>20}: regimes {tuple(round(m, 2) for m in r[0])}, rate {r[1]:g}: mean IoU {r[2]:.3f}"
    )

# %% [markdown]
# `mhekf_jax.track_adaptive` (what `mhekf track` runs for one target) makes that choice for
# you over a grid of scalings of the process noise, of the size's process noise on top of it
# and of the measurement noise: by default by the blend $\sum Z_t + \frac12 \sum E_t$ (the
# target's fit decides, and a setting that buys it by taking a neighbour's detections pays half
# of what it costs the frame), by $\sum Z_t$ with `evidence="target"`, by $\sum E_t$ with
# `evidence="frame"`. Across the project's 22 sequences, leave-one-sequence-out
# cross-validation chose the blend for every sequence, as it chose the regimes above
# (`benchmarks/eval_robust.py`, numbers in `benchmarks/results/eval_robust.md`).

# %%
for evidence in ("blend", "target", "frame"):
    res = mk.track_adaptive(dets, params, capacity=16, init_box=case.init_box, evidence=evidence)
    s = mk.evaluate(res.track.map_box, gt, tracking=res.track.tracking)
    print(
        f"by the {evidence} evidence: chose {res.setting} "
        f"(posterior {res.weights[res.index]:.2f}), mean IoU {float(s['mean_iou']):.3f}"
    )
