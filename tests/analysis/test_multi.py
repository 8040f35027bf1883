"""Many queries at once (mhekf_jax.multi): stacking, the file, and track_many vs a loop."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import mhekf_jax as mk
from mhekf_jax.analysis.multi import (
    load_multi_detections,
    save_multi_detections,
    stack_detections,
    track_many,
    unstack,
)


@pytest.fixture(scope="module")
def queries():
    a, ga = mk.synthetic.make_scenario("clutter", seed=0, num_frames=20)
    b, gb = mk.synthetic.make_scenario("distractors", seed=1, num_frames=16, max_detections=3)
    c, gc = mk.synthetic.make_scenario("easy", seed=2, num_frames=20, max_detections=1)
    return [a, b, c], [ga, gb, gc]


def assert_tracks_equal(a, b):
    for name in a._fields:
        x, y = getattr(a, name), getattr(b, name)
        if x is None or y is None:
            assert x is None and y is None, name
            continue
        np.testing.assert_allclose(
            np.asarray(x), np.asarray(y), rtol=1e-5, atol=1e-4, equal_nan=True, err_msg=name
        )


def test_stack_pads_to_common_shape_and_keeps_names(queries):
    dets, _ = queries
    s = stack_detections(dets, queries=["person", "black hat", "ball"])
    assert s.boxes.shape == (3, 20, max(d.max_detections for d in dets), 4)
    assert s.queries == ("person", "black hat", "ball") and s.num_frames == (20, 16, 20)
    assert not s.valid[1, 16:].any()
    back = s.detections("black hat")
    assert back.num_frames == 16 and back.query == "black hat"
    np.testing.assert_array_equal(back.boxes[:, :3], dets[1].boxes)


@pytest.mark.parametrize("with_init", [False, True])
def test_track_many_equals_a_loop_of_track(queries, with_init):
    dets, gts = queries
    s = stack_detections(dets)
    p = mk.Params.default(dets[0].image_size)
    init = np.stack([g[0] for g in gts]) if with_init else None
    got = unstack(track_many(s, p, capacity=8, init_boxes=init), s)
    for i, d in enumerate(dets):
        want = mk.track(d, p, capacity=8, init_box=None if init is None else init[i])
        assert_tracks_equal(got[i]._replace(weights=None), want._replace(weights=None))
        np.testing.assert_allclose(np.asarray(got[i].weights), np.asarray(want.weights), atol=1e-5)


def test_track_many_with_per_query_params_and_outputs(queries):
    dets, _ = queries
    s = stack_detections(dets)
    base = mk.Params.default(dets[0].image_size)
    per = base.stack(3).replace(meas_std_pos=np.array([3.0, 6.0, 12.0]))
    out = track_many(s, per, capacity=4, outputs=("map_box", "tracking"))
    assert out.weights is None and out.map_box.shape == (3, 20, 4)
    want = mk.track(dets[2], base.replace(meas_std_pos=12.0), capacity=4)
    np.testing.assert_allclose(
        np.asarray(out.map_box[2]), np.asarray(want.map_box), atol=1e-4, equal_nan=True
    )
    with pytest.raises(ValueError, match="batched"):
        track_many(s, base.stack(2), capacity=4)


def test_multi_query_file_round_trip_and_single_file_fallback(queries, tmp_path):
    dets, _ = queries
    s = stack_detections(dets, queries=["a", "b", "c"])
    p = save_multi_detections(s, tmp_path / "multi.npz")
    back = load_multi_detections(p)
    assert back.queries == s.queries and back.num_frames == s.num_frames
    for name in ("boxes", "scores", "valid"):
        np.testing.assert_array_equal(getattr(back, name), getattr(s, name))
    single = mk.save_detections(dets[0], tmp_path / "one.npz")
    one = load_multi_detections(single)
    assert one.num_queries == 1 and one.num_frames == (20,)


def test_bad_inputs_are_rejected(queries, tmp_path):
    dets, _ = queries
    small = dets[0].replace(image_size=(320, 240))
    with pytest.raises(ValueError, match="image size"):
        stack_detections([dets[0], small])
    with pytest.raises(ValueError, match="query names"):
        stack_detections(dets, queries=["x"])
    s = stack_detections(dets, queries=["a", "b", "c"])
    bad = s.scores.copy()
    t, m = np.argwhere(s.valid[1])[0]
    bad[1, t, m] = 2.0
    s_bad = dataclasses.replace(s, scores=bad)
    path = save_multi_detections(s_bad, tmp_path / "bad.npz")
    with pytest.raises(ValueError, match=f"query 'b': frame {t}.*scores"):
        load_multi_detections(path)
    late = s.valid.copy()
    late[1, 18, 0] = True  # a detection after query b's 16 frames
    path = save_multi_detections(dataclasses.replace(s, valid=late), tmp_path / "late.npz")
    with pytest.raises(ValueError, match="after its num_frames"):
        load_multi_detections(path)
    with pytest.raises(ValueError, match="init_boxes"):
        track_many(s, init_boxes=np.zeros((2, 4)))
