"""Real-data evaluation of the MHEKF against baselines (issue 5), plus the sweep timing.

Writes ``benchmarks/results/eval_real.md`` (tables, the command, timings and machine load),
``eval_real.json`` (every number) and ``eval_real_success.png`` (success plots); detections of
the image sequences are cached as `Detections` files in ``benchmarks/results/eval_real_dets/``.

Sections:

1. MOT15 TUD-Campus / TUD-Stadtmitte, single-target protocol: for each ground-truth id present
   in >= 40 frames, start from its first ground-truth box (``init_box``) on the frames it spans;
   every detection of the frame is a measurement (the other people are real distractors).
2. Tuning on TUD-Campus only: a 10,000-setting sweep (`mhekf_jax.sweep`) over the five
   Campus targets; the chosen setting is the one with the best *neighbourhood* mean AUC (the
   setting and its grid neighbours, one step along each axis), a rule fixed before looking at
   Stadtmitte, which is then reported untouched. The plain argmax is reported beside it.
3. Sweep timing: 10,000 settings on one 71-frame TUD-Campus target, compile included.
4. The synthetic presets, 20 seeds each (default parameters).
   A diagnostic (not a result) then sweeps the same grid on Stadtmitte, to tell whether the
   gap there is one of parameters (the test-tuned best, the correlation of the two
   sequences' AUC over the grid).
5. OTB Crossing, OTB Soccer, DAVIS breakdance and bmx-trees with the offline OpenCV detectors
   of `mhekf_jax.detect` (HOG people; Haar faces for Soccer), init at the first GT box.

Run from the repository root::

    python benchmarks/eval_real.py            # everything (about 10 min on 2 cores)
    python benchmarks/eval_real.py --quick    # smoke run: 2 seeds, small sweep, no files
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

T_START = time.perf_counter()  # before jax and mhekf_jax are imported (cold-start timing)
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import jax  # noqa: E402
from protocol import padded  # noqa: E402

import mhekf_jax as mk  # noqa: E402
from mhekf_jax import metrics  # noqa: E402
from mhekf_jax.analysis.sweep import METRICS, SweepCase, single_target, sweep  # noqa: E402
from mhekf_jax.data.groundtruth import load_groundtruth, mot_track_lengths  # noqa: E402
from mhekf_jax.eval import baselines  # noqa: E402
from mhekf_jax.io import atomic_path, atomic_write_text, load_detections  # noqa: E402

DATA = ROOT.parent / "shared" / "data"
if not DATA.exists():
    DATA = Path("/work/shared/data")
RESULTS = ROOT / "benchmarks" / "results"
CAPACITY = 16
MIN_FRAMES = 40
TRACKERS = ("raw", "nearest", "kf", "sort", "mhekf-paper", "mhekf-pda", "mhekf-pda-tuned", "oracle")

# The Campus tuning grid: 5 * 5 * 4 * 4 * 5 * 5 = 10,000 settings (pixels, frames).
TUNING_GRID = {
    "meas_std_pos": [2.0, 3.0, 4.0, 6.0, 8.0],
    "meas_std_size": [8.0, 16.0, 32.0, 64.0, 128.0],
    "accel_std_pos": [0.05, 0.1, 0.2, 0.4],
    "accel_std_size": [0.05, 0.1, 0.25, 0.5],
    "clutter_density": [1e-10, 1e-9, 1e-8, 1e-7, 1e-6],
    "init_vel_std": [0.5, 1.0, 2.0, 4.0, 8.0],
}
QUICK_GRID = {
    "meas_std_pos": [3.0, 6.0],
    "meas_std_size": [16.0, 32.0],
    "accel_std_pos": [0.1, 0.4],
    "clutter_density": [1e-9, 1e-7],
}

IMAGE_SEQUENCES = {  # name: (frames glob, gt path, detector, query, resize)
    "OTB Crossing": ("otb-crossing/img", "otb-crossing/groundtruth_rect.txt", "hog", "person", 3.0),
    "OTB Soccer": ("otb-soccer/img", "otb-soccer/groundtruth_rect.txt", "haar-face", "face", None),
    "DAVIS breakdance": (
        "davis2016/JPEGImages/480p/breakdance",
        "davis2016/Annotations/480p/breakdance",
        "hog",
        "person",
        None,
    ),
    "DAVIS bmx-trees": (
        "davis2016/JPEGImages/480p/bmx-trees",
        "davis2016/Annotations/480p/bmx-trees",
        "hog",
        "person",
        None,
    ),
}


def log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def load_avg() -> list[float]:
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except OSError:
        return []


# -- running trackers --------------------------------------------------------------------------


def run_tracker(name: str, case: SweepCase, tuned: mk.Params | None, shape):
    d, g, box = case
    if name == "oracle":
        return baselines.oracle(d, g, init_box=box)
    if name in ("raw", "nearest", "sort"):
        return baselines.run_baseline(name, d, init_box=box)
    t = d.num_frames
    dp = padded(d, *shape)
    if name == "mhekf-pda-tuned":
        out = baselines.mhekf(dp, tuned, capacity=CAPACITY, assoc="pda", init_box=box)
    else:
        out = baselines.run_baseline(name, dp, init_box=box, capacity=CAPACITY)
    return jax.tree.map(lambda a: a[:t], out)


def score_cases(cases: list[SweepCase], trackers, tuned=None) -> dict:
    """Per tracker: per-case metrics, their mean, and the mean success curve."""
    out = {}
    shape = (max(c.dets.num_frames for c in cases), max(c.dets.max_detections for c in cases))
    for name in trackers:
        per, curves = [], []
        for case in cases:
            res = run_tracker(name, case, tuned, shape)
            m = metrics.evaluate(res, case.gt)
            per.append(m)
            curves.append(
                np.asarray(
                    metrics.success_curve(
                        np.asarray(res.map_box, np.float64),
                        case.gt,
                        tracking=np.asarray(res.tracking),
                    )
                )
            )
        out[name] = {
            "mean": {k: float(np.mean([p[k] for p in per])) for k in METRICS},
            "per_case": per,
            "curve": np.mean(curves, axis=0).tolist(),
        }
    return out


# -- data --------------------------------------------------------------------------------------


def tud_cases(seq: str) -> tuple[list[SweepCase], list[int]]:
    root = DATA / "mot15-tud" / seq
    dets = load_detections(root / "det" / "det.txt", image_size=(640, 480), fps=25)
    gt_path = root / "gt" / "gt.txt"
    ids = [i for i, n in mot_track_lengths(gt_path).items() if n >= MIN_FRAMES]
    cases = [
        single_target(dets, load_groundtruth(gt_path, target_id=i, num_frames=dets.num_frames))
        for i in ids
    ]
    return cases, ids


def image_sequence_cases(quick: bool) -> tuple[dict, dict]:
    """Detections (cached npz) + GT for the OTB / DAVIS sequences; status per sequence."""
    status, cases = {}, {}
    try:
        from mhekf_jax.detect import detect_frames, make_detector
    except ImportError as e:
        return {k: f"mhekf_jax.detect not available ({e})" for k in IMAGE_SEQUENCES}, {}
    cache = RESULTS / "eval_real_dets"
    for name, (frames_dir, gt_rel, det_name, query, resize) in IMAGE_SEQUENCES.items():
        files = sorted((DATA / frames_dir).glob("*.jpg"))
        if not files:
            status[name] = f"no frames in {DATA / frames_dir}"
            continue
        gt = load_groundtruth(DATA / gt_rel, num_frames=len(files))
        path = cache / (name.lower().replace(" ", "_") + f"_{det_name}.npz")
        if path.exists():
            dets = load_detections(path)
            status[name] = (
                f"{det_name} (query {query!r}, resize {resize}) detections loaded from the "
                f"cache {path.relative_to(ROOT)} (delete it to rerun the detector)"
            )
        elif quick:
            status[name] = "skipped in --quick (no cached detections)"
            continue
        else:
            from PIL import Image

            first = np.asarray(Image.open(files[0]).convert("RGB"))
            size = (first.shape[1], first.shape[0])
            detector = make_detector(det_name, query, resize=resize)
            t0 = time.perf_counter()
            frames = (np.asarray(Image.open(f).convert("RGB")) for f in files)
            dets = detect_frames(
                frames,
                detector,
                image_size=size,
                fps=30.0,
                num_frames=len(files),
                progress=False,
                out_path=path,
            )
            status[name] = (
                f"{det_name} (query {query!r}, resize {resize}) run in "
                f"{time.perf_counter() - t0:.0f} s, cached in "
                f"{path.relative_to(ROOT)}"
            )
        log(f"{name}: {status[name]}")
        cases[name] = single_target(dets, gt)
    return status, cases


# -- tuning ------------------------------------------------------------------------------------


def neighbourhood_mean(values: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """Mean of each grid point and its one-step neighbours along every axis (edges: fewer)."""
    v = values.reshape(shape)
    total, count = v.copy(), np.ones_like(v)
    for ax in range(v.ndim):
        for step in (-1, 1):
            shifted = np.full_like(v, np.nan)
            src = [slice(None)] * v.ndim
            dst = [slice(None)] * v.ndim
            if step == 1:
                src[ax], dst[ax] = slice(1, None), slice(None, -1)
            else:
                src[ax], dst[ax] = slice(None, -1), slice(1, None)
            shifted[tuple(dst)] = v[tuple(src)]
            ok = np.isfinite(shifted)
            total += np.where(ok, shifted, 0.0)
            count += ok
    return (total / count).reshape(-1)


def tune_on_campus(campus: list[SweepCase], grid: dict) -> dict:
    base = mk.Params.spec_default((640, 480))
    log(
        f"tuning sweep: {int(np.prod([len(v) for v in grid.values()]))} settings x "
        f"{len(campus)} Campus targets, load {load_avg()}"
    )
    load0 = load_avg()
    res = sweep(campus, None, grid, capacity=CAPACITY, assoc="pda", base=base)
    shape = tuple(len(v) for v in grid.values())
    smooth = neighbourhood_mean(res.auc, shape)
    pick = int(np.argmax(smooth))
    arg = res.best("auc")
    log(
        f"  done in {res.timing['total_s']:.1f} s; robust pick auc {res.auc[pick]:.3f}, "
        f"argmax {arg['auc']:.3f}"
    )
    return {
        "result": res,
        "grid": grid,
        "timing": {**res.timing, "load_before": load0, "load_after": load_avg()},
        "robust": {
            "index": pick,
            "setting": res.settings[pick],
            "neighbourhood_auc": float(smooth[pick]),
            **{m: float(res.metric(m)[pick]) for m in METRICS},
        },
        "argmax": arg,
        "fraction_ge_055": float(np.mean(res.auc >= 0.55)),
    }


def transfer_diagnostic(campus_res, stadt: list[SweepCase], grid: dict) -> dict:
    """Stadtmitte over the tuning grid: does Campus AUC predict it? (Looks at the test set.)"""
    res = sweep(
        stadt, None, grid, capacity=CAPACITY, assoc="pda", base=mk.Params.spec_default((640, 480))
    )
    both = np.minimum(campus_res.auc, res.auc)
    j = int(np.argmax(both))
    best = res.best("auc")
    return {
        "sweep_s": res.timing["total_s"],
        "pearson_campus_vs_stadtmitte": float(np.corrcoef(campus_res.auc, res.auc)[0, 1]),
        "stadtmitte_best": {**best, "campus_auc": float(campus_res.auc[best["index"]])},
        "best_of_min_both": {
            "setting": res.settings[j],
            "campus_auc": float(campus_res.auc[j]),
            "stadtmitte_auc": float(res.auc[j]),
        },
        "fraction_stadtmitte_ge_055": float(np.mean(res.auc >= 0.55)),
        "fraction_both_ge_055": float(np.mean(both >= 0.55)),
    }


def timing_benchmark(quick: bool) -> dict:
    """10,000 settings on one 71-frame Campus target, timed in a fresh Python process.

    The child process times from before ``import mhekf_jax`` to the results on the host, so
    the number includes imports, loading, tracing and compilation: a cold start.
    """
    import subprocess

    load0 = load_avg()
    cmd = [sys.executable, str(Path(__file__).resolve()), "--timing-child"]
    if quick:
        cmd.append("--quick")
    proc = subprocess.run(cmd, capture_output=True, text=True, check=True)
    child = json.loads(proc.stdout.strip().splitlines()[-1])
    return {**child, "load_before": load0, "load_after": load_avg()}


def timing_child(quick: bool) -> int:
    """Body of the timing process (see `timing_benchmark`); prints one JSON line."""
    campus, _ = tud_cases("TUD-Campus")
    full = [c for c in campus if c.dets.num_frames == 71][0]
    grid = QUICK_GRID if quick else TUNING_GRID
    t0 = time.perf_counter()
    res = sweep(full.dets, full.gt, grid, capacity=CAPACITY, init_box=full.init_box)
    wall = time.perf_counter() - t0
    print(
        json.dumps(
            {**res.timing, "sweep_call_s": wall, "cold_wall_s": time.perf_counter() - T_START}
        )
    )
    return 0


# -- report ------------------------------------------------------------------------------------


def table(groups: dict, trackers, title: str) -> list[str]:
    lines = [
        f"### {title}",
        "",
        "| sequence | n | " + " | ".join(trackers) + " |",
        "|---|---|" + "---|" * len(trackers),
    ]
    for metric, label in (("auc", "AUC"), ("precision20", "P@20"), ("mean_iou", "mIoU")):
        for seq, res in groups.items():
            n = len(next(iter(res.values()))["per_case"])
            best = max(res[t]["mean"][metric] for t in trackers if t != "oracle")
            cells = []
            for t in trackers:
                v = res[t]["mean"][metric]
                s = f"{v:.3f}"
                cells.append(f"**{s}**" if t != "oracle" and v == best else s)
            lines.append(f"| {seq} {label} | {n} | " + " | ".join(cells) + " |")
    lines.append("")
    return lines


def success_plots(groups: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(groups)
    cols = 4
    rows = (n + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 3.2 * rows), squeeze=False)
    thr = metrics.THRESHOLDS
    for ax, (seq, res) in zip(axes.flat, groups.items(), strict=False):
        for t, r in res.items():
            style = "--" if t == "oracle" else "-"
            ax.plot(thr, r["curve"], style, label=f"{t} [{r['mean']['auc']:.2f}]", lw=1.2)
        ax.set_title(seq, fontsize=9)
        ax.set_xlabel("IoU threshold", fontsize=8)
        ax.set_ylabel("success rate", fontsize=8)
        ax.set_ylim(0, 1)
        ax.legend(fontsize=6, loc="lower left")
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    fig.suptitle("Success plots (legend: AUC)", fontsize=10)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="smoke run, writes nothing")
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--skip-images", action="store_true", help="skip OTB / DAVIS")
    ap.add_argument("--timing-child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.timing_child:
        return timing_child(args.quick)
    seeds = 2 if args.quick else args.seeds
    grid = QUICK_GRID if args.quick else TUNING_GRID
    command = "python benchmarks/eval_real.py " + " ".join(
        argv if argv is not None else sys.argv[1:]
    )
    started = time.time()
    report: dict = {
        "command": command.strip(),
        "started": datetime.datetime.now().isoformat(timespec="seconds"),
        "machine": {
            "cpus": os.cpu_count(),
            "platform": platform.platform(),
            "jax": jax.__version__,
            "devices": [str(d) for d in jax.devices()],
            "load_at_start": load_avg(),
        },
    }

    # 1-2. TUD, tuning on Campus
    campus, campus_ids = tud_cases("TUD-Campus")
    stadt, stadt_ids = tud_cases("TUD-Stadtmitte")
    tuning = tune_on_campus(campus, grid)
    tuned = mk.Params.spec_default((640, 480)).replace(**tuning["robust"]["setting"])
    argmax_params = mk.Params.spec_default((640, 480)).replace(**tuning["argmax"]["setting"])
    log("scoring TUD")
    tud = {
        "TUD-Campus": score_cases(campus, TRACKERS, tuned),
        "TUD-Stadtmitte": score_cases(stadt, TRACKERS, tuned),
    }
    argmax_scores = {
        seq: score_cases(cases, ["mhekf-pda-tuned"], argmax_params)["mhekf-pda-tuned"]["mean"]
        for seq, cases in (("TUD-Campus", campus), ("TUD-Stadtmitte", stadt))
    }

    log("transfer diagnostic: the same grid on Stadtmitte")
    diag = transfer_diagnostic(tuning["result"], stadt, grid)

    # 3. timing
    log("timing: 10,000 settings on one 71-frame Campus target, fresh process")
    timing = timing_benchmark(args.quick)
    log(
        f"  {timing['cold_wall_s']:.1f} s cold (sweep call {timing['sweep_call_s']:.1f} s, "
        f"compile {timing['compile_s']:.1f} s)"
    )

    # 4. synthetic presets
    log(f"synthetic presets, {seeds} seeds")
    synth = {}
    for preset in mk.synthetic.PRESETS:
        cases = []
        for seed in range(seeds):
            d, g = mk.synthetic.make_scenario(preset, seed=seed)
            cases.append(SweepCase(d, g, g[0]))
        synth[f"synthetic {preset}"] = score_cases(
            cases, [t for t in TRACKERS if t != "mhekf-pda-tuned"]
        )

    # 5. OTB / DAVIS
    images, image_status = {}, {}
    if not args.skip_images:
        image_status, img_cases = image_sequence_cases(args.quick)
        for name, case in img_cases.items():
            images[name] = score_cases([case], [t for t in TRACKERS if t != "mhekf-pda-tuned"])

    report.update(
        tud_targets={"TUD-Campus": campus_ids, "TUD-Stadtmitte": stadt_ids},
        tud=tud,
        tuning={k: v for k, v in tuning.items() if k != "result"},
        tuned_argmax_scores=argmax_scores,
        transfer_diagnostic=diag,
        sweep_timing=timing,
        synthetic=synth,
        image_sequences=images,
        image_status=image_status,
        elapsed_s=time.time() - started,
        load_at_end=load_avg(),
    )
    if args.quick:
        print(
            json.dumps(
                {s: {t: r["mean"]["auc"] for t, r in res.items()} for s, res in tud.items()},
                indent=1,
            )
        )
        return 0

    RESULTS.mkdir(parents=True, exist_ok=True)
    atomic_write_text(RESULTS / "eval_real.json", json.dumps(report, indent=1, default=float))
    success_plots({**tud, **synth, **images}, RESULTS / "eval_real_success.png")
    atomic_write_text(
        RESULTS / "eval_real.md",
        markdown(report, tud, synth, images, tuning, timing, argmax_scores, image_status, diag),
    )
    log(f"wrote {RESULTS / 'eval_real.md'} in {time.time() - started:.0f} s")
    return 0


def markdown(report, tud, synth, images, tuning, timing, argmax_scores, image_status, diag) -> str:
    m = report["machine"]
    tt = tuning["timing"]
    rb, am = tuning["robust"], tuning["argmax"]
    setting = ", ".join(f"{k}={v:g}" for k, v in rb["setting"].items())
    am_setting = ", ".join(f"{k}={v:g}" for k, v in am["setting"].items())
    lines = [
        "# Real-data evaluation (issue 5)",
        "",
        f"Made by `{report['command']}` on {report['started']} ({m['cpus']} CPUs, "
        f"{m['platform']}, JAX {m['jax']}, devices {m['devices']}); load average at start "
        f"{m['load_at_start']}, at end {report['load_at_end']} (the machine is shared with "
        f"other test runs). Total {report['elapsed_s']:.0f} s.",
        "",
        "Metrics (OTB conventions, `mhekf_jax.metrics`): success AUC (mean of the success "
        "curve at IoU thresholds 0:0.05:1), precision at 20 px, mean IoU. Frames where a "
        "tracker does not track count as failures; frames without ground truth are left out. "
        f"All trackers start from the first ground-truth box. MHEKF capacity {CAPACITY}. "
        "`mhekf-*` use `Params.default(image_size)` unless tuned; `oracle` takes, each frame, "
        "the detection of best IoU with the ground truth (holding its last box when none "
        "overlaps): the ceiling of a tracker that reports detection boxes (a filter can pass "
        "it by smoothing and by coasting through missed detections).",
        "",
        "## MOT15 TUD (real Faster R-CNN detections)",
        "",
        f"Single-target protocol: every ground-truth id present in >= {MIN_FRAMES} frames "
        f"(Campus ids {report['tud_targets']['TUD-Campus']}, Stadtmitte ids "
        f"{report['tud_targets']['TUD-Stadtmitte']}), started from its first ground-truth "
        "box on the frames it spans; all detections of a frame are measurements. Values are "
        "means over the targets (n).",
        "",
        *table(tud, TRACKERS, "TUD, mean over targets"),
        "Per target AUC:",
        "",
    ]
    for seq, res in tud.items():
        ids = report["tud_targets"][seq]
        lines.append(f"| {seq} id | " + " | ".join(str(i) for i in ids) + " |")
        lines.append("|---|" + "---|" * len(ids))
        for t in TRACKERS:
            lines.append(
                f"| {t} | " + " | ".join(f"{p['auc']:.2f}" for p in res[t]["per_case"]) + " |"
            )
        lines.append("")
    lines += [
        "### Tuning (TUD-Campus only; Stadtmitte untouched)",
        "",
        f"`mhekf_jax.analysis.sweep.sweep` over the five Campus targets at once: "
        f"{tt['num_settings']:,} settings (grid below, `assoc='pda'`, capacity {CAPACITY}) "
        f"x {tt['num_sequences']} sequences padded to {tt['num_frames']} frames, in "
        f"{tt['total_s']:.1f} s ({tt['compile_s']:.1f} s compile, {tt['num_chunks']} chunks of "
        f"{tt['chunk_size']}; load {tt['load_before']} -> {tt['load_after']}). "
        f"{100 * tuning['fraction_ge_055']:.1f} % of the settings reach Campus AUC >= 0.55.",
        "",
        "Grid: " + "; ".join(f"`{k}` {v}" for k, v in tuning["grid"].items()),
        "",
        "Selection rule (fixed before Stadtmitte was scored): the setting with the best mean "
        "AUC over itself and its one-step grid neighbours, which prefers a plateau to a spike.",
        "",
        f"- **chosen** (`mhekf-pda-tuned` above): {setting}; Campus AUC {rb['auc']:.3f} "
        f"(neighbourhood {rb['neighbourhood_auc']:.3f}), Stadtmitte AUC "
        f"{tud['TUD-Stadtmitte']['mhekf-pda-tuned']['mean']['auc']:.3f}.",
        f"- plain argmax, for comparison: {am_setting}; Campus AUC "
        f"{argmax_scores['TUD-Campus']['auc']:.3f}, Stadtmitte AUC "
        f"{argmax_scores['TUD-Stadtmitte']['auc']:.3f}.",
        "",
        "Reference (issue 5, a direct implementation at default-like parameters): MHEKF mean "
        "AUC about 0.47 Campus / 0.38 Stadtmitte, nearest 0.35 / 0.31, oracle 0.63 / 0.65.",
        "",
        "### Diagnostic: does Campus tuning transfer? (uses Stadtmitte; not a result)",
        "",
        f"The same {tt['num_settings']:,}-setting grid swept on the nine Stadtmitte targets "
        f"({diag['sweep_s']:.0f} s). Pearson correlation of the two sequences' mean AUC over "
        f"the grid: **{diag['pearson_campus_vs_stadtmitte']:.2f}**. The best setting *for "
        f"Stadtmitte* reaches {diag['stadtmitte_best']['auc']:.3f} there (Campus "
        f"{diag['stadtmitte_best']['campus_auc']:.3f}); only "
        f"{100 * diag['fraction_stadtmitte_ge_055']:.1f} % of the settings reach 0.55 on "
        f"Stadtmitte and {100 * diag['fraction_both_ge_055']:.2f} % on both (best of the two's "
        f"minimum: Campus {diag['best_of_min_both']['campus_auc']:.3f}, Stadtmitte "
        f"{diag['best_of_min_both']['stadtmitte_auc']:.3f}). So tuning on Campus cannot find "
        "the settings that are good on Stadtmitte (they are poor on Campus), and even tuned "
        f"on itself Stadtmitte reaches only {diag['stadtmitte_best']['auc']:.2f}. Its losses "
        "are identity switches onto people who cross the target, which a single-target "
        "filter with no appearance cue and no exclusion (in SORT the other tracks claim "
        "their detections) keeps making.",
        "",
        "## Sweep timing",
        "",
        f"{timing['num_settings']:,} settings on one TUD-Campus target spanning all "
        f"{timing['num_frames']} frames (M = {timing['max_detections']}, capacity "
        f"{timing['capacity']}, float32) as one compiled vmapped computation, timed in a "
        f"fresh Python process: **{timing['cold_wall_s']:.1f} s from process start (imports, "
        f"loading the files, tracing and compilation included)**; the `sweep` call itself "
        f"{timing['sweep_call_s']:.1f} s ({timing['compile_s']:.1f} s compile, "
        f"{timing['run_s']:.1f} s run, {timing['num_chunks']} chunks of "
        f"{timing['chunk_size']} on {timing['num_devices']} {timing['backend']} device). "
        f"Target: < 60 s. Load average {timing['load_before']} before, "
        f"{timing['load_after']} after (2 cores shared with other engineers' runs). The "
        f"tuning sweep above (the same 10,000 settings on all five Campus targets) took "
        f"{tt['total_s']:.1f} s.",
        "",
        "## Synthetic presets",
        "",
        *table(
            synth,
            [t for t in TRACKERS if t != "mhekf-pda-tuned"],
            "`mhekf_jax.data.synthetic` presets, mean over seeds (n), default parameters",
        ),
        "## OTB and DAVIS with the offline detectors",
        "",
    ]
    for name, st in image_status.items():
        lines.append(f"- {name}: {st}")
    lines.append("")
    if images:
        lines += table(
            images,
            [t for t in TRACKERS if t != "mhekf-pda-tuned"],
            "One target per sequence, default parameters",
        )
    lines += ["![success plots](eval_real_success.png)", ""]
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
