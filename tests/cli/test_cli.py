"""The `mhekf` command driven as a user drives it: subprocesses, exit codes, one-line errors.

Every subprocess pays for a JAX import (seconds on a loaded 2-core machine), so the
subprocess tests are `track` and one case of each kind of bad input; render, eval, detect and
the remaining option checks call `cli.main` in-process, which is the same code minus the
process boundary.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("cv2")

import mhekf_jax as mk  # noqa: E402
from mhekf_jax import cli  # noqa: E402
from mhekf_jax.cli import common  # noqa: E402
from mhekf_jax.cli.main import COMMANDS, build_parser  # noqa: E402
from mhekf_jax.io import save_detections  # noqa: E402
from mhekf_jax.io.tracks import load_track, save_track  # noqa: E402
from mhekf_jax.viz.video import open_video, write_video  # noqa: E402

OTB = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "otb-crossing"
T, SIZE = 16, (160, 120)


def mhekf(*args):
    return subprocess.run(
        [sys.executable, "-m", "mhekf_jax", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=300,
    )


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A small sequence on disk: detections, a matching video, OTB-style ground truth.

    The same shapes (T, M = 6, capacity 8) as in test_trackio and test_render, so the
    in-process runs share one compilation.
    """
    d = tmp_path_factory.mktemp("seq")
    dets, gt = mk.synthetic.make_scenario(
        "clutter", seed=3, num_frames=T, image_size=SIZE, max_detections=6
    )
    save_detections(dets, d / "dets.npz")
    write_video(
        d / "video.mp4", (np.full((SIZE[1], SIZE[0], 3), 90, np.uint8) for _ in range(T)), fps=10
    )
    xywh = np.concatenate([gt[:, :2] - gt[:, 2:] / 2, gt[:, 2:]], 1)
    (d / "gt.txt").write_text("".join("\t".join(f"{v:.3f}" for v in r) + "\n" for r in xywh))
    (d / "fake.mp4").write_text("not a video\n")
    (d / "bad.npz").write_bytes(b"PK\x03\x04 this is no zip archive")
    (d / "bad.json").write_text('{"format": "mhekf-track", "frames": [{"tracking": "yes"}]}')
    save_track(mk.track(dets, capacity=8, init_box=gt[0]), d / "track.json")
    return d


@pytest.fixture(autouse=True)
def _keep_pjrt_nproc():
    """In-process `main` sets PJRT_NPROC for track and demo (`cli.process`): put it back."""
    before = os.environ.get("PJRT_NPROC")
    yield
    if before is None:
        os.environ.pop("PJRT_NPROC", None)
    else:
        os.environ["PJRT_NPROC"] = before


def run(argv, capsys):
    """``cli.main`` in-process as the entry point runs it: (exit status, stdout, stderr)."""
    try:
        rc = cli.main([str(a) for a in argv])
    except SystemExit as e:  # argparse: --help, usage errors
        rc = e.code
    out, err = capsys.readouterr()
    return rc, out, err


# --------------------------------------------------------------------------------------------
# the pipeline, as a user runs it


def test_track_writes_json_with_the_settings_used(files, tmp_path):
    res = mhekf(
        "track",
        files / "dets.npz",
        "-o",
        tmp_path / "track.json",
        "--capacity",
        "8",
        "--set",
        "meas_std_pos=3",
        "--init-from-gt",
        files / "gt.txt",
    )
    assert res.returncode == 0, res.stderr
    rec = load_track(tmp_path / "track.json")
    assert rec.num_frames == T and rec.tracking.all()
    assert rec.metadata["capacity"] == 8 and rec.metadata["params"]["meas_std_pos"] == 3.0
    assert "adapt" not in rec.metadata  # a noise given by --set is kept: no adapting
    assert "tracking in 16" in res.stdout and "mhekf track:" in res.stderr
    # it starts from the ground truth's frame-0 box (the file's x, y, w, h as the centre form)
    _, gt = mk.synthetic.make_scenario(
        "clutter", seed=3, num_frames=T, image_size=SIZE, max_detections=6
    )
    np.testing.assert_allclose(rec.metadata["init_box"], gt[0], atol=2e-3)
    np.testing.assert_allclose(rec.map_box[0], gt[0], atol=2e-3)


