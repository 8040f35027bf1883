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
# # 06 · Every instance: multi-object tracks with stable ids
#
# A query like "person" answers with every person in the frame. `mhekf_jax.track_objects`
# returns all of them from the same filter that follows one target: the context objects that
# compete with the target for the detections are the other instances, each with an
# existence probability, born from detections no object explains and deleted when their
# existence falls. Here: TUD-Campus (MOT15), its public Faster R-CNN detections and its video,
# scored with TrackEval. The data come from `$MHEKF_DATA` (default `../../shared/data`).

# %%
import os
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from IPython.display import Image, display

import mhekf_jax as mk
from mhekf_jax.analysis.objects import link_online, refine, relabel
from mhekf_jax.io.objects import ObjectRecord, mot_rows
from mhekf_jax.viz.render import id_color, render_objects_frame
from mhekf_jax.viz.video import open_video

plt.rcParams.update({"figure.dpi": 72, "axes.grid": True, "grid.alpha": 0.3, "font.size": 9})
DATA = Path(os.environ.get("MHEKF_DATA", "../../shared/data"))
SEQ = DATA / "mot15-tud" / "TUD-Campus"

dets = mk.load_detections(SEQ / "det" / "det.txt")  # seqinfo.ini gives size and frame rate
print(dets)

# %% [markdown]
# ## Track every instance
#
# No `init_box`: there is no queried target, all 32 columns are objects. `Params.default` is
# the same calibrated default the single-target tracker uses. One jitted `lax.scan`.

# %%
objs = mk.track_objects(dets, objects=32)
ids = np.asarray(objs.id)
print("Objects fields:", objs._fields, "shape", ids.shape)
print("objects alive per frame (first 20):", (ids > 0).sum(1)[:20])
rows = mot_rows(objs)  # MOTChallenge rows of the confirmed objects on the frames they took a detection
print(f"{len(np.unique(rows[:, 1]))} confirmed ids, {len(rows)} boxes")

# %% [markdown]
# `refine` is the optional offline step: it links tracklets one person left and re-entered
# within 2 s and fills their gaps by interpolation. The same id map relabels `Objects`.
# A table that must stay online gets `link_online` instead (`mhekf track --all --online`):
# a person lost and found again within 2 s keeps their id when the frame they are found on
# says so, from the frames up to it only, and no gap is filled.

# %%
refined, mapping = refine(rows, dets.fps)
objs_linked = relabel(objs, mapping)
print(f"after linking: {len(np.unique(refined[:, 1]))} ids, {len(refined)} boxes")
online_linked = mot_rows(relabel(objs, link_online(objs, dets.fps)))
print(f"online, relinked: {len(np.unique(online_linked[:, 1]))} ids, {len(online_linked)} boxes")

# %% [markdown]
# ## One frame with every id
#
# Each id keeps its colour in every frame (`id_color`); thin boxes are the raw detections.

# %%
video = open_video(SEQ / "video.mp4")
t_show = 40
frame = next(f for i, f in enumerate(video) if i == t_show)
frames = [[] for _ in range(dets.num_frames)]
for r in refined:
    t, i = int(r[0]) - 1, int(r[1])
    frames[t].append((i, np.array([r[2] + r[4] / 2, r[3] + r[5] / 2, r[4], r[5]]), r[6]))
record = ObjectRecord(frames, {})
img = render_objects_frame(frame, t_show, record, dets=dets, trail=20)
out = Path(os.environ.get("MHEKF_NOTEBOOK_CACHE", ".cache"))
out.mkdir(exist_ok=True)
plt.imsave(out / "tud_all_ids.png", img)
display(Image(filename=str(out / "tud_all_ids.png")))

# %% [markdown]
# ## Who was where: the ids over time

# %%
fig, ax = plt.subplots(figsize=(8, 3))
for i in np.unique(refined[:, 1]).astype(int):
    r = refined[refined[:, 1] == i]
    ax.scatter(r[:, 0], np.full(len(r), i), s=6, color=np.array(id_color(i)) / 255)
ax.set_xlabel("frame")
ax.set_ylabel("id")
ax.set_title("TUD-Campus: every id's frames (linked, gaps filled)")
plt.show()

# %% [markdown]
# ## Scores from the field's evaluator
#
# TrackEval (HOTA, IDF1, MOTA under the MOT15 rules) is the optional extra `mot`
# (`pip install -e ".[mot]"` and `pip install --no-deps trackeval==1.3.0`).
# `benchmarks/eval_mot.py` runs the peers (SORT, ByteTrack, OC-SORT, BoT-SORT, motpy, norfair)
# on the same detections.

# %%
try:
    from mhekf_jax.eval.mot import evaluate_mot
except ImportError as e:
    evaluate_mot = None
    print("TrackEval not installed:", str(e).splitlines()[0])


def show_scores(tables):
    """TrackEval's HOTA, IDF1, MOTA and IDSW of each (name, MOT table) on TUD-Campus."""
    if evaluate_mot is None:
        return
    for name, table in tables:
        s = evaluate_mot(SEQ / "gt" / "gt.txt", table, seq_name="TUD-Campus",
                         num_frames=dets.num_frames)
        print(f"{name:20s}", {k: round(s[k], 3) for k in ("HOTA", "IDF1", "MOTA", "IDSW")})


