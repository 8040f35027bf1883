"""Tests of the seeded synthetic world (mhekf_jax.synthetic)."""

from __future__ import annotations

import dataclasses
import doctest
import functools

import numpy as np
import pytest

from mhekf_jax.core.detections import Detections
from mhekf_jax.data import synthetic
from mhekf_jax.data.synthetic import (
    PRESETS,
    SOURCE_CLUTTER,
    SOURCE_PADDING,
    SOURCE_TARGET,
    ScenarioConfig,
    World,
    get_config,
    make_scenario,
    make_world,
)

PRESET_NAMES = list(PRESETS)
SEEDS = (0, 1, 2)


@functools.cache
def world_of(preset: str, seed: int = 0) -> World:
    """Cached default-sized world (the worlds are immutable, so sharing them is safe)."""
    return make_world(preset, seed)


def worlds(preset: str) -> list[World]:
    return [world_of(preset, seed) for seed in SEEDS]


# -- determinism ------------------------------------------------------------------------------


@pytest.mark.parametrize("preset", PRESET_NAMES)
def test_same_seed_gives_identical_output(preset):
    dets_a, gt_a = make_scenario(preset, seed=7)
    dets_b, gt_b = make_scenario(preset, seed=7)
    np.testing.assert_array_equal(gt_a, gt_b)
    np.testing.assert_array_equal(dets_a.boxes, dets_b.boxes)
    np.testing.assert_array_equal(dets_a.scores, dets_b.scores)
    np.testing.assert_array_equal(dets_a.valid, dets_b.valid)


@pytest.mark.parametrize("preset", PRESET_NAMES)
def test_different_seeds_differ(preset):
    dets_a, gt_a = make_scenario(preset, seed=0)
    dets_b, gt_b = make_scenario(preset, seed=1)
    assert not np.allclose(gt_a, gt_b)
    assert not np.array_equal(dets_a.scores, dets_b.scores)


def test_clutter_knobs_leave_target_path_unchanged():
    _, gt_quiet = make_scenario("easy", seed=4, clutter_rate=0.0)
    _, gt_busy = make_scenario("easy", seed=4, clutter_rate=10.0, max_detections=30)
    np.testing.assert_array_equal(gt_quiet, gt_busy)


# -- shapes and validity ----------------------------------------------------------------------


@pytest.mark.parametrize("preset", PRESET_NAMES)
def test_shapes_and_dtypes(preset):
    world = world_of(preset)
    dets, gt = world.detections, world.gt_boxes
    t_len, m, d = 150, PRESETS[preset].max_detections, PRESETS[preset].num_distractors
    assert isinstance(dets, Detections)
    assert dets.boxes.shape == (t_len, m, 4) and dets.boxes.dtype == np.float64
    assert dets.scores.shape == (t_len, m) and dets.scores.dtype == np.float64
    assert dets.valid.shape == (t_len, m) and dets.valid.dtype == np.bool_
    assert gt.shape == (t_len, 4) and gt.dtype == np.float64
    assert world.distractor_boxes.shape == (t_len, d, 4)
    assert world.occluded.shape == (t_len,) and world.occluded.dtype == np.bool_
    assert world.occluder_boxes.shape == (t_len, 4)
    assert world.target_slot.shape == (t_len,)
    assert world.distractor_slots.shape == (t_len, d)
    assert world.det_source.shape == (t_len, m)


@pytest.mark.parametrize("preset", PRESET_NAMES)
def test_detections_are_valid(preset):
    for world in worlds(preset):
        dets = world.detections
        boxes, scores = dets.boxes[dets.valid], dets.scores[dets.valid]
        assert np.isfinite(boxes).all()
        assert (boxes[:, 2:] > 0).all()
        assert ((scores >= 0) & (scores <= 1)).all()
        # valid slots are packed first, padding is zero and labelled as padding
        n = dets.valid.sum(1)
        np.testing.assert_array_equal(dets.valid, np.arange(dets.max_detections) < n[:, None])
        assert (dets.boxes[~dets.valid] == 0).all() and (dets.scores[~dets.valid] == 0).all()
        np.testing.assert_array_equal(world.det_source == SOURCE_PADDING, ~dets.valid)