def test_track_with_the_detector_bias_model_records_it(files, tmp_path, capsys):
    out = tmp_path / "track.json"
    argv = ["track", files / "dets.npz", "-o", out, "--capacity", "8", "--model", "detector_bias"]
    rc, _, err = run([*argv, "--init-from-gt", files / "gt.txt"], capsys)
    assert rc == 0, err
    rec = load_track(out)
    assert rec.metadata["model"] == "detector_bias" and rec.tracking.all()
    assert np.isfinite(rec.map_box).all()
    cv = tmp_path / "cv.json"  # the same command with constant velocity tracks differently
    rc, _, err = run([*argv[:-1], "cv", "-o", cv, "--init-from-gt", files / "gt.txt"], capsys)
    assert rc == 0, err
    assert np.abs(load_track(cv).map_box - rec.map_box).max() > 1e-3


def test_render_writes_a_side_by_side_mp4_and_a_trajectory(files, capsys):
    d = files
    rc, out, err = run(
        [
            "render",
            d / "video.mp4",
            d / "dets.npz",
            d / "track.json",
            "-o",
            d / "overlay.mp4",
            "--side-by-side",
            "--gt",
            d / "gt.txt",
            "--trajectory",
            d / "traj.png",
            "--scale",
            "1",
        ],
        capsys,
    )
    assert rc == 0, err
    video = open_video(d / "overlay.mp4")
    assert video.size == (2 * SIZE[0], SIZE[1]) and sum(1 for _ in video) == T
    assert (d / "traj.png").stat().st_size > 1000
    assert "rendering 16/16 frames" in err and "overlay.mp4: 16 frames" in out


def test_render_scales_small_videos_up_by_default(files, tmp_path, capsys):
    d = files
    rc, _, err = run(
        [
            "render",
            d / "video.mp4",
            d / "dets.npz",
            d / "track.json",
            "-o",
            tmp_path / "o.mp4",
            "-q",
        ],
        capsys,
    )
    assert rc == 0, err
    assert open_video(tmp_path / "o.mp4").size == (4 * SIZE[0], 4 * SIZE[1])  # 120 px -> 480


def test_eval_prints_and_saves_auc_precision_and_iou(files, capsys):
    d = files
    rc, out, err = run(
        [
            "eval",
            d / "track.json",
            "--gt",
            d / "gt.txt",
            "--dets",
            d / "dets.npz",
            "--json",
            d / "scores.json",
        ],
        capsys,
    )
    assert rc == 0, err
    for word in ("success AUC", "precision@20px", "mean IoU", "raw detector", "MHEKF"):
        assert word in out
    scores = json.loads((d / "scores.json").read_text())
    assert 0 < scores["MHEKF (MAP track)"]["auc"] <= 1 and scores["gt_frames"] == T


@pytest.mark.parametrize("suffix", [".txt", ".csv"])
def test_track_formats_from_the_extension_load_back(files, capsys, suffix):
    out = files / f"track{suffix}"
    rc, _, err = run(
        [
            "track",
            files / "dets.npz",
            "-o",
            out,
            "-q",
            "--capacity",
            "8",
            "--init-box",
            "10,10,20,30",
        ],
        capsys,
    )
    assert rc == 0, err
    assert load_track(out, num_frames=T).num_frames == T


@pytest.mark.skipif(not (OTB / "img").is_dir(), reason="shared OTB data not present")
def test_detect_with_an_offline_detector_on_otb_frames(tmp_path, capsys):
    rc, out, err = run(
        [
            "detect",
            OTB / "img",
            "--query",
            "person",
            "--detector",
            "hog",
            "--max-frames",
            "2",
            "-o",
            tmp_path / "d.npz",
            "-q",
        ],
        capsys,
    )
    assert rc == 0, err
    dets = mk.load_detections(tmp_path / "d.npz")
    assert dets.num_frames == 2 and dets.image_size == (360, 240) and dets.detector


