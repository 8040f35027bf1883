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
# # 04 · Hindsight trajectories and gradient tuning
#
# Two things an online filter does not do by itself, both possible because the MHEKF is a
# pure JAX function of fixed-shape arrays:
#
# 1. **Hindsight.** Once the video is over, take the best final hypothesis, trace it back
#    through `parent` and `det_index` to the detection it absorbed in every frame, and run a
#    Rauch–Tung–Striebel smoother over exactly those measurements (`mhekf_jax.smooth`). A
#    fixed-lag variant does the same online, with a delay of L frames.
# 2. **Gradients.** The per-frame log normaliser Z_t sums to the sequence's log evidence, and
#    the tracking error against ground truth can be made smooth; `mhekf_jax.fit` runs Adam on
#    the log of the noise parameters with `jax.grad` through the whole scan. We compare it
#    with the grid sweep of `03_parameter_sweeps`.

# %%
import os
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

import mhekf_jax as mk
from mhekf_jax.analysis.fit import fit
from mhekf_jax.analysis.multi import pad_arrays
from mhekf_jax.analysis.smooth import smooth
from mhekf_jax.analysis.sweep import single_target, sweep
from mhekf_jax.core.detections import Detections
from mhekf_jax.data.groundtruth import load_groundtruth, mot_track_lengths
from mhekf_jax.eval import metrics
from mhekf_jax.viz.demo import DEMO_SCENARIO, DEMO_SEED

plt.rcParams.update({"figure.dpi": 72, "axes.grid": True, "grid.alpha": 0.3, "font.size": 9})

DATA = Path(os.environ.get("MHEKF_DATA", "../../shared/data"))
SMOKE = os.environ.get("MHEKF_NB_SMOKE") == "1"  # set by tests/test_notebooks.py: quick run

# %% [markdown]
# ## 1 · Hindsight on the quickstart's scene
#
# The quickstart's world is `DEMO_SEED` (11), a typical one (near the median of seeds 0–49),
# not one picked for this section. In `01_quickstart` the MAP box took two clutter boxes
# inside the occlusion and drifted off the hidden target (IoU down to 0.10) until it
# reappeared. The hindsight trajectory replays the history of the hypothesis that is best at
# the *end*, and smooths it with everything that came after as well as before.

# %%
dets, gt, world = mk.synthetic.make_scenario(DEMO_SCENARIO, DEMO_SEED, return_world=True)
params = mk.Params.default(dets.image_size)
out = mk.track(dets, params, capacity=32, init_box=gt[0])
hind = smooth(out, dets, params, init_box=gt[0])
lag10 = smooth(out, dets, params, init_box=gt[0], lag=10)
occ = np.flatnonzero(world.occluded)
estimates = {"filter (MAP)": (out.map_box, out.tracking, "tab:green"),
             "fixed lag, L = 10": (lag10.box, lag10.tracking, "tab:orange"),
             "hindsight (full smoother)": (hind.box, hind.tracking, "tab:red")}

lo, hi = max(occ.min() - 15, 0), min(occ.max() + 20, dets.num_frames)
fr = np.arange(lo, hi)
fig, axes = plt.subplots(1, 3, figsize=(11, 3.2), layout="constrained")
for k, name in enumerate(("centre x (px)", "centre y (px)")):
    ax = axes[k]
    ax.axvspan(occ.min(), occ.max(), color="0.85", lw=0)
    ax.plot(fr, gt[lo:hi, k], "k--", lw=1, label="ground truth")
    for label, (box, _, color) in estimates.items():
        ax.plot(fr, np.asarray(box)[lo:hi, k], color=color, lw=1.6, label=label)
    ax.set(xlabel="frame", ylabel=name)
axes[0].legend(fontsize=7)
for box, tracking, color in estimates.values():
    err = np.asarray(metrics.frame_scores(box, gt, tracking=tracking)[1])
    axes[2].plot(fr, np.minimum(err[lo:hi], 150), color=color, lw=1.6)
