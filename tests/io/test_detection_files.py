"""Detection files (npz, MOT det.txt, COCO json) and atomic writes."""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mhekf_jax.core.detections import Detections
from mhekf_jax.io import (
    atomic_open,
    atomic_path,
    atomic_write_bytes,
    atomic_write_text,
    load_detections,
    read_seqinfo,
    save_detections,
    transform_scores,
)

IMAGE = (640, 480)
MOT15 = Path("/work/shared/data/mot15-tud")
EXT = {"npz": "npz", "mot": "txt", "coco": "json"}


def _sample() -> Detections:
    """4 frames: ragged, an empty frame in the middle and at the end, a padding hole."""
    boxes = np.zeros((4, 3, 4))
    boxes[0] = [[100.5, 200.25, 30.1, 60.7], [0.1, 0.3, 0.2, 0.6], [639.9, 479.9, 0.2, 0.2]]
    boxes[2, 0] = [321.123456789, 99.987654321, 12.3, 45.6]
    boxes[2, 2] = [10.0, 20.0, 20.0, 40.0]
    scores = np.array([[0.9, 0.0, 1.0], [0, 0, 0], [0.3333333333333333, 0, 0.5], [0, 0, 0]])
    valid = np.array([[1, 1, 1], [0, 0, 0], [1, 0, 1], [0, 0, 0]], dtype=bool)
    return Detections.from_arrays(
        boxes, scores, valid, image_size=IMAGE, fps=25.0, query="a person", detector="frcnn"
    )


def _assert_same_frames(a: Detections, b: Detections) -> None:
    assert a.num_frames == b.num_frames
    for (ba, sa), (bb, sb) in zip(a.to_frames(), b.to_frames(), strict=True):
        np.testing.assert_array_equal(ba, bb)  # exact: see save_detections' x, y choice
        np.testing.assert_array_equal(sa, sb)


def _save_load(d: Detections, path: Path, fmt: str, **load_kw) -> Detections:
    save_detections(d, path)
    if fmt == "mot":  # MOT files carry no metadata and no trailing empty frames
        load_kw = {"image_size": d.image_size, "num_frames": d.num_frames, **load_kw}
    return load_detections(path, **load_kw)


def _write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


# -- round trips ---------------------------------------------------------------------------


def test_npz_round_trip_is_exact_including_padding_and_metadata(tmp_path):
    d = _sample()
    e = _save_load(d, tmp_path / "d.npz", "npz")
    for name in ("boxes", "scores", "valid"):
        np.testing.assert_array_equal(getattr(e, name), getattr(d, name))
        assert getattr(e, name).dtype == getattr(d, name).dtype
    assert (e.image_size, e.fps, e.query, e.detector) == (
        d.image_size,
        d.fps,
        d.query,
        d.detector,
    )


@pytest.mark.parametrize("fmt", ["mot", "coco"])
def test_text_format_round_trip_is_per_frame_equal(tmp_path, fmt):
    d = _sample()
    _assert_same_frames(_save_load(d, tmp_path / f"d.{EXT[fmt]}", fmt), d)


def test_coco_round_trip_keeps_metadata_and_m(tmp_path):
    d = _sample()
    e = _save_load(d, tmp_path / "d.json", "coco")
    assert (e.image_size, e.fps, e.query, e.detector) == (
        d.image_size,
        d.fps,
        d.query,
        d.detector,
    )
    assert e.boxes.shape == d.boxes.shape


@pytest.mark.parametrize("fmt", ["npz", "mot", "coco"])
@pytest.mark.parametrize("shape", [(0, 0), (3, 0), (3, 2)], ids=["T0", "M0", "all_empty"])
def test_round_trip_of_empty_sequences(tmp_path, fmt, shape):
    t_len, m = shape
    d = Detections.from_arrays(
        np.zeros((t_len, m, 4)),
        np.zeros((t_len, m)),
        np.zeros((t_len, m), bool),
        image_size=IMAGE,
    )
    e = _save_load(d, tmp_path / f"d.{EXT[fmt]}", fmt)
    assert e.num_frames == t_len
    assert not e.valid.any()


@pytest.mark.parametrize("fmt", ["npz", "mot", "coco"])
def test_format_argument_overrides_extension(tmp_path, fmt):
    d = _sample()
    path = tmp_path / "detections.dat"
    save_detections(d, path, format=fmt)
    kw = {"image_size": IMAGE, "num_frames": 4} if fmt == "mot" else {}
    _assert_same_frames(load_detections(path, format=fmt, **kw), d)
    assert [p.name for p in tmp_path.iterdir()] == ["detections.dat"]


