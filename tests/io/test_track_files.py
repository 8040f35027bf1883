"""Track files: JSON / MOT / CSV round trips, metadata, atomic writes, malformed input."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import mhekf_jax as mk
from mhekf_jax.io.tracks import TrackRecord, load_track, save_track, track_format


@pytest.fixture(scope="module")
def track():
    # the same shapes as in test_render and test_cli: one compilation per test process
    dets, gt = mk.synthetic.make_scenario(
        "clutter", seed=0, num_frames=16, image_size=(160, 120), max_detections=6
    )
    return mk.track(dets, capacity=8, init_box=gt[0])


def _lost_record():
    box = np.array([[10.0, 20, 4, 6], [np.nan] * 4, [30.5, 40.25, 8, 10]])
    cov = np.stack([np.eye(4) * (i + 1) for i in range(3)])
    cov[1] = np.nan
    return TrackRecord(
        box,
        cov,
        np.array([True, False, True]),
        np.array([2, 0, 1]),
        weights=np.array([[0.75, 0.25], [0, 0], [1, 0]]),
    )


def test_json_round_trip_keeps_boxes_hypotheses_and_metadata(tmp_path, track):
    meta = {"query": "person", "params": {"gate": math.inf}, "init_box": [1.0, 2.0, 3.0, 4.0]}
    rec = load_track(save_track(track, tmp_path / "t.json", metadata=meta))
    assert rec.num_frames == 16
    np.testing.assert_allclose(rec.map_box, np.asarray(track.map_box), rtol=1e-6)
    np.testing.assert_allclose(rec.map_cov, np.asarray(track.map_cov), rtol=1e-6)
    np.testing.assert_allclose(rec.mixture_box, np.asarray(track.mixture_box), rtol=1e-6)
    np.testing.assert_array_equal(rec.tracking, np.asarray(track.tracking))
    np.testing.assert_array_equal(rec.n_active, np.asarray(track.n_active))
    np.testing.assert_allclose(rec.weights, np.asarray(track.weights), rtol=1e-6)
    np.testing.assert_array_equal(rec.det_index, np.asarray(track.det_index))
    np.testing.assert_array_equal(rec.parent, np.asarray(track.parent))
    assert rec.metadata["query"] == "person" and rec.metadata["params"]["gate"] == "inf"
    assert rec.metadata["capacity"] == 8


def test_json_frames_hold_both_box_conventions(tmp_path, track):
    doc = json.loads(save_track(track, tmp_path / "t.json").read_text())
    f = doc["frames"][3]
    cx, cy, w, h = f["box_cxcywh"]
    x, y, w2, h2 = f["box_xywh"]
    assert (x + w / 2, y + h / 2, w2, h2) == pytest.approx((cx, cy, w, h))
    assert set(f) >= {"frame", "tracking", "n_active", "covariance", "hypotheses"}


@pytest.mark.parametrize("suffix", [".json", ".txt", ".csv"])
def test_every_format_keeps_lost_frames_lost(tmp_path, suffix):
    rec = _lost_record()
    back = load_track(save_track(rec, tmp_path / f"t{suffix}"), num_frames=3)
    np.testing.assert_array_equal(back.tracking, [True, False, True])
    np.testing.assert_allclose(back.map_box, rec.map_box)  # NaN where lost
    np.testing.assert_allclose(back.map_weight, [0.75, 0.0, 1.0])


def test_csv_keeps_the_covariance_diagonal(tmp_path):
    back = load_track(save_track(_lost_record(), tmp_path / "t.csv"))
    np.testing.assert_allclose(np.diagonal(back.map_cov[2]), [3, 3, 3, 3])
    np.testing.assert_array_equal(back.n_active, [2, 0, 1])


def test_mot_file_is_one_based_xywh(tmp_path):
    text = save_track(_lost_record(), tmp_path / "t.txt").read_text().splitlines()
    assert text == ["1,1,8,17,4,6,0.75,-1,-1,-1", "3,1,26.5,35.25,8,10,1,-1,-1,-1"]


def test_mot_without_num_frames_ends_at_its_last_line(tmp_path):
    assert load_track(save_track(_lost_record(), tmp_path / "t.txt")).num_frames == 3


def test_save_replaces_an_existing_file_and_leaves_no_temp(tmp_path, track):
    out = tmp_path / "t.csv"
    out.write_text("old\n")
    save_track(track, out)
    assert out.read_text().startswith("frame,tracking")
    assert [p.name for p in tmp_path.iterdir()] == ["t.csv"]


def test_unknown_extension_is_refused_before_writing(tmp_path, track):
    with pytest.raises(ValueError, match=r"\.json, \.txt, \.csv"):
        save_track(track, tmp_path / "t.xml")
    assert list(tmp_path.iterdir()) == []
    assert track_format("a.xml", "csv") == "csv"


@pytest.mark.parametrize(
    "name, text, match",
    [
        ("t.json", "{not json", "not valid JSON"),
        ("t.json", '{"frames": []}', "not an mhekf track file"),
        (
            "t.json",
            '{"format": "mhekf-track", "frames": [{"frame": 0, "tracking": 1}]}',
            "frame 0: field 'tracking'",
        ),
        (
            "t.json",
            '{"format": "mhekf-track", "frames": [{"frame": 0, "tracking": true, '
            '"box_cxcywh": [1, 2, 3]}]}',
            "box_cxcywh",
        ),
        ("t.txt", "1,1,0,0,4,4,1\n2,1,0,0\n", "line 2"),
        ("t.txt", "1,1,0,0,4,4,1\n2,2,0,0,4,4,1\n", "one target"),
        ("t.txt", "0,1,0,0,4,4,1\n", "frame must be an integer >= 1"),
        ("t.csv", "a,b,c\n", "header"),
        (
            "t.csv",
            "frame,tracking,n_active,cx,cy,w,h,x,y,var_cx,var_cy,var_w,var_h,map_weight\n"
            "0,1,1,,,,,,,,,,,\n",
            "line 2",
        ),
    ],
)
def test_malformed_files_name_the_file_and_place(tmp_path, name, text, match):
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(ValueError, match=match) as e:
        load_track(path)
    assert str(path) in str(e.value)


def test_missing_file_is_filenotfound(tmp_path):
    with pytest.raises(FileNotFoundError):
        load_track(tmp_path / "nope.json")


def test_num_frames_shorter_than_the_file_is_refused(tmp_path):
    with pytest.raises(ValueError, match="more than num_frames"):
        load_track(save_track(_lost_record(), tmp_path / "t.json"), num_frames=2)


def test_docstring_examples_run():
    import doctest

    from mhekf_jax.io import tracks as module

    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0 and result.failed == 0