def test_an_unavailable_detector_is_a_runtime_failure(files, monkeypatch, capsys):
    import mhekf_jax.detect as detect

    def unavailable(*args, **kwargs):
        raise detect.DetectorUnavailable(
            "OWLv2 weights are not available offline: pass --model-id /path/to/owlv2."
        )

    monkeypatch.setattr(detect, "make_detector", unavailable)
    rc, _, err = run(
        [
            "detect",
            files / "video.mp4",
            "--query",
            "x",
            "--detector",
            "owlv2",
            "-o",
            files / "d.npz",
        ],
        capsys,
    )
    assert rc == 1 and err.strip().splitlines()[-1].startswith("mhekf detect: error: OWLv2")
    assert not (files / "d.npz").exists()


def test_an_unwritable_output_is_a_runtime_failure(files, capsys):
    rc, _, err = run(
        ["track", files / "dets.npz", "-o", files / "dets.npz" / "t.json", "-q"], capsys
    )
    assert rc == 1 and len(err.strip().splitlines()) == 1
    assert err.startswith("mhekf track: error:")


# --------------------------------------------------------------------------------------------
# bad input: one line, exit status 2, no traceback. One subprocess per kind, started together.

BAD = {
    "missing-file": (["track", "{d}/nope.npz", "-o", "{d}/t.json"], "not found"),
    "malformed-detections": (
        ["track", "{d}/bad.npz", "-o", "{d}/t.json"],
        "cannot load detections",
    ),
    "unreadable-video": (
        ["render", "{d}/fake.mp4", "{d}/dets.npz", "{d}/track.json", "-o", "{d}/o.mp4"],
        "cannot read video",
    ),
    "unknown-option-value": (
        ["detect", "{d}/video.mp4", "--query", "x", "--detector", "yolo", "-o", "{d}/d.npz"],
        "invalid choice: 'yolo'",
    ),
    "bad-set-name": (
        ["track", "{d}/dets.npz", "-o", "{d}/t.json", "--set", "nope=1"],
        "unknown parameter 'nope'",
    ),
}


@pytest.mark.parametrize("name", list(BAD))
def test_bad_input_is_one_line_naming_the_problem(files, name):
    args, match = BAD[name]
    res = mhekf(*(a.format(d=files) for a in args))
    lines = res.stderr.strip().splitlines()
    assert res.returncode == 2, res.stderr
    assert len(lines) == 1 and "Traceback" not in res.stderr
    assert lines[0].startswith(f"mhekf {args[0]}: error:") and match in lines[0], lines[0]
    assert res.stdout == ""
    assert not list(files.glob(".*.tmp*"))  # no temporary file left behind


@pytest.mark.parametrize(
    "argv, match",
    [
        (["track", "{d}/dets.npz", "-o", "{d}/t.xml"], "must end in .json, .txt, .csv"),
        (["track", "{d}/dets.npz", "-o", "{d}/t.json", "--init-box", "1,2,3"], "x,y,w,h"),
        (["track", "{d}/dets.npz", "-o", "{d}/t.json", "--capacity", "0"], "positive integer"),
        (["track", "{d}/dets.npz", "-o", "{d}/t.json", "--set", "gate=-1"], "must be > 0"),
        (["track", "{d}/dets.npz", "-o", "{d}/t.json", "--set", "gate"], "name=value"),
        (["track", "{d}/dets.npz", "-o", "{d}/t.json", "--assoc", "nn"], "invalid choice"),
        (["demo", "--size", "big"], "WxH"),
        (
            ["render", "{d}/video.mp4", "{d}/dets.npz", "{d}/track.json", "-o", "{d}/o.gif"],
            "must end in .mp4",
        ),
        (
            [
                "detect",
                "{d}/video.mp4",
                "--query",
                "x",
                "--detector",
                "hog",
                "--resize",
                "huge",
                "-o",
                "{d}/d.npz",
            ],
            "--resize",
        ),
        (["eval", "{d}/nope.json", "--gt", "{d}/gt.txt"], "track file not found"),
        (["eval", "{d}/bad.json", "--gt", "{d}/gt.txt"], "malformed track"),
        (["eval", "{d}/bad.json", "--gt", "{d}/nope.txt"], "ground truth not found"),
        (["track", "{d}/dets.npz", "-o", "{d}/t.json", "--set", "gate=wide"], "expected a number"),
        (["track", "{d}/dets.npz"], "required: -o"),
        (
            ["detect", "{d}/nope.mp4", "--query", "x", "--detector", "hog", "-o", "{d}/d.npz"],
            "video not found",
        ),
        (["track", "{d}/gt.txt", "-o", "{d}/t.json"], "cannot load detections"),
        (["eval", "{d}/bad.json", "--gt", "{d}/bad.npz"], "bad ground truth"),
        (["track", "{d}/dets.npz", "-o", "{d}/t.json", "--objects", "4"], "need --all"),
        (["track", "{d}/dets.npz", "-o", "{d}/t.csv", "--all"], "must end in .txt, .json"),
        (
            ["render", "{d}/video.mp4", "{d}/dets.npz", "{d}/gt.txt", "--all", "-o", "{d}/o.mp4"],
            "line 1: expected at least 6",
        ),
    ],
)
def test_more_bad_input_exits_2_with_one_line(files, capsys, argv, match):
    rc, out, err = run([a.format(d=files) for a in argv], capsys)
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1, err
    assert lines[0].startswith(f"mhekf {argv[0]}: error:") and match in lines[0], lines[0]


