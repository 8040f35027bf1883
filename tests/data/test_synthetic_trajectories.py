"""Tests of the simulated detector on given trajectories and of the motion presets
(mhekf_jax.data.synthetic.detect_trajectories, MOTION_PRESETS)."""

from __future__ import annotations

import numpy as np
import pytest

from mhekf_jax.core.detections import Detections
from mhekf_jax.data.synthetic import (
    MOTION_PRESETS,
    PRESETS,
    SOURCE_CLUTTER,
    SOURCE_PADDING,
    SOURCE_TARGET,
    ScenarioConfig,
    detect_trajectories,
    get_config,
    make_world,
)


def walk(t_len: int, size=(40.0, 80.0), start=(200.0, 150.0), step=(2.0, 1.0)) -> np.ndarray:
    t = np.arange(t_len)[:, None]
    centre = np.asarray(start) + t * np.asarray(step)
    return np.concatenate([centre, np.broadcast_to(size, (t_len, 2))], axis=1)


def test_shapes_metadata_and_validity():
    gt = walk(50)
    others = np.stack([walk(50, start=(100.0, 300.0)), walk(50, start=(400.0, 100.0))])
    d, src = detect_trajectories(
        gt, others, image_size=(640, 360), fps=24.0, seed=0, return_source=True
    )
    assert isinstance(d, Detections)
    assert d.num_frames == 50 and d.image_size == (640, 360) and d.fps == 24.0
    assert src.shape == d.valid.shape
    # default M: the busiest frame, nothing dropped
    assert d.valid.sum(1).max() == d.max_detections
    np.testing.assert_array_equal(src == SOURCE_PADDING, ~d.valid)
    assert np.isfinite(d.boxes[d.valid]).all() and (d.boxes[d.valid][:, 2:] > 0).all()
    assert set(np.unique(src)) <= {SOURCE_PADDING, SOURCE_CLUTTER, SOURCE_TARGET, 1, 2}


def test_explicit_max_detections_keeps_the_best():
    gt = walk(30)
    cfg = ScenarioConfig(clutter_rate=6.0)
    full = detect_trajectories(gt, image_size=(640, 480), config=cfg, seed=3)
    small = detect_trajectories(gt, image_size=(640, 480), config=cfg, seed=3, max_detections=2)
    assert small.max_detections == 2
    top = -np.sort(-full.scores, axis=1)[:, :2]
    np.testing.assert_array_equal(-np.sort(-small.scores, axis=1), top)


def test_absent_frames_give_no_detection_of_that_object():
    gt = walk(60)
    gt[10:25] = np.nan
    gt[40, 2] = 0.0  # zero width: absent too
    other = walk(60, start=(400.0, 300.0))
    other[:20] = np.nan
    cfg = ScenarioConfig(miss_prob=0.0)
    _, src = detect_trajectories(
        gt, other[None], image_size=(640, 480), config=cfg, seed=1, return_source=True
    )
    has_target = (src == SOURCE_TARGET).any(1)
    absent = np.zeros(60, bool)
    absent[10:25] = absent[40] = True
    np.testing.assert_array_equal(has_target, ~absent)  # no misses: detected wherever present
    has_other = (src == 1).any(1)
    assert not has_other[:20].any() and has_other[20:].all()


def test_seeded_determinism():
    gt = walk(40)
    a = detect_trajectories(gt, image_size=(640, 480), seed=5)
    b = detect_trajectories(gt, image_size=(640, 480), seed=5)
    c = detect_trajectories(gt, image_size=(640, 480), seed=6)
    np.testing.assert_array_equal(a.boxes, b.boxes)
    np.testing.assert_array_equal(a.scores, b.scores)
    np.testing.assert_array_equal(a.valid, b.valid)
    assert not np.array_equal(a.scores, c.scores)


def target_errors(size, seed=0, t_len=400):
    gt = walk(t_len, size=size, step=(0.0, 0.0), start=(320.0, 240.0))
    cfg = ScenarioConfig(clutter_rate=0.0, miss_prob=0.0, pos_noise=0.05, size_noise=0.1)
    d, src = detect_trajectories(
        gt, image_size=(640, 480), config=cfg, seed=seed, return_source=True
    )
    t, slot = np.nonzero(src == SOURCE_TARGET)
    det = d.boxes[t, slot]
    return det[:, :2] - gt[t, :2], np.log(det[:, 2:] / gt[t, 2:])