def test_extension_is_case_insensitive(tmp_path):
    d = _sample()
    _assert_same_frames(_save_load(d, tmp_path / "D.JSON", "coco"), d)


def test_mot_writes_shortest_decimals_with_one_based_frames(tmp_path):
    d = Detections.from_frames([([], []), ([[15.0, 30.0, 10.0, 20.0]], [0.5])], image_size=IMAGE)
    path = save_detections(d, tmp_path / "det.txt")
    assert path.read_text() == "2,-1,10,20,10,20,0.5,-1,-1,-1\n"


@st.composite
def _detections(draw):
    """Random padded detections whose boxes have a non-negative top-left corner."""
    t_len = draw(st.integers(0, 4))
    m = draw(st.integers(0, 3))
    size = st.floats(0, 1e4, allow_nan=False, allow_infinity=False)
    boxes = np.zeros((t_len, m, 4))
    for t in range(t_len):
        for i in range(m):
            w, h = draw(size), draw(size)
            x, y = draw(size), draw(size)
            boxes[t, i] = [x + w / 2, y + h / 2, w, h]
    scores = np.array(draw(st.lists(st.floats(0, 1), min_size=t_len * m, max_size=t_len * m)))
    valid = np.array(draw(st.lists(st.booleans(), min_size=t_len * m, max_size=t_len * m)))
    return Detections.from_arrays(
        boxes, scores.reshape(t_len, m), valid.reshape(t_len, m), image_size=IMAGE
    )


@pytest.mark.parametrize("fmt", ["npz", "mot", "coco"])
@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(d=_detections())
def test_round_trip_property_per_frame_equal(tmp_path, fmt, d):
    _assert_same_frames(_save_load(d, tmp_path / f"h.{EXT[fmt]}", fmt), d)


def test_round_trip_with_negative_corner_is_close(tmp_path):
    # A box hanging off the left edge may have no x that reads back to the same centre.
    d = Detections.from_frames([([[0.3, 0.7, 1000.1, 3000.3]], [0.5])], image_size=IMAGE)
    e = _save_load(d, tmp_path / "det.txt", "mot")
    np.testing.assert_allclose(e.boxes, d.boxes, rtol=1e-12)


# -- MOT specifics -------------------------------------------------------------------------


def test_mot_slots_follow_file_order_within_a_frame(tmp_path):
    path = _write(
        tmp_path / "det.txt",
        "2,-1,0,0,2,2,0.9\n1,-1,10,10,2,2,0.8\n2,-1,20,20,4,4,0.7\n\n",
    )
    d = load_detections(path, image_size=IMAGE)
    assert d.valid.tolist() == [[True, False], [True, True]]
    assert d.boxes[1, :, 0].tolist() == [1.0, 22.0]
    assert d.scores[1].tolist() == [0.9, 0.7]


def test_mot_extra_columns_are_ignored_and_seven_suffice(tmp_path):
    path = _write(tmp_path / "det.txt", "1,-1,10,20,4,8,0.9\n1,3,0,0,2,2,0.5,1,2,3,4,5\n")
    d = load_detections(path, image_size=IMAGE)
    assert d.boxes[0].tolist() == [[12.0, 24.0, 4.0, 8.0], [1.0, 1.0, 2.0, 2.0]]


SEQINFO = "[Sequence]\nname=S\nimDir=img1\nframeRate=14\nseqLength=6\nimWidth=320\nimHeight=240\n"


@pytest.mark.parametrize("where", ["SEQ/seqinfo.ini", "SEQ/det/seqinfo.ini"])
def test_mot_reads_size_fps_and_length_from_seqinfo(tmp_path, where):
    _write(tmp_path / where, SEQINFO)
    path = _write(tmp_path / "SEQ/det/det.txt", "1,-1,10,20,4,8,0.9\n")
    d = load_detections(path)
    assert (d.image_size, d.fps, d.num_frames) == ((320, 240), 14.0, 6)


def test_mot_arguments_override_seqinfo(tmp_path):
    _write(tmp_path / "SEQ/seqinfo.ini", SEQINFO)
    path = _write(tmp_path / "SEQ/det/det.txt", "1,-1,10,20,4,8,0.9\n")
    d = load_detections(path, image_size=(64, 48), fps=5, num_frames=2)
    assert (d.image_size, d.fps, d.num_frames) == ((64, 48), 5.0, 2)