def test_track_all_writes_mot_and_json_and_render_draws_every_id(files, tmp_path, capsys):
    rc, out, err = run(
        ["track", files / "dets.npz", "--all", "-o", tmp_path / "tracks.txt", "--objects", "6"],
        capsys,
    )
    assert rc == 0, err
    lines = (tmp_path / "tracks.txt").read_text().splitlines()
    assert lines and all(len(li.split(",")) == 10 and li.endswith(",-1,-1,-1") for li in lines)
    frames = [int(li.split(",")[0]) for li in lines]
    assert min(frames) >= 1 and max(frames) <= T and frames == sorted(frames)
    doc = json.loads((tmp_path / "tracks.json").read_text())
    assert doc["format"] == "mhekf-objects" and doc["metadata"]["objects"] == 6
    assert len(doc["frames"]) == T and "linked, gaps filled" in out
    adapt = doc["metadata"]["adapt"]  # every instance adapts by default, by the frame's evidence
    assert adapt["evidence"] == "frame" and len(adapt["settings"]) == 18
    assert adapt["chosen"] == adapt["settings"][int(np.argmax(adapt["log_evidence"]))]
    assert "by the frame evidence" in err
    rc, out, err = run(
        [
            "render",
            files / "video.mp4",
            files / "dets.npz",
            tmp_path / "tracks.json",
            "--all",
            "-o",
            tmp_path / "all.mp4",
        ],
        capsys,
    )
    assert rc == 0, err
    assert (tmp_path / "all.mp4").stat().st_size > 0 and f"{T} frames" in out


def test_track_all_online_relinks_ids_causally_and_no_link_keeps_the_filters(
    files, tmp_path, capsys
):
    import jax

    from mhekf_jax.analysis.objects import link_online, relabel
    from mhekf_jax.io import load_detections
    from mhekf_jax.io.objects import mot_rows

    base = ["track", files / "dets.npz", "--all", "--objects", "6", "--no-adapt", "--online"]
    rc, out, err = run([*base, "-o", tmp_path / "a.txt", "--max-gap", "3"], capsys)
    assert rc == 0, err
    assert "(online, ids relinked)" in out
    rc, out, err = run([*base, "--no-link", "-o", tmp_path / "b.txt"], capsys)
    assert rc == 0 and "(online)" in out, err
    dets = load_detections(files / "dets.npz")
    objs = jax.tree.map(np.asarray, mk.track_objects(dets, objects=6))
    mapping = link_online(objs, float(dets.fps), max_gap=3.0)
    raw = np.loadtxt(tmp_path / "b.txt", delimiter=",", ndmin=2)
    linked = np.loadtxt(tmp_path / "a.txt", delimiter=",", ndmin=2)
    np.testing.assert_allclose(raw, mot_rows(objs), atol=1e-3)
    np.testing.assert_allclose(linked, mot_rows(relabel(objs, mapping)), atol=1e-3)
    meta = json.loads((tmp_path / "a.json").read_text())["metadata"]
    assert meta["online_relink"] == {
        "relink_max_gap_s": 3.0, "relink_max_dist": 0.5, "relink_by_colour": None,
    }  # fmt: skip
    assert meta["offline"] is None
    assert json.loads((tmp_path / "b.json").read_text())["metadata"]["online_relink"] is None
    for extra, match in (
        (["--no-link"], "is for --online"),
        (["--online", "--no-link", "--max-gap", "1"], "--no-link has none"),
    ):
        argv = ["track", files / "dets.npz", "--all", *extra, "-o", tmp_path / "c.txt"]
        rc, _, err = run(argv, capsys)
        assert rc == 2 and match in err, err


