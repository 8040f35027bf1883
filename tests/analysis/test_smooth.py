"""Hindsight smoothing: backtrace, RTS against NumPy, fixed lag, segments (mhekf_jax.smooth)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import IMAGE, clean_sequence, random_dets

import mhekf_jax as mk
from mhekf_jax.analysis.smooth import backtrace, smooth


def numpy_rts(ys, p):
    """Textbook constant-velocity KF from a birth at ys[0], then the RTS pass (float64)."""
    dt = float(p.dt)
    F = np.block([[np.eye(4), dt * np.eye(4)], [np.zeros((4, 4)), np.eye(4)]])
    H = np.hstack([np.eye(4), np.zeros((4, 4))])
    va = np.array([float(p.accel_std_pos)] * 2 + [float(p.accel_std_size)] * 2) ** 2
    Q = np.block(
        [
            [np.diag(va * dt**4 / 4), np.diag(va * dt**3 / 2)],
            [np.diag(va * dt**3 / 2), np.diag(va * dt**2)],
        ]
    )
    R = np.diag(np.array([float(p.meas_std_pos)] * 2 + [float(p.meas_std_size)] * 2) ** 2)
    x = np.concatenate([ys[0], np.zeros(4)])
    P = np.diag(np.concatenate([np.diag(R), np.full(4, float(p.init_vel_std) ** 2)]))
    xf, Pf, xp, Pp = [x], [P], [None], [None]
    for y in ys[1:]:
        x, P = F @ x, F @ P @ F.T + Q
        xp.append(x), Pp.append(P)
        K = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)
        x = x + K @ (y - H @ x)
        P = (np.eye(8) - K @ H) @ P
        xf.append(x), Pf.append(P)
    xs, Ps = [xf[-1]], [Pf[-1]]
    for t in range(len(ys) - 2, -1, -1):
        G = Pf[t] @ F.T @ np.linalg.inv(Pp[t + 1])
        xs.insert(0, xf[t] + G @ (xs[0] - xp[t + 1]))
        Ps.insert(0, Pf[t] + G @ (Ps[0] - Pp[t + 1]) @ G.T)
    return np.array(xs), np.array(Ps)


def numpy_backtrace(parent, tracking):
    slot, cur = np.full(len(tracking), -1), -1
    for t in range(len(tracking) - 1, -1, -1):
        if not tracking[t]:
            cur = -1
            continue
        cur = 0 if cur < 0 else cur
        slot[t] = cur
        cur = parent[t, cur]
    return slot


@pytest.mark.parametrize("capacity", [1, 4])
def test_smoothed_single_detection_track_equals_numpy_rts(x64, capacity):
    dets, boxes = clean_sequence(num_frames=30)
    p = mk.Params.spec_default(IMAGE).replace(max_hypotheses=1.0)
    out = mk.track(dets, p, capacity=capacity)
    res = smooth(out, dets, p)
    xs, ps = numpy_rts(boxes, p)
    np.testing.assert_allclose(np.asarray(res.mean), xs, rtol=1e-9, atol=1e-8)
    np.testing.assert_allclose(np.asarray(res.state_cov), ps, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(np.asarray(res.box), xs[:, :4], rtol=1e-9, atol=1e-8)
    np.testing.assert_allclose(np.asarray(res.filtered_box), np.asarray(out.map_box), atol=1e-8)
    assert np.all(np.asarray(res.det_index) == 0)


def test_backtrace_follows_parents_from_the_final_map_slot():
    dets, _ = random_dets(2, num_frames=30, num_det=6)
    out = mk.track(dets, mk.Params.spec_default(IMAGE).replace(max_misses=3.0), capacity=8)
    par, det, tr = (np.asarray(a) for a in (out.parent, out.det_index, out.tracking))
    bt = backtrace(out.parent, out.det_index, out.tracking)
    want = numpy_backtrace(par, tr)
    np.testing.assert_array_equal(np.asarray(bt.slot), want)
    t = np.flatnonzero(want >= 0)
    np.testing.assert_array_equal(np.asarray(bt.det_index)[t], det[t, want[t]])
    np.testing.assert_array_equal(np.asarray(bt.start)[t], par[t, want[t]] == -1)
    assert np.all(np.asarray(bt.det_index)[want < 0] == -1)


def test_backtrace_reproduces_map_history_when_map_never_switches(x64):
    dets, gt = mk.synthetic.make_scenario("clutter", seed=3, num_frames=40)
    p = mk.Params.spec_default(dets.image_size)
    out = mk.track(dets, p, capacity=16, init_box=gt[0])
    assert np.all(np.asarray(out.parent)[1:, 0] == 0)  # the MAP hypothesis never switches
    res = smooth(out, dets, p, init_box=gt[0])
    np.testing.assert_array_equal(np.asarray(res.slot), 0)
    np.testing.assert_array_equal(np.asarray(res.det_index), np.asarray(out.det_index)[:, 0])
    # its forward pass over that history is the MAP track itself
    np.testing.assert_allclose(np.asarray(res.filtered_box), np.asarray(out.map_box), atol=1e-8)
    lag0 = smooth(out, dets, p, init_box=gt[0], lag=0)
    np.testing.assert_allclose(np.asarray(lag0.box), np.asarray(res.filtered_box), atol=1e-8)


@pytest.mark.parametrize("seed", [0, 1])
def test_fixed_lag_zero_is_filtered_and_long_lag_is_full_smoother(x64, seed):
    dets, _ = random_dets(seed, num_frames=25, num_det=5)
    p = mk.Params.spec_default(IMAGE).replace(max_misses=4.0)
    out = mk.track(dets, p, capacity=8)
    full = smooth(out, dets, p)
    lag0 = smooth(out, dets, p, lag=0)
    long = smooth(out, dets, p, lag=dets.num_frames)
    np.testing.assert_allclose(np.asarray(lag0.box), np.asarray(out.map_box), atol=1e-8)
    np.testing.assert_allclose(np.asarray(lag0.filtered_box), np.asarray(lag0.box), atol=1e-12)
    for name in ("box", "cov", "filtered_box", "det_index", "slot", "start", "tracking"):
        np.testing.assert_allclose(
            np.asarray(getattr(long, name)),
            np.asarray(getattr(full, name)),
            atol=1e-8,
            equal_nan=True,
            err_msg=name,
        )


def test_fixed_lag_output_uses_data_up_to_t_plus_lag_only(x64):
    dets, _ = random_dets(4, num_frames=30, num_det=5)
    p, lag, k = mk.Params.spec_default(IMAGE), 3, 18
    whole = smooth(mk.track(dets, p, capacity=8), dets, p, lag=lag)
    head_dets = dets.slice_frames(0, k)
    head = smooth(mk.track(head_dets, p, capacity=8), head_dets, p, lag=lag)
    n = k - lag  # frames t with t + lag <= k - 1 saw the same data
    np.testing.assert_allclose(np.asarray(head.box)[:n], np.asarray(whole.box)[:n], atol=1e-9)


def test_resets_and_gaps_split_the_trajectory_into_independent_segments(x64):
    dets, _ = random_dets(5, num_frames=40, num_det=4, p_valid=1.0)
    valid = dets.valid.copy()
    valid[12:17] = False  # misses at 12, 13 -> reset after 13; no track 14..16; birth at 17
    dets = mk.Detections.from_arrays(dets.boxes, dets.scores, valid, image_size=IMAGE)
    p = mk.Params.spec_default(IMAGE).replace(max_misses=2.0)
    res = smooth(mk.track(dets, p, capacity=8), dets, p)
    tr = np.asarray(res.tracking)
    np.testing.assert_array_equal(np.flatnonzero(~tr), [14, 15, 16])
    assert np.isnan(np.asarray(res.box)[~tr]).all()
    assert bool(res.start[0]) and bool(res.start[17]) and np.asarray(res.start).sum() == 2
    for a, b in ((0, 14), (17, 40)):
        piece = dets.slice_frames(a, b)
        alone = smooth(mk.track(piece, p, capacity=8), piece, p)
        np.testing.assert_allclose(np.asarray(res.box)[a:b], np.asarray(alone.box), atol=1e-8)


def test_smooth_needs_the_init_box_and_the_hindsight_fields():
    dets, gt = random_dets(6, num_frames=5)
    out = mk.track(dets, capacity=4, init_box=gt[0])
    with pytest.raises(ValueError, match="init_box"):
        smooth(out, dets)
    with pytest.raises(ValueError, match="parent"):
        smooth(mk.track(dets, capacity=4, outputs=("map_box",)), dets)
    with pytest.raises(ValueError, match="lag"):
        smooth(out, dets, init_box=gt[0], lag=-1)


def test_empty_sequence_and_general_model_run():
    empty = mk.Detections.from_frames([], image_size=IMAGE)
    assert smooth(mk.track(empty, capacity=4), empty).box.shape == (0, 4)
    dets, gt = random_dets(7, num_frames=12, num_det=3)
    model = mk.models.log_size()
    out = mk.track(dets, capacity=4, model=model, init_box=gt[0])
    res = smooth(out, dets, model=model, init_box=gt[0], lag=2)
    assert np.isfinite(np.asarray(res.box)).all() and (np.asarray(res.box)[:, 2:] > 0).all()
