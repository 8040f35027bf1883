"""The offline demo: a synthetic scene rendered to video, a simulated detector, the filter.

`run_demo` needs no network and no model weights. It simulates a world with
`mhekf_jax.synthetic` (a target, look-alike distractors, an occluder, clutter) and draws it as
a video of coloured textured shapes (`SceneRenderer`). No detector looks at those pixels: the
detections are sampled from the simulated world itself (each visible object's true box plus
box-relative noise, sometimes missed, none behind the occluder, plus random clutter boxes;
see `mhekf_jax.data.synthetic`), as a noisy open-vocabulary detector might report them. The
video is drawn from the same world, so the boxes sit on the figures. It tracks those
detections with the MHEKF and writes, into one folder:

* ``overlay.mp4``: side by side, the raw detector (every box with its score, the top-scoring
  one thick orange) and the filtered track (MAP box, trail, hypotheses; see
  `mhekf_jax.render`); the ground truth is the thin dashed white box;
* ``scene.mp4``: the plain rendered scene (the "input video");
* ``detections.npz``, ``track.json``, ``trajectory.png``, ``metrics.json`` and the target's
  true boxes as an OTB ``groundtruth_rect.txt`` (``x,y,w,h`` per line).

It returns (and the CLI prints) the accuracy of the raw detector (the highest-scoring
detection of every frame) and of the filter: success AUC, precision at 20 px, mean IoU.
As in single-object benchmarks (OTB), the target's true box in frame 0 is given to the filter
(``init_box``); everything after frame 0 is detections only. One world says little on its own,
so it also scores the filter on the worlds of seeds ``0 .. spread - 1`` at the same settings
(`seed_spread`; about 1 s for 30 worlds at the defaults) and reports where this world's result
lies among them (`spread_line`).

The same files come out of the command-line pipeline::

    cd DIR
    mhekf track detections.npz -o track.json --init-from-gt groundtruth_rect.txt
    mhekf render scene.mp4 detections.npz track.json -o overlay.mp4 --side-by-side \\
        --gt groundtruth_rect.txt
    mhekf eval track.json --gt groundtruth_rect.txt --dets detections.npz

Example:
    >>> import tempfile
    >>> result = run_demo(tempfile.mkdtemp(), num_frames=12, image_size=(160, 120), capacity=8,
    ...                   spread=4, log=None)
    >>> sorted(result["metrics"]), result["spread"]["seeds"]
    (['mhekf', 'raw'], [0, 1, 2, 3])
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from mhekf_jax.data.synthetic import PRESETS, ScenarioConfig, World
from mhekf_jax.progress import Bar

__all__ = [
    "DEMO_SCENARIO",
    "DEMO_SEED",
    "DEMO_SPREAD",
    "SceneRenderer",
    "run_demo",
    "seed_spread",
    "spread_line",
]

DEMO_SCENARIO: ScenarioConfig = PRESETS["clutter"].replace(
    name="demo",
    num_distractors=2,
    distractor_cross_prob=0.5,
    num_occlusions=1,
    clutter_rate=4.0,
)
"""The demo's world: the ``clutter`` preset plus two look-alikes and one occlusion."""

DEMO_SEED = 11
"""The demo's default seed: a typical world, at the median of seeds 0-49.

At the defaults (150 frames, 640 x 480, 64 slots, 16 hypotheses kept) the filter's success
AUC over seeds 0-49 has median 0.805 (10-90 %: 0.755-0.830); seed 11 scores 0.809 (rank 18 of
50). In 47 of the 50 worlds the filter holds the target (AUC 0.70-0.85); in 3 it loses it (AUC
0.14-0.45: seeds 0, 9 and 24). The top-scoring detection alone scores 0.13-0.27. In this world the
MAP box takes two clutter boxes inside the occlusion (frames 80-91) and drifts off the hidden
target, and another hypothesis wins again when the target reappears. Every seed's scores:
``benchmarks/results/demo_seeds.md`` (``python benchmarks/demo_seeds.py``). Until issue 16 the
default was seed 6, picked for a clean track (0.822, rank 7 of 50).
"""