def test_mot_without_image_size_raises_asking_for_it(tmp_path):
    path = _write(tmp_path / "det.txt", "1,-1,10,20,4,8,0.9\n")
    with pytest.raises(ValueError, match=r"det\.txt.*pass image_size"):
        load_detections(path)


def test_mot_length_defaults_to_largest_frame(tmp_path):
    path = _write(tmp_path / "det.txt", "5,-1,10,20,4,8,0.9\n")
    assert load_detections(path, image_size=IMAGE).num_frames == 5


def test_read_seqinfo_bad_value_raises_naming_file(tmp_path):
    path = _write(tmp_path / "seqinfo.ini", "[Sequence]\nimWidth=wide\nimHeight=480\n")
    with pytest.raises(ValueError, match=r"seqinfo\.ini.*imWidth"):
        read_seqinfo(path)


MOT_GOOD = "1,-1,10,20,4,8,0.9\n"
MOT_BAD = {
    "too_few_values": ("1,-1,10,20,4", "expected at least 7 comma-separated values, got 5"),
    "non_numeric_x": ("1,-1,abc,20,4,8,0.9", "field 'x' (column 3) is not a number: 'abc'"),
    "empty_field": ("1,-1,10,,4,8,0.9", "field 'y' (column 4) is not a number"),
    "nan_x": ("1,-1,nan,20,4,8,0.9", "field 'x' is not finite"),
    "inf_w": ("1,-1,10,20,inf,8,0.9", "field 'w' is not finite"),
    "nan_score": ("1,-1,10,20,4,8,nan", "field 'score' is not finite"),
    "negative_w": ("1,-1,10,20,-4,8,0.9", "field 'w' (width) is negative"),
    "negative_h": ("1,-1,10,20,4,-8,0.9", "field 'h' (height) is negative"),
    "score_above_one": ("1,-1,10,20,4,8,2.3", "field 'score' = 2.3 is outside [0, 1]"),
    "score_below_zero": ("1,-1,10,20,4,8,-0.1", "field 'score' = -0.1 is outside [0, 1]"),
    "frame_zero": ("0,-1,10,20,4,8,0.9", "frame number 0 is before the first frame 1"),
    "frame_not_integer": ("1.5,-1,10,20,4,8,0.9", "field 'frame' must be an integer"),
    "frame_beyond_length": ("9,-1,10,20,4,8,0.9", "frame number 9 is beyond"),
}


def test_mot_implausible_frame_number_raises_naming_line(tmp_path):
    path = _write(tmp_path / "det.txt", MOT_GOOD + "1e12,-1,10,20,4,8,0.9\n")
    with pytest.raises(ValueError, match=r"det\.txt line 2: frame number .* implausibly large"):
        load_detections(path, image_size=IMAGE)


@pytest.mark.parametrize("case", MOT_BAD, ids=list(MOT_BAD))
def test_mot_malformed_line_raises_naming_file_and_line(tmp_path, case):
    bad, message = MOT_BAD[case]
    path = _write(tmp_path / "det.txt", MOT_GOOD * 2 + "\n" + bad + "\n" + MOT_GOOD)
    with pytest.raises(ValueError, match=r"det\.txt line 4: " + re.escape(message)):
        load_detections(path, image_size=IMAGE, num_frames=3)


# -- COCO specifics ------------------------------------------------------------------------


def test_coco_plain_list_uses_image_id_or_frame_as_zero_based_index(tmp_path):
    entries = [
        {"image_id": 2, "bbox": [10, 20, 4, 8], "score": 0.9, "category_id": 1},
        {"frame": 0, "image_id": 7, "bbox": [0, 0, 2, 2], "score": 0.5},
    ]
    path = _write(tmp_path / "res.json", json.dumps(entries))
    d = load_detections(path, image_size=IMAGE)
    assert d.num_frames == 3
    assert d.valid.tolist() == [[True], [False], [True]]
    assert d.boxes[2, 0].tolist() == [12.0, 24.0, 4.0, 8.0]


def test_coco_first_frame_shifts_numbering(tmp_path):
    path = _write(
        tmp_path / "res.json", json.dumps([{"image_id": 1, "bbox": [0, 0, 2, 2], "score": 0.5}])
    )
    d = load_detections(path, image_size=IMAGE, first_frame=1)
    assert (d.num_frames, d.valid.tolist()) == (1, [[True]])


