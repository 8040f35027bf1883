"""SPEC §1: the `Detections` container validates at the boundary and pads."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from mhekf_jax.core.detections import Detections, convert_boxes

IMAGE = (640, 480)


def _arrays(t_len: int = 3, m: int = 2):
    """Valid cxcywh boxes, scores and an all-True valid mask of shape [t_len, m]."""
    rng = np.random.default_rng(0)
    boxes = np.concatenate(
        [rng.uniform(50, 400, (t_len, m, 2)), rng.uniform(5, 50, (t_len, m, 2))], axis=-1
    )
    return boxes, rng.uniform(0, 1, (t_len, m)), np.ones((t_len, m), dtype=bool)


def _set_box(index: int, value: float):
    def mutate(boxes, scores):
        boxes[1, 1, index] = value

    return mutate


def _set_score(value: float):
    def mutate(boxes, scores):
        scores[1, 1] = value

    return mutate


BAD_VALUES = {
    "nan_coordinate": (_set_box(0, np.nan), "boxes"),
    "inf_coordinate": (_set_box(1, np.inf), "boxes"),
    "negative_inf_coordinate": (_set_box(1, -np.inf), "boxes"),
    "negative_width": (_set_box(2, -1.0), "boxes"),
    "negative_height": (_set_box(3, -0.5), "boxes"),
    "score_below_zero": (_set_score(-0.01), "scores"),
    "score_above_one": (_set_score(1.01), "scores"),
    "nan_score": (_set_score(np.nan), "scores"),
    "inf_score": (_set_score(np.inf), "scores"),
}


@pytest.mark.parametrize("case", BAD_VALUES, ids=list(BAD_VALUES))
def test_from_arrays_bad_value_raises_naming_frame_and_field(case):
    mutate, field = BAD_VALUES[case]
    boxes, scores, valid = _arrays()
    mutate(boxes, scores)
    with pytest.raises(ValueError, match=rf"frame 1, detection 1: field '{field}'"):
        Detections.from_arrays(boxes, scores, valid, image_size=IMAGE)


@pytest.mark.parametrize("case", BAD_VALUES, ids=list(BAD_VALUES))
def test_from_frames_bad_value_raises_naming_frame_and_field(case):
    mutate, field = BAD_VALUES[case]
    boxes, scores, _ = _arrays()
    mutate(boxes, scores)
    frames = [(boxes[t], scores[t]) for t in range(len(boxes))]
    with pytest.raises(ValueError, match=rf"frame 1, detection 1: field '{field}'"):
        Detections.from_frames(frames, image_size=IMAGE)


@pytest.mark.parametrize("case", BAD_VALUES, ids=list(BAD_VALUES))
def test_bad_value_in_padding_slot_is_ignored_and_zeroed(case):
    mutate, _ = BAD_VALUES[case]
    boxes, scores, valid = _arrays()
    mutate(boxes, scores)
    valid[1, 1] = False
    d = Detections.from_arrays(boxes, scores, valid, image_size=IMAGE)
    assert d.boxes[1, 1].tolist() == [0.0, 0.0, 0.0, 0.0]
    assert d.scores[1, 1] == 0.0
    np.testing.assert_array_equal(d.boxes[valid], boxes[valid])


BAD_SHAPES = {
    "scores_wrong_T": (lambda b, s, v: (b, s[:2], v), "scores"),
    "scores_wrong_M": (lambda b, s, v: (b, s[:, :1], v), "scores"),
    "valid_wrong_shape": (lambda b, s, v: (b, s, v[:, :1]), "valid"),
    "boxes_not_4_wide": (lambda b, s, v: (b[..., :3], s, v), "boxes"),
    "boxes_missing_axis": (lambda b, s, v: (b[0], s, v), "boxes"),
}


@pytest.mark.parametrize("case", BAD_SHAPES, ids=list(BAD_SHAPES))
def test_mismatched_shapes_raise_naming_field(case):
    reshape, field = BAD_SHAPES[case]
    boxes, scores, valid = reshape(*_arrays())
    with pytest.raises(ValueError, match=rf"field '{field}'.*shape"):
        Detections.from_arrays(boxes, scores, valid, image_size=IMAGE)


def test_from_frames_score_count_mismatch_raises_naming_frame_and_field():
    frames = [([[10, 10, 2, 2]], [0.5]), ([[10, 10, 2, 2], [5, 5, 1, 1]], [0.5])]
    with pytest.raises(ValueError, match=r"frame 1: field 'scores'"):
        Detections.from_frames(frames, image_size=IMAGE)


def test_from_frames_non_numeric_raises_naming_frame():
    with pytest.raises(ValueError, match=r"frame 0: fields 'boxes'/'scores' must be numeric"):
        Detections.from_frames([([["a", 1, 2, 3]], [0.5])], image_size=IMAGE)


@pytest.mark.parametrize("score", [0.0, 1.0])
def test_scores_at_bounds_are_accepted(score):
    d = Detections.from_frames([([[10, 10, 2, 2]], [score])], image_size=IMAGE)
    assert d.scores[0, 0] == score


def test_zero_width_and_height_are_accepted():
    d = Detections.from_frames([([[10, 10, 0, 0]], [0.5])], image_size=IMAGE)
    assert d.boxes[0, 0].tolist() == [10.0, 10.0, 0.0, 0.0]


@pytest.mark.parametrize(
    ("box_format", "box"),
    [
        ("cxcywh", [15.0, 30.0, 10.0, 20.0]),
        ("xyxy", [10.0, 20.0, 20.0, 40.0]),
        ("xywh", [10.0, 20.0, 10.0, 20.0]),
    ],
)
def test_box_format_converts_to_cxcywh(box_format, box):
    d = Detections.from_arrays([[box]], [[0.5]], image_size=IMAGE, box_format=box_format)
    assert d.boxes[0, 0].tolist() == [15.0, 30.0, 10.0, 20.0]


@pytest.mark.parametrize("src", ["cxcywh", "xyxy", "xywh"])
@pytest.mark.parametrize("dst", ["cxcywh", "xyxy", "xywh"])
def test_convert_boxes_round_trip_is_identity(src, dst):
    boxes, _, _ = _arrays()
    there = convert_boxes(boxes, "cxcywh", src)
    back = convert_boxes(convert_boxes(there, src, dst), dst, src)
    np.testing.assert_allclose(back, there, rtol=1e-12)


def test_unknown_box_format_raises():
    with pytest.raises(ValueError, match="box_format"):
        Detections.from_arrays([[[0, 0, 1, 1]]], [[0.5]], image_size=IMAGE, box_format="yxyx")


def test_negative_width_is_checked_after_xyxy_conversion():
    with pytest.raises(
        ValueError, match=r"frame 0, detection 0: field 'boxes' has a negative width"
    ):
        Detections.from_arrays([[[20, 0, 10, 5]]], [[0.5]], image_size=IMAGE, box_format="xyxy")


def test_from_frames_pads_ragged_frames_with_empty_frames():
    frames = [
        ([[10, 10, 2, 2], [20, 20, 4, 4], [30, 30, 6, 6]], [0.9, 0.8, 0.7]),
        ([], []),
        ([[5, 5, 1, 1]], [0.5]),
    ]
    d = Detections.from_frames(frames, image_size=IMAGE)
    assert d.boxes.shape == (3, 3, 4)
    assert d.valid.tolist() == [[True, True, True], [False, False, False], [True, False, False]]
    for (b, s), (b2, s2) in zip(frames, d.to_frames(), strict=True):
        np.testing.assert_array_equal(b2, np.reshape(b, (-1, 4)))
        np.testing.assert_array_equal(s2, s)


def test_from_frames_max_detections_pads_to_m():
    d = Detections.from_frames([([[10, 10, 2, 2]], [0.9])], image_size=IMAGE, max_detections=4)
    assert d.boxes.shape == (1, 4, 4)
    assert d.valid.tolist() == [[True, False, False, False]]


def test_from_frames_max_detections_smaller_than_a_frame_raises():
    frames = [([[10, 10, 2, 2], [20, 20, 4, 4]], [0.9, 0.8])]
    with pytest.raises(ValueError, match="max_detections"):
        Detections.from_frames(frames, image_size=IMAGE, max_detections=1)


def test_empty_sequence_has_zero_frames():
    d = Detections.from_frames([], image_size=IMAGE)
    assert d.boxes.shape == (0, 0, 4)
    assert d.scores.shape == d.valid.shape == (0, 0)
    assert len(d) == 0
    assert d.to_frames() == []


@pytest.mark.parametrize(
    "build",
    [
        lambda: Detections.from_frames([([], []), ([], [])], image_size=IMAGE),
        lambda: Detections.from_arrays(np.zeros((2, 0, 4)), np.zeros((2, 0)), image_size=IMAGE),
    ],
    ids=["from_frames", "from_arrays"],
)
def test_zero_detection_slots_give_m_zero(build):
    d = build()
    assert (d.num_frames, d.max_detections) == (2, 0)
    assert all(b.shape == (0, 4) and s.shape == (0,) for b, s in d.to_frames())


@pytest.mark.parametrize(
    "image_size", [(0, 480), (640, -1), (640,), (640, 480, 3), None, (np.inf, 480)]
)
def test_bad_image_size_raises_naming_field(image_size):
    with pytest.raises(ValueError, match="image_size"):
        Detections.from_frames([], image_size=image_size)


def test_metadata_is_kept():
    d = Detections.from_frames([], image_size=(64, 48), fps=25, query="a dog", detector="gdino")
    assert (d.image_size, d.fps, d.query, d.detector) == ((64, 48), 25.0, "a dog", "gdino")


def test_pytree_round_trip_keeps_arrays_and_metadata():
    boxes, scores, valid = _arrays()
    d = Detections.from_arrays(boxes, scores, valid, image_size=IMAGE, query="q")
    leaves, treedef = jax.tree_util.tree_flatten(d)
    e = jax.tree_util.tree_unflatten(treedef, leaves)
    assert len(leaves) == 3
    np.testing.assert_array_equal(e.boxes, d.boxes)
    assert (e.image_size, e.query) == (d.image_size, d.query)
