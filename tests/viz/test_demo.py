"""`mhekf demo`: the offline end-to-end run, driven as a user would, and its scene renderer."""

from __future__ import annotations

import re
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("cv2")

from mhekf_jax.data.synthetic import make_world  # noqa: E402
from mhekf_jax.io.tracks import load_track  # noqa: E402
from mhekf_jax.viz.demo import DEMO_SCENARIO, SceneRenderer  # noqa: E402
from mhekf_jax.viz.video import open_video  # noqa: E402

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


def test_demo_end_to_end_writes_its_files_and_prints_accuracy(tmp_path):
    # One run checked several ways: the run is the expensive part (a JAX import, a compile).
    out = tmp_path / "out"
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "mhekf_jax",
            "demo",
            "-o",
            str(out),
            "--frames",
            "40",
            "--size",
            "320x240",
            "--capacity",
            "16",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 0, res.stderr
    assert sorted(p.name for p in out.iterdir()) == FILES
    # overlay: side by side, every frame; the plain scene beside it
    overlay, scene = open_video(out / "overlay.mp4"), open_video(out / "scene.mp4")
    assert overlay.size == (640, 240) and scene.size == (320, 240)
    assert sum(1 for _ in overlay) == 40
    assert load_track(out / "track.json").num_frames == 40
    # raw vs filtered accuracy, and the filter wins on this world
    rows = _table(res.stdout)
    assert set(rows) == {"raw detector", "MHEKF"}
    assert rows["MHEKF"][0] > rows["raw detector"][0]  # success AUC
    assert "success AUC" in res.stdout and "precision@20px" in res.stdout
    # progress on stderr
    assert "rendering 40/40 frames" in res.stderr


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
