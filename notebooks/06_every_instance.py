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
from mhekf_jax.analysis.objects import refine, relabel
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

# %%
refined, mapping = refine(rows, dets.fps)
objs_linked = relabel(objs, mapping)
print(f"after linking: {len(np.unique(refined[:, 1]))} ids, {len(refined)} boxes")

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

    for name, table in [("online", rows), ("linked + filled", refined)]:
        s = evaluate_mot(SEQ / "gt" / "gt.txt", table, seq_name="TUD-Campus",
                         num_frames=dets.num_frames)
        print(f"{name:16s}", {k: round(s[k], 3) for k in ("HOTA", "IDF1", "MOTA", "IDSW")})
except ImportError as e:
    print("TrackEval not installed:", str(e).splitlines()[0])
