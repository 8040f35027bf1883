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
# # 02 · A real sequence end to end: frames → detector → track → score
#
# OTB-2015 *Crossing*: a fixed camera looks down on a street crossing; the target is a
# pedestrian, 13–22 px wide, walking through sun and shadow while cars pass and a second
# pedestrian walks at the top left. We run the pipeline a user would: an offline detector
# for the query "person" (OpenCV's HOG people detector: no download, no weights), the MHEKF,
# then the OTB success and precision plots against the baselines of `mhekf_jax.baselines`.
#
# The data come from the project's shared folder: `$MHEKF_DATA`, default
# `../../shared/data` relative to this notebook (nothing is copied into the repository).

# %%
import os
import time
from pathlib import Path

import cv2
import matplotlib.pyplot as plt
import numpy as np
from IPython.display import Image, display

import mhekf_jax as mk
from mhekf_jax.data.groundtruth import load_groundtruth
from mhekf_jax.detect import detect_frames, make_detector
from mhekf_jax.eval import baselines, metrics
from mhekf_jax.viz.render import render_frame
from mhekf_jax.viz.video import open_video

plt.rcParams.update({"figure.dpi": 72, "axes.grid": True, "grid.alpha": 0.3, "font.size": 9})

DATA = Path(os.environ.get("MHEKF_DATA", "../../shared/data"))
SEQ = DATA / "otb-crossing"
CACHE = Path(os.environ.get("MHEKF_NOTEBOOK_CACHE", ".cache"))  # gitignored
# Cap on the frames processed: all 120 by default; MHEKF_NB_MAX_FRAMES sets one, and the
# test suite's quick run (MHEKF_NB_SMOKE=1) takes 20, so that HOG on an empty cache fits CI.
SMOKE = os.environ.get("MHEKF_NB_SMOKE") == "1"
MAX_FRAMES = int(os.environ.get("MHEKF_NB_MAX_FRAMES", "0")) or (20 if SMOKE else None)

video = open_video(SEQ / "img")
T = min(video.num_frames, MAX_FRAMES or video.num_frames)
gt = load_groundtruth(SEQ / "groundtruth_rect.txt", num_frames=video.num_frames)[:T]
print(video, f"-> using {T} frames")

# %% [markdown]
# ## Detections
#
# HOG scans a 64 × 128 window, so a person 40 px tall is invisible at the native size; the
# frames go in upscaled 3× (`resize=3.0`; boxes come back in original pixels). That costs
# about 0.2–0.8 s per frame on two busy cores, so the result is cached as a `Detections`
# file under `.cache/` next to this notebook; delete it to run the detector again.

# %%
detector = make_detector("hog", "person", resize=3.0)
cache_file = CACHE / f"otb-crossing_hog_3x_{T}frames.npz"
if cache_file.exists():
    dets = mk.load_detections(cache_file)
    print(f"loaded {cache_file} (delete it to rerun HOG)")
else:
    CACHE.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    frames = (f for _, f in zip(range(T), video, strict=False))
    dets = detect_frames(frames, detector, image_size=video.size, fps=video.fps, num_frames=T,
                         progress=False, out_path=cache_file)
    print(f"HOG on {T} frames: {time.perf_counter() - t0:.1f} s, cached in {cache_file}")
print(dets)

# %% [markdown]
# What the detector gives: about one box per frame, the target found in roughly half the
# frames, the other pedestrian and parts of cars in some. Colour = whether the box overlaps
# the ground truth (IoU ≥ 0.3). The scores of true and false boxes overlap, so no score
# threshold separates them. Note also the IoU of a *correct* box: HOG's window has a margin
# around the person, so its boxes are about twice the size of OTB's tight box and their IoU
# with it rarely exceeds 0.5. That caps the success plot of every tracker below.

# %%
boxes, scores, valid = np.asarray(dets.boxes), np.asarray(dets.scores), np.asarray(dets.valid)
overlap = np.where(valid, np.asarray(metrics.iou(boxes, gt[:, None])), 0.0)
hit = valid & (overlap >= 0.3)
tt = np.broadcast_to(np.arange(T)[:, None], valid.shape)
print(f"{valid.sum()} detections, {valid.sum() / T:.2f} per frame; the target is found in "
      f"{hit.any(1).sum()} of {T} frames")

fig, axes = plt.subplots(1, 2, figsize=(10, 2.8), layout="constrained",
                         gridspec_kw={"width_ratios": [2.2, 1]})
