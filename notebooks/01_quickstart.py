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
# # 01 · Quickstart: one synthetic scene, one track
#
# An open-vocabulary detector answers a text query with a handful of candidate boxes per
# frame: the target (noisy, sometimes missing), look-alikes, and clutter. The MHEKF keeps a
# fixed-size set of Kalman hypotheses, branches each one on every detection, weights the
# children by confidence × likelihood and keeps the best. Its output is one box per frame.
#
# This notebook runs it once on a seeded synthetic world — the one `mhekf demo` renders: a
# target, two look-alikes, an occluder and about four clutter boxes per frame — and looks at
# what comes out: the MAP box against the raw detections, the mixture box, and the
# hypotheses themselves. The world is `DEMO_SEED` (11), a typical one rather than a
# hand-picked one: the filter's success AUC in it is near the median of seeds 0–49
# (`benchmarks/results/demo_seeds.md`).

# %%
import time

import cv2
import jax
import matplotlib.pyplot as plt
import numpy as np
from IPython.display import Image, display

import mhekf_jax as mk
from mhekf_jax.eval import metrics
from mhekf_jax.viz.demo import DEMO_SCENARIO, DEMO_SEED, SceneRenderer
from mhekf_jax.viz.render import render_frame, top_detection_boxes

plt.rcParams.update({"figure.dpi": 72, "axes.grid": True, "grid.alpha": 0.3, "font.size": 9})

# %% [markdown]
# ## The world and its detections
#
# `make_scenario` returns `Detections` (padded arrays: boxes `[T, M, 4]` as cx, cy, w, h,
# scores `[T, M]`, a validity mask) and the true box of the target in every frame. With
# `return_world=True` it also returns everything the simulator knows: who produced each
# detection, when the target is occluded, where the look-alikes are.

# %%
dets, gt, world = mk.synthetic.make_scenario(DEMO_SCENARIO, DEMO_SEED, return_world=True)
T = dets.num_frames
occluded = np.flatnonzero(world.occluded)
print(dets)
print(f"{T} frames, {dets.valid.sum(1).mean():.1f} detections per frame, target detected in "
      f"{world.target_visible.mean():.0%} of frames, occluded in frames "
      f"{occluded.min()}–{occluded.max()}")

# %% [markdown]
# ## Track
#
# `track` is one jitted `lax.scan` over the frames. As in single-object benchmarks, the
# target's first box is given (`init_box`); after that the filter sees detections only.
# The first call compiles; a second call with data of the same shape reuses the compiled
# program.

# %%
params = mk.Params.default(dets.image_size)
t0 = time.perf_counter()
out = jax.block_until_ready(mk.track(dets, params, capacity=32, init_box=gt[0]))
t1 = time.perf_counter()
out = jax.block_until_ready(mk.track(dets, params, capacity=32, init_box=gt[0]))
t2 = time.perf_counter()
print(f"first call (compile + run) {t1 - t0:.2f} s; second call {1e3 * (t2 - t1):.1f} ms "
      f"for {T} frames x 32 hypothesis slots")

# %% [markdown]
# ## Raw detections vs the MAP box vs the mixture
#
# Each dot is a detection, darker for a higher score. Trusting the detector frame by frame
# (orange: the top-scoring box) jumps between the target, the look-alikes and clutter. The
# MAP box (green) is the best hypothesis; the mixture (purple) averages all hypotheses by
# weight, so it is pulled toward the alternatives while they carry weight. The grey band is
# the occlusion: no detection of the target at all.
#
# The bottom strip says what the MAP hypothesis was updated with in each frame. In this
# world it takes the target's box in every frame where the target is detected, and never a
# look-alike's. The one stretch of trouble is the occlusion (frames 80–91): the MAP takes
# two clutter boxes there (frames 83 and 86) and, predicting from them, drifts off the
# hidden target (IoU down to 0.10 at the end of the occlusion), without losing it
# altogether. Hypotheses that only predicted stay in the set, and when the target reappears
# one of them wins again: from frame 92 the MAP box is back on the target.

# %%
raw = top_detection_boxes(dets)
map_box = np.asarray(out.map_box)
mix_box = np.asarray(out.mixture_box)
tt = np.broadcast_to(np.arange(T)[:, None], dets.valid.shape)
v = dets.valid

fig, axes = plt.subplots(4, 1, figsize=(9, 9), sharex=True, layout="constrained",
                         gridspec_kw={"height_ratios": [1.3, 1.3, 1, 0.7]})
for k, (ax, name) in enumerate(zip(axes[:2], ["centre x (px)", "centre y (px)"], strict=True)):
    ax.axvspan(occluded.min(), occluded.max(), color="0.85", lw=0, label="occlusion")
    ax.scatter(tt[v], dets.boxes[..., k][v], s=6, c=dets.scores[v], cmap="Blues", vmin=-0.3,
               vmax=1, lw=0, label="detections")
    ax.plot(raw[:, k], "x", ms=3.5, color="tab:orange", label="top-score detection")
    ax.plot(gt[:, k], "k--", lw=1, label="ground truth")
    ax.plot(mix_box[:, k], color="tab:purple", lw=1.2, label="mixture")
    ax.plot(map_box[:, k], color="tab:green", lw=2, label="MAP")
    ax.set_ylabel(name)
axes[0].legend(ncol=6, fontsize=7, loc="upper center", bbox_to_anchor=(0.5, 1.25))

ious = {name: np.asarray(metrics.iou(np.nan_to_num(b), gt)) for name, b in
        [("top-score detection", raw), ("mixture", mix_box), ("MAP", map_box)]}