axes[2].axvspan(occ.min(), occ.max(), color="0.85", lw=0)
axes[2].set(xlabel="frame", ylabel="centre error (px)")
plt.show()
for label, (box, tracking, _) in estimates.items():
    m = metrics.evaluate(box, gt, tracking=tracking)
    print(f"{label:>26}: AUC {m['auc']:.3f}, frames lost {m['frames_lost']:.0f}")

# %% [markdown]
# What the hindsight trajectory absorbed inside the occlusion, from `SmoothResult.det_index`
# and the simulator's record of who produced each detection:

# %%
names = {0: "target", -1: "clutter"}
absorbed = [(t, int(hind.det_index[t])) for t in range(occ.min(), occ.max() + 1)
            if int(hind.det_index[t]) >= 0]
print("inside the occlusion, the traced hypothesis took: " + (", ".join(
    f"frame {t}: {names.get(int(world.det_source[t, d]), 'a look-alike')}"
    for t, d in absorbed) or "nothing (it only predicted)"))

# %% [markdown]
# The best final hypothesis took two clutter boxes inside the occlusion (frames 83 and 86),
# but the smoother also sees where the target reappears and bends the stretch toward it:
# inside the occlusion the centre error stays under about 15 px, where the filter's grows to
# about 40 px by the occlusion's end. In this world the filter loses no frame either, so
# hindsight turns a drift into a close track rather than repairing a loss. The fixed-lag
# version (online, ten frames late) is as close inside the occlusion, and over the whole
# sequence it scores higher than the full smoother here (AUC 0.868 against 0.859).
#
# Does hindsight help in general? The same scene type over 20 seeds, one vmapped call per
# estimator (the filter and the smoother run inside one `jit`, batched over the seeds):

# %%
seeds = range(6) if SMOKE else range(20)
worlds = [mk.synthetic.make_scenario(DEMO_SCENARIO, s) for s in seeds]
boxes, scores, valid, _ = pad_arrays([d for d, _ in worlds])
gts = np.stack([g for _, g in worlds])


@jax.jit
def filter_and_smooth(b, s, v, g):
    d = Detections(b, s, v, (640, 480))
    tr = mk.track(d, params, capacity=32, init_box=g[0])
    sm = smooth(tr, d, params, init_box=g[0])
    return (metrics.compute(tr.map_box, g, tracking=tr.tracking),
            metrics.compute(sm.box, g, tracking=sm.tracking))


t0 = time.perf_counter()
m_filter, m_smooth = jax.vmap(filter_and_smooth)(
    *(jnp.asarray(a, jnp.float32) for a in (boxes, scores)), jnp.asarray(valid),
    jnp.asarray(gts, jnp.float32))
print(f"{len(worlds)} seeds, filter + smoother: {time.perf_counter() - t0:.1f} s (compile "
      f"included); mean AUC filter {m_filter.auc.mean():.3f}, hindsight "
      f"{m_smooth.auc.mean():.3f}")

fig, ax = plt.subplots(figsize=(4.2, 4), layout="constrained")
ax.scatter(m_filter.auc, m_smooth.auc, s=25, color="tab:red")
for i, s in enumerate(seeds):
    ax.annotate(str(s), (m_filter.auc[i], m_smooth.auc[i]), fontsize=6, xytext=(3, -3),
                textcoords="offset points")
ax.plot([0, 1], [0, 1], color="0.6", lw=0.8)
ax.set(xlabel="success AUC, filter (MAP)", ylabel="success AUC, hindsight",
       xlim=(0, 1), ylim=(0, 1), title="one point per seed")
plt.show()

# %% [markdown]
# Hindsight moves up every point where the filter holds the target, by 0.01 to 0.09 (smoother
# boxes, and drifts inside the occlusion bent back, as in seed 11); most, by 0.07 to 0.09, in
# seeds 16, 10 and 8. It cannot repair a loss: in seed 9 the filter ends on a look-alike, the
# best final hypothesis's history is the look-alike's from the switch on, and smoothing it
# changes nothing; seed 0, lost as well with the default's 16 hypotheses (with all 32 slots
# live it holds the target, AUC 0.77), stays lost. A better tracker, not a better smoother,
# moves those points (with one motion regime, the defaults before issue 22, seeds 0 and 10
# were such losses too).
#
# ## 2 · Gradient tuning against the sweep (MOT15 TUD)
#
# The single-target protocol of `03_parameter_sweeps`: every ground-truth person of at
# least 40 frames, started from its first box; tune on TUD-Campus, report TUD-Stadtmitte.

