"""`mhekf demo`: the offline end-to-end run, driven as a user would, and its scene renderer."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("cv2")

import mhekf_jax as mk  # noqa: E402
from mhekf_jax.data.synthetic import make_world  # noqa: E402
from mhekf_jax.eval.metrics import evaluate  # noqa: E402
from mhekf_jax.io.tracks import load_track  # noqa: E402
from mhekf_jax.viz.demo import DEMO_SCENARIO, DEMO_SEED, SceneRenderer, run_demo  # noqa: E402
from mhekf_jax.viz.video import open_video  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
SPREAD_LINE = re.compile(
    r"filter AUC ([\d.]+) \(seeds 0-29 at these settings: median ([\d.]+), 10-90 % "
    r"([\d.]+)-([\d.]+); this world ranks (\d+)/30, 1 = best\)"
)

FILES = [
    "detections.npz",
    "groundtruth_rect.txt",
    "metrics.json",
    "overlay.mp4",
    "scene.mp4",
    "track.json",
    "trajectory.png",
]


def _table(stdout: str) -> dict[str, list[float]]:
    rows = {}
    for line in stdout.splitlines():
        m = re.match(r"(raw detector|MHEKF).*?\s+([\d.]+)\s+([\d.]+)\s+([\d.]+)\s+(\d+)$", line)
        if m:
            rows[m.group(1)] = [float(v) for v in m.groups()[1:]]
    return rows


def _filter_aucs(seeds, *, capacity):
    """The filter's success AUC on the demo scenario's worlds (its default length and size),
    each tracked as a user would: `make_scenario`, `track` from the first true box."""
    aucs = []
    for seed in seeds:
        dets, gt = mk.synthetic.make_scenario(DEMO_SCENARIO, seed)
        out = mk.track(dets, mk.Params.default(dets.image_size), capacity=capacity, init_box=gt[0])
        aucs.append(evaluate(out.map_box, gt, tracking=out.tracking)["auc"])
    return np.array(aucs)


def test_demo_end_to_end_writes_its_files_and_prints_accuracy(tmp_path):
    # One run of `mhekf demo` at its defaults, as a user runs it, checked several ways: the run
    # is the expensive part (a JAX import, a compile), and so is the independent recomputation
    # of the 30 worlds' scores below (one compile in this process).
    out = tmp_path / "out"
    res = subprocess.run(
        [sys.executable, "-m", "mhekf_jax", "demo", "-o", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 0, res.stderr
    assert sorted(p.name for p in out.iterdir()) == FILES
    # overlay: side by side, every frame; the plain scene beside it
    overlay, scene = open_video(out / "overlay.mp4"), open_video(out / "scene.mp4")
    assert overlay.size == (1280, 480) and scene.size == (640, 480)
    assert sum(1 for _ in overlay) == 150
    assert load_track(out / "track.json").num_frames == 150
    meta = json.loads((out / "track.json").read_text())["metadata"]
    assert (meta["seed"], meta["capacity"], meta["image_size"]) == (DEMO_SEED, 64, [640, 480])
    # raw vs filtered accuracy, and the filter wins on this world
    rows = _table(res.stdout)
    assert set(rows) == {"raw detector", "MHEKF"}
    assert rows["MHEKF"][0] > rows["raw detector"][0]  # success AUC
    assert "success AUC" in res.stdout and "precision@20px" in res.stdout
    # progress on stderr
    assert "rendering 150/150 frames" in res.stderr

    # The filter's AUC beside its spread over seeds 0-29 at the same settings: every number
    # recomputed here with the public API, one world at a time.
    line = SPREAD_LINE.search(res.stdout)
    assert line, res.stdout
    own, median, p10, p90 = (float(v) for v in line.groups()[:4])
    assert f"{own:.3f}" == f"{rows['MHEKF'][0]:.3f}"
    aucs = _filter_aucs(range(30), capacity=64)
    assert DEMO_SEED < 30 and own == pytest.approx(aucs[DEMO_SEED], abs=6e-4)
    for printed, q in ((median, 50), (p10, 10), (p90, 90)):
        assert printed == pytest.approx(np.percentile(aucs, q), abs=6e-4)
    others = np.delete(aucs, DEMO_SEED)
    rank = int(line.group(5))
    assert 1 + (others > own + 1e-3).sum() <= rank <= 1 + (others > own - 1e-3).sum()
    spread = json.loads((out / "metrics.json").read_text())["spread"]
    assert spread["seeds"] == list(range(30)) and spread["rank"] == rank
    np.testing.assert_allclose(spread["auc"], aucs, atol=1e-4)

    # The default world is a typical one: between the 30th and 70th percentile of seeds 0-29
    # (a world picked for a good result sits near the top).
    lo, hi = np.percentile(aucs, [30, 70])
    assert lo <= aucs[DEMO_SEED] <= hi, (aucs[DEMO_SEED], lo, hi)


def test_run_demo_refuses_a_negative_spread(tmp_path):
    with pytest.raises(ValueError, match="spread"):
        run_demo(tmp_path, spread=-1, log=None)


def test_readme_says_the_detections_are_sampled_from_the_world_not_the_pixels():
    flat = " ".join((ROOT / "README.md").read_text().split())
    # the old claim: "runs a simulated noisy open-vocabulary detector on it" (the scene)
    assert "detector on it" not in flat
    assert "the detections are sampled from the simulated world, not from its pixels" in flat
    # and the accuracy it reports: a typical world, beside the spread over seeds
    assert "is a typical one" in flat and "over seeds 0-29 the filter's median is" in flat


def test_scene_draws_the_occluder_over_the_target():
    world = make_world(DEMO_SCENARIO, seed=6, num_frames=60, image_size=(320, 240))
    scene = SceneRenderer(world)
    t = int(np.flatnonzero(world.occluded)[0])
    occ = world.occluder_boxes[t]
    cx, cy = (int(round(v)) for v in world.target_boxes[t, :2])
    hidden = scene.frame(t)[cy, cx].astype(int)
    # the occluder is grey, the target orange
    assert abs(hidden[0] - hidden[2]) < 40 and np.isfinite(occ).all()
    visible = np.flatnonzero(~world.occluded & ~np.isfinite(world.occluder_boxes).all(-1))[0]
    cx, cy = (int(round(v)) for v in world.target_boxes[visible, :2])
    r, g, b = scene.frame(visible)[cy, cx].astype(int)
    assert r > b + 60


def test_scene_frames_are_deterministic():
    world = make_world(DEMO_SCENARIO, seed=2, num_frames=3, image_size=(64, 48))
    assert np.array_equal(SceneRenderer(world).frame(2), SceneRenderer(world).frame(2))


def test_docstring_examples_run():
    import doctest

    from mhekf_jax.viz import demo as module

    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0 and result.failed == 0