def test_noise_scales_with_box_size():
    small_c, small_s = target_errors((20.0, 40.0))
    big_c, big_s = target_errors((80.0, 160.0))
    ratio = big_c.std(0) / small_c.std(0)
    np.testing.assert_allclose(ratio, [4.0, 4.0], rtol=0.15)
    # centre noise std = pos_noise * (w, h); log-size noise does not depend on the size
    np.testing.assert_allclose(big_c.std(0), [0.05 * 80, 0.05 * 160], rtol=0.15)
    np.testing.assert_allclose(big_s.std(0), small_s.std(0), rtol=0.15)
    np.testing.assert_allclose(big_s.std(0), [0.1, 0.1], rtol=0.15)


def test_same_detector_statistics_as_simulate():
    cfg = get_config("clutter")
    world = make_world(cfg, seed=2)
    d, src = detect_trajectories(
        world.target_boxes, image_size=cfg.image_size, config=cfg, seed=2, return_source=True
    )
    rate = (src == SOURCE_TARGET).any(1).mean()
    assert abs(rate - (1 - cfg.miss_prob)) < 0.05
    assert abs(d.scores[src == SOURCE_TARGET].mean() - cfg.target_score_mean) < 0.03
    assert abs(d.scores[src == SOURCE_CLUTTER].mean() - cfg.clutter_score_mean) < 0.03
    assert abs((src == SOURCE_CLUTTER).sum(1).mean() - cfg.clutter_rate) < 1.0


def test_bad_shapes_raise():
    with pytest.raises(ValueError, match="target_boxes"):
        detect_trajectories(np.zeros((5, 3)), image_size=(64, 64))
    with pytest.raises(ValueError, match="others"):
        detect_trajectories(walk(5), np.zeros((1, 4, 4)), image_size=(64, 64))


# -- motion presets ---------------------------------------------------------------------------


def test_motion_presets_are_named_and_apart():
    assert {"fast", "turns", "jumps", "zoom", "camera"} <= set(MOTION_PRESETS)
    assert not set(MOTION_PRESETS) & set(PRESETS)
    for name, cfg in MOTION_PRESETS.items():
        assert cfg.name == name and get_config(name) is cfg
    for cfg in PRESETS.values():  # the new knobs are off in the original presets
        assert cfg.jump_prob == 0 and cfg.camera_speed_std == 0


def steps(world):
    return np.linalg.norm(np.diff(world.target_boxes[:, :2], axis=0), axis=1)


def test_fast_and_turns_move_as_described():
    fast = np.mean([steps(make_world("fast", s)).mean() for s in range(3)])
    easy = np.mean([steps(make_world("easy", s)).mean() for s in range(3)])
    assert fast > 2 * easy

    def turn_corr(world):
        v = np.diff(world.target_boxes[:, :2], axis=0)
        return np.mean(np.sum(v[1:] * v[:-1], 1) / np.maximum(np.sum(v[:-1] ** 2, 1), 1e-9))

    # the velocity direction decorrelates much faster than the smooth walker's
    assert turn_corr(make_world("turns", 0)) < turn_corr(make_world("easy", 0)) - 0.2


def test_jumps_jump():
    world = make_world("jumps", 0)
    assert steps(world).max() > 3 * MOTION_PRESETS["jumps"].max_speed


def test_zoom_changes_size_fast():
    zoom = make_world("zoom", 0).target_boxes
    easy = make_world("easy", 0).target_boxes
    dz = np.abs(np.diff(np.log(zoom[:, 2:]), axis=0)).mean()
    de = np.abs(np.diff(np.log(easy[:, 2:]), axis=0)).mean()
    assert dz > 3 * de


def test_camera_moves_everything_together():
    cfg = MOTION_PRESETS["camera"].replace(num_distractors=1, distractor_cross_prob=0.0)
    moving = make_world(cfg, 4)
    still = make_world(cfg.replace(camera_speed_std=0.0), 4)
    shift_t = moving.target_boxes[:, :2] - still.target_boxes[:, :2]
    shift_d = moving.distractor_boxes[:, 0, :2] - still.distractor_boxes[:, 0, :2]
    np.testing.assert_allclose(shift_t, shift_d, atol=1e-9)
    assert np.abs(shift_t).max() > 30
    np.testing.assert_array_equal(moving.target_boxes[:, 2:], still.target_boxes[:, 2:])
    # clutter stays inside the image
    clutter = moving.detections.boxes[moving.det_source == SOURCE_CLUTTER]
    assert ((clutter[:, :2] >= 0) & (clutter[:, :2] <= [640, 480])).all()
