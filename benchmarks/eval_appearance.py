"""Appearance term on real sequences: MOT15 TUD (issue 14 part 4), OTB Soccer, DAVIS breakdance.

**TUD** (the main section): the real Faster R-CNN detections of TUD-Campus and TUD-Stadtmitte
(`benchmarks/protocol.py`: every ground-truth id with >= 40 frames is a target, every detection
of a frame a measurement) get an 8x8x8 HSV colour histogram per box, computed from the
sequence's ``video.mp4`` (frame t of the video is MOT frame t + 1; the frame count is checked
against ``seqinfo.ini``) on the *full* sequence, before `mhekf_jax.analysis.sweep.single_target`
crops each target's frames (it crops ``embeddings`` with the boxes; checked). Each target's
init embedding is `mhekf_jax.analysis.appearance.init_embedding` of its first ground-truth box
in the video frame of that box. The MHEKF (pda, capacity 16, context 16,
``Params.default(image_size, fps=25)``) then runs for ``appearance_weight`` in
{0, 0.5, 1, 2, 4, 8} x ``template_rate`` in {0.05, 0.1, 0.3}, without and with
``init_embedding``: all settings x all targets of both sequences as one jitted, doubly vmapped
computation per variant (targets padded to common T and M; SPEC §1: padding changes nothing).

Selection rule, fixed before any number was looked at: TUD-Campus is the training sequence,
TUD-Stadtmitte the validation one. For each variant (without / with init embedding) the chosen
(weight, template_rate) is the best mean Campus AUC, ties to the smaller weight, then the smaller
rate; the overall choice is the better of the two variants' on Campus (ties: without). Only the
chosen settings' Stadtmitte numbers are the validation result; the whole Stadtmitte grid is
printed too, for transparency, and is not used to choose.

Checks (the script stops if one fails): weight 0 gives the same metrics for every rate and with
or without init embedding; the weight-0 metrics equal `mhekf_jax.sweep` without embeddings;
the chosen settings' vmapped metrics equal plain `mhekf_jax.track(..., init_embedding=...)`
runs scored with `protocol.score`. Recorded, not enforced: whether `mhekf_jax.sweep` given
detections *with* embeddings applies the appearance term.

**OTB Soccer / DAVIS breakdance** (issue 6 part 4): the cached offline OpenCV detections of
``benchmarks/eval_real.py`` (Haar faces on Soccer, HOG people on breakdance, in
``benchmarks/results/eval_real_dets/``), same histograms from the JPEG frames, MHEKF pda,
capacity 16, default parameters and context, ``appearance_weight`` in {0, 2, 5, 10}
(``template_rate`` 0.1), without and with the init embedding. Weight 0 is checked to be
bit-identical to the run without embeddings. Diagnostics beside AUC / P@20 / mIoU: how often the
detector fires on the target at all (a used detection with IoU >= 0.5 with the ground truth),
and the mean cosine similarity of on-target and off-target detections to the first frame's
ground-truth crop (is the colour histogram able to tell the target from its look-alikes?).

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
sys.path.insert(0, str(ROOT / "benchmarks"))

import harness  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import protocol  # noqa: E402

import mhekf_jax as mk  # noqa: E402
from mhekf_jax import metrics  # noqa: E402
from mhekf_jax.analysis import appearance  # noqa: E402
from mhekf_jax.analysis.sweep import CPU_COMPILER_OPTIONS, single_target  # noqa: E402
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
# TUD (issue 14 part 4)
TUD_TRAIN, TUD_VALID = protocol.TUD  # TUD-Campus, TUD-Stadtmitte
TUD_FPS, TUD_CONTEXT = 25.0, 16
TUD_WEIGHTS = (0.0, 0.5, 1.0, 2.0, 4.0, 8.0)
TUD_RATES = (0.05, 0.1, 0.3)
VARIANTS = ("no_init", "init")  # without / with init_embedding
VARIANT_LABEL = {"no_init": "without init embedding", "init": "with init embedding"}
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
    ref = appearance.init_embedding(files[0], case.init_box, bins=BINS, space=SPACE)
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
    e0 = appearance.init_embedding(files[0], case.init_box, bins=BINS, space=SPACE)
    rows, rows_init = {}, {}
    for w in WEIGHTS:
        p = base.replace(appearance_weight=w)
        out = mk.track(case.dets, p, capacity=CAPACITY, init_box=case.init_box)
        out_init = mk.track(
            case.dets, p, capacity=CAPACITY, init_box=case.init_box, init_embedding=e0
        )
        if w == 0.0:
            for other in (plain, out_init):
                same = harness.same_outputs(other, out)
                assert same, "appearance_weight 0 must be bit-identical to no embeddings"
        for res, into in ((out, rows), (out_init, rows_init)):
            m = metrics.evaluate(res, case.gt)
            m["updated_frames"] = int((np.asarray(res.det_index)[:, 0] >= 0).sum())
            into[str(w)] = m
        log(
            f"  weight {w:>4}: AUC {rows[str(w)]['auc']:.3f} "
            f"(init embedding {rows_init[str(w)]['auc']:.3f})  "
            f"P@20 {rows[str(w)]['precision20']:.3f}  mIoU {rows[str(w)]['mean_iou']:.3f}"
        )
    return {
        "metrics": rows,
        "metrics_init_embedding": rows_init,
        "diagnostics": diagnostics(case, files),
        "histogram_s": hist_s,
        "weight0_bit_identical_to_no_embeddings": True,
    }


# -- TUD (issue 14 part 4) ------------------------------------------------------------------


def tud_sequence(name: str) -> dict:
    """The sequence's targets: cases cut from detections that carry video colour histograms.

    The histograms are computed on the full sequence (every detection of every frame), then
    each target's case is cut by `single_target`; the init embedding of a target is the
    histogram of its first ground-truth box in that frame of the video.
    """
    info = protocol.seqinfo(name)
    dets = protocol.detections(name)
    path = protocol.SEQUENCES[name] / "video.mp4"
    video = mk.video.open_video(path)
    if video.num_frames != info["num_frames"] or video.num_frames != dets.num_frames:
        raise SystemExit(
            f"{path}: {video.num_frames} frames, seqinfo.ini says {info['num_frames']}, "
            f"the detections have T = {dets.num_frames}"
        )
    if tuple(video.size) != tuple(info["image_size"]):
        raise SystemExit(f"{path}: frames are {video.size}, seqinfo.ini says {info['image_size']}")
    ids = protocol.target_ids(name)
    gts = [
        load_groundtruth(protocol.gt_path(name), target_id=i, num_frames=dets.num_frames)
        for i in ids
    ]
    firsts = [int(np.flatnonzero(np.isfinite(g).all(-1))[0]) for g in gts]
    kept: dict[int, np.ndarray] = {}
    decoded = [0]

    def bgr_frames():  # video frame t is MOT frame t + 1, i.e. detection frame t
        for t, rgb in enumerate(video):  # open_video gives RGB; the histograms take BGR
            bgr = np.ascontiguousarray(rgb[..., ::-1])
            decoded[0] += 1
            if t in firsts:
                kept[t] = bgr
            yield bgr

    t0 = time.perf_counter()
    # raises unless the video decodes to exactly T frames
    dets_e = appearance.attach_color_histograms(dets, bgr_frames(), bins=BINS, space=SPACE)
    hist_s = time.perf_counter() - t0
    assert decoded[0] == info["num_frames"]
    plain = protocol.cases(name)  # the protocol's own cases, for the check below
    cases, inits = [], []
    for k, (g, a) in enumerate(zip(gts, firsts, strict=True)):
        case = single_target(dets_e, g)
        t_len = case.dets.num_frames
        # single_target crops the embeddings with the boxes
        assert case.dets.embeddings is not None
        assert np.array_equal(case.dets.embeddings, dets_e.embeddings[a : a + t_len])
        ref = plain[k]
        assert np.array_equal(case.dets.boxes, ref.dets.boxes)
        assert np.array_equal(case.gt, ref.gt, equal_nan=True)
        assert np.array_equal(case.init_box, ref.init_box)
        cases.append(case)
        inits.append(appearance.init_embedding(kept[a], case.init_box, bins=BINS, space=SPACE))
    log(
        f"{name}: {len(ids)} targets, {info['num_frames']} frames decoded, "
        f"histograms in {hist_s:.1f} s"
    )
    return {
        "ids": list(ids),
        "cases": cases,
        "init_embeddings": inits,
        "first_frames": firsts,
        "video": str(path.relative_to(protocol.DATA.parent)),
        "video_frames": decoded[0],
        "histogram_s": hist_s,
    }


def tud_diagnostics(seq: dict) -> dict:
    """Can the colour histogram tell each target from the other people?

    Over every frame the filter updates with (frames 1.. of each case) and the used detections:
    on-target = IoU >= 0.5 with the target's ground truth, off-target = IoU < 0.1 (mostly the
    other people). Cosines are to the target's init embedding. "Rank 1" counts the frames with
    an on-target and an off-target detection where an on-target one is the most similar.
    """
    cos_on, cos_off, rank1, contested = [], [], 0, 0
    per_target = []
    for case, e0 in zip(seq["cases"], seq["init_embeddings"], strict=True):
        d, gt = case.dets, case.gt
        p = mk.Params.default(d.image_size, fps=TUD_FPS)
        used = np.asarray(d.valid) & (np.asarray(d.scores) >= float(p.score_threshold))
        used[0] = False  # the init frame's detections are not used (SPEC §7)
        ious = np.asarray(metrics.iou(np.asarray(d.boxes), gt[:, None, :]))
        ious = np.where(used, np.nan_to_num(ious, nan=0.0), 0.0)
        on, off = used & (ious >= 0.5), used & (ious < 0.1)
        cos = np.asarray(d.embeddings) @ e0
        cos_on.append(cos[on])
        cos_off.append(cos[off])
        both = on.any(-1) & off.any(-1)
        best_on = np.where(on, cos, -np.inf).max(-1)
        best_off = np.where(off, cos, -np.inf).max(-1)
        r1 = int((both & (best_on > best_off)).sum())
        rank1 += r1
        contested += int(both.sum())
        per_target.append(
            {
                "on_target_frames": int(on.any(-1).sum()),
                "contested_frames": int(both.sum()),
                "rank1_frames": r1,
                "mean_cos_on": float(cos[on].mean()) if on.any() else None,
                "mean_cos_off": float(cos[off].mean()) if off.any() else None,
            }
        )
    on_all, off_all = np.concatenate(cos_on), np.concatenate(cos_off)
    return {
        "on_target_detections": int(on_all.size),
        "off_target_detections": int(off_all.size),
        "mean_cos_on": float(on_all.mean()),
        "mean_cos_off": float(off_all.mean()),
        "contested_frames": contested,
        "rank1_frames": rank1,
        "rank1_rate": rank1 / contested if contested else None,
        "per_target": per_target,
    }


def pad_cases(cases, inits):
    """Every case padded to common T and M: boxes, scores, valid, embeddings, gt, counted,
    init boxes, init embeddings (padding frames have no detection and are not counted)."""
    s = len(cases)
    t_max = max(c.dets.num_frames for c in cases)
    m_max = max(c.dets.max_detections for c in cases)
    dim = cases[0].dets.embeddings.shape[-1]
    boxes, scores = np.zeros((s, t_max, m_max, 4)), np.zeros((s, t_max, m_max))
    valid, emb = np.zeros((s, t_max, m_max), bool), np.zeros((s, t_max, m_max, dim))
    gt, counted = np.full((s, t_max, 4), np.nan), np.zeros((s, t_max), bool)
    for k, c in enumerate(cases):
        t, m = c.dets.num_frames, c.dets.max_detections
        boxes[k, :t, :m], scores[k, :t, :m], valid[k, :t, :m] = (
            c.dets.boxes,
            c.dets.scores,
            c.dets.valid,
        )
        emb[k, :t, :m], gt[k, :t], counted[k, :t] = c.dets.embeddings, c.gt, True
    init = np.stack([c.init_box for c in cases])
    return boxes, scores, valid, emb, gt, counted, init, np.stack(inits)


def grid_metrics(params, arrays, image_size, use_init: bool):
    """Metrics [N settings, S cases] of the whole grid, one jitted doubly vmapped call."""

    def one(p, b, s, v, e, g, c, ib, e0):
        d = mk.Detections(b, s, v, image_size, fps=TUD_FPS, embeddings=e)
        out = mk.track(
            d,
            p,
            capacity=CAPACITY,
            init_box=ib,
            context=TUD_CONTEXT,
            init_embedding=e0 if use_init else None,
            outputs=("map_box", "tracking"),
        )
        return metrics.compute(out.map_box, g, valid=c, tracking=out.tracking)

    over_cases = jax.vmap(one, in_axes=(None,) + (0,) * 8)
    fn = jax.jit(jax.vmap(over_cases, in_axes=(0,) + (None,) * 8))
    dtype = np.dtype(jnp.result_type(params.dt))
    data = [a.astype(dtype) if a.dtype.kind == "f" else a for a in arrays]
    t0 = time.perf_counter()
    lowered = fn.lower(params, *data)
    try:
        exe = lowered.compile(compiler_options=CPU_COMPILER_OPTIONS)
    except Exception:  # a backend or XLA without the option
        exe = lowered.compile()
    t1 = time.perf_counter()
    out = jax.tree.map(lambda x: np.asarray(x, np.float64), exe(params, *data))
    t2 = time.perf_counter()
    return out, {"compile_s": t1 - t0, "run_s": t2 - t1}


def choose(auc: np.ndarray, settings: list[dict]) -> int:
    """Index of the best mean Campus AUC; ties to the smaller weight, then the smaller rate."""
    best = float(np.max(auc))
    tied = [i for i in range(len(auc)) if auc[i] >= best - 1e-9]
    return min(tied, key=lambda i: (settings[i]["appearance_weight"], settings[i]["template_rate"]))


def padded_case(case, t_len: int, m: int):
    """``case.dets`` with empty frames appended and padding slots added (no effect: causal)."""
    d = case.dets
    t, k = d.num_frames, d.max_detections
    boxes, scores, valid = np.zeros((t_len, m, 4)), np.zeros((t_len, m)), np.zeros((t_len, m), bool)
    emb = np.zeros((t_len, m, d.embeddings.shape[-1]))
    boxes[:t, :k], scores[:t, :k], valid[:t, :k], emb[:t, :k] = (
        d.boxes,
        d.scores,
        d.valid,
        d.embeddings,
    )
    return d.replace(boxes=boxes, scores=scores, valid=valid, embeddings=emb)


def plain_track_metrics(seqs, params: mk.Params, use_init: bool, shape) -> dict:
    """Per case metrics of one setting with plain `mhekf_jax.track` + `protocol.score`."""
    out = {}
    for name, seq in seqs.items():
        rows = []
        for case, e0 in zip(seq["cases"], seq["init_embeddings"], strict=True):
            t = case.dets.num_frames
            res = mk.track(
                padded_case(case, *shape),
                params,
                capacity=CAPACITY,
                init_box=case.init_box,
                context=TUD_CONTEXT,
                init_embedding=e0 if use_init else None,
            )
            rows.append(
                protocol.score(np.asarray(res.map_box)[:t], np.asarray(res.tracking)[:t], case.gt)
            )
        out[name] = rows
    return out


def evaluate_tud() -> dict:
    t_start = time.perf_counter()
    seqs = {name: tud_sequence(name) for name in (TUD_TRAIN, TUD_VALID)}
    image_size = protocol.seqinfo(TUD_TRAIN)["image_size"]
    for name in seqs:
        info = protocol.seqinfo(name)
        assert tuple(info["image_size"]) == tuple(image_size) and info["fps"] == TUD_FPS
    base = mk.Params.default(image_size, fps=TUD_FPS)
    params, settings = mk.grid_params(
        base, {"appearance_weight": list(TUD_WEIGHTS), "template_rate": list(TUD_RATES)}
    )
    settings = [{k: float(v) for k, v in st.items()} for st in settings]
    all_cases = [c for seq in seqs.values() for c in seq["cases"]]
    all_inits = [e for seq in seqs.values() for e in seq["init_embeddings"]]
    owner = [name for name, seq in seqs.items() for _ in seq["cases"]]
    arrays = pad_cases(all_cases, all_inits)
    shape = arrays[0].shape[1:3]
    log(
        f"TUD grid: {len(settings)} settings x {len(all_cases)} targets, padded to "
        f"T={shape[0]}, M={shape[1]}"
    )
    raw, timing = {}, {}
    for variant in VARIANTS:
        raw[variant], timing[variant] = grid_metrics(params, arrays, image_size, variant == "init")
        log(
            f"  {VARIANT_LABEL[variant]}: compile {timing[variant]['compile_s']:.1f} s, "
            f"run {timing[variant]['run_s']:.1f} s"
        )
    grid = {}
    for variant in VARIANTS:
        grid[variant] = {}
        for name in seqs:
            cols = [k for k, o in enumerate(owner) if o == name]
            grid[variant][name] = {
                m: getattr(raw[variant], m)[:, cols]
                for m in ("auc", "precision20", "mean_iou", "frames_lost")
            }

    # -- checks ------------------------------------------------------------------------
    zero = [i for i, st in enumerate(settings) if st["appearance_weight"] == 0.0]
    for variant in VARIANTS:
        for m in ("auc", "precision20", "mean_iou", "frames_lost"):
            a = getattr(raw[variant], m)
            assert all(np.array_equal(a[zero[0]], a[i]) for i in zero), "w=0 differs by rate"
            assert np.array_equal(a[zero[0]], getattr(raw["no_init"], m)[zero[0]]), (
                "w=0 differs with the init embedding"
            )
    t0 = time.perf_counter()
    no_emb = [(c.dets.with_embeddings(None), c.gt, c.init_box) for c in all_cases]
    ref = mk.sweep(
        no_emb, grid={"appearance_weight": [0.0]}, capacity=CAPACITY, base=base, context=TUD_CONTEXT
    )
    sweep_w0_max_diff = max(
        float(np.max(np.abs(ref.per_sequence[m][0] - getattr(raw["no_init"], m)[zero[0]])))
        for m in ("auc", "precision20", "mean_iou", "frames_lost")
    )
    assert sweep_w0_max_diff < 1e-6, f"weight 0 differs from mhekf_jax.sweep: {sweep_w0_max_diff}"
    log(f"  weight 0 = mhekf_jax.sweep without embeddings (max diff {sweep_w0_max_diff:.1e})")

    # -- choice on Campus only ---------------------------------------------------------
    chosen = {}
    for variant in VARIANTS:
        auc_train = grid[variant][TUD_TRAIN]["auc"].mean(axis=1)
        i = choose(auc_train, settings)
        chosen[variant] = {"index": i, **settings[i], "train_auc": float(auc_train[i])}
    a, b = (chosen[v]["train_auc"] for v in VARIANTS)
    chosen["overall"] = {"variant": "init" if b > a + 1e-9 else "no_init"}

    # does mhekf_jax.sweep apply the appearance term when its detections carry embeddings?
    probe = next((chosen[v] for v in VARIANTS if chosen[v]["appearance_weight"] > 0), None)
    probe_w = probe["appearance_weight"] if probe else 4.0
    probe_r = probe["template_rate"] if probe else 0.1
    with_emb = [(c.dets, c.gt, c.init_box) for c in all_cases]
    sw = mk.sweep(
        with_emb,
        grid={"appearance_weight": [probe_w], "template_rate": [probe_r]},
        capacity=CAPACITY,
        base=base,
        context=TUD_CONTEXT,
    )
    j = next(
        i
        for i, st in enumerate(settings)
        if st["appearance_weight"] == probe_w and st["template_rate"] == probe_r
    )
    mine = raw["no_init"].auc[j]
    sweep_probe = {
        "appearance_weight": probe_w,
        "template_rate": probe_r,
        "sweep_mean_auc": float(sw.auc[0]),
        "track_mean_auc": float(mine.mean()),
        "weight0_mean_auc": float(raw["no_init"].auc[zero[0]].mean()),
        "sweep_equals_weight0": bool(
            np.allclose(sw.per_sequence["auc"][0], raw["no_init"].auc[zero[0]], atol=1e-6)
        ),
        "sweep_equals_track": bool(np.allclose(sw.per_sequence["auc"][0], mine, atol=1e-6)),
    }
    log(f"  mhekf_jax.sweep with embeddings: {sweep_probe}")

    # the chosen settings once more with plain mhekf_jax.track and protocol.score
    plain_diff = {}
    for variant in VARIANTS:
        i = chosen[variant]["index"]
        p = base.replace(
            appearance_weight=settings[i]["appearance_weight"],
            template_rate=settings[i]["template_rate"],
        )
        per = plain_track_metrics(seqs, p, variant == "init", shape)
        diff = 0.0
        for name, rows in per.items():
            for m in ("auc", "precision20", "mean_iou", "frames_lost"):
                got = np.array([r[m] for r in rows])
                diff = max(diff, float(np.max(np.abs(got - grid[variant][name][m][i]))))
        plain_diff[variant] = diff
        assert diff < 1e-6, f"{variant}: plain track differs from the vmapped grid by {diff}"
    log(f"  chosen settings = plain mhekf_jax.track + protocol.score (max diff {plain_diff})")
    checks_s = time.perf_counter() - t0

    return {
        "protocol": {
            "train": TUD_TRAIN,
            "validation": TUD_VALID,
            "capacity": CAPACITY,
            "context": TUD_CONTEXT,
            "fps": TUD_FPS,
            "params": "Params.default(image_size, fps=25)",
            "weights": list(TUD_WEIGHTS),
            "template_rates": list(TUD_RATES),
            "min_frames": protocol.MIN_FRAMES,
            "rule": "per variant: best mean TUD-Campus AUC, ties to the smaller weight, then the "
            "smaller template_rate; overall: the better variant on Campus (ties: without init "
            "embedding)",
        },
        "default_params": {
            k: v
            for k, v in json.loads(
                (ROOT / "mhekf_jax" / "core" / "default_params.json").read_text()
            ).items()
            if k in ("source", "date")
        },
        "settings": settings,
        "sequences": {
            name: {
                "targets": seq["ids"],
                "first_gt_frames": seq["first_frames"],
                "frames_per_target": [c.dets.num_frames for c in seq["cases"]],
                "video": seq["video"],
                "video_frames": seq["video_frames"],
                "histogram_s": round(seq["histogram_s"], 2),
                "diagnostics": tud_diagnostics(seq),
            }
            for name, seq in seqs.items()
        },
        "grid": {
            v: {n: {m: a.tolist() for m, a in g.items()} for n, g in grid[v].items()}
            for v in VARIANTS
        },
        "chosen": chosen,
        "checks": {
            "weight0_same_for_every_rate_and_with_init_embedding": True,
            "weight0_equals_sweep_without_embeddings_max_diff": sweep_w0_max_diff,
            "chosen_equal_plain_track_max_diff": plain_diff,
            "single_target_crops_embeddings": True,
            "video_frames_equal_seqlength": True,
            "sweep_with_embeddings": sweep_probe,
        },
        "timing": {
            **{v: {k: round(x, 2) for k, x in t.items()} for v, t in timing.items()},
            "checks_s": round(checks_s, 2),
            "total_s": round(time.perf_counter() - t_start, 1),
        },
    }


def _mean(values) -> float:
    return float(np.mean(values))


def tud_summary(tud: dict) -> dict:
    """The headline rows: weight 0 and each variant's chosen setting, mean AUC / P@20."""
    settings = tud["settings"]
    zero = next(i for i, st in enumerate(settings) if st["appearance_weight"] == 0.0)
    rows = [("weight 0 (appearance off)", "no_init", zero)]
    for v in VARIANTS:
        i = tud["chosen"][v]["index"]
        st = settings[i]
        rows.append(
            (
                f"chosen {VARIANT_LABEL[v]}: w = {st['appearance_weight']:g}, "
                f"rate = {st['template_rate']:g}",
                v,
                i,
            )
        )
    out = []
    for label, v, i in rows:
        g = tud["grid"][v]
        out.append(
            {
                "label": label,
                "variant": v,
                "index": i,
                **{
                    f"{name}_{m}": _mean(g[name][m][i])
                    for name in (TUD_TRAIN, TUD_VALID)
                    for m in ("auc", "precision20")
                },
            }
        )
    return {"zero": zero, "rows": out}