@pytest.mark.parametrize("preset", PRESET_NAMES)
def test_metadata(preset):
    dets = world_of(preset).detections
    assert dets.image_size == (640, 480)
    assert dets.fps == 30.0
    assert dets.query == "target"
    assert dets.detector == "synthetic"


def test_zero_frames_give_empty_sequence():
    dets, gt, world = make_scenario("hard", seed=0, num_frames=0, return_world=True)
    assert dets.boxes.shape == (0, 24, 4) and gt.shape == (0, 4)
    assert world.distractor_boxes.shape == (0, 3, 4)


# -- slot bookkeeping -------------------------------------------------------------------------


@pytest.mark.parametrize("preset", PRESET_NAMES)
def test_visible_mask_agrees_with_target_slot(preset):
    for world in worlds(preset):
        has_target = (world.det_source == SOURCE_TARGET).any(1)
        np.testing.assert_array_equal(world.target_visible, world.target_slot >= 0)
        np.testing.assert_array_equal(world.target_visible, has_target)
        t = np.flatnonzero(world.target_visible)
        assert (world.det_source[t, world.target_slot[t]] == SOURCE_TARGET).all()


@pytest.mark.parametrize("preset", PRESET_NAMES)
def test_distractor_slots_agree_with_sources(preset):
    for world in worlds(preset):
        for d in range(world.num_distractors):
            np.testing.assert_array_equal(
                world.distractor_visible[:, d], (world.det_source == 1 + d).any(1)
            )
            t = np.flatnonzero(world.distractor_visible[:, d])
            assert (world.det_source[t, world.distractor_slots[t, d]] == 1 + d).all()


@pytest.mark.parametrize("preset", PRESET_NAMES)
def test_target_is_not_always_slot_zero(preset):
    slots = np.concatenate([w.target_slot for w in worlds(preset)])
    if PRESETS[preset].clutter_rate < 1 and PRESETS[preset].num_distractors == 0:
        # mostly alone in its frame: just require some frames where it is not first
        assert (slots > 0).any()
    else:
        assert (slots[slots >= 0] > 0).mean() > 0.3


def test_truncation_keeps_highest_scores():
    small = make_world("clutter", seed=3, max_detections=3)
    large = make_world("clutter", seed=3, max_detections=64)
    assert large.detections.valid.sum(1).max() < 64  # nothing dropped in the large world
    top = -np.sort(-large.detections.scores, axis=1)[:, :3]
    kept = -np.sort(-small.detections.scores, axis=1)
    np.testing.assert_array_equal(kept, top)


# -- world model ------------------------------------------------------------------------------


@pytest.mark.parametrize("preset", PRESET_NAMES)
def test_gt_stays_mostly_in_image(preset):
    gt = np.concatenate([w.gt_boxes for w in worlds(preset)])
    inside = (gt[:, 0] >= 0) & (gt[:, 0] <= 640) & (gt[:, 1] >= 0) & (gt[:, 1] <= 480)
    assert inside.mean() > 0.95
    lo, hi = PRESETS[preset].size_bounds
    assert ((gt[:, 2:] >= lo) & (gt[:, 2:] <= hi)).all()


@pytest.mark.parametrize("preset", PRESET_NAMES)
def test_gt_motion_is_smooth(preset):
    cfg = PRESETS[preset]
    gt = world_of(preset).gt_boxes
    assert np.linalg.norm(np.diff(gt[:, :2], axis=0), axis=1).max() <= cfg.max_speed + 1e-9
    assert np.abs(np.diff(np.log(gt[:, 2:]), axis=0)).max() < 0.05