# %%
TUD = DATA / "mot15-tud"


def targets(seq, min_frames=40):
    d = mk.load_detections(TUD / seq / "det/det.txt", image_size=(640, 480), fps=25)
    gt_file = TUD / seq / "gt/gt.txt"
    ids = [i for i, n in mot_track_lengths(gt_file).items() if n >= min_frames]
    return [single_target(d, load_groundtruth(gt_file, target_id=i, num_frames=len(d)))
            for i in ids]


campus, stadt = targets("TUD-Campus"), targets("TUD-Stadtmitte")
# Tuning in the SPEC's own parametrisation (absolute pixels and frames, no relative noise):
# the calibrated `Params.default` came from such a search, by `benchmarks/calibrate_defaults.py`.
default = mk.Params.spec_default((640, 480))

grid = {
    "meas_std_pos": [2.0, 3.0, 4.0, 6.0, 8.0, 12.0],
    "accel_std_pos": [0.05, 0.1, 0.2, 0.4, 0.8, 1.6],
    "meas_std_size": [8.0, 16.0, 32.0, 64.0, 128.0],
    "clutter_density": [1e-11, 1e-10, 1e-9, 1e-8, 1e-7, 1e-6, 1e-5],
}
if SMOKE:
    grid = {k: v[::3] for k, v in grid.items()}
grid_res = sweep(campus, grid=grid, capacity=16, base=default)
print(f"grid sweep: {len(grid_res)} settings x {len(campus)} targets in "
      f"{grid_res.timing['total_s']:.1f} s; best Campus AUC {grid_res.best()['auc']:.3f}")

# %% [markdown]
# Two objectives for `fit`, both by Adam on log-parameters (the same four fields the grid
# spans, plus the size noise and the birth velocity spread):
#
# * **evidence**: maximise Σ_t E_t (`Track.frame_log_evidence`), the log likelihood of the
#   detections under the filter's own model of every object — needs no ground truth. The clutter density κ stays out of it: κ is the
#   normaliser of the clutter distribution, and the evidence is unbounded in it;
# * **tracking loss**: a smooth distance of the mixture box to the ground truth (centre
#   distance + 1 − IoU) — supervised, like the grid search's AUC.
#
# One step = one forward and one backward pass of the filter per target.

# %%
FIELDS = ("meas_std_pos", "accel_std_pos", "meas_std_size", "clutter_density",
          "accel_std_size", "init_vel_std")
STEPS = 4 if SMOKE else 60
common = dict(steps=STEPS, learning_rate=0.2, capacity=16, init_box=[c.init_box for c in campus])
fits = {
    "evidence": fit([c.dets for c in campus], default,
                    fields=[f for f in FIELDS if f != "clutter_density"], **common),
    "tracking loss": fit([c.dets for c in campus], default, gt=[c.gt for c in campus],
                         fields=FIELDS, **common),
}
for name, f in fits.items():
    print(f"fit on {name}: {f.num_evaluations} evaluations in {f.timing['total_s']:.1f} s "
          f"(compile {f.timing['compile_s']:.1f} s), best iterate {f.best_step}")


# %% [markdown]
# Every iterate of a fit is a `Params`; stacked, they are one more batched grid, so the AUC
# of the whole optimisation path comes from one `sweep` call. Below: the best Campus AUC
# found so far against the number of filter runs spent — for the grid in random order
# (median and range over 50 orders) and for the two fits.

# %%
def iterates(f):
    n = len(f.loss)
    batch = jax.tree.map(lambda x: jnp.broadcast_to(x, (n,)), default)
    return batch.replace(**{k: jnp.asarray(v, jnp.float32) for k, v in f.history.items()})


path_auc = {name: sweep(campus, grid=iterates(f), capacity=16).auc for name, f in fits.items()}

rng = np.random.default_rng(0)
n_grid = len(grid_res)
orders = np.stack([np.maximum.accumulate(grid_res.auc[rng.permutation(n_grid)])
                   for _ in range(50)])
