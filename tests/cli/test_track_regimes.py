"""`mhekf track` and issue 22: --regimes, --adapt, and the lost count of the summary."""

from __future__ import annotations

import json

import numpy as np
import pytest

import mhekf_jax as mk
from mhekf_jax.analysis.adapt import scale_noise, settings_grid
from mhekf_jax.cli.main import main
from mhekf_jax.io import save_detections
from mhekf_jax.io.tracks import load_track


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
    assert adapt["settings"] == settings_grid()  # the library's default grid
    assert adapt["chosen"] == adapt["settings"][int(ev.argmax())]


@pytest.mark.parametrize(
    ("evidence", "weights"),
    [
        ("target", {"log_evidence": 1.0}),
        ("frame", {"frame_log_evidence": 1.0}),
        ("blend", {"log_evidence": 1.0, "frame_log_evidence": 0.5}),
    ],
)
def test_adapt_evidence_sums_that_evidence(dets_file, capsys, cli_env, evidence, weights):
    out = dets_file / f"{evidence}.json"
    args = ("-o", out, "--capacity", 8, "--context", 2, "--adapt-evidence", evidence)
    assert run(capsys, dets_file / "dets.npz", *args)[0] == 0
    adapt = json.loads(out.read_text())["metadata"]["adapt"]
    assert adapt["evidence"] == evidence
    dets = mk.load_detections(dets_file / "dets.npz")
    p = mk.Params.default(dets.image_size, fps=dets.fps)
    want = []
    for s in adapt["settings"]:  # each setting by a plain call
        tr = mk.track(dets, scale_noise(p, **s), capacity=8, context=2)
        want.append(
            sum(
                w * float(np.sum(np.asarray(getattr(tr, f), np.float64)))
                for f, w in weights.items()
            )
        )
    np.testing.assert_allclose(adapt["log_evidence"], want, rtol=1e-4, atol=1e-2)


@pytest.mark.parametrize("ask", [("--adapt",), ("--adapt-evidence", "target")])
def test_set_noise_with_adapt_scales_it_and_keeps_the_base(dets_file, capsys, cli_env, ask):
    out = dets_file / "s.json"
    args = ("-o", out, "--capacity", 8, "--context", 2, "--set", "meas_rel_pos=0.1", *ask)
    assert run(capsys, dets_file / "dets.npz", *args)[0] == 0
    meta = json.loads(out.read_text())["metadata"]
    chosen = meta["adapt"]["chosen"]
    assert meta["adapt"]["base_params"]["meas_rel_pos"] == pytest.approx(0.1)
    assert meta["params"]["meas_rel_pos"] == pytest.approx(0.1 * chosen["meas"])


def test_no_detections_keeps_the_base_noise(tmp_path, capsys, cli_env):
    """Every setting has the same evidence without a detection: the tie goes to (1, 1)."""
    dets = mk.Detections.from_frames([([], [])] * 5, image_size=(320, 240), fps=10.0)
    save_detections(dets, tmp_path / "empty.npz")
    out = tmp_path / "e.json"
    args = ("-o", out, "--capacity", 4, "--context", 2, "--init-box", "50,50,10,20")
    assert run(capsys, tmp_path / "empty.npz", *args)[0] == 0
    adapt = json.loads(out.read_text())["metadata"]["adapt"]
    assert len(set(adapt["log_evidence"])) == 1
    assert adapt["chosen"] == {"accel": 1.0, "meas": 1.0, "size": 1.0}


def test_one_target_adapts_by_default_and_no_adapt_runs_the_filter_once(dets_file, capsys, cli_env):
    dets = mk.load_detections(dets_file / "dets.npz")
    on, off = dets_file / "on.json", dets_file / "off.json"
    assert run(capsys, dets_file / "dets.npz", "-o", on, "--capacity", 8, "--context", 2)[0] == 0
    args = ("-o", off, "--capacity", 8, "--context", 2, "--no-adapt")
    assert run(capsys, dets_file / "dets.npz", *args)[0] == 0
    meta_on = json.loads(on.read_text())["metadata"]
    meta_off = json.loads(off.read_text())["metadata"]
    assert meta_on["adapt"]["evidence"] == "blend" and "adapt" not in meta_off
    # the adapted track is the chosen setting's own track
    p = mk.Params.default(dets.image_size, fps=dets.fps)
    c = meta_on["adapt"]["chosen"]
    own = mk.track(dets, scale_noise(p, **c), capacity=8, context=2)
    own_box = np.where(np.asarray(own.tracking)[:, None], np.asarray(own.map_box), np.nan)
    np.testing.assert_allclose(np.asarray(load_track(on).map_box), own_box, rtol=1e-5, atol=1e-3)
    plain = mk.track(dets, capacity=8, context=2)  # the default Params, once
    plain_box = np.where(np.asarray(plain.tracking)[:, None], np.asarray(plain.map_box), np.nan)
    boxes = np.asarray(load_track(off).map_box)
    np.testing.assert_allclose(boxes, plain_box, rtol=1e-5, atol=1e-3)


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (("--no-adapt", "--adapt-evidence", "frame"), "--adapt-evidence needs --adapt"),
        (("--all", "--adapt-evidence", "target"), "--all adapts by the frame's evidence"),
        (("--all", "--regimes", "0.5,1"), "are for one target"),
    ],
)
def test_adapt_flags_are_checked(dets_file, capsys, cli_env, flags, message):
    out = dets_file / "bad.json"
    rc, io = run(capsys, dets_file / "dets.npz", "-o", out, *flags)
    assert rc == 2 and message in io.err
    assert not out.exists()