@pytest.mark.parametrize("preset", PRESET_NAMES)
def test_true_slot_detections_are_close_to_gt(preset):
    cfg = PRESETS[preset]
    for world in worlds(preset):
        t = np.flatnonzero(world.target_visible)
        det = world.detections.boxes[t, world.target_slot[t]]
        gt = world.gt_boxes[t]
        centre_err = np.abs(det[:, :2] - gt[:, :2]) / gt[:, 2:]
        size_err = np.abs(np.log(det[:, 2:] / gt[:, 2:]))
        assert centre_err.max() < 5 * cfg.pos_noise
        assert size_err.max() < 5 * cfg.size_noise


@pytest.mark.parametrize("preset", PRESET_NAMES)
def test_target_detection_rate_matches_miss_and_occlusion(preset):
    cfg = PRESETS[preset]
    rates = []
    for world in worlds(preset):
        free = ~world.occluded
        rates.append(world.target_visible[free].mean())
    assert abs(np.mean(rates) - (1 - cfg.miss_prob)) < 0.05


@pytest.mark.parametrize("preset", ["occlusion", "hard"])
def test_occluded_frames_have_no_target_detection(preset):
    for world in worlds(preset):
        assert world.occluded.sum() >= 8
        assert (world.target_slot[world.occluded] == -1).all()
        assert not world.target_visible[world.occluded].any()


@pytest.mark.parametrize("preset", ["occlusion", "hard"])
def test_occlusions_are_contiguous_spans(preset):
    cfg = PRESETS[preset]
    for world in worlds(preset):
        edges = np.diff(np.concatenate([[0], world.occluded.astype(int), [0]]))
        starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
        lengths = stops - starts
        assert 1 <= len(lengths) <= cfg.num_occlusions
        assert ((lengths >= cfg.occlusion_length[0]) & (lengths <= cfg.occlusion_length[1])).all()
        assert starts.min() >= cfg.occlusion_warmup


@pytest.mark.parametrize("preset", ["occlusion", "hard"])
def test_occluder_covers_occluded_target(preset):
    for world in worlds(preset):
        assert world.occluder_visible[world.occluded].all()
        occ, gt = world.occluder_boxes[world.occluded], world.gt_boxes[world.occluded]
        assert (np.abs(gt[:, :2] - occ[:, :2]) + gt[:, 2:] / 2 <= occ[:, 2:] / 2 + 1e-9).all()


@pytest.mark.parametrize("preset", ["easy", "clutter", "distractors"])
def test_presets_without_occlusion_show_no_occluder(preset):
    world = world_of(preset)
    assert not world.occluded.any()
    assert np.isnan(world.occluder_boxes).all()


@pytest.mark.parametrize("preset", ["distractors", "hard"])
def test_distractor_detections_exist(preset):
    for world in worlds(preset):
        assert world.num_distractors >= 2
        assert world.distractor_visible.mean() > 0.5


@pytest.mark.parametrize("preset", ["distractors", "hard"])
def test_distractor_scores_match_target_scores(preset):
    source = np.concatenate([w.det_source for w in worlds(preset)])
    scores = np.concatenate([w.detections.scores for w in worlds(preset)])
    target, distractor = scores[source == SOURCE_TARGET], scores[source >= 1]
    assert abs(target.mean() - distractor.mean()) < 0.05
    assert abs(target.std() - distractor.std()) < 0.05


@pytest.mark.parametrize("preset", ["distractors", "hard"])
def test_distractors_cross_target_path(preset):
    crossings = 0
    for world in worlds(preset):
        gap = world.distractor_boxes[..., :2] - world.gt_boxes[:, None, :2]
        closest = np.linalg.norm(gap, axis=-1).min(axis=0)  # [D]
        crossings += int((closest < world.gt_boxes[:, 2].mean()).sum())
    assert crossings >= 2


def test_distractors_are_look_alikes():
    for world in worlds("distractors"):
        ratio = world.distractor_boxes[..., 2:].mean(0) / world.gt_boxes[:, 2:].mean(0)
        assert (ratio > 0.5).all() and (ratio < 2.0).all()


