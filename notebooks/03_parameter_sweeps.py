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
# # 03 · Parameter sweeps with `vmap`: thousands of settings in seconds
#
# The filter's parameters (`Params`: noise levels, clutter density, gate, ...) are traced
# arrays, and a whole sequence is one `lax.scan` over fixed-shape hypothesis arrays. So
# `jax.vmap` over a batch of `Params` runs many settings as one compiled program.
# `mhekf_jax.sweep` does that for a grid and scores every run with the OTB metrics inside
# the same program.
#
# Data: MOT15 TUD-Campus and TUD-Stadtmitte, real Faster R-CNN detections (no images).
# Single-target protocol: each ground-truth person present for at least 40 frames is a
# target, started from its first box; all detections of a frame are measurements, so the
# other people are real distractors. We tune on Campus and check on Stadtmitte.

# %%
import os
from pathlib import Path

import jax
import matplotlib.pyplot as plt
import numpy as np

import mhekf_jax as mk
from mhekf_jax.analysis.sweep import single_target, sweep
from mhekf_jax.data.groundtruth import load_groundtruth, mot_track_lengths

plt.rcParams.update({"figure.dpi": 72, "font.size": 9})

DATA = Path(os.environ.get("MHEKF_DATA", "../../shared/data"))
TUD = DATA / "mot15-tud"
CAPACITY = 16
SMOKE = os.environ.get("MHEKF_NB_SMOKE") == "1"  # set by tests/test_notebooks.py


def targets(seq, min_frames=40):
    """One single-target case (detections, GT, init box) per long enough GT id."""
    dets = mk.load_detections(TUD / seq / "det/det.txt", image_size=(640, 480), fps=25)
    gt_file = TUD / seq / "gt/gt.txt"
    ids = [i for i, n in mot_track_lengths(gt_file).items() if n >= min_frames]
    return [single_target(dets, load_groundtruth(gt_file, target_id=i, num_frames=len(dets)))
            for i in ids], ids


campus, campus_ids = targets("TUD-Campus")
stadt, stadt_ids = targets("TUD-Stadtmitte")
for name, cases, ids in (("TUD-Campus", campus, campus_ids),
                         ("TUD-Stadtmitte", stadt, stadt_ids)):
    print(f"{name}: targets {ids}, frames per target "
          f"{[c.dets.num_frames for c in cases]}")

# %% [markdown]
# ## The idea in three lines
#
# `Params.stack(n).replace(field=values)` is a batch of n settings; `jax.vmap` maps `track`
# over it. Here: eight measurement-noise levels on one target, one compiled call.

# %%
case = campus[1]
batch = mk.Params.spec_default((640, 480)).stack(8).replace(
    meas_std_pos=np.geomspace(1.0, 32.0, 8))
boxes = jax.vmap(lambda p: mk.track(case.dets, p, capacity=CAPACITY, init_box=case.init_box,
                                    outputs=("map_box",)).map_box)(batch)
print(boxes.shape, "(settings, frames, box)")

# %% [markdown]
# `sweep` wraps exactly this, with the metrics computed inside the vmapped function (only
# they leave the device; the per-frame hypothesis arrays are never stored), several
# sequences padded and vmapped as well, the settings chunked to bound memory and sharded
# over every device `jax.devices()` lists.
#
# ## A four-axis grid on Campus
#
# The full product of four axes: the measurement noise of the centre and of the size, the
# acceleration noise of the centre, and the clutter density κ (how likely a detection is
# clutter rather than the target), 1,260 settings × 5 targets. The first call compiles;
# `timing` separates compile and run time.

# %%
# The grid spans the SPEC's absolute-pixel fields, so it replaces them in the SPEC defaults
# (`Params.spec_default`: pixels and frames, no box-relative noise); `track`'s other
# default, `context=16` other instances beside the target, stays on.
spec = mk.Params.spec_default((640, 480))
grid = {
    "meas_std_pos": [2.0, 3.0, 4.0, 6.0, 8.0, 12.0],
    "accel_std_pos": [0.05, 0.1, 0.2, 0.4, 0.8, 1.6],
    "meas_std_size": [8.0, 16.0, 32.0, 64.0, 128.0],
    "clutter_density": [1e-11, 1e-10, 1e-9, 1e-8, 1e-7, 1e-6, 1e-5],
}
if SMOKE:  # the test suite's quick run: every third value of each axis
    grid = {k: v[::3] for k, v in grid.items()}