def test_coco_plain_list_without_image_size_raises_asking_for_it(tmp_path):
    path = _write(tmp_path / "res.json", "[]")
    with pytest.raises(ValueError, match="pass image_size"):
        load_detections(path)


def test_coco_arguments_override_info(tmp_path):
    path = save_detections(_sample(), tmp_path / "d.json")
    d = load_detections(path, image_size=(64, 48), query="a dog", num_frames=5)
    assert (d.image_size, d.query, d.detector, d.num_frames) == ((64, 48), "a dog", "frcnn", 5)


COCO_GOOD = {"frame": 0, "bbox": [10, 20, 4, 8], "score": 0.9}
COCO_BAD = {
    "not_an_object": ([1, 2], "entry 1: must be an object"),
    "no_frame": ({"bbox": [1, 2, 3, 4], "score": 0.5}, "entry 1: has neither 'frame' nor"),
    "missing_score": ({"frame": 0, "bbox": [1, 2, 3, 4]}, "entry 1: missing field 'score'"),
    "missing_bbox": ({"frame": 0, "score": 0.5}, "entry 1: missing field 'bbox'"),
    "bbox_length": ({"frame": 0, "bbox": [1, 2, 3], "score": 0.5}, "entry 1: field 'bbox'"),
    "bbox_string": (
        {"frame": 0, "bbox": [1, "2", 3, 4], "score": 0.5},
        "entry 1: field 'bbox' must be a number",
    ),
    "score_null": (
        {"frame": 0, "bbox": [1, 2, 3, 4], "score": None},
        "entry 1: field 'score' must be a number",
    ),
    "frame_bool": (
        {"frame": True, "bbox": [1, 2, 3, 4], "score": 0.5},
        "entry 1: field 'frame' must be a number",
    ),
    "nan_score": (
        {"frame": 0, "bbox": [1, 2, 3, 4], "score": float("nan")},
        "entry 1: field 'score' is not finite",
    ),
    "negative_w": (
        {"frame": 0, "bbox": [1, 2, -3, 4], "score": 0.5},
        "entry 1: field 'w' (width) is negative",
    ),
    "score_above_one": (
        {"frame": 0, "bbox": [1, 2, 3, 4], "score": 1.5},
        "entry 1: field 'score' = 1.5 is outside",
    ),
    "negative_frame": (
        {"frame": -1, "bbox": [1, 2, 3, 4], "score": 0.5},
        "entry 1: frame number -1 is before the first frame 0",
    ),
}


@pytest.mark.parametrize("case", COCO_BAD, ids=list(COCO_BAD))
def test_coco_malformed_entry_raises_naming_file_and_entry(tmp_path, case):
    bad, message = COCO_BAD[case]
    path = _write(tmp_path / "res.json", json.dumps([COCO_GOOD, bad, COCO_GOOD]))
    with pytest.raises(ValueError, match=r"res\.json " + re.escape(message)):
        load_detections(path, image_size=IMAGE)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('[{"frame": 0,\n "bbox": [1, 2, 3, 4]\n "score": 0.5}]', r"line 3 column 2: invalid JSON"),
        ('{"boxes": []}', r"'detections' list, got an object with keys \['boxes'\]"),
        ('"hello"', "expected a list of detections, got str"),
        ('{"info": {"image_size": [640]}, "detections": []}', "'info': field 'image_size'"),
    ],
    ids=["invalid_json", "wrong_keys", "not_a_list", "bad_info"],
)
def test_coco_malformed_file_raises_naming_file(tmp_path, text, message):
    path = _write(tmp_path / "res.json", text)
    with pytest.raises(ValueError, match=rf"res\.json.*{message}"):
        load_detections(path, image_size=IMAGE)


# -- npz specifics -------------------------------------------------------------------------


def test_npz_minmax_score_transform_ignores_padding(tmp_path):
    d = _sample().replace(scores=np.where(_sample().valid, 0.5 + _sample().scores / 4, 0.0))
    path = save_detections(d, tmp_path / "d.npz")
    e = load_detections(path, score_transform="minmax")
    assert (e.scores[e.valid].min(), e.scores[e.valid].max()) == (0.0, 1.0)
    assert not e.scores[~e.valid].any()


def test_npz_rejects_first_frame(tmp_path):
    path = save_detections(_sample(), tmp_path / "d.npz")
    with pytest.raises(ValueError, match="first_frame"):
        load_detections(path, first_frame=1)