show_scores([("online", rows), ("online, relinked", online_linked), ("linked + filled", refined)])

# %% [markdown]
# Relinking online repairs identities here (IDF1 0.619 → 0.647, IDSW 7 → 5) for a little
# HOTA (0.490 → 0.481); the offline step, which also sees both ends of a gap and fills it,
# gains most. Over five MOT15 sequences the online relinking gains HOTA as well
# (`benchmarks/results/eval_mot_loso.md`, third round).

# %% [markdown]
# ## Two people cross: identities with appearance
#
# Position and velocity alone cannot tell two people apart where they overlap. With
# embeddings, every object carries an appearance template, and the term
# `appearance_weight · cos(template, embedding)` enters the belief-propagation weights of the
# association (docs/DESIGN.md, "Other instances", step 3), so colour decides where motion
# cannot. The embeddings here are the colour histograms of each detection's crop in the
# video (`attach_color_histograms`; a ReID model's vectors work the same through
# `Detections.with_embeddings`). With embeddings and no `params`, `track_objects` uses the
# appearance settings chosen on the TUD sequences (`APPEARANCE`; leave-one-sequence-out numbers
# in `benchmarks/results/eval_identity.md`), and `refine` links tracklets by colour as well as
# motion when given each tracklet's appearance (`tracklet_appearance`: the mean embedding of
# the detections it took): a pair that looks alike may link across a larger extrapolation
# error, a pair that does not never links. On the command line: `mhekf track DETS --all
# --video VIDEO` does both.

# %%
from mhekf_jax.analysis.appearance import attach_color_histograms
from mhekf_jax.analysis.objects import APPEARANCE, tracklet_appearance

print("appearance settings:", APPEARANCE)
bgr = (f[..., ::-1] for f in open_video(SEQ / "video.mp4"))  # the histograms take BGR frames
dets_app = attach_color_histograms(dets, bgr)
objs_app = mk.track_objects(dets_app, objects=32)
refined_app, _ = refine(
    mot_rows(objs_app), dets.fps, appearance=tracklet_appearance(objs_app, dets_app)
)

# %% [markdown]
# Which of our ids covers each ground-truth person, frame by frame (IoU ≥ 0.5; `-` where
# none does): ground-truth persons 2 and 7 pass each other around frames 34–41. Without
# appearance, person 7 takes person 2's id while they overlap and leaves the crossing with a
# new one; with it, both leave with the ids they came in with.

# %%
from mhekf_jax.eval.mot import read_mot

gt_rows = read_mot(SEQ / "gt" / "gt.txt")


def iou(a, b):
    x0, y0 = np.maximum(a[:2], b[:2])
    x1, y1 = np.minimum(a[:2] + a[2:], b[:2] + b[2:])
    inter = max(x1 - x0, 0) * max(y1 - y0, 0)
    return inter / (a[2] * a[3] + b[2] * b[3] - inter)


def ids_of(person, table, frames):
    out = []
    for f in frames:
        g = gt_rows[(gt_rows[:, 0] == f) & (gt_rows[:, 1] == person)]
        hits = [(iou(g[0, 2:6], r[2:6]), int(r[1])) for r in table[table[:, 0] == f]] if len(g) else []
        best = max(hits, default=(0.0, -1))
        out.append(str(best[1]) if best[0] >= 0.5 else "-")
    return " ".join(out)


span = range(30, 48)
print("frame      ", " ".join(f"{f}" for f in span))
for label, table in [("without", refined), ("with", refined_app)]:
    for person in (2, 7):
        print(f"{label:8s} gt {person}:", ids_of(person, table, span))

# %% [markdown]
# The same frames drawn: without appearance (top) and with it (bottom), every id in its colour.

# %%
def record_of(table):
    frames = [[] for _ in range(dets.num_frames)]
    for r in table:
        t, i = int(r[0]) - 1, int(r[1])
        frames[t].append((i, np.array([r[2] + r[4] / 2, r[3] + r[5] / 2, r[4], r[5]]), r[6]))
    return ObjectRecord(frames, {})


show = (30, 37, 44)  # 0-based video frames = MOT frame - 1
video_frames = {i: f for i, f in enumerate(open_video(SEQ / "video.mp4")) if i in show}
fig, axes = plt.subplots(2, len(show), figsize=(10, 7))
for row, (label, table) in enumerate([("without appearance", refined), ("with appearance", refined_app)]):
    rec = record_of(table)
    for col, t in enumerate(show):
        ax = axes[row, col]
        img = render_objects_frame(video_frames[t], t, rec, trail=10)
        ax.imshow(img[60:, :330])  # the left half, where persons 2 and 7 cross
        ax.set_title(f"{label}, frame {t + 1}")
        ax.axis("off")
plt.tight_layout()
plt.show()

# %% [markdown]
# And the whole sequence, scored as above.

# %%
show_scores([("without appearance", refined), ("with appearance", refined_app)])
