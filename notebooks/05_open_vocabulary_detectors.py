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
# # 05 · Open-vocabulary detectors: Grounding DINO + SAM and OWLv2
#
# The paper's front end is Grounding DINO (boxes for a text query) refined by SAM (each box
# replaced by the tight box of its mask); OWLv2 is the second open-vocabulary detector.
# Both sit behind `mhekf_jax.detect.make_detector`, and `detect_frames` streams a video
# through either into a `Detections` — the same container the filter, the renderer and
# the metrics take. This notebook runs both on the DAVIS *breakdance* sequence (a dancer in
# red in front of a row of spectators: every person detector fires on the spectators).
#
# **Which weights run.** The next cell names the models: the hub defaults, or your local
# folders through `MHEKF_GDINO_MODEL`, `MHEKF_SAM_MODEL`, `MHEKF_OWLV2_MODEL`. Where they
# cannot be loaded (no network and nothing in the Hugging Face cache — as on CI), the
# notebook says so in one sentence and falls back to **tiny random-weight models** of the
# same architectures (built by `tiny_models.py` beside this notebook). Those run through
# exactly the same code path, but their boxes are noise: with them, read this notebook for
# the plumbing, not for accuracy. The output of the loading cell says which ran.

# %%
import os
import time
import warnings
from pathlib import Path

import cv2
import matplotlib.pyplot as plt
import numpy as np
from IPython.display import Image, display

import mhekf_jax as mk
from mhekf_jax.data.groundtruth import load_groundtruth
from mhekf_jax.detect import DetectorUnavailable, detect_frames, make_detector
from mhekf_jax.eval import metrics
from mhekf_jax.viz.video import open_video

plt.rcParams.update({"figure.dpi": 72, "axes.grid": True, "grid.alpha": 0.3, "font.size": 9})
with warnings.catch_warnings():  # tqdm's note that ipywidgets is missing
    warnings.filterwarnings("ignore", message="IProgress not found")
    import transformers
transformers.utils.logging.disable_progress_bar()  # no per-tensor loading bars in the output

DATA = Path(os.environ.get("MHEKF_DATA", "../../shared/data"))
CACHE = Path(os.environ.get("MHEKF_NOTEBOOK_CACHE", ".cache"))  # gitignored
MODELS = {
    "grounding-dino": os.environ.get("MHEKF_GDINO_MODEL", "IDEA-Research/grounding-dino-tiny"),
    "sam": os.environ.get("MHEKF_SAM_MODEL", "facebook/sam-vit-base"),
    "owlv2": os.environ.get("MHEKF_OWLV2_MODEL", "google/owlv2-base-patch16-ensemble"),
}
QUERY = "a person"

# %% [markdown]
# ## Load the detectors (real weights, else the tiny fallback)

# %%
def load(name, **opts):
    """make_detector with the real weights; on DetectorUnavailable, the tiny random model."""
    import tiny_models

    model = MODELS["grounding-dino" if name.startswith("grounding-dino") else name]
    sam = {"sam_model_id": MODELS["sam"]} if name == "grounding-dino-sam" else {}
    try:
        return make_detector(name, QUERY, model_id=model, **sam, **opts), "real weights"
    except DetectorUnavailable as e:
        print(f"{name}: {e}")
    tiny = {"model_id": tiny_models.build(name.split("-sam")[0], CACHE / "tiny-models")}
    if name == "grounding-dino-sam":
        tiny["sam_model_id"] = tiny_models.build("sam", CACHE / "tiny-models")
    return make_detector(name, QUERY, **tiny, **opts), "TINY RANDOM MODEL (boxes are noise)"


t0 = time.perf_counter()
gdino, gdino_kind = load("grounding-dino-sam", keep_masks=True, max_detections=8)
owl, owl_kind = load("owlv2", max_detections=8)
tiny = "TINY" in gdino_kind or "TINY" in owl_kind
if tiny:
    import torch

    torch.set_num_threads(1)  # tiny models gain nothing from threads on shared cores
for det, kind in ((gdino, gdino_kind), (owl, owl_kind)):
    print(f"-> {det.name}: {kind}, model {det.model_id}, device {det.device}")
print(f"loading took {time.perf_counter() - t0:.1f} s")

# %% [markdown]
# ## Frames and ground truth
#
# DAVIS annotates one object per frame as a mask; the ground-truth box is the mask's tight
# box (`load_groundtruth` on the mask folder). With the tiny models a few frames suffice;
# with real weights the whole sequence runs (set `MHEKF_NB_MAX_FRAMES` to cap it).

# %%
seq = DATA / "davis2016"
video = open_video(seq / "JPEGImages/480p/breakdance", fps=24)
T = min(video.num_frames, int(os.environ.get("MHEKF_NB_MAX_FRAMES", "0")) or
        (16 if tiny else video.num_frames))
gt = load_groundtruth(seq / "Annotations/480p/breakdance", num_frames=video.num_frames)[:T]
frames = [f for _, f in zip(range(T), video, strict=False)]
print(video, f"-> {T} frames")