res_campus = sweep(campus, grid=grid, capacity=CAPACITY, base=spec)
tm = res_campus.timing
print(f"{tm['num_settings']} settings x {tm['num_sequences']} targets x {tm['num_frames']} "
      f"frames: compile {tm['compile_s']:.1f} s, run {tm['run_s']:.1f} s "
      f"({tm['num_settings'] * tm['num_sequences'] / tm['run_s']:,.0f} sequence runs per "
      f"second on {tm['num_devices']} {tm['backend']} device)")
best = res_campus.best()
print("best on Campus:", best["setting"], f"AUC {best['auc']:.3f}")

# %% [markdown]
# ## Heatmaps over two axes
#
# Each cell is the best mean success AUC over the two axes not shown (`SweepResult.pivot`).
# Top row Campus, bottom row Stadtmitte (swept on the same grid below): if tuning
# transferred, the bright regions would agree.

# %%
res_stadt = sweep(stadt, grid=grid, capacity=CAPACITY, base=spec)
print(f"Stadtmitte: {res_stadt.timing['num_settings']} settings x 9 targets x 179 frames in "
      f"{res_stadt.timing['total_s']:.1f} s (compile {res_stadt.timing['compile_s']:.1f} s)")

pairs = [("meas_std_pos", "accel_std_pos"), ("meas_std_size", "clutter_density")]
fig, axes = plt.subplots(2, 2, figsize=(9, 7), layout="constrained")
for row, (name, res) in enumerate((("TUD-Campus", res_campus), ("TUD-Stadtmitte", res_stadt))):
    for col, (a, b) in enumerate(pairs):
        v1, v2, table = res.pivot(a, b)
        ax = axes[row, col]
        im = ax.imshow(table, cmap="viridis", vmin=0.2, vmax=0.7, aspect="auto")
        ax.set_xticks(range(len(v2)), [f"{v:g}" for v in v2], rotation=45)
        ax.set_yticks(range(len(v1)), [f"{v:g}" for v in v1])
        ax.set(xlabel=b, ylabel=a, title=f"{name}: best AUC")
        for i in range(len(v1)):
            for j in range(len(v2)):
                ax.text(j, i, f"{table[i, j]:.2f}", ha="center", va="center", fontsize=6.5,
                        color="w" if table[i, j] < 0.5 else "k")
fig.colorbar(im, ax=axes, shrink=0.6, label="success AUC (mean over targets)")
plt.show()

# %% [markdown]
# ## Compile once, reuse
#
# The compiled sweep is cached on the shapes (settings per chunk, sequences, frames,
# detection slots) and the static configuration. A different grid of the *same size* —
# here a finer grid around the Campus optimum — runs on the executable already built:
# no compile at all.

# %%
b = best["setting"]
fine = {k: list(np.geomspace(v / 2, v * 2, len(grid[k]))) for k, v in b.items()}
res_fine = sweep(campus, grid=fine, capacity=CAPACITY, base=spec)
print("finer grid:", res_fine.timing["num_settings"], "settings, compiled executable reused:",
      res_fine.timing["cached_executable"], f"({res_fine.timing['total_s']:.2f} s in all)")
fine_best = res_fine.best()
print("best on the finer grid:", {k: float(f"{v:.3g}") for k, v in fine_best["setting"].items()},
      f"AUC {fine_best['auc']:.3f}")

runs = {"Campus grid\n(first call)": res_campus, "Stadtmitte grid\n(new shapes)": res_stadt,
        "Campus, finer grid\n(same shapes)": res_fine}
fig, ax = plt.subplots(figsize=(7, 2.4), layout="constrained")
names = list(runs)
comp = [r.timing["compile_s"] for r in runs.values()]
run = [r.timing["run_s"] for r in runs.values()]
ax.barh(names, comp, color="tab:red", label="compile")
ax.barh(names, run, left=comp, color="tab:blue", label="run")
for i, r in enumerate(runs.values()):
    t = r.timing
    ax.text(comp[i] + run[i] + 0.1, i, f"{t['num_settings']} settings x {t['num_sequences']} "
            f"targets x {t['num_frames']} frames", va="center", fontsize=8)