@pytest.mark.parametrize("preset", PRESET_NAMES)
def test_clutter_scores_lower_than_target_but_overlapping(preset):
    source = np.concatenate([w.det_source for w in worlds(preset)])
    scores = np.concatenate([w.detections.scores for w in worlds(preset)])
    target, clutter = scores[source == SOURCE_TARGET], scores[source == SOURCE_CLUTTER]
    assert clutter.mean() < target.mean()
    assert clutter.max() > np.quantile(target, 0.1)


@pytest.mark.parametrize(
    ("preset", "min_clutter", "max_clutter"),
    [("easy", 0.0, 1.0), ("clutter", 5.0, 12.0), ("hard", 4.0, 10.0)],
)
def test_clutter_per_frame_matches_preset(preset, min_clutter, max_clutter):
    per_frame = np.mean([w.summary()["clutter_per_frame"] for w in worlds(preset)])
    assert min_clutter <= per_frame <= max_clutter


def test_easy_preset_is_easy():
    for world in worlds("easy"):
        assert world.num_distractors == 0 and not world.occluded.any()
        assert world.target_visible.mean() > 0.9


def test_image_size_scales_the_world():
    small = make_world("hard", seed=5)
    big = make_world("hard", seed=5, image_size=(1280, 960))
    np.testing.assert_allclose(big.gt_boxes, 2 * small.gt_boxes, rtol=1e-9)
    np.testing.assert_allclose(big.distractor_boxes, 2 * small.distractor_boxes, rtol=1e-9)
    np.testing.assert_array_equal(big.occluded, small.occluded)


# -- configuration --------------------------------------------------------------------------


def test_overrides_replace_fields():
    dets, gt, world = make_scenario(
        "easy",
        seed=0,
        num_frames=40,
        image_size=(320, 240),
        max_detections=5,
        num_distractors=1,
        clutter_rate=2.0,
        return_world=True,
    )
    assert dets.boxes.shape == (40, 5, 4) and gt.shape == (40, 4)
    assert dets.image_size == (320, 240)
    assert world.config.num_distractors == 1 and world.config.clutter_rate == 2.0
    assert world.config.name == "easy"


def test_overrides_do_not_change_the_preset():
    get_config("easy", clutter_rate=9.0)
    assert PRESETS["easy"].clutter_rate == ScenarioConfig().clutter_rate


def test_config_instance_can_be_passed_as_preset():
    cfg = PRESETS["hard"].replace(num_frames=20)
    a, _ = make_scenario(cfg, seed=2)
    b, _ = make_scenario("hard", seed=2, num_frames=20)
    np.testing.assert_array_equal(a.boxes, b.boxes)


def test_unknown_override_raises_listing_known_fields():
    with pytest.raises(ValueError, match="unknown ScenarioConfig field.*clutter_rate"):
        make_scenario("easy", clutter_rat=1.0)


def test_unknown_preset_raises_listing_presets():
    with pytest.raises(ValueError, match="unknown preset 'nope'.*easy.*hard"):
        make_scenario("nope")


@pytest.mark.parametrize(
    "bad",
    [
        {"miss_prob": 1.5},
        {"num_frames": -1},
        {"max_detections": 0},
        {"target_score_mean": 1.0},
        {"size_bounds": (50.0, 10.0)},
        {"image_size": (0, 480)},
    ],
)
def test_bad_config_value_raises(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        make_scenario("easy", **bad)


def test_config_is_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        PRESETS["easy"].num_frames = 3


def test_presets_include_the_named_ones():
    assert {"easy", "clutter", "occlusion", "distractors", "hard"} <= set(PRESETS)
    assert all(cfg.name == name for name, cfg in PRESETS.items())


def test_return_world_matches_make_world():
    dets, gt, world = make_scenario("distractors", seed=9, return_world=True)
    again = make_world("distractors", seed=9)
    np.testing.assert_array_equal(dets.boxes, again.detections.boxes)
    np.testing.assert_array_equal(gt, again.gt_boxes)
    np.testing.assert_array_equal(world.det_source, again.det_source)


def test_docstring_examples_run():
    result = doctest.testmod(synthetic, optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0 and result.failed == 0
