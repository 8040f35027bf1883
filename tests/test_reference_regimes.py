"""The NumPy reference's motion regimes, frame evidence, lost flag and floored boxes
(docs/DESIGN.md, "Motion regimes, the frame's evidence, lost and found (issue 22)").

The reference alone, against numbers derived here: outputs recorded from the reference before
issue 22 (R = 1 must not change them), R > 1 with no switching against R = 1 bit for bit, one
slot and one detection in two regimes worked out by hand with the per-coordinate Kalman
formulas, regime probabilities after predict-only frames from the transition matrix, the
Bethe evidence against brute-force enumeration of the associations on trees, the lost flag
on a sequence with a long gap, and the 1 px floor of the reported boxes.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from mhekf_jax import reference
from mhekf_jax.core.detections import Detections
from mhekf_jax.core.params import Params

IMAGE = (640, 480)

# A small sequence: a target moving right and down, a second person, a weak clutter detection,
# an empty frame and a low-score detection.
FRAMES = [
    ([[100, 100, 20, 40], [300, 200, 30, 60]], [0.9, 0.8]),
    ([[104, 101, 20, 40], [298, 203, 30, 60], [110, 104, 22, 41]], [0.85, 0.7, 0.4]),
    ([[109, 103, 21, 40]], [0.6]),
    ([], []),
    ([[118, 106, 21, 41], [296, 209, 30, 60]], [0.9, 0.2]),
    ([[121, 108, 20, 42], [294, 212, 31, 61], [140, 120, 20, 40]], [0.95, 0.75, 0.5]),
]
CASES = {
    "pda": dict(assoc="pda", context=0),
    "paper": dict(assoc="paper", context=0),
    "nscan": dict(assoc="pda", context=0, n_scan=2),
    "ctx": dict(assoc="pda", context=2),
}
# The reference before issue 22 (regimes, frame evidence, lost, floors), on FRAMES with
# `base_params()` and capacity 6: Z_t per frame, the last frame's boxes, n_active per frame.
GOLDEN = {
    "pda": dict(
        log_evidence=[
            0.0,
            11.408858568266448,
            10.116018752986271,
            0.0,
            11.428000462099346,
            13.174575876231579,
        ],
        map_box=[121.13881709776906, 107.65305630836625, 20.543790386541897, 41.444919165064],
        mixture_box=[121.2431978015478, 107.71981718156908, 20.548379493468932, 41.43707972381685],
        n_active=[2, 3, 2, 2, 2, 3],
    ),
    "paper": dict(
        log_evidence=[
            0.0,
            9.876013541748776,
            9.070634730622457,
            0.0,
            9.130024623764701,
            10.269330135010806,
        ],
        map_box=[121.13881709776906, 107.65305630836625, 20.543790386541897, 41.444919165064],
        mixture_box=[122.22081198650494, 108.33907413175464, 20.558347837261028, 41.35133425470913],
        n_active=[2, 3, 2, 2, 2, 4],
    ),
    "nscan": dict(
        log_evidence=[
            0.0,
            11.408858568266448,
            10.116018752986271,
            0.0,
            11.425861178111813,
            13.174633629656471,
        ],
        map_box=[121.13881709776906, 107.65305630836625, 20.543790386541897, 41.444919165064],
        mixture_box=[121.26042558729834, 107.72986167017422, 20.543790386541897, 41.43379017166746],
        n_active=[2, 3, 2, 1, 1, 2],
    ),
    "ctx": dict(
        log_evidence=[
            0.0,
            11.408858568266448,
            0.7102530182014407,
            0.0,
            3.2815563845139786,
            13.131202503627144,
        ],
        map_box=[121.13881709776906, 107.65305630836625, 20.543790386541897, 41.444919165064],
        mixture_box=[121.21796453660072, 107.70810292192442, 20.53087467723989, 41.452816615347565],
        n_active=[2, 3, 5, 5, 6, 6],
        context_exist=[0.5, 0.5],
    ),
}
FIELDS = (
    "map_box",
    "map_cov",
    "mixture_box",
    "mixture_cov",
    "tracking",
    "n_active",
    "weights",
    "parent",
    "det_index",
    "log_evidence",
    "frame_log_evidence",
    "lost",
    "context_box",
    "context_exist",
    "context_age",
    "context_det",
)


def base_params(**changes) -> dict[str, float]:
    """SPEC defaults with a gate and a small capacity, as a plain mapping (so it may carry
    regime_switch and max_coast before `Params` has them)."""
    values = Params.spec_default(IMAGE).to_dict()
    values.update(gate=25.0, max_hypotheses=6.0, prune_threshold=1e-3)
    values.update(changes)
    return values


def sequence() -> Detections:
    return Detections.from_frames(FRAMES, image_size=IMAGE)


def assert_same(out_a, out_b, fields=FIELDS):
    for name in fields:
        x, y = getattr(out_a, name, None), getattr(out_b, name, None)
        if x is None or y is None:
            assert x is None and y is None, name
            continue
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y), err_msg=name)


# --------------------------------------------------------------------------------------------
# R = 1 is the filter before issue 22; no switching gives R = 1 whatever R is
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("case", sorted(CASES))
def test_one_regime_is_todays_reference(case):
    out = reference.track(sequence(), base_params(), capacity=6, regimes=(1.0,), **CASES[case])
    gold = GOLDEN[case]
    np.testing.assert_allclose(out.log_evidence, gold["log_evidence"], rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(out.map_box[-1], gold["map_box"], rtol=1e-13)
    np.testing.assert_allclose(out.mixture_box[-1], gold["mixture_box"], rtol=1e-13)
    assert out.n_active.tolist() == gold["n_active"]
    if "context_exist" in gold:
        np.testing.assert_allclose(out.context_exist[-1], gold["context_exist"], rtol=1e-13)
    assert out.regime_prob is None
    assert out.frame_log_evidence.shape == (len(FRAMES),)
    assert out.frame_log_evidence.dtype == np.float64
    assert out.lost.dtype == bool and not out.lost.any()
    # A list of one 1.0 is the same filter.
    assert_same(
        out, reference.track(sequence(), base_params(), capacity=6, regimes=[1.0], **CASES[case])
    )


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize(
    "regimes", [(0.5, 1.0, 2.0), (1.0, 4.0), reference.DEFAULT_REGIMES], ids=str
)
@pytest.mark.parametrize("init_box", [None, (101.0, 99.0, 20.0, 40.0)], ids=["birth", "init"])
def test_no_switching_is_one_regime(case, regimes, init_box):
    kw = dict(capacity=6, init_box=init_box, **CASES[case])
    params = base_params(regime_switch=0.0)
    one = reference.track(sequence(), params, regimes=(1.0,), **kw)
    many = reference.track(sequence(), params, regimes=regimes, **kw)
    assert_same(one, many)
    if len(regimes) == 1:
        assert many.regime_prob is None
        return
    nominal = list(regimes).index(1.0)
    prob = np.asarray(many.regime_prob)
    assert prob.shape == (len(FRAMES), len(regimes)) and prob.dtype == np.float64
    expect = np.zeros_like(prob)
    expect[:, nominal] = many.weights.sum(axis=1)
    np.testing.assert_array_equal(prob[:, [r for r in range(len(regimes)) if r != nominal]], 0.0)
    np.testing.assert_allclose(prob, expect, rtol=1e-15, atol=0)


@pytest.mark.parametrize("case", sorted(CASES))
def test_switching_invariants(case):
    out = reference.track(
        sequence(),
        base_params(regime_switch=0.7),
        capacity=6,
        regimes=(0.4, 1.0, 3.0),
        **CASES[case],
    )
    tracking = out.tracking
    np.testing.assert_allclose(out.regime_prob.sum(axis=1)[tracking], 1.0, rtol=1e-12)
    np.testing.assert_array_equal(out.regime_prob[~tracking], 0.0)
    np.testing.assert_allclose(out.weights.sum(axis=1)[tracking], 1.0, rtol=1e-12)
    assert (out.parent >= -1).all() and (out.parent < 6).all()
    assert (out.n_active <= 6).all()
    assert np.isfinite(out.frame_log_evidence).all()
    # Some other regime lives.
    assert (out.regime_prob[1:, [0, 2]] > 0).any()


# --------------------------------------------------------------------------------------------
# One slot, one detection, two regimes, by hand
# --------------------------------------------------------------------------------------------


def hand_predicted_variances(p, m):
    """Per box coordinate c = cx, cy, w, h: the predicted position variance P̄_c of a birth
    (P0 = diag(r_c, σ_v²), zero velocity) after one constant-velocity predict with process
    noise m²·σ_a,c²·[[dt⁴/4, dt³/2], [dt³/2, dt²]], and the measurement variance r_c."""
    dt = p["dt"]
    r = [p["meas_std_pos"] ** 2] * 2 + [p["meas_std_size"] ** 2] * 2
    q = [p["accel_std_pos"] ** 2] * 2 + [p["accel_std_size"] ** 2] * 2
    v0 = p["init_vel_std"] ** 2
    # [[1, dt], [0, 1]] diag(r, v0) [[1, 0], [dt, 1]] + Q: the (0, 0) entry.
    pbar = [r[c] + dt * dt * v0 + m * m * q[c] * dt**4 / 4 for c in range(4)]
    return pbar, r


def hand_update(p, m, prior_box, y):
    """(log N(y; h(μ̄), S), updated box) for the birth of ``prior_box`` predicted in regime
    multiplier m: independent per coordinate, S_c = P̄_c + r_c, gain P̄_c / S_c."""
    pbar, r = hand_predicted_variances(p, m)
    log_n, box = 0.0, []
    for c in range(4):
        s = pbar[c] + r[c]
        nu = y[c] - prior_box[c]  # μ̄ = μ (zero velocity)
        log_n += -0.5 * nu * nu / s - 0.5 * math.log(2 * math.pi * s)
        box.append(prior_box[c] + pbar[c] / s * nu)
    return log_n, box


def test_two_regimes_by_hand():
    init = [100.0, 100.0, 20.0, 40.0]
    y = [112.0, 95.0, 23.0, 38.0]
    gamma = 0.8
    switch = 0.3  # p
    params = base_params(
        regime_switch=-math.log(1 - switch),
        prune_threshold=0.0,
        max_hypotheses=math.inf,
        gate=math.inf,
    )
    p = {k: float(v) for k, v in params.items()}
    dets = Detections.from_frames([([], []), ([y], [gamma])], image_size=IMAGE)
    regimes = (3.0, 1.0)  # the nominal regime is index 1
    out = reference.track(dets, params, capacity=8, init_box=init, regimes=regimes)

    kappa = p["clutter_density"]
    o = math.log(gamma) - math.log(1 - gamma)
    # Virtual parents v = 0 (regime 0, m = 3: a switch) and v = 1 (regime 1: stay).
    log_t = [math.log(switch), math.log(1 - switch)]
    children = []  # (log-weight, det_index, regime, box), flat order v·B + j
    for r, m in enumerate(regimes):
        log_n, box = hand_update(p, m, init, y)
        children.append((log_t[r] + o + log_n - math.log(kappa), 0, r, box))
        children.append((log_t[r], -1, r, init))
    log_z = np.logaddexp.reduce([c[0] for c in children])
    ranked = sorted(range(4), key=lambda i: -children[i][0])

    assert out.n_active.tolist() == [1, 4]
    w = [math.exp(children[i][0] - log_z) for i in ranked]
    np.testing.assert_allclose(out.weights[1, :4], w, rtol=1e-12)
    assert out.det_index[1, :4].tolist() == [children[i][1] for i in ranked]
    assert out.parent[1, :4].tolist() == [0, 0, 0, 0]
    np.testing.assert_allclose(out.log_evidence[1], log_z, rtol=1e-12)
    np.testing.assert_allclose(out.map_box[1], children[ranked[0]][3], rtol=1e-12)
    prob = [sum(math.exp(c[0] - log_z) for c in children if c[2] == r) for r in range(2)]
    np.testing.assert_allclose(out.regime_prob[1], prob, rtol=1e-12)
    np.testing.assert_array_equal(out.regime_prob[0], [0.0, 1.0])  # init_box: nominal
    # K = 0: E_t = log((1 − γ) κ) + Z_t; 0 on the init_box frame.
    e1 = math.log(1 - gamma) + math.log(kappa) + log_z
    np.testing.assert_allclose(out.frame_log_evidence, [0.0, e1], rtol=1e-12)


def test_regime_probabilities_follow_the_transitions():
    """Predict-only frames from the init_box: the regime posterior is the nominal row of
    T, then of T²  (T[r, r] = 1 − p, T[r, r′] = p / 2 for three regimes)."""
    switch = 0.2
    dt = 0.5
    rate = -math.log(1 - switch) / dt  # p = 1 − exp(−rate·dt)
    params = base_params(regime_switch=rate, dt=dt, prune_threshold=0.0, max_hypotheses=math.inf)
    dets = Detections.from_frames([([], [])] * 3, image_size=IMAGE)
    out = reference.track(
        dets, params, capacity=16, init_box=[200, 200, 30, 50], regimes=(0.5, 1.0, 2.0)
    )
    trans = np.full((3, 3), switch / 2) + np.eye(3) * (1 - switch - switch / 2)
    np.testing.assert_allclose(out.regime_prob[0], [0, 1, 0], rtol=0, atol=0)
    np.testing.assert_allclose(out.regime_prob[1], trans[1], rtol=1e-12)
    np.testing.assert_allclose(out.regime_prob[2], (trans @ trans)[1], rtol=1e-12)
    assert out.n_active.tolist() == [1, 3, 9]
    np.testing.assert_allclose(out.frame_log_evidence, 0.0, atol=1e-12)


# --------------------------------------------------------------------------------------------
# The frame's evidence
# --------------------------------------------------------------------------------------------


def used_log_kappa(dets: Detections, p: dict) -> np.ndarray:
    """Σ_i log((1 − γ_i) κ_i) over each frame's used detections, κ_i = κ + clutter_rel / (w h)²,
    γ_i = clip(s_i, 1e−6, 1 − 1e−6)."""
    out = []
    for t in range(dets.boxes.shape[0]):
        total = 0.0
        for i in range(dets.boxes.shape[1]):
            if dets.valid[t, i] and dets.scores[t, i] >= p["score_threshold"]:
                w, h = max(float(dets.boxes[t, i, 2]), 1.0), max(float(dets.boxes[t, i, 3]), 1.0)
                total += math.log(p["clutter_density"] + p["clutter_rel"] / (w * h) ** 2)
                gamma = min(max(float(dets.scores[t, i]), 1e-6), 1 - 1e-6)
                total += math.log1p(-gamma)
        out.append(total)
    return np.array(out)


@pytest.mark.parametrize("assoc", ["pda", "paper"])
@pytest.mark.parametrize("init_box", [None, (101.0, 99.0, 20.0, 40.0)], ids=["birth", "init"])
def test_frame_evidence_without_context(assoc, init_box):
    frames = [([], [])] + FRAMES  # a frame of no track first
    dets = Detections.from_frames(frames, image_size=IMAGE)
    params = base_params(clutter_rel=3e3, regime_switch=0.3)
    out = reference.track(
        dets, params, capacity=6, assoc=assoc, init_box=init_box, regimes=(1.0, 2.0), context=0
    )
    p = {k: float(v) for k, v in params.items()}
    sum_log_kappa = used_log_kappa(dets, p)
    active_before = np.concatenate([[False], out.tracking[:-1]])  # no resets here
    expect = sum_log_kappa + np.where(active_before, out.log_evidence, 0.0)
    if init_box is not None:
        expect[0] = 0.0
    np.testing.assert_allclose(out.frame_log_evidence, expect, rtol=1e-13, atol=1e-13)
    assert len(set(np.round(sum_log_kappa[sum_log_kappa != 0], 6))) > 1  # κ_i vary


def brute_log_partition(a: np.ndarray, b: np.ndarray) -> float:
    """log Σ over the valid joint associations (each object one detection or missed, each
    detection at most one object) of Π_j (e^{a_ji} or e^{b_j})."""
    num_objects, num_dets = a.shape
    terms = []
    for choice in itertools.product(range(-1, num_dets), repeat=num_objects):
        taken = [i for i in choice if i >= 0]
        if len(taken) != len(set(taken)):
            continue
        terms.append(sum(b[j] if i < 0 else a[j, i] for j, i in enumerate(choice)))
    return float(np.logaddexp.reduce(terms))


def is_forest(mask: np.ndarray) -> bool:
    """Whether the bipartite graph of ``mask`` [J, U] has no cycle (union-find)."""
    num_objects, num_dets = mask.shape
    root = list(range(num_objects + num_dets))

    def find(x):
        while root[x] != x:
            x = root[x]
        return x

    for j in range(num_objects):
        for i in range(num_dets):
            if mask[j, i]:
                rj, ri = find(j), find(num_objects + i)
                if rj == ri:
                    return False
                root[rj] = ri
    return True


def tree_cases():
    rng = np.random.default_rng(22)
    cases = []
    for num_objects in (1, 2, 3):
        for num_dets in (1, 2, 3):
            masks = [
                np.array(bits, bool).reshape(num_objects, num_dets)
                for bits in itertools.product([0, 1], repeat=num_objects * num_dets)
            ]
            masks = [m for m in masks if is_forest(m)]
            for k in rng.choice(len(masks), size=min(6, len(masks)), replace=False):
                cases.append(
                    (
                        masks[k],
                        rng.normal(0.5, 2.0, masks[k].shape),
                        np.log(rng.uniform(0.05, 1.0, num_objects)),
                    )
                )
    return cases


@pytest.mark.parametrize("mask, weights, b", tree_cases())
def test_bethe_is_exact_on_trees(mask, weights, b):
    a = np.where(mask, weights, -np.inf)
    b = b.copy()
    b[0] = 0.0  # the target's row, as in the filter (also covers b_j < 0 below)
    lam, nu = reference._belief_propagation(a, b, 12)  # ≥ the diameter of any graph here
    got = reference._bethe_log_evidence(a, b, lam, nu)
    np.testing.assert_allclose(got, brute_log_partition(a, b), rtol=1e-12, atol=1e-12)


def test_bethe_no_detections_and_one_pair():
    b = np.log(np.array([1.0, 0.7, 0.4]))
    a = np.zeros((3, 0))
    lam, nu = reference._belief_propagation(a, b, 3)
    assert reference._bethe_log_evidence(a, b, lam, nu) == pytest.approx(b.sum(), abs=1e-15)
    a = np.array([[1.3]])
    b = np.array([-0.2])
    lam, nu = reference._belief_propagation(a, b, 1)
    assert reference._bethe_log_evidence(a, b, lam, nu) == pytest.approx(
        math.log(math.exp(-0.2) + math.exp(1.3)), rel=1e-14
    )


def test_frame_evidence_one_object_one_detection_by_hand():
    """init_box, then one detection; K = 1 but no context object exists yet on frame 1
    (they are born after the association), so E_1 = log(e^{b_0} + e^{a_00}) + log((1 − γ) κ) with
    b_0 = 0 and a_00 = o + log N − log κ by hand."""
    init = [300.0, 200.0, 30.0, 60.0]
    y = [306.0, 197.0, 31.0, 58.0]
    gamma = 0.7
    params = base_params(gate=math.inf)
    p = {k: float(v) for k, v in params.items()}
    dets = Detections.from_frames([([], []), ([y], [gamma])], image_size=IMAGE)
    out = reference.track(dets, params, capacity=4, init_box=init, context=1, regimes=(1.0,))
    log_n, _ = hand_update(p, 1.0, init, y)
    kappa = p["clutter_density"]
    a00 = math.log(gamma) - math.log(1 - gamma) + log_n - math.log(kappa)
    expect = math.log(1.0 + math.exp(a00)) + math.log(kappa) + math.log(1 - gamma)
    np.testing.assert_allclose(out.frame_log_evidence, [0.0, expect], rtol=1e-12)
    np.testing.assert_allclose(out.log_evidence[1], math.log(1.0 + math.exp(a00)), rtol=1e-12)
    assert out.context_exist[1, 0] == 0.0  # the target took the detection: no birth


# --------------------------------------------------------------------------------------------
# Lost and found
# --------------------------------------------------------------------------------------------


def gap_sequence():
    """2 empty frames, 5 frames of a moving target, 10 empty frames, 5 frames again."""
    frames = [([], [])] * 2
    frames += [([[100 + 3 * t, 120 + t, 25, 50]], [0.9]) for t in range(5)]
    frames += [([], [])] * 10
    frames += [([[180 + 3 * t, 140 + t, 25, 50]], [0.9]) for t in range(5)]
    return Detections.from_frames(frames, image_size=IMAGE)


@pytest.mark.parametrize("dt", [1.0, 0.5])
def test_max_coast_loses_the_target(dt):
    dets = gap_sequence()
    # Coasting starts on frame 7; misses 1, 2, 3, 4 on frames 7..10; 4·dt > 3.5·dt on 10.
    params = base_params(dt=dt, max_coast=3.5 * dt)
    out = reference.track(dets, params, capacity=6, regimes=(1.0,))
    expect_lost = [False] * 10 + [True] * 7 + [False] * 5
    assert out.lost.tolist() == expect_lost
    assert out.tracking.tolist() == [False] * 2 + [True] * 9 + [False] * 6 + [True] * 5
    assert out.parent[17].tolist() == [-1] * 6  # born again
    assert out.log_evidence[17] == 0.0

    never = reference.track(dets, base_params(dt=dt), capacity=6, regimes=(1.0,))
    assert not never.lost.any() and never.tracking[2:].all()
    np.testing.assert_array_equal(never.map_box[:11], out.map_box[:11])


def test_max_misses_also_sets_lost():
    dets = gap_sequence()
    out = reference.track(dets, base_params(max_misses=2.0), capacity=6, regimes=(1.0, 2.0))
    # misses 1, 2 on frames 7, 8: reset after frame 8.
    assert out.lost.tolist() == [False] * 8 + [True] * 9 + [False] * 5
    assert out.tracking[8] and not out.tracking[9]


def test_lost_with_context_objects_keeps_them():
    dets = gap_sequence()
    out = reference.track(dets, base_params(max_coast=2.5), capacity=6, context=2, regimes=(1.0,))
    assert out.lost.tolist() == [False] * 9 + [True] * 8 + [False] * 5
    assert out.tracking[17:].all()


def test_never_tracked_is_not_lost():
    dets = Detections.from_frames([([], [])] * 4, image_size=IMAGE)
    out = reference.track(dets, base_params(max_coast=0.0), capacity=3, regimes=(1.0,))
    assert out.lost.tolist() == [False] * 4
    np.testing.assert_array_equal(out.frame_log_evidence, 0.0)


# --------------------------------------------------------------------------------------------
# Reported boxes floored at 1 px
# --------------------------------------------------------------------------------------------


def test_reported_boxes_are_floored():
    small = [50.0, 60.0, 0.5, 0.3]
    other = [50.0, 60.0, 3.0, 11.0]
    dets = Detections.from_frames([([small, other], [0.9, 0.1])], image_size=IMAGE)
    params = base_params(score_threshold=0.05, prune_threshold=0.0)
    out = reference.track(dets, params, capacity=4, regimes=(1.0,))
    np.testing.assert_allclose(out.map_box[0], [50.0, 60.0, 1.0, 1.0])
    # Birth weights are the normalised γ = 0.9, 0.1: the mixture of the unfloored boxes,
    # w = 0.45 + 0.3 = 0.75 → 1, h = 0.27 + 1.1 = 1.37 (the floored boxes would give 1.2, 2.0).
    np.testing.assert_allclose(out.mixture_box[0], [50.0, 60.0, 1.0, 1.37], rtol=1e-12)
    # Covariances from the unfloored boxes: birth variance r_w = meas_std_size² plus spread.
    r_size = float(params["meas_std_size"]) ** 2
    np.testing.assert_allclose(
        out.mixture_cov[0, 2, 2], r_size + 0.9 * 0.25**2 + 0.1 * 2.25**2, rtol=1e-12
    )
    np.testing.assert_allclose(out.map_cov[0, 2, 2], r_size, rtol=1e-12)


def test_context_boxes_are_floored_and_empty_stay_nan():
    dets = Detections.from_frames([([[40.0, 30.0, 0.2, 7.0]], [0.9])], image_size=IMAGE)
    out = reference.track(dets, base_params(), capacity=2, context=2, target=False, regimes=(1.0,))
    np.testing.assert_allclose(out.context_box[0, 0], [40.0, 30.0, 1.0, 7.0])
    assert np.isnan(out.context_box[0, 1]).all()
    assert np.isnan(out.map_box[0]).all() and not out.lost[0]


# --------------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "regimes",
    [
        (),
        (2.0,),
        (1.0, 1.0),
        (1.0, -2.0),
        (1.0, 0.0),
        (1.0, math.inf),
        (1.0, math.nan),
        (1.0, True),
        "1",
        None,
    ],
    ids=str,
)
def test_bad_regimes(regimes):
    with pytest.raises(ValueError, match="regime"):
        reference.track(sequence(), base_params(), capacity=2, regimes=regimes)


def test_negative_switch_rate():
    with pytest.raises(ValueError, match="regime_switch"):
        reference.track(sequence(), base_params(regime_switch=-1.0), capacity=2, regimes=(1.0, 2.0))