def tud_markdown(tud: dict) -> list[str]:
    settings, summ = tud["settings"], tud_summary(tud)
    pr = tud["protocol"]
    seq = tud["sequences"]
    lines = [
        "## TUD-Campus (training) and TUD-Stadtmitte (validation): real detections, video colour",
        "",
        f"Protocol of `benchmarks/protocol.py`: every ground-truth id with >= {pr['min_frames']} "
        f"frames is a target (Campus ids {seq[TUD_TRAIN]['targets']}, Stadtmitte ids "
        f"{seq[TUD_VALID]['targets']}), started from its first ground-truth box, every Faster "
        f"R-CNN detection of a frame a measurement. MHEKF pda, capacity {pr['capacity']}, "
        f"context {pr['context']}, `{pr['params']}` (`mhekf_jax/core/default_params.json` "
        f"of {tud['default_params']['date']}, from {tud['default_params']['source']}). "
        f"Embeddings: {BINS}x{BINS}x{BINS} {SPACE.upper()} "
        f"histograms of every detection, from the sequence's `video.mp4` (frame t = MOT frame "
        f"t + 1; {seq[TUD_TRAIN]['video_frames']} and {seq[TUD_VALID]['video_frames']} frames "
        f"decoded = seqLength), attached before the per-target crop; init embedding: the "
        f"histogram of the target's first ground-truth box in that video frame. Grid: "
        f"`appearance_weight` in {{{', '.join(f'{w:g}' for w in pr['weights'])}}} x "
        f"`template_rate` in {{{', '.join(f'{r:g}' for r in pr['template_rates'])}}}, each "
        f"without and with `init_embedding`. Rule fixed before the run: {pr['rule']}.",
        "",
        "Mean over targets (each target weighs the same):",
        "",
        f"| setting | {TUD_TRAIN} AUC (train) | {TUD_TRAIN} P@20 | {TUD_VALID} AUC "
        f"(validation) | {TUD_VALID} P@20 |",
        "|---|---|---|---|---|",
    ]
    for r in summ["rows"]:
        lines.append(
            f"| {r['label']} | {r[TUD_TRAIN + '_auc']:.3f} | {r[TUD_TRAIN + '_precision20']:.3f} "
            f"| {r[TUD_VALID + '_auc']:.3f} | {r[TUD_VALID + '_precision20']:.3f} |"
        )
    v_best = tud["chosen"]["overall"]["variant"]
    st = settings[tud["chosen"][v_best]["index"]]
    lines += [
        "",
        f"Chosen on Campus (overall): {VARIANT_LABEL[v_best]}, w = "
        f"{st['appearance_weight']:g}, template_rate = {st['template_rate']:g}.",
        "",
        "Per target AUC (weight 0 | chosen without | chosen with init embedding):",
        "",
        "| sequence | id | frames | w = 0 | chosen, no init | chosen, init |",
        "|---|---|---|---|---|---|",
    ]
    for name in (TUD_TRAIN, TUD_VALID):
        for k, tid in enumerate(seq[name]["targets"]):
            vals = [
                tud["grid"]["no_init"][name]["auc"][summ["zero"]][k],
                tud["grid"]["no_init"][name]["auc"][tud["chosen"]["no_init"]["index"]][k],
                tud["grid"]["init"][name]["auc"][tud["chosen"]["init"]["index"]][k],
            ]
            lines.append(
                f"| {name} | {tid} | {seq[name]['frames_per_target'][k]} | "
                + " | ".join(f"{v:.3f}" for v in vals)
                + " |"
            )
    lines += [
        "",
        "### The whole grid (mean AUC; the Stadtmitte columns were not used to choose)",
        "",
        f"| weight | template_rate | {TUD_TRAIN}, no init | {TUD_TRAIN}, init | "
        f"{TUD_VALID}, no init | {TUD_VALID}, init |",
        "|---|---|---|---|---|---|",
    ]
    for i, st in enumerate(settings):
        vals = [
            _mean(tud["grid"][v][name]["auc"][i])
            for name in (TUD_TRAIN, TUD_VALID)
            for v in VARIANTS
        ]
        lines.append(
            f"| {st['appearance_weight']:g} | {st['template_rate']:g} | "
            + " | ".join(f"{v:.3f}" for v in vals)
            + " |"
        )
    lines += [
        "",
        "### Can a colour histogram tell the target from the other people?",
        "",
        "Used detections of the frames the filter updates with (frames 1.. of each target), "
        "cosine similarity to the target's init embedding; on-target: IoU >= 0.5 with its "
        "ground truth, off-target: IoU < 0.1. Rank 1: of the frames with both an on- and an "
        "off-target detection, those where an on-target one is the most similar.",
        "",
        "| sequence | on / off-target detections | mean cos on / off | rank 1 |",
        "|---|---|---|---|",
    ]
    for name in (TUD_TRAIN, TUD_VALID):
        g = seq[name]["diagnostics"]
        lines.append(
            f"| {name} | {g['on_target_detections']} / {g['off_target_detections']} | "
            f"{g['mean_cos_on']:.3f} / {g['mean_cos_off']:.3f} | {g['rank1_frames']} of "
            f"{g['contested_frames']} ({100 * (g['rank1_rate'] or 0):.1f} %) |"
        )
    ch = tud["checks"]
    sp = ch["sweep_with_embeddings"]
    lines += [
        "",
        "Checks: weight 0 gives identical metrics for every rate and with or without the init "
        "embedding; it equals `mhekf_jax.sweep` without embeddings (max difference "
        f"{ch['weight0_equals_sweep_without_embeddings_max_diff']:.1e}); the chosen settings "
        "equal plain `mhekf_jax.track(..., init_embedding=...)` runs scored by "
        "`protocol.score` (max difference "
        + ", ".join(
            f"{VARIANT_LABEL[v]} {d:.1e}"
            for v, d in ch["chosen_equal_plain_track_max_diff"].items()
        )
        + "). `mhekf_jax.sweep` given the same detections *with* embeddings at w = "
        f"{sp['appearance_weight']:g}, rate {sp['template_rate']:g}: mean AUC "
        f"{sp['sweep_mean_auc']:.3f} (`track` gives {sp['track_mean_auc']:.3f}, weight 0 "
        f"{sp['weight0_mean_auc']:.3f})"
        + (
            ", i.e. `sweep` drops the embeddings (its padding keeps boxes, scores and valid "
            "only), so this script runs its own vmapped grid."
            if sp["sweep_equals_weight0"] and not sp["sweep_equals_track"]
            else "."
        ),
        "",
        f"Timing: grid without init embedding {tud['timing']['no_init']['compile_s']:.1f} s "
        f"compile + {tud['timing']['no_init']['run_s']:.1f} s run, with "
        f"{tud['timing']['init']['compile_s']:.1f} s + {tud['timing']['init']['run_s']:.1f} s; "
        f"checks {tud['timing']['checks_s']:.1f} s; TUD total {tud['timing']['total_s']:.1f} s.",
        "",
    ]
    return lines


