"""Baselines: the `track`-like contract, the behaviour that defines each, and MHEKF > raw."""

from __future__ import annotations

import numpy as np
import pytest

import mhekf_jax as mk
from mhekf_jax.core.detections import Detections
from mhekf_jax.eval import baselines, metrics


@pytest.fixture(scope="module")
def scene():
    return mk.synthetic.make_scenario("distractors", seed=0, num_frames=40)


@pytest.mark.parametrize("name", baselines.BASELINES)
def test_every_baseline_has_the_track_outputs(scene, name):
    d, g = scene
    out = baselines.run_baseline(name, d, init_box=g[0], capacity=4)
    box, trk = np.asarray(out.map_box), np.asarray(out.tracking)
    assert box.shape == (40, 4) and trk.shape == (40,) and trk.all()
    np.testing.assert_allclose(box[0], g[0], rtol=1e-6)  # frame 0 is the init box
    assert np.isfinite(box).all()


def two_walkers(t_len=12, swap_scores=True):
    """Target walks right at y=100, a distractor walks left at y=300 with higher scores."""
    t = np.arange(t_len, dtype=float)
    target = np.column_stack([100 + 5 * t, np.full(t_len, 100.0), np.full((t_len, 2), 40.0)])
    other = np.column_stack([500 - 5 * t, np.full(t_len, 300.0), np.full((t_len, 2), 40.0)])
    boxes = np.stack([target, other], axis=1)
    scores = np.tile([0.6, 0.9] if swap_scores else [0.9, 0.6], (t_len, 1))
    return Detections.from_arrays(boxes, scores, image_size=(640, 480)), target


def test_raw_takes_the_top_score_and_holds_the_last_box():
    d, target = two_walkers()
    valid = np.asarray(d.valid).copy()
    valid[5:] = False  # no detections from frame 5 on
    d = d.replace(valid=valid)
    out = baselines.raw(d)
    np.testing.assert_array_equal(out.map_box[3], d.boxes[3, 1])  # the distractor's score wins
    np.testing.assert_array_equal(out.map_box[8], d.boxes[4, 1])  # held
    assert out.det_index[8] == -1 and out.det_index[4] == 1


@pytest.mark.parametrize("name", ["nearest", "sort"])
def test_association_baselines_stay_on_the_target(name):
    d, target = two_walkers()
    out = baselines.run_baseline(name, d, init_box=target[0])
    assert metrics.evaluate(out, target)["mean_iou"] > 0.8
    assert metrics.evaluate(baselines.raw(d, init_box=target[0]), target)["mean_iou"] < 0.2


def test_nearest_holds_when_nothing_overlaps():
    d, target = two_walkers()
    out = baselines.nearest(d, init_box=target[0] + np.array([0, 100, 0, 0]))
    np.testing.assert_array_equal(out.map_box[-1], target[0] + np.array([0, 100, 0, 0]))


def test_oracle_picks_the_detection_that_matches_the_gt():
    d, target = two_walkers()
    out = baselines.oracle(d, target)
    np.testing.assert_array_equal(out.map_box, target)


def test_without_init_box_baselines_start_on_the_first_used_detection():
    d, _ = two_walkers(swap_scores=False)
    valid = np.asarray(d.valid).copy()
    valid[:2] = False
    d = d.replace(valid=valid)
    for name in ("raw", "nearest", "sort"):
        out = baselines.run_baseline(name, d)
        assert not out.tracking[:2].any() and out.tracking[2:].all()
        np.testing.assert_array_equal(out.map_box[2], d.boxes[2, 0])


def test_kf_is_one_hypothesis(scene):
    d, g = scene
    assert int(np.max(baselines.kf(d, init_box=g[0]).n_active)) == 1


def test_mhekf_beats_raw_on_distractors():
    # Robust claim only: better on average and on most seeds (one seed can lose the target).
    gains = []
    for seed in range(5):
        d, g = mk.synthetic.make_scenario("distractors", seed=seed, num_frames=80)
        raw = metrics.evaluate(baselines.raw(d, init_box=g[0]), g)["auc"]
        mh = metrics.evaluate(baselines.mhekf(d, capacity=16, init_box=g[0]), g)["auc"]
        gains.append(mh - raw)
    assert np.mean(gains) > 0.15 and np.sum(np.array(gains) > 0) >= 4


def test_unknown_baseline_and_bad_inputs():
    d, target = two_walkers()
    with pytest.raises(ValueError, match="unknown baseline 'x'"):
        baselines.run_baseline("x", d)
    with pytest.raises(ValueError, match="init_box"):
        baselines.raw(d, init_box=[1, 2, 3])
    with pytest.raises(ValueError, match="gt must be"):
        baselines.oracle(d, target[:3])
    with pytest.raises(TypeError):
        baselines.sort(np.zeros((3, 1, 4)))