def test_npz_num_frames_pads_with_empty_frames(tmp_path):
    path = save_detections(_sample(), tmp_path / "d.npz")
    d = load_detections(path, num_frames=6)
    assert d.num_frames == 6
    assert not d.valid[4:].any()


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"not a zip file", "not a readable .npz"),
        ({"boxes": np.zeros((1, 1, 4))}, "missing array"),
    ],
    ids=["garbage", "missing_keys"],
)
def test_npz_malformed_raises_naming_file(tmp_path, content, message):
    path = tmp_path / "d.npz"
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        np.savez(path, **content)
    with pytest.raises(ValueError, match=rf"d\.npz.*{message}"):
        load_detections(path)


# -- formats, missing files ----------------------------------------------------------------


def test_missing_file_raises_file_not_found_with_path(tmp_path):
    path = tmp_path / "nope" / "det.txt"
    with pytest.raises(FileNotFoundError, match="nope"):
        load_detections(path, image_size=IMAGE)


@pytest.mark.parametrize("call", ["load", "save"])
def test_unknown_extension_raises_listing_formats(tmp_path, call):
    path = _write(tmp_path / "d.csv", "")
    with pytest.raises(ValueError, match=r"'\.csv'.*\('npz', 'mot', 'coco'\)"):
        if call == "load":
            load_detections(path)
        else:
            save_detections(_sample(), path)


def test_unknown_format_argument_raises_listing_formats(tmp_path):
    with pytest.raises(ValueError, match=r"format must be one of \('npz', 'mot', 'coco'\)"):
        load_detections(tmp_path / "d.txt", format="yolo")


# -- scores outside [0, 1] -----------------------------------------------------------------


RAW = "1,-1,10,20,4,8,2.3\n1,-1,10,20,4,8,-1\n2,-1,10,20,4,8,9\n"


@pytest.mark.parametrize(
    ("how", "expected"),
    [
        ("clip", [[1.0, 0.0], [1.0, 0.0]]),
        ("minmax", [[0.33, 0.0], [1.0, 0.0]]),
        ("sigmoid", [[1 / (1 + np.exp(-2.3)), 1 / (1 + np.exp(1))], [1 / (1 + np.exp(-9)), 0]]),
        (lambda s: s / 10 + 0.1, [[0.33, 0.0], [1.0, 0.0]]),
    ],
    ids=["clip", "minmax", "sigmoid", "callable"],
)
def test_score_transform_maps_raw_scores(tmp_path, how, expected):
    path = _write(tmp_path / "det.txt", RAW)
    d = load_detections(path, image_size=IMAGE, score_transform=how)
    np.testing.assert_allclose(d.scores, expected, rtol=1e-12)


def test_score_transform_bad_output_raises_naming_line(tmp_path):
    path = _write(tmp_path / "det.txt", RAW)
    with pytest.raises(ValueError, match=r"det\.txt line 2: score_transform gave"):
        load_detections(path, image_size=IMAGE, score_transform=lambda s: s / 5)


def test_unknown_score_transform_raises(tmp_path):
    path = _write(tmp_path / "det.txt", RAW)
    with pytest.raises(ValueError, match="score_transform must be"):
        load_detections(path, image_size=IMAGE, score_transform="softmax")


@pytest.mark.parametrize("how", ["clip", "minmax", "sigmoid"])
def test_score_transforms_are_monotone_into_unit_interval(how):
    raw = np.array([-50.0, -1.0, 0.0, 0.2, 2.3, 100.0, 1e3])
    out = transform_scores(raw, how)
    assert np.all(np.diff(out) >= 0)
    assert out.min() >= 0 and out.max() <= 1


def test_minmax_of_equal_scores_is_one():
    assert transform_scores([4.0, 4.0], "minmax").tolist() == [1.0, 1.0]


# -- the real MOT15 files ------------------------------------------------------------------


MOT15_SEQS = {"TUD-Campus": (71, 321), "TUD-Stadtmitte": (179, 951)}


