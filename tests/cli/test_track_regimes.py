"""`mhekf track` and issue 22: --regimes, --adapt, and the lost count of the summary."""

from __future__ import annotations

import json

import numpy as np
import pytest

import mhekf_jax as mk
from mhekf_jax.cli.main import main
from mhekf_jax.io import save_detections


@pytest.fixture(scope="module")
def dets_file(tmp_path_factory):
    """A target that disappears for 3 s at 10 fps (max_coast 2 s: lost), then comes back."""
    frames = []
    for t in range(60):
        boxes, scores = [], []
        if not 10 <= t < 40:
            boxes.append([60.0 + 2 * t, 60.0, 20.0, 40.0])
            scores.append(0.9)
        frames.append((boxes, scores))
    d = tmp_path_factory.mktemp("lost")
    dets = mk.Detections.from_frames(frames, image_size=(320, 240), fps=10.0)
    save_detections(dets, d / "dets.npz")
    return d


def run(capsys, *args):
    rc = main(["track", *map(str, args), "-q"])
    return rc, capsys.readouterr()


def test_summary_counts_lost_frames_and_metadata_lists_them(dets_file, capsys, cli_env):
    out = dets_file / "t.json"
    rc, io = run(capsys, dets_file / "dets.npz", "-o", out, "--capacity", 8, "--context", 2)
    assert rc == 0
    meta = json.loads(out.read_text())["metadata"]
    lost = meta["lost_frames"]
    # coasting from frame 10: misses * 0.1 s > 2 s on frame 30 (the 21st miss), then no
    # detection until frame 40, so no track and still lost; born again on frame 40
    assert lost == list(range(30, 40))
    assert "lost in 10" in io.out
    assert meta["regimes"] == list(mk.DEFAULT_REGIMES)


def test_regimes_flag_is_checked_and_recorded(dets_file, capsys, cli_env):
    out = dets_file / "r.json"
    rc, _ = run(capsys, dets_file / "dets.npz", "-o", out, "--capacity", 8, "--regimes", "1")
    assert rc == 0
    assert json.loads(out.read_text())["metadata"]["regimes"] == [1.0]
    with pytest.raises(SystemExit) as e:
        main(["track", str(dets_file / "dets.npz"), "-o", str(out), "--regimes", "0.5,2"])
    assert e.value.code == 2
    assert "exactly one 1.0" in capsys.readouterr().err


def test_adapt_reports_the_chosen_setting(dets_file, capsys, cli_env):
    out = dets_file / "a.json"
    rc, io = run(
        capsys, dets_file / "dets.npz", "-o", out, "--capacity", 8, "--context", 2, "--adapt"
    )
    assert rc == 0
    adapt = json.loads(out.read_text())["metadata"]["adapt"]
    ev = np.asarray(adapt["log_evidence"])
    assert len(adapt["settings"]) == 9 and adapt["chosen"] == adapt["settings"][int(ev.argmax())]