DEMO_SPREAD = 30
"""Worlds (seeds ``0 .. DEMO_SPREAD - 1``) that `run_demo` scores beside its own by default."""

# RGB colours of the scene
_TARGET = (236, 128, 36)
_DISTRACTORS = ((222, 104, 58), (240, 156, 44), (226, 138, 70))
_OCCLUDER = (118, 122, 134)


class SceneRenderer:
    """Draws the frames of a synthetic `World` as coloured, textured shapes.

    The background is a fixed tiled floor with soft blotches; the target and the
    distractors are striped, shaded figures (an ellipse body and a round head) filling their
    true boxes, each with a shadow; the occluder is a brick wall drawn in front of them.
    Distractors are look-alikes (the same shape, close hues), which is why a detector for
    "the target" also fires on them.

    Example:
        >>> from mhekf_jax.data.synthetic import make_world
        >>> scene = SceneRenderer(make_world("occlusion", seed=0, num_frames=3,
        ...                                  image_size=(64, 48)))
        >>> scene.frame(0).shape, scene.frame(0).dtype
        ((48, 64, 3), dtype('uint8'))
    """

    def __init__(self, world: World, seed: int | None = None):
        self.world = world
        self.size = tuple(int(v) for v in world.config.image_size)
        self.num_frames = int(world.config.num_frames)
        rng = np.random.default_rng(world.seed if seed is None else seed)
        self.background = _background(self.size, rng, world.config.length_scale)

    def __len__(self) -> int:
        return self.num_frames

    def __iter__(self):
        for t in range(self.num_frames):
            yield self.frame(t)

    def frame(self, t: int) -> np.ndarray:
        """Frame t as H x W x 3 uint8 RGB."""
        img = self.background.copy()
        w = self.world
        objects = [(w.target_boxes[t], _TARGET, 0)]
        for d in range(w.distractor_boxes.shape[1]):
            objects.append((w.distractor_boxes[t, d], _DISTRACTORS[d % len(_DISTRACTORS)], 1))
        # farther (smaller y of the feet) first, so nearer objects overlap them
        objects.sort(key=lambda o: o[0][1] + o[0][3] / 2)
        for box, _, _ in objects:
            _shadow(img, box)
        for box, color, kind in objects:
            _figure(img, box, color, stripes="diagonal" if kind == 0 else "horizontal")
        occ = w.occluder_boxes[t]
        if np.isfinite(occ).all():
            _wall(img, occ)
        return img