runs = np.arange(1, n_grid + 1) * len(campus)
fig, ax = plt.subplots(figsize=(8, 3.6), layout="constrained")
ax.fill_between(runs, orders.min(0), orders.max(0), color="tab:blue", alpha=0.2, lw=0)
ax.plot(runs, np.median(orders, 0), color="tab:blue", label="grid sweep, random order")
for (name, auc), color in zip(path_auc.items(), ("tab:purple", "tab:red"), strict=True):
    k = np.arange(1, len(auc) + 1) * len(campus)
    ax.plot(k, np.maximum.accumulate(auc), color=color, lw=2, label=f"fit: {name}")
    ax.plot(k, auc, color=color, lw=0.7, alpha=0.6)
ax.axhline(grid_res.best()["auc"], color="tab:blue", ls=":", lw=1, label="grid optimum")
ax.set(xscale="log", xlabel="filter runs (one target each; a fit step also runs backward)",
       ylabel="best Campus AUC so far", ylim=(0.2, 0.75))
ax.legend(fontsize=8, loc="lower right")
plt.show()

# %% [markdown]
# Then the check that matters: each tuned setting on Stadtmitte, untouched.

# %%
candidates = {"defaults": default,
              "grid optimum": grid_res.params._replace(
                  **{k: v[grid_res.best()["index"]] for k, v in grid_res.params._asdict().items()}),
              "fit: evidence": fits["evidence"].params,
              "fit: tracking loss": fits["tracking loss"].params}
batch = jax.tree.map(lambda *xs: jnp.stack(xs), *candidates.values())
auc_c = sweep(campus, grid=batch, capacity=16).auc
auc_s = sweep(stadt, grid=batch, capacity=16).auc

fig, ax = plt.subplots(figsize=(7, 2.8), layout="constrained")
y = np.arange(len(candidates))
ax.barh(y - 0.2, auc_c, 0.4, color="tab:blue", label="TUD-Campus (tuned on)")
ax.barh(y + 0.2, auc_s, 0.4, color="tab:orange", label="TUD-Stadtmitte (held out)")
for i in range(len(y)):
    ax.text(auc_c[i] + 0.005, y[i] - 0.2, f"{auc_c[i]:.3f}", va="center", fontsize=7)
    ax.text(auc_s[i] + 0.005, y[i] + 0.2, f"{auc_s[i]:.3f}", va="center", fontsize=7)
ax.set_yticks(y, list(candidates))
ax.invert_yaxis()
ax.set(xlabel="success AUC (mean over targets)", xlim=(0, 0.8))
ax.legend(fontsize=8, loc="upper right")
plt.show()
for name, p in candidates.items():
    print(f"{name:>19}: " + ", ".join(f"{k} {float(getattr(p, k)):.3g}" for k in FIELDS))

# %%
fit_best = float(np.max(path_auc["tracking loss"]))
fit_runs = (int(np.argmax(path_auc["tracking loss"])) + 1) * len(campus)
median = np.median(orders, 0)
reach = np.flatnonzero(median >= fit_best)
print(f"supervised fit: best Campus AUC {fit_best:.3f} after {fit_runs} filter runs (plus "
      f"as many backward passes), run one step after another")
print("grid in random order (median): " + (
    f"the same AUC after {runs[reach[0]]} filter runs" if reach.size else
    f"never reaches it (best {median[-1]:.3f})") +
      f"; all {runs[-1]} runs of the grid took {grid_res.timing['run_s']:.1f} s batched")

# %% [markdown]
# What the plots say. Maximising the evidence, which counts every object since issue 22
# (`Track.frame_log_evidence`: the target, the context objects and clutter), buys AUC here
# without a label: on Campus 0.58, above the defaults, and on Stadtmitte, untouched, 0.43
# from 0.34, more than the grid optimum carries over (0.39). The supervised fit climbs on
# Campus, even though the discrete choices (which child survives) give no gradient, but on
# this four-to-six-parameter problem it is no cheaper than sampling the grid at random (a
# sweep's runs are batched into one compiled program, a fit's steps are sequential), and its
# setting does not carry over to Stadtmitte (0.18). Held-out numbers are the ones to report.
