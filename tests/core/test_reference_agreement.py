"""The jitted filter against the plain NumPy reference (SPEC §6.6), in float64.

The capacity x detections x assoc matrices run the SPEC filter (``context=0``): the context
objects are held to the reference across K, capacity and assoc in
``tests/test_reference_context.py``, and with K = 16 the reference's plain loops would make
this matrix the slowest file of the suite for no path it does not already cover.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import IMAGE, random_dets

import mhekf_jax as mk
from mhekf_jax import reference


def compare(dets, params, **kw):
    # One regime: the SPEC machinery. With several, (slot, regime) histories that commute
    # (switch then stay, stay then switch) tie exactly in arithmetic and their order at the
    # prune boundary is decided by rounding; tests/core/test_regimes.py holds the regimes.
    kw.setdefault("regimes", (1.0,))
    got = mk.track(dets, params, **kw)
    want = reference.track(dets, params, **kw)
    np.testing.assert_array_equal(np.asarray(got.tracking), want.tracking)
    np.testing.assert_array_equal(np.asarray(got.n_active), want.n_active)
    np.testing.assert_array_equal(np.asarray(got.parent), want.parent)
    np.testing.assert_array_equal(np.asarray(got.det_index), want.det_index)
    for name in ("map_box", "map_cov", "mixture_box", "mixture_cov", "weights", "log_evidence"):
        np.testing.assert_allclose(
            np.asarray(getattr(got, name)),
            getattr(want, name),
            rtol=1e-8,
            atol=1e-8,
            equal_nan=True,
            err_msg=name,
        )


@pytest.mark.parametrize("assoc", ["pda", "paper"])
@pytest.mark.parametrize("capacity", [1, 2, 7, 16, 64])
@pytest.mark.parametrize("num_det", [0, 1, 4, 16])
def test_track_matches_reference(x64, assoc, capacity, num_det):
    dets, _ = random_dets(100 + capacity + num_det, num_frames=12, num_det=num_det)
    p = mk.Params.default(IMAGE).replace(prune_threshold=1e-5)
    compare(dets, p, capacity=capacity, assoc=assoc, context=0)


@pytest.mark.parametrize("assoc", ["pda", "paper"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_track_matches_reference_with_init_box_and_limits(x64, assoc, seed):
    dets, gt = random_dets(seed, num_frames=20, num_det=6)
    p = mk.Params.default(IMAGE).replace(
        max_hypotheses=5.0, prune_threshold=1e-3, gate=25.0, max_misses=3.0
    )
    compare(dets, p, capacity=8, assoc=assoc, init_box=gt[0])


@pytest.mark.parametrize("assoc", ["pda", "paper"])
@pytest.mark.parametrize("num_det", [0, 3, 16])
@pytest.mark.parametrize("init", [False, True])
def test_single_frame_matches_reference(x64, assoc, num_det, init):
    dets, gt = random_dets(7, num_frames=1, num_det=num_det)
    p = mk.Params.default(IMAGE).replace(prune_threshold=1e-6)
    compare(dets, p, capacity=16, assoc=assoc, init_box=gt[0] if init else None)


@pytest.mark.parametrize("preset", ["easy", "clutter", "occlusion"])
@pytest.mark.parametrize("assoc", ["pda", "paper"])
@pytest.mark.parametrize("seed", [0, 1])
def test_synthetic_presets_match_reference(x64, preset, assoc, seed):
    dets, gt = mk.synthetic.make_scenario(preset, seed, num_frames=30)
    p = mk.Params.default(dets.image_size).replace(prune_threshold=1e-4, max_hypotheses=16.0)
    compare(dets, p, capacity=32, assoc=assoc, init_box=gt[0] if seed else None)


@pytest.mark.parametrize(("assoc", "separable"), [("pda", True), ("paper", False)])
def test_log_size_model_matches_reference(x64, assoc, separable):
    # both layouts of log_size (its 2x2 blocks, the default, and dense 8x8) against the reference
    dets, gt = random_dets(21, num_frames=15, num_det=4)
    p = mk.Params.default(IMAGE).replace(prune_threshold=1e-4)
    compare(dets, p, capacity=8, assoc=assoc, model=mk.models.log_size(separable=separable))


@pytest.mark.parametrize("assoc", ["pda", "paper"])
@pytest.mark.parametrize("capacity,num_det", [(1, 1), (8, 4), (16, 16)])
def test_general_path_matches_reference(x64, assoc, capacity, num_det):
    dets, gt = random_dets(30 + capacity, num_frames=12, num_det=num_det)
    p = mk.Params.default(IMAGE).replace(prune_threshold=1e-5, max_misses=4.0)
    model = mk.models.constant_velocity(separable=False)
    compare(dets, p, capacity=capacity, assoc=assoc, model=model, context=0)
    compare(dets, p, capacity=capacity, assoc=assoc, model=model, init_box=gt[0], context=4)


@pytest.mark.parametrize("assoc", ["pda", "paper"])
def test_separable_and_general_paths_agree(x64, assoc):
    dets, gt = random_dets(40, num_frames=25, num_det=6)
    p = mk.Params.default(IMAGE).replace(prune_threshold=1e-4, gate=30.0)
    fast = mk.track(dets, p, capacity=16, assoc=assoc, regimes=(1.0,))
    slow = mk.track(
        dets, p, capacity=16, assoc=assoc, model=mk.models.constant_velocity(separable=False),
        regimes=(1.0,),
    )  # fmt: skip
    for name in fast._fields:
        if getattr(fast, name) is None:
            continue
        np.testing.assert_allclose(
            np.asarray(getattr(fast, name)),
            np.asarray(getattr(slow, name)),
            rtol=1e-9,
            atol=1e-9,
            equal_nan=True,
            err_msg=name,
        )