def tud_reading(tud: dict) -> str:
    summ = tud_summary(tud)
    r0 = summ["rows"][0]
    parts = []
    for r in summ["rows"][1:]:
        d_train = r[TUD_TRAIN + "_auc"] - r0[TUD_TRAIN + "_auc"]
        d_valid = r[TUD_VALID + "_auc"] - r0[TUD_VALID + "_auc"]
        parts.append(
            f"{r['label']}: Campus AUC {d_train:+.4f}, Stadtmitte AUC {d_valid:+.4f} against "
            f"weight 0"
        )
    v = tud["chosen"]["overall"]["variant"]
    r = summ["rows"][1 + VARIANTS.index(v)]
    helps = r[TUD_VALID + "_auc"] > r0[TUD_VALID + "_auc"]
    verdict = (
        "The setting chosen on Campus also raises the validation AUC on Stadtmitte."
        if helps
        else "The setting chosen on Campus does not raise the validation AUC on Stadtmitte, "
        "so this evidence does not support turning the appearance term on by default."
    )
    ids = tud["sequences"][TUD_VALID]["targets"]
    d = np.asarray(tud["grid"][v][TUD_VALID]["auc"][r["index"]]) - np.asarray(
        tud["grid"]["no_init"][TUD_VALID]["auc"][summ["zero"]]
    )
    small = np.abs(d) <= 0.05
    largest_small = float(np.max(np.abs(d[small]))) if small.any() else 0.0
    up = [f"{ids[k]} ({d[k]:+.3f})" for k in np.flatnonzero(d > 0.05)]
    down = [f"{ids[k]} ({d[k]:+.3f})" for k in np.flatnonzero(d < -0.05)]
    verdict += (
        f" Per Stadtmitte target ({VARIANT_LABEL[v]}): {len(up)} of {len(ids)} gain more than "
        f"0.05 AUC{' (ids ' + ', '.join(up) + ')' if up else ''}, {len(down)} lose more than "
        f"0.05{' (ids ' + ', '.join(down) + ')' if down else ''}, the others move by at most "
        f"0.05 (largest {largest_small:.3f})."
    )
    # how the grid moves single targets: larger changes are identity switches
    zero, settings = summ["zero"], tud["settings"]
    moves = []
    for name in (TUD_TRAIN, TUD_VALID):
        base = np.asarray(tud["grid"]["no_init"][name]["auc"][zero])
        for variant in VARIANTS:
            a = np.asarray(tud["grid"][variant][name]["auc"])
            nz = [i for i, st in enumerate(settings) if st["appearance_weight"] > 0]
            d = a[nz] - base
            moves.append(
                f"{name} {VARIANT_LABEL[variant]}: {int((d < -0.05).sum())} (setting, target) "
                f"pairs lose more than 0.05 AUC, {int((d > 0.05).sum())} gain more than 0.05"
            )
    g = tud["sequences"][TUD_VALID]["diagnostics"]
    return (
        "; ".join(parts)
        + f". {verdict} Over the {len(settings) - len(settings) // len(TUD_WEIGHTS)} settings "
        "with w > 0: "
        + "; ".join(moves)
        + f". On Stadtmitte the colour histogram ranks an on-target detection first in "
        f"{100 * (g['rank1_rate'] or 0):.0f} % of the contested frames (mean cosine "
        f"{g['mean_cos_on']:.2f} on target vs {g['mean_cos_off']:.2f} off); "
        f"on Campus in {100 * (tud['sequences'][TUD_TRAIN]['diagnostics']['rank1_rate'] or 0):.0f} "
        f"%. With {len(tud['sequences'][TUD_TRAIN]['targets'])} training and "
        f"{len(tud['sequences'][TUD_VALID]['targets'])} validation targets, one target "
        "switching identity moves the mean AUC by several hundredths (see the per-target "
        "table)."
    )


