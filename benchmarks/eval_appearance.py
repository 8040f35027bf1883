"""Appearance term on real sequences (issue 6 part 4): OTB Soccer and DAVIS breakdance.

The cached offline OpenCV detections of ``benchmarks/eval_real.py`` (Haar faces on Soccer, HOG
people on breakdance, in ``benchmarks/results/eval_real_dets/``) get an 8x8x8 HSV colour
histogram per box (`mhekf_jax.analysis.appearance.color_histograms`); the MHEKF (pda, capacity 16,
default parameters, init at the first ground-truth box) then runs with
``appearance_weight`` in {0, 2, 5, 10} (``template_rate`` 0.1). Weight 0 is checked to be
bit-identical to the run without embeddings.

Diagnostics beside AUC / P@20 / mIoU: how often the detector fires on the target at all
(a used detection with IoU >= 0.5 with the ground truth), and the mean cosine similarity of
on-target and off-target detections to the first frame's ground-truth crop (is the colour
histogram able to tell the target from its look-alikes?).

Writes ``benchmarks/results/eval_appearance.md`` and ``eval_appearance.json``. Run from the
repository root::

    python benchmarks/eval_appearance.py
"""

from __future__ import annotations

import datetime
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import cv2  # noqa: E402
import jax  # noqa: E402

import mhekf_jax as mk  # noqa: E402
from mhekf_jax import metrics  # noqa: E402
from mhekf_jax.analysis import appearance  # noqa: E402
from mhekf_jax.analysis.sweep import single_target  # noqa: E402
from mhekf_jax.data.groundtruth import load_groundtruth  # noqa: E402
from mhekf_jax.io import atomic_write_text, load_detections  # noqa: E402

DATA = ROOT.parent / "shared" / "data"
if not DATA.exists():
    DATA = Path("/work/shared/data")
RESULTS = ROOT / "benchmarks" / "results"
CAPACITY = 16
WEIGHTS = (0.0, 2.0, 5.0, 10.0)
TEMPLATE_RATE = 0.1
BINS, SPACE = 8, "hsv"
SEQUENCES = {  # name: (frames dir, gt path, cached detections)
    "OTB Soccer": ("otb-soccer/img", "otb-soccer/groundtruth_rect.txt", "otb_soccer_haar-face.npz"),
    "DAVIS breakdance": (
        "davis2016/JPEGImages/480p/breakdance",
        "davis2016/Annotations/480p/breakdance",
        "davis_breakdance_hog.npz",
    ),
}


def log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def diagnostics(case, files) -> dict:
    """Detector hit rate and colour separability of on- vs off-target detections."""
    d, gt = case.dets, case.gt
    p = mk.Params.default(d.image_size)
    used = np.asarray(d.valid) & (np.asarray(d.scores) >= float(p.score_threshold))
    ious = np.asarray(metrics.iou(np.asarray(d.boxes), gt[:, None, :]))
    ious = np.where(used, np.nan_to_num(ious, nan=0.0), 0.0)
    present = np.isfinite(gt).all(-1)
    on = used & (ious >= 0.5)
    off = used & (ious < 0.1)
    ref = appearance.crop_histogram(
        cv2.imread(str(files[0])), case.init_box, bins=BINS, space=SPACE
    )
    e = np.asarray(d.embeddings)
    cos = e @ ref
    return {
        "frames": int(d.num_frames),
        "gt_frames": int(present.sum()),
        "used_detections": int(used.sum()),
        "frames_with_any_used_detection": int(used.any(-1).sum()),
        "frames_with_on_target_detection": int(on.any(-1).sum()),
        "on_target_rate": float(on.any(-1)[present].mean()),
        "on_target_detections": int(on.sum()),
        "off_target_detections": int(off.sum()),
        "mean_cos_to_first_gt_on_target": float(cos[on].mean()) if on.any() else None,
        "mean_cos_to_first_gt_off_target": float(cos[off].mean()) if off.any() else None,
    }


def evaluate_sequence(name: str) -> dict:
    frames_dir, gt_rel, det_file = SEQUENCES[name]
    files = sorted((DATA / frames_dir).glob("*.jpg"))
    dets = load_detections(RESULTS / "eval_real_dets" / det_file)
    gt = load_groundtruth(DATA / gt_rel, num_frames=len(files))
    t0 = time.perf_counter()
    emb = appearance.color_histograms(files, dets, bins=BINS, space=SPACE)
    hist_s = time.perf_counter() - t0
    plain_case = single_target(dets, gt)
    case = single_target(dets.with_embeddings(emb), gt)
    # the cropped frames' files, for the reference crop of the init box
    first = int(np.flatnonzero(np.isfinite(gt).all(-1))[0])
    files = files[first : first + case.dets.num_frames]
    log(
        f"{name}: T={case.dets.num_frames}, M={case.dets.max_detections}, "
        f"histograms in {hist_s:.1f} s"
    )
    base = mk.Params.default(case.dets.image_size).replace(template_rate=TEMPLATE_RATE)
    plain = mk.track(plain_case.dets, base, capacity=CAPACITY, init_box=case.init_box)
    rows = {}
    for w in WEIGHTS:
        out = mk.track(
            case.dets, base.replace(appearance_weight=w), capacity=CAPACITY, init_box=case.init_box
        )
        if w == 0.0:
            same = all(
                np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True)
                for a, b in zip(plain, out, strict=True)
            )
            assert same, "appearance_weight 0 must be bit-identical to no embeddings"
        m = metrics.evaluate(out, case.gt)
        m["updated_frames"] = int((np.asarray(out.det_index)[:, 0] >= 0).sum())
        rows[str(w)] = m
        log(
            f"  weight {w:>4}: AUC {m['auc']:.3f}  P@20 {m['precision20']:.3f}  "
            f"mIoU {m['mean_iou']:.3f}"
        )
    return {
        "metrics": rows,
        "diagnostics": diagnostics(case, files),
        "histogram_s": hist_s,
        "weight0_bit_identical_to_no_embeddings": True,
    }