def _background(size, rng: np.random.Generator, scale: float) -> np.ndarray:
    import cv2

    w, h = size
    yy = np.linspace(0.0, 1.0, h, dtype=np.float32)[:, None, None]
    top = np.array([78, 96, 104], np.float32)
    bottom = np.array([118, 128, 112], np.float32)
    img = np.broadcast_to(top + (bottom - top) * yy, (h, w, 3)).copy()
    # soft, nearly grey blotches (luminance plus a little chroma)
    lum = rng.standard_normal((max(h // 60, 3), max(w // 60, 3), 1)).astype(np.float32)
    chroma = rng.standard_normal((max(h // 60, 3), max(w // 60, 3), 3)).astype(np.float32)
    blot = cv2.resize(10.0 * lum + 3.0 * chroma, (w, h), interpolation=cv2.INTER_CUBIC)
    img += blot.reshape(h, w, 3)
    fine = rng.standard_normal((h, w, 1)).astype(np.float32)
    img += 4.0 * fine
    tile = max(int(round(48 * scale)), 8)
    img[::tile, :, :] -= 18
    img[:, ::tile, :] -= 18
    img[1::tile, :, :] += 8
    img[:, 1::tile, :] += 8
    # a few static landmarks (planters, mats) so the scene is not empty
    for _ in range(5):
        cx, cy = rng.uniform(0, w), rng.uniform(0, h)
        rw, rh = rng.uniform(20, 60) * scale, rng.uniform(14, 40) * scale
        color = rng.uniform(60, 140, 3)
        cv2.rectangle(
            img,
            (int(cx - rw), int(cy - rh)),
            (int(cx + rw), int(cy + rh)),
            color.tolist(),
            -1,
            cv2.LINE_AA,
        )
        cv2.rectangle(
            img,
            (int(cx - rw), int(cy - rh)),
            (int(cx + rw), int(cy + rh)),
            (color * 0.7).tolist(),
            max(1, int(2 * scale)),
            cv2.LINE_AA,
        )
    return np.clip(img, 0, 255).astype(np.uint8)


def _roi(img, x0, y0, x1, y1):
    h, w = img.shape[:2]
    return (
        max(int(math.floor(x0)), 0),
        max(int(math.floor(y0)), 0),
        min(int(math.ceil(x1)), w),
        min(int(math.ceil(y1)), h),
    )


def _shadow(img, box) -> None:
    import cv2

    cx, cy, bw, bh = (float(v) for v in box)
    foot = cy + bh / 2
    ax, ay = bw * 0.55, max(bh * 0.08, 2.0)
    x0, y0, x1, y1 = _roi(img, cx - ax - 2, foot - ay - 2, cx + ax + 2, foot + ay + 2)
    if x1 <= x0 or y1 <= y0:
        return
    mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
    cv2.ellipse(
        mask,
        (int(cx - x0), int(foot - y0)),
        (max(int(ax), 1), max(int(ay), 1)),
        0,
        0,
        360,
        255,
        -1,
        cv2.LINE_AA,
    )
    a = (mask.astype(np.float32) / 255.0 * 0.35)[..., None]
    roi = img[y0:y1, x0:x1].astype(np.float32)
    img[y0:y1, x0:x1] = (roi * (1 - a)).astype(np.uint8)


def _figure(img, box, color, *, stripes: str) -> None:
    """A striped, shaded figure filling ``box``: ellipse body and a round head."""
    import cv2

    cx, cy, bw, bh = (float(v) for v in box)
    x0f, y0f = cx - bw / 2, cy - bh / 2
    x0, y0, x1, y1 = _roi(img, x0f, y0f, cx + bw / 2, cy + bh / 2)
    if x1 <= x0 or y1 <= y0:
        return
    mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
    ox, oy = x0f - x0, y0f - y0  # box corner in ROI coordinates (may be negative)
    head_r = max(int(round(min(bw * 0.28, bh * 0.17))), 1)
    head_c = (int(round(ox + bw / 2)), int(round(oy + head_r + 1)))
    body_c = (int(round(ox + bw / 2)), int(round(oy + bh * 0.61)))
    body_ax = (max(int(round(bw * 0.48)), 1), max(int(round(bh * 0.39)), 1))
    cv2.ellipse(mask, body_c, body_ax, 0, 0, 360, 255, -1, cv2.LINE_AA)
    cv2.circle(mask, head_c, head_r, 255, -1, cv2.LINE_AA)
    yy, xx = np.mgrid[y0:y1, x0:x1].astype(np.float32)
    period = max(bw / 5.0, 3.0)
    phase = (xx - x0f + yy - y0f) if stripes == "diagonal" else (yy - y0f)
    band = ((phase / period) % 1.0 < 0.5).astype(np.float32)
    shade = 1.15 - 0.35 * (yy - y0f) / max(bh, 1.0)  # lit from above
    side = 1.0 - 0.25 * np.abs((xx - cx) / max(bw / 2, 1.0)) ** 2  # rounded look
    tex = np.asarray(color, np.float32) * (shade * side * (1.0 - 0.28 * band))[..., None]
    a = (mask.astype(np.float32) / 255.0)[..., None]
    roi = img[y0:y1, x0:x1].astype(np.float32)
    img[y0:y1, x0:x1] = np.clip(roi * (1 - a) + tex * a, 0, 255).astype(np.uint8)
    # an outline makes look-alikes read as separate objects where they overlap
    edge = cv2.Canny(mask, 50, 150) > 0
    img[y0:y1, x0:x1][edge] = (np.asarray(color) * 0.45).astype(np.uint8)


def _wall(img, box) -> None:
    """A brick wall: mortar lines, per-brick tint, a lit top edge."""
    cx, cy, bw, bh = (float(v) for v in box)
    x0f, y0f = cx - bw / 2, cy - bh / 2
    x0, y0, x1, y1 = _roi(img, x0f, y0f, cx + bw / 2, cy + bh / 2)
    if x1 <= x0 or y1 <= y0:
        return
    yy, xx = np.mgrid[y0:y1, x0:x1].astype(np.float32)
    brick_h = max(bh / 9.0, 6.0)
    brick_w = brick_h * 2.2
    row = np.floor((yy - y0f) / brick_h)
    col = np.floor((xx - x0f) / brick_w + 0.5 * (row % 2))
    tint = 0.88 + 0.18 * ((np.sin(row * 12.9898 + col * 78.233) * 43758.5453) % 1.0)
    mortar = (((yy - y0f) % brick_h) < 1.5) | (
        (((xx - x0f) / brick_w + 0.5 * (row % 2)) % 1.0) * brick_w < 1.5
    )
    base = np.asarray(_OCCLUDER, np.float32)
    tex = base * tint[..., None]
    tex[mortar] = base * 0.55
    tex[(yy - y0f) < 3] = base * 1.35
    img[y0:y1, x0:x1] = np.clip(tex, 0, 255).astype(np.uint8)


def seed_spread(
    scenario: str | ScenarioConfig,
    seeds,
    *,
    capacity: int,
    num_frames: int | None = None,
    image_size: tuple[int, int] | None = None,
    params=None,
    known: dict[int, float] | None = None,
) -> dict:
    """The filter's success AUC on the worlds of several seeds at the same settings.

    Every world is simulated with `mhekf_jax.synthetic.make_scenario` and tracked as
    `run_demo` tracks its own (``init_box`` the first true box, the same ``capacity`` and
    ``params``). The worlds of one scenario, length and size have the same shapes, so the
    filter compiled for the first one serves all of them (one call per world, no new compile).

    Args:
        scenario: a `ScenarioConfig` or a preset name.
        seeds: the seeds (ints).
        capacity: hypothesis slots of the filter.
        num_frames: T (None: the scenario's).
        image_size: (W, H) (None: the scenario's).
        params: the filter's `Params` (default ``Params.default(image_size)``).
        known: seed -> AUC already computed (reused, not tracked again).

    Returns:
        ``{"metric": "auc", "seeds": [...], "auc": [...], "median", "p10", "p90", "seconds"}``:
        one AUC per seed, their median and 10th / 90th percentiles (linear interpolation), and
        the wall time spent.
    """
    from mhekf_jax.core.filter import track
    from mhekf_jax.core.params import Params
    from mhekf_jax.data.synthetic import make_scenario
    from mhekf_jax.eval import metrics

    start = time.perf_counter()
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("seed_spread: seeds must not be empty")
    known = dict(known or {})
    aucs = []
    for s in seeds:
        if s not in known:
            dets, gt = make_scenario(scenario, s, num_frames=num_frames, image_size=image_size)
            p = Params.default(dets.image_size) if params is None else params
            out = track(dets, p, capacity=capacity, init_box=gt[0])  # run_demo's program
            known[s] = metrics.evaluate(out.map_box, gt, tracking=out.tracking)["auc"]
        aucs.append(float(known[s]))
    values = np.asarray(aucs)
    p10, median, p90 = (float(v) for v in np.percentile(values, [10, 50, 90]))
    return {
        "metric": "auc",
        "seeds": seeds,
        "auc": aucs,
        "median": median,
        "p10": p10,
        "p90": p90,
        "seconds": time.perf_counter() - start,
    }


def _seed_label(seeds: list[int]) -> str:
    if len(seeds) == 1:
        return f"seed {seeds[0]}"
    if seeds == list(range(seeds[0], seeds[0] + len(seeds))):
        return f"seeds {seeds[0]}-{seeds[-1]}"
    return f"{len(seeds)} seeds"


def spread_line(auc: float, seed: int, spread: dict) -> str:
    """One line: this world's filter AUC beside the spread over the seeds of `seed_spread`.

    The rank counts this world among the spread's worlds (with it, if its seed is not one of
    them); 1 is the best, ties share the better rank.

    Example:
        >>> print(spread_line(0.5, 7, {"seeds": [0, 1, 2], "auc": [0.2, 0.6, 0.5], "median": 0.5,
        ...                            "p10": 0.26, "p90": 0.58}))  # doctest: +ELLIPSIS
        filter AUC 0.500 (seeds 0-2 at these settings: median 0.500, ...; this world ranks 2/4, ...)
    """
    rank, of = _rank(auc, seed, spread)
    return (
        f"filter AUC {auc:.3f} ({_seed_label(spread['seeds'])} at these settings: median "
        f"{spread['median']:.3f}, 10-90 % {spread['p10']:.3f}-{spread['p90']:.3f}; this world "
        f"ranks {rank}/{of}, 1 = best)"
    )


def _rank(auc: float, seed: int, spread: dict) -> tuple[int, int]:
    """(rank, number of worlds) of this world among the spread's worlds and itself."""
    others = [a for s, a in zip(spread["seeds"], spread["auc"], strict=True) if s != seed]
    return 1 + sum(a > auc for a in others), len(others) + 1


def run_demo(
    out_dir: str | os.PathLike,
    *,
    num_frames: int | None = None,
    image_size: tuple[int, int] | None = None,
    seed: int = DEMO_SEED,
    scenario: str | ScenarioConfig = DEMO_SCENARIO,
    capacity: int = 64,
    spread: int = DEMO_SPREAD,
    progress: bool | None = None,
    log: Callable[[str], None] | None = print,
) -> dict:
    """Simulate, render, detect (simulated), track, and write the demo's files.

    Args:
        out_dir: folder for the outputs (created).
        num_frames: T (default the scenario's, 150).
        image_size: (W, H) (default 640 x 480).
        seed: the world's seed.
        scenario: a `ScenarioConfig` or a preset name of `mhekf_jax.synthetic.PRESETS`.
        capacity: hypothesis slots of the filter.
        spread: also score the filter on the worlds of seeds ``0 .. spread - 1`` at the same
            settings (`seed_spread`) and return `spread_line`'s line; 0: off.
        progress: progress on stderr while the videos are written (`mhekf_jax.progress.Bar`):
            None, a bar only on a terminal; True, also a summary line elsewhere; False, nothing.
        log: where status lines go (None: silent).

    Returns:
        ``{"metrics": {"raw": {...}, "mhekf": {...}}, "spread": {...} or None,
        "spread_line": str or None, "files": {name: path}, "seconds": s, "num_frames": T,
        "image_size": (W, H)}``; ``spread`` is `seed_spread`'s dict plus this world's
        ``"rank"`` and ``"of"``, and is also written to ``metrics.json``.

    Raises:
        ValueError: for a negative ``spread``.
    """
    if int(spread) != spread or spread < 0:
        raise ValueError(f"run_demo: spread must be an integer >= 0, got {spread!r}")
    spread = int(spread)  # 3.0 is 3
    from mhekf_jax.core.filter import track
    from mhekf_jax.core.params import Params
    from mhekf_jax.data.synthetic import make_scenario
    from mhekf_jax.eval import metrics
    from mhekf_jax.io import atomic_write_text, save_detections
    from mhekf_jax.io.tracks import save_track
    from mhekf_jax.viz.render import plot_trajectory, render_frame, top_detection_boxes
    from mhekf_jax.viz.video import VideoWriter

    start = time.perf_counter()
    say = log or (lambda _msg: None)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    dets, gt, world = make_scenario(
        scenario, seed, num_frames=num_frames, image_size=image_size, return_world=True
    )
    t_len, size = dets.num_frames, dets.image_size
    cfg = world.config
    say(
        f"scene: {t_len} frames {size[0]}x{size[1]}, scenario {cfg.name!r} seed {seed}: a "
        f"target, {cfg.num_distractors} look-alike(s), {cfg.num_occlusions} occlusion(s), "
        f"~{cfg.clutter_rate:g} clutter boxes/frame"
    )

    params = Params.default(size)
    say(f"tracking with {capacity} hypothesis slots (the first call compiles)")
    out_track = track(dets, params, capacity=capacity, init_box=gt[0])
    meta = {
        "image_size": list(size),
        "fps": dets.fps,
        "query": dets.query,
        "detector": dets.detector,
        "capacity": capacity,
        "assoc": "pda",
        "model": "constant_velocity",
        "params": params.to_dict(),
        "init_box": np.asarray(gt[0]).tolist(),
        "detections": "detections.npz",
        "scenario": cfg.name,
        "seed": seed,
    }
    xywh = np.concatenate([gt[:, :2] - gt[:, 2:] / 2, gt[:, 2:]], axis=1)
    files = {
        "groundtruth": atomic_write_text(
            out / "groundtruth_rect.txt",
            "".join(",".join(repr(float(v)) for v in row) + "\n" for row in xywh),
        ),
        "detections": save_detections(dets, out / "detections.npz"),
        "track": save_track(out_track, out / "track.json", metadata=meta),
    }

    scene = SceneRenderer(world)
    raw_top = top_detection_boxes(dets)
    with (
        VideoWriter(out / "scene.mp4", fps=dets.fps, size=size) as scene_w,
        VideoWriter(out / "overlay.mp4", fps=dets.fps, size=(2 * size[0], size[1])) as ov_w,
        Bar(t_len, "rendering", unit="frames", progress=progress) as bar,
    ):
        for t, frame in enumerate(scene):
            scene_w.write(frame)
            ov_w.write(
                render_frame(frame, t, dets, out_track, gt=gt, side_by_side=True, raw_top=raw_top)
            )
            bar.update()
    files["overlay"] = out / "overlay.mp4"
    files["scene"] = out / "scene.mp4"
    files["trajectory"] = plot_trajectory(
        dets,
        out_track,
        out / "trajectory.png",
        gt=gt,
        title=f"synthetic demo (seed {seed}): raw detections vs MHEKF track",
    )

    scores = {
        "raw": metrics.evaluate(raw_top, gt),
        "mhekf": metrics.evaluate(out_track.map_box, gt, tracking=out_track.tracking),
    }
    scores = {k: {m: float(v) for m, v in d.items()} for k, d in scores.items()}
    spread_info = line = None
    if spread:
        say(f"scoring the worlds of seeds 0-{spread - 1} at these settings, for the spread")
        spread_info = seed_spread(
            scenario,
            range(spread),
            capacity=capacity,
            num_frames=t_len,
            image_size=size,
            params=params,
            known={seed: scores["mhekf"]["auc"]},
        )
        rank, of = _rank(scores["mhekf"]["auc"], seed, spread_info)
        spread_info.update(rank=rank, of=of)
        line = spread_line(scores["mhekf"]["auc"], seed, spread_info)
    seconds = time.perf_counter() - start
    files["metrics"] = atomic_write_text(
        out / "metrics.json",
        json.dumps({"num_frames": t_len, "seed": seed, **scores, "spread": spread_info}, indent=2)
        + "\n",
    )
    return {
        "metrics": scores,
        "spread": spread_info,
        "spread_line": line,
        "files": files,
        "seconds": seconds,
        "num_frames": t_len,
        "image_size": tuple(size),
    }