@pytest.mark.skipif(not MOT15.is_dir(), reason="shared MOT15 data not present")
@pytest.mark.parametrize("seq", MOT15_SEQS)
def test_real_mot15_det_file_loads(seq):
    path = MOT15 / seq / "det" / "det.txt"
    d = load_detections(path, image_size=(640, 480), fps=25)
    raw = np.loadtxt(path, delimiter=",")
    assert (d.num_frames, int(d.valid.sum())) == MOT15_SEQS[seq]
    used = d.scores[d.valid]
    assert 0.5 <= used.min() and used.max() < 1  # thresholded by the SORT authors
    order = np.argsort(raw[:, 0], kind="stable")  # frame-major, file order within a frame
    np.testing.assert_allclose(d.boxes[d.valid][:, 2:], raw[order, 4:6], rtol=0)
    np.testing.assert_allclose(
        d.boxes[d.valid][:, :2], raw[order, 2:4] + raw[order, 4:6] / 2, rtol=1e-15
    )


@pytest.mark.skipif(not MOT15.is_dir(), reason="shared MOT15 data not present")
@pytest.mark.parametrize("seq", MOT15_SEQS)
def test_real_mot15_det_file_rewrites_to_the_same_numbers(tmp_path, seq):
    path = MOT15 / seq / "det" / "det.txt"
    d = load_detections(path, image_size=(640, 480))
    out = save_detections(d, tmp_path / "det.txt")

    def fields(text):  # frame and x, y, w, h, score as written
        return [line.split(",")[:1] + line.split(",")[2:7] for line in text.splitlines()]

    assert fields(out.read_text()) == fields(path.read_text())


# -- atomic writes -------------------------------------------------------------------------


class _Boom(Exception):
    pass


def _fail_in_atomic_path(target: Path) -> None:
    with atomic_path(target) as tmp:
        tmp.write_text("half")
        raise _Boom


def _fail_in_atomic_open(target: Path) -> None:
    with atomic_open(target) as f:
        f.write("half")
        raise _Boom


@pytest.mark.parametrize("writer", [_fail_in_atomic_path, _fail_in_atomic_open])
def test_atomic_write_failure_keeps_old_file_and_leaves_no_temp(tmp_path, writer):
    target = _write(tmp_path / "out.txt", "old")
    with pytest.raises(_Boom):
        writer(target)
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["out.txt"]


def test_atomic_write_failure_without_old_file_leaves_nothing(tmp_path):
    with pytest.raises(_Boom):
        _fail_in_atomic_path(tmp_path / "out.txt")
    assert list(tmp_path.iterdir()) == []


def test_save_detections_failure_keeps_old_file(tmp_path, monkeypatch):
    target = save_detections(_sample(), tmp_path / "d.npz")
    before = target.read_bytes()

    def fail(*args, **kwargs):
        raise _Boom

    monkeypatch.setattr(np, "savez_compressed", fail)
    with pytest.raises(_Boom):
        save_detections(_sample(), target)
    assert target.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["d.npz"]


def test_atomic_path_temp_is_beside_target_with_same_suffix(tmp_path):
    target = tmp_path / "a" / "b" / "video.mp4"
    with atomic_path(target) as tmp:
        assert tmp.parent == target.parent and tmp.suffix == ".mp4" and tmp.exists()
        tmp.write_bytes(b"x")
    assert target.read_bytes() == b"x"
    assert not tmp.exists()


def test_atomic_path_works_with_suffix_choosing_writer(tmp_path):
    target = tmp_path / "arr.npz"
    with atomic_path(target) as tmp:
        np.savez(tmp, a=np.arange(3))
    assert np.load(target)["a"].tolist() == [0, 1, 2]
    assert [p.name for p in tmp_path.iterdir()] == ["arr.npz"]


def test_atomic_write_replaces_and_keeps_permissions(tmp_path):
    target = _write(tmp_path / "x.txt", "old")
    os.chmod(target, 0o640)
    atomic_write_text(target, "new")
    assert target.read_text() == "new"
    assert target.stat().st_mode & 0o777 == 0o640


def test_atomic_write_bytes_creates_parents(tmp_path):
    target = atomic_write_bytes(tmp_path / "p" / "q" / "x.bin", b"\x00\x01")
    assert target.read_bytes() == b"\x00\x01"


def test_atomic_open_rejects_append_mode(tmp_path):
    with pytest.raises(ValueError, match="mode"), atomic_open(tmp_path / "x.txt", "a"):
        pass


def test_corrupt_npz_raises_value_error_naming_file(tmp_path):
    bad = tmp_path / "dets.npz"
    bad.write_bytes(b"PK\x03\x04" + b"not really a zip archive" * 4)
    with pytest.raises(ValueError, match="dets.npz"):
        load_detections(bad)