# %% [markdown]
# ## Detect
#
# `detect_frames` feeds the frames through a detector `batch_size` at a time and returns a
# `Detections` (boxes in original pixels, scores in [0, 1]). Grounding DINO + SAM with
# `keep_masks=True` also keeps each box's mask (pass `masks_path=` to store them beside
# the detections file).

# %%
results = {}
for det in (gdino, owl):
    t0 = time.perf_counter()
    d = detect_frames(frames, det, image_size=video.size, fps=video.fps, progress=False)
    results[det.name] = d
    print(f"{det.name}: {time.perf_counter() - t0:.1f} s for {T} frames, "
          f"{d.valid.sum() / T:.1f} boxes per frame, scores "
          f"{d.scores[d.valid].min():.2f}–{d.scores[d.valid].max():.2f}")
masks = gdino.last_masks  # masks of the last batch, [n, H, W] per frame

# %% [markdown]
# One frame with both detectors' boxes (Grounding DINO + SAM in orange with the SAM masks
# shaded, OWLv2 in blue, the ground truth in white), and the scores over time. An
# open-vocabulary detector's scores are not calibrated across models: look at their spread
# before choosing `Params.score_threshold` (0.3 by default, the paper's).

# %%
t_show = len(masks) - 1  # a frame of the last batch, whose masks were kept
t_frame = T - len(masks) + t_show
img = frames[t_frame].copy()
for m in masks[t_show]:
    img[m] = (0.6 * img[m] + 0.4 * np.array([255, 140, 0])).astype(np.uint8)
for name, color in (("grounding-dino-sam", (255, 140, 0)), ("owlv2", (60, 140, 255))):
    for (cx, cy, w, h), s in zip(*results[name].frame(t_frame), strict=True):
        p0, p1 = (int(cx - w / 2), int(cy - h / 2)), (int(cx + w / 2), int(cy + h / 2))
        cv2.rectangle(img, p0, p1, color, 2)
        cv2.putText(img, f"{s:.2f}", (p0[0], p0[1] + 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, color, 1)
cx, cy, w, h = gt[t_frame]
cv2.rectangle(img, (int(cx - w / 2), int(cy - h / 2)), (int(cx + w / 2), int(cy + h / 2)),
              (255, 255, 255), 1)
small = cv2.resize(img, None, fx=0.6, fy=0.6, interpolation=cv2.INTER_AREA)
display(Image(cv2.imencode(".jpg", small[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 80])[1].tobytes()))

fig, ax = plt.subplots(figsize=(9, 2.6), layout="constrained")
for (name, d), color in zip(results.items(), ("tab:orange", "tab:blue"), strict=True):
    tt = np.broadcast_to(np.arange(T)[:, None], d.valid.shape)
    ax.scatter(tt[d.valid] + (0.15 if name == "owlv2" else -0.15), d.scores[d.valid], s=10,
               color=color, label=name)
ax.axhline(0.3, color="0.5", lw=0.8, ls="--", label="default score_threshold")
ax.set(xlabel="frame", ylabel="score", ylim=(0, 1))
ax.legend(fontsize=8, ncol=3)
plt.show()

# %% [markdown]
# ## Track
#
# The filter does not care where the detections came from. Each detector's output is
# tracked with the default parameters from the first ground-truth box, and scored against
# the mask boxes.

# %%
fig, ax = plt.subplots(figsize=(9, 2.6), layout="constrained")
for (name, d), color in zip(results.items(), ("tab:orange", "tab:blue"), strict=True):
    out = mk.track(d, mk.Params.default(d.image_size), capacity=16, init_box=gt[0])
    score = metrics.evaluate(out.map_box, gt, tracking=out.tracking)
    print(f"{name:>20}: success AUC {score['auc']:.3f}, precision@20px "
          f"{score['precision20']:.3f}")
    ax.plot(np.asarray(metrics.iou(np.nan_to_num(out.map_box), gt)), color=color, label=name)
ax.set(xlabel="frame", ylabel="IoU of the MAP box with GT", ylim=(0, 1))
ax.legend(fontsize=8)
plt.show()
if tiny:
    print("(tiny random models: these numbers measure nothing but the plumbing)")

# %% [markdown]
# ## The same from the shell
#
# ```bash
# D=../shared/data/davis2016
# mhekf detect $D/JPEGImages/480p/breakdance --query "a person" --detector grounding-dino-sam \
#     -o dets.npz            # --model-id / --sam-model-id for local folders
# mhekf detect $D/JPEGImages/480p/breakdance --query "a person" --detector owlv2 -o owl.npz
# mhekf track dets.npz -o track.json --init-from-gt $D/Annotations/480p/breakdance
# ```
#
# To get the real weights onto a machine without network, download them where there is
# one (`hf download IDEA-Research/grounding-dino-tiny --local-dir grounding-dino-tiny`,
# likewise `facebook/sam-vit-base` and `google/owlv2-base-patch16-ensemble`) and point
# `MHEKF_GDINO_MODEL`, `MHEKF_SAM_MODEL` and `MHEKF_OWLV2_MODEL` (or `--model-id`) at the
# folders. On a GPU `make_detector` picks CUDA by itself.
