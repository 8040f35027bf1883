"""Properties of SPEC §6 for the jitted filter, plus jit/vmap/grad/retrace behaviour."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import IMAGE, clean_sequence, random_dets

import mhekf_jax as mk
from mhekf_jax.core.filter import _track_arrays, state_covariances

ASSOC = ["pda", "paper"]


def default_params(**changes):
    return mk.Params.spec_default(IMAGE).replace(**changes)


# -- §6.1 -----------------------------------------------------------------------------------
@pytest.mark.parametrize("assoc", ASSOC)
@pytest.mark.parametrize("seed", [0, 1])
def test_weights_sum_to_one_on_tracking_frames(assoc, seed):
    dets, _ = random_dets(seed)
    out = mk.track(dets, default_params(prune_threshold=1e-6), capacity=16, assoc=assoc)
    tr = np.asarray(out.tracking)
    assert tr.any()
    np.testing.assert_allclose(np.asarray(out.weights).sum(1)[tr], 1.0, atol=1e-5)
    assert np.all(np.asarray(out.weights)[~tr] == 0)


@pytest.mark.parametrize("assoc", ASSOC)
@pytest.mark.parametrize("max_h", [1, 3, 16, np.inf])
def test_active_count_within_max_hypotheses_and_capacity(assoc, max_h):
    dets, _ = random_dets(3, num_det=8)
    out = mk.track(
        dets, default_params(max_hypotheses=max_h, prune_threshold=0.0), capacity=8, assoc=assoc
    )
    n = np.asarray(out.n_active)
    assert n.max() <= min(max_h, 8)
    assert n[np.asarray(out.tracking)].min() >= 1
    # the count is the number of non-zero weights
    np.testing.assert_array_equal(n, (np.asarray(out.weights) > 0).sum(1))


@pytest.mark.parametrize("assoc", ASSOC)
def test_no_nan_in_outputs_of_tracking_frames(assoc):
    dets, _ = random_dets(4, num_det=6)
    out = mk.track(dets, capacity=32, assoc=assoc)
    tr = np.asarray(out.tracking)
    for name in ("map_box", "map_cov", "mixture_box", "mixture_cov", "weights", "log_evidence"):
        a = np.asarray(getattr(out, name))[tr]
        assert np.isfinite(a).all(), name


def test_weights_sorted_best_first():
    dets, _ = random_dets(5)
    w = np.asarray(mk.track(dets, default_params(prune_threshold=0.0), capacity=16).weights)
    assert np.all(np.diff(w, axis=1) <= 1e-7)


# -- §6.2 -----------------------------------------------------------------------------------
def filterpy_track(boxes, p):
    from filterpy.kalman import KalmanFilter

    dt = float(p.dt)
    kf = KalmanFilter(dim_x=8, dim_z=4)
    kf.F = np.block([[np.eye(4), dt * np.eye(4)], [np.zeros((4, 4)), np.eye(4)]])
    kf.H = np.hstack([np.eye(4), np.zeros((4, 4))])
    var = np.array([float(p.accel_std_pos)] * 2 + [float(p.accel_std_size)] * 2) ** 2
    kf.Q = np.block(
        [
            [np.diag(var * dt**4 / 4), np.diag(var * dt**3 / 2)],
            [np.diag(var * dt**3 / 2), np.diag(var * dt**2)],
        ]
    )
    kf.R = np.diag(np.array([float(p.meas_std_pos)] * 2 + [float(p.meas_std_size)] * 2) ** 2)
    kf.x = np.concatenate([boxes[0], np.zeros(4)])[:, None]
    kf.P = np.diag(np.concatenate([np.diag(kf.R), np.full(4, float(p.init_vel_std) ** 2)]))
    means, covs = [kf.x[:4, 0].copy()], [kf.P[:4, :4].copy()]
    for y in boxes[1:]:
        kf.predict()
        kf.update(y)
        means.append(kf.x[:4, 0].copy())
        covs.append(kf.P[:4, :4].copy())
    return np.array(means), np.array(covs)


@pytest.mark.parametrize("capacity", [1, 4])
def test_single_hypothesis_equals_filterpy_kalman(x64, capacity):
    dets, boxes = clean_sequence()
    p = default_params(max_hypotheses=1.0)
    out = mk.track(dets, p, capacity=capacity, assoc="pda")
    means, covs = filterpy_track(boxes, p)
    assert np.all(np.asarray(out.det_index)[:, 0] == 0)  # the update always wins
    np.testing.assert_allclose(np.asarray(out.map_box), means, rtol=1e-9, atol=1e-8)
    np.testing.assert_allclose(np.asarray(out.map_cov), covs, rtol=1e-9, atol=1e-8)


# -- §6.3 -----------------------------------------------------------------------------------
def assert_tracks_equal(a, b, atol=1e-5):
    for name in a._fields:
        if getattr(a, name) is None and getattr(b, name) is None:
            continue
        x, y = np.asarray(getattr(a, name)), np.asarray(getattr(b, name))
        np.testing.assert_allclose(x, y, atol=atol, rtol=1e-5, equal_nan=True, err_msg=name)


@pytest.mark.parametrize("assoc", ASSOC)
def test_padding_slots_change_nothing(assoc):
    dets, _ = random_dets(6, num_det=5)
    rng = np.random.default_rng(2)
    junk = rng.normal(0, 1e3, (dets.num_frames, 7, 4))
    junk[0, 0] = np.nan  # padding content is never looked at
    padded = mk.Detections.from_arrays(
        np.concatenate([dets.boxes, junk], 1),
        np.concatenate([dets.scores, rng.uniform(-5, 5, (dets.num_frames, 7))], 1),
        np.concatenate([dets.valid, np.zeros((dets.num_frames, 7), bool)], 1),
        image_size=IMAGE,
    )
    a = mk.track(dets, capacity=16, assoc=assoc, regimes=(1.0,))
    b = mk.track(padded, capacity=16, assoc=assoc, regimes=(1.0,))
    assert_tracks_equal(a, b)
    # with the default regimes, hypotheses whose regime histories commute tie exactly in
    # arithmetic (their order at the prune boundary is rounding's); the MAP box is unchanged
    a = mk.track(dets, capacity=16, assoc=assoc)
    b = mk.track(padded, capacity=16, assoc=assoc)
    np.testing.assert_allclose(np.asarray(a.map_box), np.asarray(b.map_box), rtol=1e-5, atol=1e-3)


@pytest.mark.parametrize("assoc", ASSOC)
def test_below_threshold_detections_change_nothing(assoc):
    dets, _ = random_dets(7, num_det=5)
    rng = np.random.default_rng(0)
    extra = rng.uniform(0, 400, (dets.num_frames, 3, 4))
    boxes = np.concatenate([dets.boxes, extra], 1)
    scores = np.concatenate([dets.scores, rng.uniform(0, 0.29, (dets.num_frames, 3))], 1)
    valid = np.concatenate([dets.valid, np.ones((dets.num_frames, 3), bool)], 1)
    more = mk.Detections.from_arrays(boxes, scores, valid, image_size=IMAGE)
    p = default_params(score_threshold=0.3)
    a = mk.track(dets, p, capacity=16, assoc=assoc)
    b = mk.track(more, p, capacity=16, assoc=assoc)
    assert_tracks_equal(a, b)


# -- §6.4 -----------------------------------------------------------------------------------
@pytest.mark.parametrize("assoc", ASSOC)
def test_permuting_detections_changes_nothing_but_tie_order(assoc):
    dets, _ = random_dets(8, num_det=6)
    rng = np.random.default_rng(1)
    perm = np.stack([rng.permutation(6) for _ in range(dets.num_frames)])
    t = np.arange(dets.num_frames)[:, None]
    shuffled = mk.Detections.from_arrays(
        dets.boxes[t, perm], dets.scores[t, perm], dets.valid[t, perm], image_size=IMAGE
    )
    p = default_params(prune_threshold=1e-6)
    a = mk.track(dets, p, capacity=16, assoc=assoc)
    b = mk.track(shuffled, p, capacity=16, assoc=assoc)
    for name in ("map_box", "mixture_box", "weights", "n_active", "log_evidence"):
        np.testing.assert_allclose(
            np.asarray(getattr(a, name)),
            np.asarray(getattr(b, name)),
            rtol=1e-4,
            atol=1e-3,
            equal_nan=True,
            err_msg=name,
        )
    # det_index maps through the permutation
    da, db = np.asarray(a.det_index), np.asarray(b.det_index)
    mapped = np.where(db >= 0, perm[t, np.maximum(db, 0)], -1)
    agree = (da == mapped) | (np.diff(np.asarray(a.weights), axis=1, prepend=2) > -1e-6)
    assert agree.mean() > 0.99


# -- §6.5 -----------------------------------------------------------------------------------
@pytest.mark.parametrize("assoc", ASSOC)
def test_frame_without_detection_is_predict_only(x64, assoc):
    dets, _ = random_dets(9, num_frames=12, num_det=3)
    valid = dets.valid.copy()
    valid[6] = False
    dets = mk.Detections.from_arrays(dets.boxes, dets.scores, valid, image_size=IMAGE)
    p = default_params(prune_threshold=1e-6)
    cfg = mk.make_config(8, assoc)
    state = mk.init(p, cfg)
    frames = mk.Frame(jnp.asarray(dets.boxes), jnp.asarray(dets.scores), jnp.asarray(dets.valid))
    step = jax.jit(mk.step, static_argnames="config")  # one program, not one per operation
    for t in range(6):
        state, _ = step(state, jax.tree.map(lambda a, t=t: a[t], frames), p, config=cfg)
    new, info = step(state, jax.tree.map(lambda a: a[6], frames), p, config=cfg)
    alive = np.isfinite(np.asarray(state.log_weight))
    n = int(alive.sum())
    np.testing.assert_array_equal(np.asarray(info.parent)[:n], np.arange(n))
    assert np.all(np.asarray(info.det_index) == -1)
    f = np.block([[np.eye(4), np.eye(4)], [np.zeros((4, 4)), np.eye(4)]])
    np.testing.assert_allclose(np.asarray(new.mean)[:n], np.asarray(state.mean)[:n] @ f.T)
    cov0 = np.asarray(state_covariances(state, cfg))[:n]
    cov1 = np.asarray(state_covariances(new, cfg))[:n]
    grow = np.linalg.eigvalsh(cov1 - f @ cov0 @ f.T)
    assert grow.min() > -1e-9  # Σ' − F Σ Fᵀ = Q is PSD
    assert np.all(np.trace(cov1, axis1=1, axis2=2) > np.trace(cov0, axis1=1, axis2=2))
    np.testing.assert_allclose(
        np.asarray(new.log_weight)[:n], np.asarray(state.log_weight)[:n], atol=1e-12
    )


# -- §6.6 -----------------------------------------------------------------------------------
@pytest.mark.parametrize("assoc", ASSOC)
def test_jit_and_no_jit_agree(assoc):
    dets, _ = random_dets(10, num_frames=6, num_det=3)
    # 4 context objects: their path runs too, at a quarter of the default's un-jitted cost
    a = mk.track(dets, capacity=4, assoc=assoc, context=4)
    with jax.disable_jit():
        b = mk.track(dets, capacity=4, assoc=assoc, context=4)
    assert_tracks_equal(a, b, atol=1e-3)


def test_vmap_over_params_equals_loop():
    dets, _ = random_dets(11, num_frames=20, num_det=4)
    base = default_params()
    batched, settings = mk.grid_params(
        base, {"meas_std_pos": [3.0, 8.0, 20.0], "max_hypotheses": [1.0, 4.0]}
    )
    got = jax.vmap(lambda p: mk.track(dets, p, capacity=8))(batched)
    for i, s in enumerate(settings):
        want = mk.track(dets, base.replace(**s), capacity=8)
        one = jax.tree.map(lambda a, i=i: a[i], got)
        assert_tracks_equal(one, want, atol=1e-4)


def test_the_default_keeps_16_hypotheses_at_a_larger_capacity():
    # `Params.default`'s max_hypotheses = 16 (benchmarks/calibrate_loso.py --grid hypotheses):
    # at capacity 64 (track's default) the top-k keeps 16, and the track is the one of a
    # filter of capacity 16; a Params that asks for more (inf) fills the capacity
    dets, _ = random_dets(14, num_frames=12, num_det=6)
    wide = mk.track(dets, capacity=64, context=4)
    narrow = mk.track(dets, capacity=16, context=4)
    assert int(np.max(wide.n_active)) == 16
    np.testing.assert_allclose(np.asarray(wide.map_box), np.asarray(narrow.map_box), atol=1e-3)
    np.testing.assert_allclose(
        np.asarray(wide.log_evidence), np.asarray(narrow.log_evidence), rtol=1e-4, atol=1e-3
    )
    every = mk.Params.default(dets.image_size, fps=dets.fps).replace(max_hypotheses=np.inf)
    assert int(np.max(mk.track(dets, every, capacity=64, context=4).n_active)) > 16


def test_vmap_map_box_as_documented():
    dets, _ = random_dets(12, num_frames=15)
    batched = default_params().stack(5).replace(meas_std_pos=jnp.linspace(2, 10, 5))
    boxes = jax.vmap(lambda p: mk.track(dets, p, capacity=64).map_box)(batched)
    assert boxes.shape == (5, 15, 4)


def test_second_call_with_new_data_does_not_retrace():
    a, _ = random_dets(13, num_frames=25, num_det=4)
    b, _ = random_dets(14, num_frames=25, num_det=4)
    jax.clear_caches()  # the programs of earlier modules stay (tests/conftest.py): none here
    mk.track(a, default_params(), capacity=8)
    before = _track_arrays._cache_size()
    mk.track(b, default_params(), capacity=8)
    mk.track(a, default_params(meas_std_pos=3.0, regime_switch=0.0), capacity=8)
    assert _track_arrays._cache_size() == before
    # the one value that picks a program: switching or not (`live_regimes`), once each
    mk.track(a, default_params(regime_switch=0.2), capacity=8)
    mk.track(b, default_params(regime_switch=0.5), capacity=8)
    assert _track_arrays._cache_size() == before + 1


def test_grad_of_log_evidence_wrt_noise_is_finite():
    dets, _ = random_dets(15, num_frames=30, num_det=4)
    base = default_params(prune_threshold=1e-3)
    names = ["accel_std_pos", "accel_std_size", "meas_std_pos", "meas_std_size"]

    def loss(log_noise):
        p = base.replace(**{k: jnp.exp(v) for k, v in log_noise.items()})
        return mk.track(dets, p, capacity=8).log_evidence.sum()

    x = {k: jnp.log(getattr(base, k)) for k in names}
    g = jax.grad(loss)(x)
    vals = np.array([float(g[k]) for k in names])
    assert np.isfinite(vals).all()
    assert np.abs(vals).sum() > 0


# -- §6.7 -----------------------------------------------------------------------------------
@pytest.mark.parametrize("assoc", ASSOC)
def test_empty_sequence_runs(assoc):
    dets = mk.Detections.from_frames([], image_size=IMAGE)
    out = mk.track(dets, capacity=4, assoc=assoc)
    assert out.map_box.shape == (0, 4) and out.weights.shape == (0, 4)


@pytest.mark.parametrize("assoc", ASSOC)
@pytest.mark.parametrize("init", [False, True])
def test_single_frame_runs(assoc, init):
    dets = mk.Detections.from_frames([([[10, 10, 5, 5]], [0.8])], image_size=IMAGE)
    box = np.array([12.0, 11, 5, 5]) if init else None
    out = mk.track(dets, capacity=4, assoc=assoc, init_box=box)
    assert bool(out.tracking[0])
    want = box if init else np.array([10.0, 10, 5, 5])
    np.testing.assert_allclose(np.asarray(out.map_box[0]), want)


@pytest.mark.parametrize("assoc", ASSOC)
def test_all_empty_frames_give_no_track(assoc):
    dets = mk.Detections.from_frames([([], [])] * 5, image_size=IMAGE)
    out = mk.track(dets, capacity=4, assoc=assoc)
    assert not np.asarray(out.tracking).any()
    assert np.isnan(np.asarray(out.map_box)).all()
    assert np.all(np.asarray(out.parent) == -1) and np.all(np.asarray(out.n_active) == 0)
    np.testing.assert_array_equal(np.asarray(out.log_evidence), 0.0)


@pytest.mark.parametrize("assoc", ASSOC)
def test_all_empty_frames_with_init_box_predict(assoc):
    dets = mk.Detections.from_frames([([], [])] * 5, image_size=IMAGE)
    out = mk.track(dets, capacity=4, assoc=assoc, init_box=[100, 100, 20, 20])
    assert np.asarray(out.tracking).all()
    np.testing.assert_allclose(np.asarray(out.map_box), [[100, 100, 20, 20]] * 5, atol=1e-4)
    assert np.all(np.diff(np.asarray(out.map_cov)[:, 0, 0]) > 0)


@pytest.mark.parametrize("assoc", ASSOC)
def test_border_boxes_extreme_scores_and_huge_coordinates_run(assoc):
    frames = [
        ([[0, 0, 10, 10], [640, 480, 30, 30]], [0.0, 1.0]),
        ([[1e4, 1e4, 1e4, 1e4], [0, 480, 0, 0]], [1.0, 1.0]),
        ([[1e4, 9e3, 2e3, 1e3]], [1.0]),
        ([[-50, 500, 100, 100]], [0.3]),
    ]
    dets = mk.Detections.from_frames(frames, image_size=(10_000, 10_000))
    out = mk.track(dets, capacity=8, assoc=assoc)
    tr = np.asarray(out.tracking)
    assert tr.all()
    for name in ("map_box", "map_cov", "mixture_box", "weights", "log_evidence"):
        assert np.isfinite(np.asarray(getattr(out, name))).all(), name


def test_no_detection_slots_at_all_runs():
    dets = mk.Detections.from_arrays(np.zeros((4, 0, 4)), np.zeros((4, 0)), image_size=IMAGE)
    assert not np.asarray(mk.track(dets, capacity=4).tracking).any()
    out = mk.track(dets, capacity=4, init_box=[50, 50, 10, 10])
    assert np.asarray(out.tracking).all()


# -- the rest of SPEC §3 / §7 ---------------------------------------------------------------
def test_init_box_frame_outputs_initial_hypothesis_and_ignores_frame0():
    dets, gt = random_dets(16, num_frames=5)
    p = default_params()
    out = mk.track(dets, p, capacity=4, init_box=gt[0])
    np.testing.assert_allclose(np.asarray(out.map_box[0]), gt[0], rtol=1e-6)
    sp, ss = float(p.meas_std_pos), float(p.meas_std_size)
    np.testing.assert_allclose(
        np.asarray(out.map_cov[0]), np.diag([sp**2, sp**2, ss**2, ss**2]), rtol=1e-6
    )
    np.testing.assert_allclose(np.asarray(out.weights[0]), [1, 0, 0, 0])
    assert int(out.parent[0, 0]) == -1 and int(out.det_index[0, 0]) == -1
    assert float(out.log_evidence[0]) == 0.0


def test_birth_weights_are_normalised_scores():
    frames = [([[100, 100, 20, 20], [300, 200, 20, 20], [500, 400, 20, 20]], [0.9, 0.6, 0.3])]
    dets = mk.Detections.from_frames(frames, image_size=IMAGE)
    out = mk.track(dets, default_params(prune_threshold=0.0), capacity=4)
    np.testing.assert_allclose(np.asarray(out.weights[0]), [0.5, 1 / 3, 1 / 6, 0], rtol=1e-5)
    np.testing.assert_array_equal(np.asarray(out.det_index[0]), [0, 1, 2, -1])
    np.testing.assert_array_equal(np.asarray(out.parent[0]), [-1, -1, -1, -1])
    assert float(out.log_evidence[0]) == 0.0


def test_gate_removes_far_updates():
    frames = [([[100, 100, 20, 20]], [0.9]), ([[600, 400, 20, 20]], [0.9])]
    dets = mk.Detections.from_frames(frames, image_size=IMAGE)
    out = mk.track(dets, default_params(gate=16.0, prune_threshold=0.0), capacity=4)
    assert np.all(np.asarray(out.det_index[1]) == -1)
    assert int(out.n_active[1]) == 1
    np.testing.assert_allclose(np.asarray(out.map_box[1]), [100, 100, 20, 20], atol=1e-4)


def test_max_misses_resets_then_births_again():
    frames = [([[100, 100, 20, 20]], [0.9])] + [([], [])] * 3 + [([[400, 300, 20, 20]], [0.9])]
    dets = mk.Detections.from_frames(frames, image_size=IMAGE)
    out = mk.track(dets, default_params(max_misses=2.0), capacity=4)
    # frames 1, 2 predict (misses 1, 2 -> reset after frame 2's outputs), frame 3 no track,
    # frame 4 birth at the new detection.
    np.testing.assert_array_equal(np.asarray(out.tracking), [True, True, True, False, True])
    np.testing.assert_allclose(np.asarray(out.map_box[4]), [400, 300, 20, 20])
    assert int(out.parent[4, 0]) == -1


def test_paper_mode_keeps_identical_false_positive_children():
    frames = [([[100, 100, 20, 20]], [0.9]), ([[105, 100, 20, 20], [400, 300, 20, 20]], [0.5, 0.5])]
    dets = mk.Detections.from_frames(frames, image_size=IMAGE)
    out = mk.track(dets, default_params(prune_threshold=0.0), capacity=8, assoc="paper")
    # one parent, two used detections: 2 true + 2 false-positive children, no "none" child
    assert int(out.n_active[1]) == 4
    det = np.asarray(out.det_index[1])
    assert sorted(det.tolist())[:2] == [-1, -1]


def test_outputs_option_keeps_only_requested_fields_with_same_values():
    dets, gt = random_dets(17, num_frames=20)
    full = mk.track(dets, capacity=8, init_box=gt[0])
    some = mk.track(dets, capacity=8, init_box=gt[0], outputs=("map_box", "tracking"))
    assert some.weights is None and some.parent is None and some.map_cov is None
    np.testing.assert_array_equal(np.asarray(some.map_box), np.asarray(full.map_box))
    np.testing.assert_array_equal(np.asarray(some.tracking), np.asarray(full.tracking))
    with pytest.raises(ValueError, match="unknown Track output"):
        mk.track(dets, capacity=8, outputs=("map_boxes",))
