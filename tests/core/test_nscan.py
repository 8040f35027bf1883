"""N-scan pruning (paper Fig. 4): jitted filter vs reference, and the pruning property."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import IMAGE, random_dets
from test_reference_agreement import compare

import mhekf_jax as mk


def ancestor_back(parent, t, slot, n):
    """The slot n frames before frame t that ``slot`` descends from (-1: none that far)."""
    for j in range(n):
        if slot < 0:
            return -1
        slot = parent[t - j, slot]
    return slot


def survivors_share_best_ancestor(out, n):
    par, na = np.asarray(out.parent), np.asarray(out.n_active)
    return [
        all(ancestor_back(par, t, k, n) == ancestor_back(par, t, 0, n) for k in range(na[t]))
        for t in range(len(na))
    ]


# every depth and both associations, not their full product: each case is a compile and a
# slow NumPy reference run, and the suite must fit CI's time budget
@pytest.mark.parametrize(("n_scan", "assoc"), [(1, "pda"), (2, "paper"), (4, "pda")])
def test_n_scan_matches_reference(x64, assoc, n_scan):
    dets, gt = random_dets(50 + n_scan, num_frames=18, num_det=5)
    p = mk.Params.default(IMAGE).replace(prune_threshold=1e-5, max_misses=4.0)
    compare(dets, p, capacity=16, assoc=assoc, n_scan=n_scan)
    compare(
        dets, p.replace(max_hypotheses=6.0), capacity=8, assoc=assoc, n_scan=n_scan, init_box=gt[0]
    )


def test_n_scan_general_path_matches_reference(x64):
    dets, _ = random_dets(60, num_frames=12, num_det=4)
    p = mk.Params.default(IMAGE).replace(prune_threshold=1e-5)
    compare(dets, p, capacity=8, n_scan=2, model=mk.models.constant_velocity(separable=False))


@pytest.mark.parametrize("assoc", ["pda", "paper"])
@pytest.mark.parametrize("n_scan", [1, 3])
def test_survivors_share_the_best_ancestor_n_frames_back(assoc, n_scan):
    dets, gt = random_dets(70, num_frames=30, num_det=6)
    p = mk.Params.default(IMAGE).replace(prune_threshold=1e-6, max_misses=5.0)
    out = mk.track(dets, p, capacity=16, assoc=assoc, n_scan=n_scan)
    assert all(survivors_share_best_ancestor(out, n_scan))
    tr = np.asarray(out.tracking)
    np.testing.assert_allclose(np.asarray(out.weights).sum(1)[tr], 1.0, atol=1e-5)
    # without N-scan the property fails somewhere, so the test has teeth
    off = mk.track(dets, p, capacity=16, assoc=assoc)
    assert not all(survivors_share_best_ancestor(off, n_scan))


def test_n_scan_deeper_than_the_sequence_changes_nothing():
    dets, gt = random_dets(80, num_frames=15, num_det=5)
    off = mk.track(dets, capacity=8, init_box=gt[0], regimes=(1.0,))
    deep = mk.track(dets, capacity=8, init_box=gt[0], n_scan=15, regimes=(1.0,))
    for name in off._fields:
        if getattr(off, name) is None:
            continue
        a, b = np.asarray(getattr(deep, name)), np.asarray(getattr(off, name))
        if np.issubdtype(a.dtype, np.floating):  # two programs: equal up to rounding
            np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-3, equal_nan=True, err_msg=name)
        else:
            np.testing.assert_array_equal(a, b, err_msg=name)


def test_n_scan_state_carries_ancestors_and_rejects_bad_depth():
    cfg = mk.make_config(4, n_scan=3)
    assert mk.init(mk.Params.default(), cfg).ancestors.shape == (4, 3)
    assert mk.init(mk.Params.default(), mk.make_config(4)).ancestors.shape == (4, 0)
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match="n_scan"):
            mk.make_config(4, n_scan=bad)
    dets, _ = random_dets(0, num_frames=3)
    with pytest.raises(ValueError, match="n_scan"):
        mk.reference.track(dets, capacity=4, n_scan=-2)