axes[0].scatter(tt[valid & ~hit], scores[valid & ~hit], s=14, c="tab:red", label="not the target")
axes[0].scatter(tt[hit], scores[hit], s=14, c="tab:green", label="on the target (IoU ≥ 0.3)")
axes[0].set_xlabel("frame")
axes[0].set_ylabel("HOG score")
axes[0].legend(fontsize=8)
axes[1].hist(overlap[hit], bins=np.linspace(0.3, 0.8, 11), color="tab:green")
axes[1].set_xlabel("IoU of the target's detection with GT")
axes[1].set_ylabel("frames")
plt.show()

# %% [markdown]
# ## Track and compare
#
# The MHEKF with its default parameters (`Params.default(image_size, fps)`: noise relative to
# the box size, in seconds, calibrated by `benchmarks/calibrate_defaults.py`), 16 context
# objects for the other people and 16 hypothesis slots, started from the first ground-truth box as in
# OTB's protocol. The baselines take the same detections and the same start: `raw` (the
# top-scoring box), `nearest` (greedy best IoU with the last estimate), `kf` (the same
# filter with one hypothesis), `sort` (SORT restricted to the target), the MHEKF in the
# paper's branching mode, and `oracle` — each frame the detection that best matches the
# ground truth, the ceiling of any tracker that reports detector boxes.

# %%
params = mk.Params.default(dets.image_size, fps=dets.fps)
out = mk.track(dets, params, capacity=16, init_box=gt[0])
runs = {"MHEKF (pda)": out}
for name in ("raw", "nearest", "kf", "sort", "mhekf-paper"):
    runs[name] = baselines.run_baseline(name, dets, params, init_box=gt[0])
runs["oracle"] = baselines.oracle(dets, gt, params, init_box=gt[0])

curves, errors = {}, {}
for name, r in runs.items():
    curves[name] = np.asarray(metrics.success_curve(r.map_box, gt, tracking=r.tracking))
    errors[name] = np.asarray(metrics.frame_scores(r.map_box, gt, tracking=r.tracking)[1])

style = {"MHEKF (pda)": dict(color="tab:green", lw=2.5), "oracle": dict(color="k", ls=":"),
         "raw": dict(color="tab:orange"), "nearest": dict(color="tab:blue"),
         "kf": dict(color="tab:purple"), "sort": dict(color="tab:brown"),
         "mhekf-paper": dict(color="tab:olive", ls="--")}
px = np.arange(0, 51)
fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), layout="constrained")
for name in sorted(runs, key=lambda n: -curves[n].mean()):
    axes[0].plot(metrics.THRESHOLDS, curves[name], **style[name],
                 label=f"{name} [{curves[name].mean():.3f}]")
    prec = (errors[name][:, None] <= px).mean(0)
    axes[1].plot(px, prec, **style[name], label=f"{name} [{prec[20]:.3f}]")
axes[0].set(xlabel="IoU threshold", ylabel="success rate", title="success plot [AUC]",
            xlim=(0, 1), ylim=(0, 1.02))
axes[1].set(xlabel="centre error threshold (px)", ylabel="precision",
            title="precision plot [at 20 px]", xlim=(0, 50), ylim=(0, 1.02))
axes[1].axvline(20, color="0.6", lw=0.8)
for ax in axes:
    ax.legend(fontsize=7, loc="upper right" if ax is axes[0] else "lower right")
plt.show()

# %% [markdown]
# The IoU cap shows in the success plot: no tracker, the oracle included, gets far past an
# IoU of 0.5, so the precision plot (distance of centres) is the more telling picture here.
# With the default parameters the MHEKF and the same filter with one hypothesis (`kf`) stay
# on the target the whole way (printed below: every centre within 20 px). The SPEC's pixel
# defaults (`Params.spec_default`, no context objects), which this project started from, do
# not: their centre error over time shows one long excursion.

# %%
spec = mk.track(dets, mk.Params.spec_default(dets.image_size), capacity=16, init_box=gt[0],
                context=0)  # fmt: skip
errors["SPEC defaults"] = np.asarray(metrics.frame_scores(spec.map_box, gt,
                                                          tracking=spec.tracking)[1])  # fmt: skip
style["SPEC defaults"] = dict(color="tab:red", ls="--")
for name in ("MHEKF (pda)", "kf", "nearest", "SPEC defaults"):
    print(f"{name:>12}: largest centre error {np.nanmax(errors[name]):5.0f} px, "
          f"precision at 20 px {(errors[name] <= 20).mean():.3f}")
fig, ax = plt.subplots(figsize=(10, 2.6), layout="constrained")
for name in ("MHEKF (pda)", "kf", "nearest", "SPEC defaults"):
    ax.plot(np.minimum(errors[name], 200), **{**style[name], "lw": 1.5}, label=name)
