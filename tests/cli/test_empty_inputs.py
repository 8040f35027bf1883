"""Empty inputs, as a new user meets them: no frames, or frames without a detection.

Every command and library call must give a clear one-line message and a well-formed empty
output, or a clear error (exit 2, or a ValueError), never a NumPy RuntimeWarning (errors
here), a NaN summary or a traceback.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("cv2")

import mhekf_jax as mk  # noqa: E402
from mhekf_jax import cli  # noqa: E402
from mhekf_jax.io import load_objects, save_detections  # noqa: E402
from mhekf_jax.io.tracks import TrackRecord, load_track, save_track  # noqa: E402
from mhekf_jax.viz.video import write_video  # noqa: E402

pytestmark = pytest.mark.filterwarnings("error::RuntimeWarning")

T, SIZE = 6, (160, 120)


def _dets(num_frames: int, slots: int = 2):
    z = np.zeros
    return mk.Detections.from_arrays(
        z((num_frames, slots, 4)),
        z((num_frames, slots)),
        z((num_frames, slots), bool),
        image_size=SIZE,
        fps=10.0,
    )


def _lost(num_frames: int) -> TrackRecord:
    return TrackRecord(
        np.full((num_frames, 4), np.nan),
        np.full((num_frames, 4, 4), np.nan),
        np.zeros(num_frames, bool),
        np.zeros(num_frames, np.int64),
    )


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("empty")
    (d / "empty.txt").write_text("")
    save_detections(_dets(0, 0), d / "t0.npz")
    save_detections(_dets(T), d / "zero.npz")  # T frames, not one detection
    save_track(_lost(0), d / "t0.json")
    save_track(_lost(T), d / "lost.json")
    frames = (np.full((SIZE[1], SIZE[0], 3), 90, np.uint8) for _ in range(T))
    write_video(d / "video.mp4", frames, fps=10)
    (d / "gt.txt").write_text("".join(f"{10 + i},20,30,40\n" for i in range(T)))
    (d / "gt_absent.txt").write_text("0,0,0,0\n" * T)  # OTB's "not visible" on every line
    (d / "mot_gt.txt").write_text("".join(f"{i + 1},1,10,20,30,40,1,-1,-1,-1\n" for i in range(T)))
    (d / "mot_empty.txt").write_text("")
    (d / "grid.json").write_text(json.dumps({"gate": [4.0, 9.0]}))
    return d


pytestmark = pytest.mark.usefixtures("cli_env")  # tests/conftest.py


def run(argv, capsys):
    import jax.numpy as jnp

    jnp.zeros(()).block_until_ready()  # JAX has started: `sweep` cannot add devices to pytest
    try:
        rc = cli.main([str(a) for a in argv])
    except SystemExit as e:
        rc = e.code
    out, err = capsys.readouterr()
    return rc, out, err


# name -> (argv with {d} for the files' folder, exit status, text stderr must hold, outputs
# that must exist afterwards (None: the first output must not exist))
CASES = {
    "track-all-no-frames": (
        "track {d}/empty.txt --image-size 160x120 --fps 10 --all --objects 2 --online -o {o}/a.txt",
        0,
        "empty.txt has no frames: the output has no objects",
        ["a.txt", "a.json"],
    ),
    "track-all-no-detection": (
        "track {d}/zero.npz --all --objects 2 -o {o}/a.txt",
        0,
        "zero.npz has 6 frames, no detection: the output has no objects",
        ["a.txt", "a.json"],
    ),
    "track-init-box-no-detection": (
        "track {d}/zero.npz --init-box 10,10,20,20 --capacity 4 --context 0 -o {o}/t.json",
        0,
        "no detection: the target only coasts from its init box",
        ["t.json"],
    ),
    "render-track-without-frames": (
        "render {d}/video.mp4 {d}/t0.npz {d}/t0.json -o {o}/r.mp4",
        2,
        "error: nothing to render: the track",
        None,
    ),
    "render-all-without-frames": (
        "render {d}/video.mp4 {d}/t0.npz {d}/empty.txt --all -o {o}/r.mp4",
        2,
        "error: nothing to render: the track",
        None,
    ),
    "eval-track-without-frames": (
        "eval {d}/t0.json --gt {d}/gt.txt --json {o}/e.json",
        2,
        "error: nothing to score: the track",
        None,
    ),
    "eval-gt-without-target": (
        "eval {d}/lost.json --gt {d}/gt_absent.txt --json {o}/e.json",
        2,
        "error: nothing to score: none of the 6 frames",
        None,
    ),
    "eval-mot-empty-gt": (
        "eval --mot {d}/mot_gt.txt --gt {d}/mot_empty.txt --json {o}/e.json",
        2,
        "mot_empty.txt has no rows",
        None,
    ),
    "sweep-no-frames": (
        "sweep {d}/t0.npz --gt {d}/gt.txt --grid {d}/grid.json -o {o}/sw",
        2,
        "t0.npz has no frames: nothing to sweep",
        None,
    ),
    "sweep-no-detection": (
        "sweep {d}/zero.npz --gt {d}/gt.txt --grid {d}/grid.json --capacity 2 --context 0 "
        "--init-from-gt -o {o}/sw",
        0,
        "zero.npz has no detection: every setting tracks the same",
        ["sw/sweep_results.csv"],
    ),
}


@pytest.mark.parametrize("name", list(CASES))
def test_an_empty_input_is_one_clear_line_and_a_well_formed_output(name, files, tmp_path, capsys):
    argv, code, message, outputs = CASES[name]
    rc, out, err = run(argv.format(d=files, o=tmp_path).split(), capsys)
    assert rc == code, err
    assert message in err, err
    assert "Traceback" not in err and "nan" not in out.lower()
    if code == 2:
        assert len(err.strip().splitlines()) == 1 or "warning" in err.splitlines()[0]
    if outputs is None:
        written = [p for p in tmp_path.rglob("*") if p.is_file()]
        assert not written, f"an output was written: {written}"
        return
    for rel in outputs:
        assert (tmp_path / rel).exists(), rel
    if name.startswith("track-all"):  # both files read back, with no object in them
        n = 0 if "no-frames" in name else T
        assert load_objects(tmp_path / "a.txt").ids == []
        assert load_objects(tmp_path / "a.json", num_frames=n).num_frames == n
    if name == "track-init-box-no-detection":
        assert load_track(tmp_path / "t.json").tracking.all()


# -- the library ----------------------------------------------------------------------------


def _smooth_with_lag(dets):
    out = mk.track(dets, capacity=4, context=0)
    return mk.smooth(out, dets, lag=2)


LIBRARY = {  # name -> (call, None if it must succeed, else the ValueError's message)
    "smooth-lag-no-frames": (lambda: _smooth_with_lag(_dets(0, 0)), None),
    "fit-no-frames": (lambda: mk.fit(_dets(0, 0), steps=1, capacity=2), "nothing to fit"),
    "fit-no-detection": (lambda: mk.fit(_dets(T), steps=1, capacity=2), "nothing to fit"),
    "sweep-no-frames": (
        lambda: mk.sweep(_dets(0, 0), np.zeros((0, 4)), {"gate": [4.0]}, capacity=2),
        "sequence 0 has no frames",
    ),
}


@pytest.mark.parametrize("name", list(LIBRARY))
def test_library_calls_on_empty_detections_succeed_or_say_why_not(name):
    call, message = LIBRARY[name]
    if message is None:
        res = call()
        assert np.asarray(res.box).shape == (0, 4)
    else:
        with pytest.raises(ValueError, match=message):
            call()