colors = {"top-score detection": "tab:orange", "mixture": "tab:purple", "MAP": "tab:green"}
axes[2].axvspan(occluded.min(), occluded.max(), color="0.85", lw=0)
for name, val in ious.items():
    axes[2].plot(val, color=colors[name], lw=1.5 if name == "MAP" else 1, label=name)
axes[2].set_ylabel("IoU with ground truth")
axes[2].set_ylim(0, 1)

# who produced the detection the MAP hypothesis was updated with, frame by frame
chosen = np.asarray(out.det_index[:, 0])
source = np.where(chosen >= 0, world.det_source[np.arange(T), np.maximum(chosen, 0)], -3)
kinds = [("target", source == 0, "tab:green"), ("look-alike", source >= 1, "tab:red"),
         ("clutter", source == -1, "tab:blue"), ("none: predict", source == -3, "0.7")]
for row, (_, mask, color) in enumerate(kinds):
    axes[3].scatter(np.flatnonzero(mask), np.full(mask.sum(), row), marker="|", s=60,
                    color=color)
axes[3].set_yticks(range(len(kinds)), [k[0] for k in kinds])
axes[3].set_ylim(len(kinds) - 0.5, -0.5)
axes[3].set_title("what the MAP hypothesis was updated with", fontsize=9)
axes[3].set_xlabel("frame")
plt.show()

scores = {"top-score detection": metrics.evaluate(raw, gt),
          "mixture": metrics.evaluate(mix_box, gt, tracking=out.tracking),
          "MAP": metrics.evaluate(map_box, gt, tracking=out.tracking)}
for name, m in scores.items():
    print(f"{name:>20}: success AUC {m['auc']:.3f}   precision@20px {m['precision20']:.3f}")

# %% [markdown]
# ## The hypotheses
#
# `Track` keeps, per frame, the weight of every hypothesis slot (best first), the slot of the
# previous frame it came from (`parent`) and the detection it was updated with
# (`det_index`, −1 for "missed": predict only).
#
# Top: how many of the 32 slots are alive. `Params.default` keeps at most 16 hypotheses
# (`max_hypotheses`, chosen by leave-one-sequence-out over the project's sequences), and the
# set is full from frame 6 on. Middle: the weights as a stacked area, best at the bottom.
# Bottom: the weight of the MAP hypothesis alone, against the total weight of the hypotheses
# that chose the *same detection* as the MAP — the filter's association probability of the
# box it reports.
#
# Before the occlusion the MAP hypothesis holds 0.28–0.66 of the weight (median 0.44), and
# nearly all of it sits on the MAP's detection: the best other hypotheses took the same
# detection, under another motion regime or after another history. Inside the occlusion, with no detection of the target, the MAP's weight
# holds at 0.27–0.29. After the target reappears the MAP holds about a quarter of the weight
# and the second hypothesis about a fifth, yet the weight on the MAP's detection is ≈ 1 — the
# filter is sure; the weight is split between hypotheses that no longer differ.

# %%
w = np.asarray(out.weights)
det_idx = np.asarray(out.det_index)
same_det = np.where(det_idx[:, 0] >= 0, (w * (det_idx == det_idx[:, :1])).sum(1), np.nan)

fig, axes = plt.subplots(3, 1, figsize=(9, 6), sharex=True, layout="constrained",
                         gridspec_kw={"height_ratios": [1, 1.6, 1]})
for ax in axes:
    ax.axvspan(occluded.min(), occluded.max(), color="0.85", lw=0)
axes[0].step(np.arange(T), np.asarray(out.n_active), where="mid", color="k")
axes[0].set_ylabel("live hypotheses")
axes[0].set_ylim(0, 34)
axes[1].stackplot(np.arange(T), w[:, :12].T, colors=plt.cm.viridis(np.linspace(0, 0.95, 12)),
                  lw=0)
axes[1].set_ylabel("weights (12 best)")
axes[1].set_ylim(0, 1)
axes[2].plot(w[:, 0], color="tab:green", label="MAP hypothesis")
axes[2].plot(same_det, color="tab:red", lw=1, label="all hypotheses on the MAP's detection")
axes[2].set_ylim(0, 1.05)
axes[2].set_ylabel("weight")
axes[2].set_xlabel("frame")
axes[2].legend(fontsize=7, loc="lower left")
plt.show()

# %% [markdown]
# ## What a viewer sees
#
# The renderer draws, on a frame: every detection with its score (blue), the detections the
# hypotheses chose, shaded by their summed weight (pink), the mixture box (thin, light), and
# the MAP box (thick green; dashed while it only predicts) with a trail of its centre. The
# thin white box is the ground truth (dashed: hidden). Four moments: all clear; the last
# frame of the occlusion, where the MAP, predicting, has drifted furthest off the hidden
# target; just after the target reappears, the MAP back on it; and the frame where a
# look-alike passes closest to the target.

# %%
scene = SceneRenderer(world)
nearest = np.linalg.norm(world.distractor_boxes[..., :2] - gt[:, None, :2], axis=-1).min(1)
moments = [10, occluded.max(), occluded.max() + 3, int(np.argmin(nearest))]
tiles = [render_frame(scene.frame(t), t, dets, out, gt=gt) for t in moments]
mosaic = np.vstack([np.hstack(tiles[:2]), np.hstack(tiles[2:])])
mosaic = cv2.resize(mosaic, None, fx=0.7, fy=0.7, interpolation=cv2.INTER_AREA)
display(Image(cv2.imencode(".jpg", mosaic[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 80])[1].tobytes()))

# %% [markdown]
# Next: `02_real_sequence` runs the same pipeline on real frames with an offline detector;
# `03_parameter_sweeps` uses `jax.vmap` to run thousands of parameter settings at once.