def test_an_empty_detections_file_is_a_clear_note_and_an_empty_track(tmp_path, capsys):
    import warnings

    (tmp_path / "empty.txt").write_text("")
    out_path = tmp_path / "t.json"
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no NumPy "mean of empty slice" on the way
        rc, out, err = run(
            ["track", tmp_path / "empty.txt", "--image-size", "640x480", "-o", out_path], capsys
        )
    assert rc == 0, err
    assert "has no frames: the output has no track" in err
    assert "nan" not in out and load_track(out_path).num_frames == 0


def test_no_command_is_a_usage_error(capsys):
    rc, _, err = run([], capsys)
    assert rc == 2 and err.startswith("mhekf: error: a command is required")


def test_render_refuses_detections_of_another_length(files, tmp_path, capsys):
    dets, _ = mk.synthetic.make_scenario("easy", seed=0, num_frames=5, image_size=SIZE)
    save_detections(dets, tmp_path / "short.npz")
    rc, _, err = run(
        [
            "render",
            files / "video.mp4",
            tmp_path / "short.npz",
            files / "track.json",
            "-o",
            tmp_path / "o.mp4",
        ],
        capsys,
    )
    assert rc == 2 and "frames" in err
    assert not (tmp_path / "o.mp4").exists()


@pytest.mark.parametrize("command", ["demo", "detect", "track", "render", "eval"])
def test_every_subcommand_has_help_with_an_example(capsys, command):
    rc, out, _ = run([command, "--help"], capsys)
    assert rc == 0
    assert out.startswith(f"usage: mhekf {command}") and f"example:\n  mhekf {command}" in out


def test_sweep_is_registered():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    assert list(sub.choices) == ["demo", "detect", "track", "render", "eval", "sweep"]
    assert [m.__name__.rsplit(".", 1)[1] for m in COMMANDS] == list(sub.choices)
    for module in COMMANDS:  # one module per sub-command, its `run` the handler
        assert sub.choices[module.__name__.rsplit(".", 1)[1]].get_default("func") is module.run


def test_sweep_runs_through_main(capsys):
    import jax.numpy as jnp

    jnp.zeros(()).block_until_ready()  # JAX has started: `main` cannot add devices to pytest
    rc, out, _ = run(["sweep", "--help"], capsys)
    assert rc == 0 and out.startswith("usage: mhekf sweep") and "--grid GRID" in out
    rc, _, err = run(
        ["sweep", "d.npz", "--gt", "g.txt", "--grid", "g.json", "--capacity", "0"], capsys
    )
    assert rc == 2 and err == "mhekf sweep: error: --capacity must be >= 1, got 0\n"


def test_version_names_the_package_and_the_topk_backend(capsys):
    rc, out, err = run(["--version"], capsys)
    assert rc == 0 and err == ""
    assert out.splitlines() == [f"mhekf-jax {mk.__version__}", mk.topk_backend()]
    assert out.splitlines()[1].startswith("top-k: ")


@pytest.mark.parametrize("traceback", [False, True])
def test_a_runtime_failure_is_one_line_unless_a_traceback_is_asked_for(
    monkeypatch, capsys, traceback
):
    from mhekf_jax import settings
    from mhekf_jax.cli import eval as eval_command

    def fails(args):
        raise ValueError("boom\nsecond line")

    monkeypatch.setattr(eval_command, "run", fails)
    monkeypatch.setattr(settings, "TRACEBACK", traceback)
    rc, out, err = run(["eval", "t.json", "--gt", "g.txt"], capsys)
    assert rc == 1 and out == ""
    assert err.splitlines()[-1] == "mhekf eval: error: ValueError: boom second line"
    assert ("Traceback" in err) == traceback and (len(err.splitlines()) == 1) != traceback