def markdown(report: dict) -> str:
    lines = [
        "# Appearance term on OTB Soccer and DAVIS breakdance",
        "",
        f"Generated {report['date']} by `python benchmarks/eval_appearance.py` "
        f"({report['machine']}; load average {report['load_avg']}).",
        "",
        f"MHEKF pda, capacity {CAPACITY}, `Params.default(image_size)`, init at the first "
        f"ground-truth box, frames from the first to the last ground-truth frame; detections: "
        f"the cached offline OpenCV detectors of `eval_real.py` (Haar faces on Soccer, HOG "
        f"people on breakdance); embeddings: {BINS}x{BINS}x{BINS} {SPACE.upper()} histograms "
        f"of each box (L2-normalised); `template_rate` {TEMPLATE_RATE}. Weight 0 was checked "
        f"bit-identical to running without embeddings.",
        "",
        "| sequence | metric | " + " | ".join(f"w = {w:g}" for w in WEIGHTS) + " |",
        "|---|---|" + "---|" * len(WEIGHTS),
    ]
    for name, res in report["sequences"].items():
        for key, label in (
            ("auc", "AUC"),
            ("precision20", "P@20"),
            ("mean_iou", "mIoU"),
            ("updated_frames", "frames MAP updated"),
        ):
            vals = [res["metrics"][str(w)][key] for w in WEIGHTS]
            fmt = (lambda v: f"{v:d}") if key == "updated_frames" else (lambda v: f"{v:.3f}")
            lines.append(f"| {name} | {label} | " + " | ".join(fmt(v) for v in vals) + " |")
    lines += [
        "",
        "## How much the detectors give the appearance term to work with",
        "",
        "| sequence | GT frames | frames with an on-target detection (IoU >= 0.5) | "
        "used detections | on / off target | mean cos to first GT crop: on / off |",
        "|---|---|---|---|---|---|",
    ]
    for name, res in report["sequences"].items():
        g = res["diagnostics"]

        def f(v):
            return "-" if v is None else f"{v:.3f}"

        lines.append(
            f"| {name} | {g['gt_frames']} | {g['frames_with_on_target_detection']} "
            f"({100 * g['on_target_rate']:.1f} %) | {g['used_detections']} | "
            f"{g['on_target_detections']} / {g['off_target_detections']} | "
            f"{f(g['mean_cos_to_first_gt_on_target'])} / "
            f"{f(g['mean_cos_to_first_gt_off_target'])} |"
        )
    lines += ["", "## Reading", "", report["reading"], ""]
    return "\n".join(lines)


def reading(report: dict) -> str:
    parts = []
    for name, res in report["sequences"].items():
        aucs = [res["metrics"][str(w)]["auc"] for w in WEIGHTS]
        g = res["diagnostics"]
        parts.append(
            f"{name}: AUC {aucs[0]:.3f} at w = 0 and {min(aucs):.3f}–{max(aucs):.3f} over "
            f"w in {{{', '.join(f'{w:g}' for w in WEIGHTS)}}}; the detector fires on the "
            f"target in {g['frames_with_on_target_detection']} of {g['gt_frames']} frames."
        )
        on, off = g["mean_cos_to_first_gt_on_target"], g["mean_cos_to_first_gt_off_target"]
        if on is not None and off is not None and on <= off:
            parts.append(
                f"On {name} the few on-target detections are *less* similar to the first "
                f"frame's target crop than the distractors are (mean cosine {on:.2f} vs "
                f"{off:.2f}), so on average the colour cue points away from the target there."
            )
    return (
        " ".join(parts)
        + " These offline detectors rarely fire on the target, so most frames offer the "
        "appearance term nothing to choose between: with no on-target detection, the term "
        "can only re-rank distractors (or the predict-only child, which it never touches). "
        "The differences above are therefore small and should not be read as evidence for "
        "or against the appearance term; an evaluation with an open-vocabulary detector that "
        "does fire on the target (and on look-alikes) is still needed."
    )


def main() -> int:
    t0 = time.perf_counter()
    seqs = {}
    for name in SEQUENCES:
        seqs[name] = evaluate_sequence(name)
    report = {
        "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "machine": f"{platform.machine()}, {os.cpu_count()} CPUs, jax {jax.__version__} "
        f"({jax.default_backend()})",
        "load_avg": [round(v, 2) for v in os.getloadavg()],
        "weights": list(WEIGHTS),
        "template_rate": TEMPLATE_RATE,
        "capacity": CAPACITY,
        "embedding": {"kind": "color_histogram", "bins": BINS, "space": SPACE},
        "sequences": seqs,
        "total_s": None,
    }
    report["reading"] = reading(report)
    report["total_s"] = round(time.perf_counter() - t0, 1)
    RESULTS.mkdir(parents=True, exist_ok=True)
    atomic_write_text(RESULTS / "eval_appearance.json", json.dumps(report, indent=2) + "\n")
    atomic_write_text(RESULTS / "eval_appearance.md", markdown(report))
    log(f"done in {report['total_s']} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