ax.set_xlabel("seconds")
ax.invert_yaxis()
ax.legend(fontsize=8, loc="lower right")
ax.set_xlim(0, 1.6 * max(c + r for c, r in zip(comp, run, strict=True)))
plt.show()

# %% [markdown]
# ## Tune on Campus, check on Stadtmitte
#
# Every point is one setting of the grid: its AUC on Campus against its AUC on Stadtmitte.
# The setting chosen on Campus (red) is reported on Stadtmitte untouched; the calibrated
# defaults (`Params.default`: box-relative noise in seconds, from
# `benchmarks/calibrate_defaults.py`, black) and the setting that would have been best on
# Stadtmitte itself (a diagnostic: choosing it uses the test sequence) are marked.

# %%
default = mk.Params.default((640, 480), fps=25.0).stack(1)
d_campus = sweep(campus, grid=default, capacity=CAPACITY).auc[0]
d_stadt = sweep(stadt, grid=default, capacity=CAPACITY).auc[0]
i_c, i_s = res_campus.best()["index"], res_stadt.best()["index"]
r = np.corrcoef(res_campus.auc, res_stadt.auc)[0, 1]

fig, ax = plt.subplots(figsize=(5.5, 5), layout="constrained")
ax.scatter(res_campus.auc, res_stadt.auc, s=5, alpha=0.35, color="tab:blue", lw=0,
           label=f"grid settings (Pearson r = {r:.2f})")
ax.scatter(d_campus, d_stadt, s=60, color="k", marker="s", label="defaults")
ax.scatter(res_campus.auc[i_c], res_stadt.auc[i_c], s=90, color="tab:red", marker="*",
           label="tuned on Campus")
ax.scatter(res_campus.auc[i_s], res_stadt.auc[i_s], s=60, color="tab:orange", marker="^",
           label="best on Stadtmitte (diagnostic)")
ax.plot([0, 1], [0, 1], color="0.7", lw=0.8)
ax.set(xlabel="success AUC on TUD-Campus", ylabel="success AUC on TUD-Stadtmitte",
       xlim=(0, 0.75), ylim=(0, 0.75))
ax.grid(alpha=0.3)
ax.legend(fontsize=8, loc="upper left")
plt.show()
print(f"defaults:        Campus {d_campus:.3f}   Stadtmitte {d_stadt:.3f}")
print(f"tuned on Campus: Campus {res_campus.auc[i_c]:.3f}   Stadtmitte {res_stadt.auc[i_c]:.3f}")
print(f"best Stadtmitte: Campus {res_campus.auc[i_s]:.3f}   Stadtmitte {res_stadt.auc[i_s]:.3f}")
gain_c, gain_s = res_campus.auc[i_c] - d_campus, res_stadt.auc[i_c] - d_stadt
print(f"Tuning on Campus changes the Campus AUC by {gain_c:+.3f} and the held-out Stadtmitte "
      f"AUC by {gain_s:+.3f}.")

# %% [markdown]
# Read the gap between the two gains as the size of the overfit. The AUC is a mean over a
# handful of targets, each of which is kept or lost at a few crossings with other people, so
# a grid optimum on one sequence is largely fitted to its particular crossings; the cloud
# shows how loosely the two sequences' AUCs are tied across settings. Report the held-out
# sequence, and prefer a plateau to a spike (a setting whose grid neighbours are good too).
# Per-target numbers are in `res.per_sequence`; `04_hindsight_and_tuning` fits the noise
# parameters by gradient instead of by grid.
#
# The same sweep from the shell, with a results table and a heatmap PNG:
#
# ```bash
# mhekf sweep ../shared/data/mot15-tud/TUD-Campus/det/det.txt \
#     --gt ../shared/data/mot15-tud/TUD-Campus/gt/gt.txt --id 4 --init-from-gt \
#     --grid grid.json --heatmap meas_std_pos,accel_std_pos -o sweep_out
# ```