def test_ctrl_c_exits_130(monkeypatch, capsys):
    from mhekf_jax.cli import eval as eval_command

    def interrupted(args):
        raise KeyboardInterrupt

    monkeypatch.setattr(eval_command, "run", interrupted)
    rc, _, err = run(["eval", "t.json", "--gt", "g.txt"], capsys)
    assert rc == 130 and err == "mhekf eval: interrupted\n"


def test_parse_set_reads_inf_and_refuses_nan():
    assert common.parse_set(["max_misses=inf", "prune_threshold=1e-3"]) == {
        "max_misses": float("inf"),
        "prune_threshold": 1e-3,
    }
    with pytest.raises(common.CLIError, match="gate"):
        common.parse_set(["gate=nan"])
    # context_patience: a time, > 0, inf = off (DESIGN "Objects that wait")
    assert common.parse_set(["context_patience=inf"]) == {"context_patience": float("inf")}
    assert common.parse_set(["context_patience=1.5"]) == {"context_patience": 1.5}
    with pytest.raises(common.CLIError, match="context_patience: must be > 0"):
        common.parse_set(["context_patience=0"])


@pytest.mark.parametrize("name", ["main", "common", "process", "sweep"])
def test_docstring_examples_run(name):
    import doctest
    import importlib

    module = importlib.import_module(f"mhekf_jax.cli.{name}")
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0 and result.failed == 0


def test_track_multi_query_file_writes_one_track_per_query(files, tmp_path, capsys):
    from mhekf_jax.analysis import multi

    a, _ = mk.synthetic.make_scenario(
        "clutter", seed=3, num_frames=T, image_size=SIZE, max_detections=6
    )
    b, _ = mk.synthetic.make_scenario(
        "easy", seed=4, num_frames=T - 4, image_size=SIZE, max_detections=6
    )
    stacked = multi.stack_detections([a, b], queries=["person", "black hat"])
    multi.save_multi_detections(stacked, tmp_path / "multi.npz")
    rc, out, err = run(
        ["track", tmp_path / "multi.npz", "-o", tmp_path / "t.json", "--capacity", "8", "-q"],
        capsys,
    )
    assert rc == 0, err
    one = load_track(tmp_path / "t.person.json")
    two = load_track(tmp_path / "t.black-hat.json")
    assert len(one.map_box) == T and len(two.map_box) == T - 4
    want = mk.track(b, capacity=8)  # a query of a multi-query file: the filter once, no adapt
    np.testing.assert_allclose(two.map_box, np.asarray(want.map_box), atol=1e-3, equal_nan=True)
    assert "adapt" not in two.metadata
    rc, _, err = run(
        ["track", tmp_path / "multi.npz", "-o", tmp_path / "y.json", "--adapt"], capsys
    )
    assert rc == 2 and "for a single-query file" in err
    rc, _, err = run(
        ["track", tmp_path / "multi.npz", "-o", tmp_path / "x.json", "--init-box", "1,2,3,4"],
        capsys,
    )
    assert rc == 2 and "multi-query" in err