def markdown(report: dict) -> str:
    lines = [
        "# Appearance term on real sequences: MOT15 TUD, OTB Soccer, DAVIS breakdance",
        "",
        f"Generated {report['date']} by `python benchmarks/eval_appearance.py` "
        f"({report['machine']}; load average {report['load_avg']}).",
        "",
        *tud_markdown(report["tud"]),
        "## Reading (TUD)",
        "",
        report["tud_reading"],
        "",
        "## OTB Soccer and DAVIS breakdance (offline OpenCV detectors)",
        "",
        f"MHEKF pda, capacity {CAPACITY}, `Params.default(image_size)` and the default context "
        f"objects, init at the first "
        f"ground-truth box, frames from the first to the last ground-truth frame; detections: "
        f"the cached offline OpenCV detectors of `eval_real.py` (Haar faces on Soccer, HOG "
        f"people on breakdance); embeddings: {BINS}x{BINS}x{BINS} {SPACE.upper()} histograms "
        f"of each box (L2-normalised); `template_rate` {TEMPLATE_RATE}. Weight 0 was checked "
        f"bit-identical to running without embeddings (with and without the init embedding).",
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
        vals = [res["metrics_init_embedding"][str(w)]["auc"] for w in WEIGHTS]
        lines.append(
            f"| {name} | AUC, init embedding | " + " | ".join(f"{v:.3f}" for v in vals) + " |"
        )
    lines += [
        "",
        "### How much the detectors give the appearance term to work with",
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
    lines += ["", "### Reading (OTB, DAVIS)", "", report["reading"], ""]
    return "\n".join(lines)


def reading(report: dict) -> str:
    parts = []
    for name, res in report["sequences"].items():
        aucs = [res["metrics"][str(w)]["auc"] for w in WEIGHTS]
        init = [res["metrics_init_embedding"][str(w)]["auc"] for w in WEIGHTS]
        g = res["diagnostics"]
        parts.append(
            f"{name}: AUC {aucs[0]:.3f} at w = 0 and {min(aucs):.3f}–{max(aucs):.3f} over "
            f"w in {{{', '.join(f'{w:g}' for w in WEIGHTS)}}} ({min(init):.3f}–{max(init):.3f} "
            f"with the init embedding); the detector fires on the target in "
            f"{g['frames_with_on_target_detection']} of {g['gt_frames']} frames."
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
        "or against the appearance term; the TUD section above, with a detector that does "
        "fire on the target and on the other people, is the informative one."
    )


def main() -> int:
    t0 = time.perf_counter()
    load_before = [round(v, 2) for v in os.getloadavg()]
    tud = evaluate_tud()
    seqs = {}
    for name in SEQUENCES:
        seqs[name] = evaluate_sequence(name)
    report = {
        "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "machine": f"{platform.machine()}, {os.cpu_count()} CPUs, jax {jax.__version__} "
        f"({jax.default_backend()})",
        "load_avg": [round(v, 2) for v in os.getloadavg()],
        "load_avg_before": load_before,
        "embedding": {"kind": "color_histogram", "bins": BINS, "space": SPACE},
        "tud": tud,
        "weights": list(WEIGHTS),
        "template_rate": TEMPLATE_RATE,
        "capacity": CAPACITY,
        "sequences": seqs,
        "total_s": None,
    }
    report["tud_summary"] = tud_summary(tud)
    report["tud_reading"] = tud_reading(tud)
    report["reading"] = reading(report)
    report["total_s"] = round(time.perf_counter() - t0, 1)
    RESULTS.mkdir(parents=True, exist_ok=True)
    atomic_write_text(RESULTS / "eval_appearance.json", json.dumps(report, indent=1) + "\n")
    atomic_write_text(RESULTS / "eval_appearance.md", markdown(report))
    log(f"done in {report['total_s']} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