used = valid & (scores >= float(params.score_threshold))
ax.scatter(np.flatnonzero((hit & used).any(1)), np.full((hit & used).any(1).sum(), -6),
           marker="|", s=30, color="tab:green", label="target detected, score ≥ threshold")
ax.set(xlabel="frame", ylabel="centre error (px)", ylim=(-12, 205))
ax.legend(fontsize=8, ncol=4, loc="upper left")
plt.show()

# %% [markdown]
# The `Track` records each hypothesis's `parent` slot and the detection it was updated with
# (`det_index`, −1: predict only), so a jump can be traced back: which hypothesis the MAP
# box came from, and how long that hypothesis had gone without a detection. Here, the jump
# of the SPEC defaults' run:

# %%
err = errors["SPEC defaults"]
jump = int(np.argmax(err > 50)) if (err > 50).any() else None
if jump is None:
    print("the MAP box never leaves the target by more than 50 px")
else:
    w, par, di = (np.asarray(a) for a in (spec.weights, spec.parent, spec.det_index))
    slot = int(par[jump, 0])
    coasting, k, t = 0, slot, jump - 1
    while t > 0 and di[t, k] < 0:
        coasting, k, t = coasting + 1, int(par[t, k]), t - 1
    print(f"frame {jump}: the MAP box jumps {err[jump]:.0f} px away from the target. It comes "
          f"from slot {slot} of frame {jump - 1}, which had weight {w[jump - 1, slot]:.3f} "
          f"and had only predicted for {coasting} frames (since frame {t}); the MAP of frame "
          f"{jump - 1} had weight {w[jump - 1, 0]:.3f}.")
    print(f"frame {jump} detections (score): " + ", ".join(
        f"{float(metrics.center_error(b, gt[jump])):.0f} px from the target ({sc:.2f})"
        for b, sc in zip(*dets.frame(jump), strict=True)))

# %% [markdown]
# The mechanism, with the SPEC's pixel noise: after a long stretch without a usable detection
# (HOG finds the target, but often with a score under the 0.3 threshold) the target's
# hypothesis is uncertain by tens of pixels. When the target is detected again, the filter
# keeps the *missed* branch as well, with a small weight and a very wide covariance. A few
# frames later the other pedestrian is detected with a high score far away: for the wide
# hypothesis that box is plausible, its child outweighs the target's predict-only
# hypothesis, and the MAP box moves to the wrong person until the target's detections win
# again. A single Kalman filter cannot make this mistake because it throws the missed
# branch away. Keeping alternatives pays when the detector's confusions are short. The
# defaults stop it with noise relative to the box and in seconds (a small, slow pedestrian
# gets a small uncertainty) and with context objects, which explain the other pedestrian's
# detections; `03_parameter_sweeps` measures such choices on MOT15, many settings at once.

# %% [markdown]
# ## Frames with the boxes drawn
#
# Left of each pair: the raw detector (every box with its score, the top-scoring one thick
# orange). Right: the MHEKF (the MAP box thick green, dashed while predicting, with its
# trail; the hypotheses' detections in pink). White: the ground truth. The frames are drawn
# at 2× so that the labels are legible.


# %%
def scaled(s, dets, track, gt):
    """Detections, track and ground truth with every box scaled by s (to draw on big frames)."""
    w, h = dets.image_size
    d = dets.replace(boxes=np.asarray(dets.boxes) * s, image_size=(w * s, h * s))
    tr = track._replace(map_box=track.map_box * s, mixture_box=track.mixture_box * s,
                        map_cov=track.map_cov * s * s, mixture_cov=track.mixture_cov * s * s)
    return d, tr, gt * s


S = 2
d2, out2, gt2 = scaled(S, dets, out, gt)
wanted = [t for t in (15, 45, 80, 110) if t < T]
frames = {t: f for t, f in zip(range(T), video, strict=False) if t in wanted}
tiles = [render_frame(cv2.resize(frames[t], None, fx=S, fy=S), t, d2, out2, gt=gt2,
                      side_by_side=True) for t in wanted]
mosaic = np.vstack(tiles)
mosaic = cv2.resize(mosaic, None, fx=0.6, fy=0.6, interpolation=cv2.INTER_AREA)
display(Image(cv2.imencode(".jpg", mosaic[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 80])[1].tobytes()))

# %% [markdown]
# The same run from the shell, for the whole sequence:
#
# ```bash
# D=../shared/data/otb-crossing
# mhekf detect $D/img --query person --detector hog --resize 3x -o dets.npz
# mhekf track dets.npz -o track.json --init-from-gt $D/groundtruth_rect.txt
# mhekf render $D/img dets.npz track.json -o overlay.mp4 --side-by-side
# mhekf eval track.json --gt $D/groundtruth_rect.txt --dets dets.npz
# ```