def test_track_video_gives_every_detection_its_colour_and_the_chosen_weight(
    files, tmp_path, capsys, monkeypatch
):
    import jax

    from mhekf_jax.analysis import objects as objlib
    from mhekf_jax.analysis.appearance import TARGET_APPEARANCE, attach_color_histograms
    from mhekf_jax.analysis.objects import (
        APPEARANCE,
        link_online,
        refine,
        relabel,
        tracklet_appearance,
    )

    video = files / "video.mp4"
    out_txt = tmp_path / "tracks.txt"
    args = ["track", files / "dets.npz", "--all", "--video", video, "-o", out_txt, "--objects", "6"]
    seen = []  # what the command hands the offline step (on this grey video the colour rule
    # links what motion alone links, so the rows below cannot tell whether it was given)
    monkeypatch.setattr(
        objlib, "refine", lambda *a, **kw: seen.append(kw.get("appearance")) or refine(*a, **kw)
    )
    rc, _, err = run(args, capsys)
    assert rc == 0, err
    monkeypatch.undo()
    assert "colour histograms of every detection" in err
    doc = json.loads((tmp_path / "tracks.json").read_text())
    for k, v in APPEARANCE.items():
        assert doc["metadata"]["params"][k] == pytest.approx(v)
    assert doc["metadata"]["offline"]["link_by_colour"] == {"min_cos": 0.7, "max_dist": 1.0}
    # the same as the library on the same frames: histograms, the chosen weight, refine
    # with the colour rule
    dets = mk.io.load_detections(files / "dets.npz")
    frames = (f[..., ::-1] for f in open_video(video))
    coloured = attach_color_histograms(dets, frames)
    objs = mk.track_objects_adaptive(coloured, objects=6).objects  # --all adapts by default
    app = tracklet_appearance(objs, coloured)
    assert len(seen) == 1 and seen[0] is not None and seen[0].keys() == app.keys() and app
    for i, v in app.items():
        np.testing.assert_allclose(seen[0][i], v, rtol=1e-5, atol=1e-6)
    rows, _ = refine(mk.io.mot_rows(objs), float(dets.fps), appearance=app)
    got = np.loadtxt(out_txt, delimiter=",", ndmin=2)
    np.testing.assert_allclose(got[:, :6], rows[:, :6], rtol=1e-5, atol=1e-3)
    # --online: the ids re-identified causally by colour as well as motion
    online = tmp_path / "online.txt"
    rc, _, err = run([*args[:-3], online, "--objects", "6", "--online"], capsys)
    assert rc == 0, err
    meta = json.loads((tmp_path / "online.json").read_text())["metadata"]
    assert meta["online_relink"]["relink_by_colour"] == {"min_cos": 0.7, "max_dist": 1.0}
    objs = jax.tree.map(np.asarray, objs)
    linked = relabel(objs, link_online(objs, float(dets.fps), dets=coloured))
    got = np.loadtxt(online, delimiter=",", ndmin=2)
    np.testing.assert_allclose(got[:, :6], mk.io.mot_rows(linked)[:, :6], rtol=1e-5, atol=1e-3)
    # one target: its own chosen weight; --set still wins
    one = tmp_path / "one.json"
    args = ["track", files / "dets.npz", "--video", video, "-o", one, "--capacity", "8"]
    rc, _, err = run([*args, "--set", "template_rate=0.3"], capsys)
    assert rc == 0, err
    params = json.loads(one.read_text())["metadata"]["params"]
    assert params["appearance_weight"] == pytest.approx(TARGET_APPEARANCE["appearance_weight"])
    assert params["template_rate"] == pytest.approx(0.3)


def test_track_video_of_another_length_or_size_is_a_clear_error(files, tmp_path, capsys):
    short = tmp_path / "short.mp4"
    write_video(short, (np.zeros((SIZE[1], SIZE[0], 3), np.uint8) for _ in range(T - 3)), fps=10)
    small = tmp_path / "small.mp4"
    write_video(small, (np.zeros((60, 80, 3), np.uint8) for _ in range(T)), fps=10)
    for video, what in ((short, "frames for detections with T"), (small, "image size")):
        out = tmp_path / "t.txt"
        args = ["track", files / "dets.npz", "--all", "--video", video, "-o", out]
        rc, _, err = run(args, capsys)
        assert rc == 2 and str(video) in err and what in err, err
        assert not out.exists()


def test_track_video_with_a_multi_query_file_is_a_clear_error(files, tmp_path, capsys):
    from mhekf_jax.analysis import multi

    a, _ = mk.synthetic.make_scenario("easy", seed=5, num_frames=T, image_size=SIZE)
    stacked = multi.stack_detections([a, a], queries=["person", "hat"])
    multi.save_multi_detections(stacked, tmp_path / "multi.npz")
    out = tmp_path / "t.json"
    args = ["track", tmp_path / "multi.npz", "--video", files / "video.mp4", "-o", out]
    rc, _, err = run(args, capsys)
    assert rc == 2 and "--video takes a single-query detections file" in err
    assert not list(tmp_path.glob("t*.json"))
