"""The NumPy reference's context objects and relative noise (docs/DESIGN.md, issue 14).

Two parts:

(a) The reference's own new pieces against numbers derived here by hand or by brute force:
    belief propagation against exhaustive enumeration of the joint associations (exact on
    trees), its fixed-point equations on loops, the size-relative variances, a per-coordinate
    textbook Kalman filter with size-dependent noise, a context object's existence by the
    JIPDA rule, birth order, and ``context=0`` / "no context object ever born" leaving the
    SPEC §3 filter unchanged bit for bit.
(b) The jitted filter against the reference in float64, skipped until the JAX side has the
    ``context`` keyword, the `Track` context fields and the relative-noise `Params` fields.
"""

from __future__ import annotations

import inspect
import itertools
import math

import numpy as np
import pytest
from conftest import IMAGE, clean_sequence, random_dets

import mhekf_jax as mk
from mhekf_jax import reference
from mhekf_jax.core.detections import Detections
from mhekf_jax.core.params import Params
from mhekf_jax.core.types import Track

REL_FIELDS = ("meas_rel_pos", "meas_rel_size", "accel_rel_pos", "accel_rel_size", "init_vel_rel")
CONTEXT_FIELDS = (
    "detect_prob",
    "context_survival",
    "context_birth",
    "context_birth_threshold",
    "context_death",
)
TARGET_FIELDS = (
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
)

JAX_HAS_REL = set(REL_FIELDS) <= set(Params._fields)
JAX_HAS_CONTEXT = (
    "context" in inspect.signature(mk.track).parameters
    and {"context_box", "context_exist"} <= set(Track._fields)
    and set(CONTEXT_FIELDS) <= set(Params._fields)
)
needs_jax_rel = pytest.mark.skipif(
    not JAX_HAS_REL, reason="mhekf_jax Params has no relative-noise fields yet"
)
needs_jax_context = pytest.mark.skipif(
    not JAX_HAS_CONTEXT, reason="mhekf_jax.track has no context objects yet"
)


def spec_values(**over) -> dict[str, float]:
    """The SPEC §5 parameters as a dict of floats (plus ``over``), for the reference."""
    base = Params.spec_default(IMAGE) if hasattr(Params, "spec_default") else Params.default(IMAGE)
    values = {k: float(v) for k, v in base._asdict().items()}
    values.update({k: float(v) for k, v in over.items()})
    return values


def jax_params(**over) -> Params:
    """The SPEC §5 `Params` with ``over`` replaced (the fields must exist)."""
    base = Params.spec_default(IMAGE) if hasattr(Params, "spec_default") else Params.default(IMAGE)
    return base.replace(**over)


def context_box(out):
    return getattr(out, "context_box", None)


def context_exist(out):
    return getattr(out, "context_exist", None)


# =============================================================================================
# (a) Belief propagation against brute force
# =============================================================================================


def brute_force(a: np.ndarray, b: np.ndarray):
    """Exact marginals of the joint association by enumerating every event.

    Each object j picks a detection c_j (weight e^{a_jc}) or "missed" (weight e^{b_j}); no
    detection is picked twice; an unpicked detection has weight 1 (clutter or new object, the
    ratio to κ). Returns (p [J, U], p∅ [J], q [U]) as probabilities.
    """
    J, U = a.shape
    p = np.zeros((J, U))
    p_miss = np.zeros(J)
    q = np.zeros(U)
    z = 0.0
    for choice in itertools.product(range(-1, U), repeat=J):
        taken = [c for c in choice if c >= 0]
        if len(taken) != len(set(taken)):
            continue  # one detection is at most one object
        w = 1.0
        for j, c in enumerate(choice):
            w *= math.exp(a[j, c]) if c >= 0 else math.exp(b[j])
        z += w
        for j, c in enumerate(choice):
            if c >= 0:
                p[j, c] += w
            else:
                p_miss[j] += w
        for i in range(U):
            if i not in taken:
                q[i] += w
    return p / z, p_miss / z, q / z


def run_bp(a, b, iters=10):
    lam, nu = reference._belief_propagation(np.asarray(a, float), np.asarray(b, float), iters)
    log_p, log_p_miss, log_q = reference._association_marginals(a, b, lam, nu)
    return lam, nu, np.exp(log_p), np.exp(log_p_miss), np.exp(log_q)


def random_weights(rng, J, U, edges=None):
    """a [J, U] in [−3, 3] (−∞ off ``edges``), b: 0 for the target row, log(1 − r P_D) else."""
    a = rng.uniform(-3, 3, (J, U))
    if edges is not None:
        a = np.where(edges, a, -np.inf)
    b = np.log1p(-rng.uniform(0.05, 0.95, J))
    b[0] = 0.0
    return a, b


def path_edges():
    # o0 – d0, o0 – d1, o1 – d1, o1 – d2: a path of four edges (a tree)
    return np.array([[1, 1, 0], [0, 1, 1]], bool)


def star_edges():
    # d0 shared by three objects, each also with a private detection: a tree of depth 4
    e = np.zeros((3, 4), bool)
    e[:, 0] = True
    for j in range(3):
        e[j, 1 + j] = True
    return e


TREES = [
    ("2 objects, 1 detection", 2, 1, None),
    ("4 objects, 1 detection", 4, 1, None),
    ("1 object, 4 detections", 1, 4, None),
    ("path", 2, 3, path_edges()),
    ("star", 3, 4, star_edges()),
]


@pytest.mark.parametrize("name,J,U,edges", TREES, ids=[t[0] for t in TREES])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_bp_is_exact_on_trees(name, J, U, edges, seed):
    # LBP is exact on a tree once the messages have crossed its diameter (≤ 4 edges here,
    # two per iteration), so the default 10 iterations give the enumeration's marginals.
    a, b = random_weights(np.random.default_rng(seed), J, U, edges)
    _, _, p, p_miss, q = run_bp(a, b)
    want_p, want_miss, want_q = brute_force(a, b)
    np.testing.assert_allclose(p, want_p, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(p_miss, want_miss, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(q, want_q, rtol=1e-12, atol=1e-14)


def test_bp_two_objects_one_detection_by_hand():
    # Events: none e^{b0+b1}, object 0 takes it e^{a0+b1}, object 1 takes it e^{b0+a1}.
    a = np.array([[0.7], [-0.4]])
    b = np.array([0.0, math.log(1 - 0.6 * 0.9)])
    lam, nu, p, p_miss, q = run_bp(a, b)
    z = math.exp(b[0] + b[1]) + math.exp(a[0, 0] + b[1]) + math.exp(b[0] + a[1, 0])
    assert p[0, 0] == pytest.approx(math.exp(a[0, 0] + b[1]) / z, rel=1e-14)
    assert p[1, 0] == pytest.approx(math.exp(b[0] + a[1, 0]) / z, rel=1e-14)
    assert q[0] == pytest.approx(math.exp(b[0] + b[1]) / z, rel=1e-14)
    assert p_miss[1] == pytest.approx(1 - p[1, 0], rel=1e-14)
    # The target's message: its clutter density becomes κ·(1 + e^{a1 − b1}).
    assert nu[1, 0] == pytest.approx(a[1, 0] - b[1], rel=1e-14)
    assert lam[0, 0] == pytest.approx(-math.log1p(math.exp(a[1, 0] - b[1])), rel=1e-14)


def test_bp_empty_rows_and_missing_edges_send_nothing():
    # An empty slot (a = −∞, b = 0) and a target without slots change nothing: the other
    # objects' marginals are those of the problem without them.
    rng = np.random.default_rng(5)
    a, b = random_weights(rng, 3, 3)
    a_full = np.vstack([np.full((1, 3), -np.inf), a, np.full((1, 3), -np.inf)])
    b_full = np.concatenate([[0.0], b, [0.0]])
    _, nu, p, p_miss, q = run_bp(a_full, b_full, iters=60)
    _, _, p0, p_miss0, q0 = run_bp(a, b, iters=60)
    assert np.all(nu[0] == -np.inf) and np.all(nu[-1] == -np.inf)
    np.testing.assert_array_equal(p[0], 0.0)
    assert p_miss[0] == 1.0 and p_miss[-1] == 1.0
    np.testing.assert_allclose(p[1:-1], p0, rtol=1e-13)
    np.testing.assert_allclose(p_miss[1:-1], p_miss0, rtol=1e-13)
    np.testing.assert_allclose(q, q0, rtol=1e-13)


@pytest.mark.parametrize("J,U", [(2, 2), (3, 3), (3, 2)])
@pytest.mark.parametrize("seed", [0, 1])
def test_bp_fixed_point_on_loops(J, U, seed):
    # On a loopy graph BP is not exact; what it must satisfy is its fixed point: after
    # convergence, one more iteration changes nothing, and the two beliefs of every edge
    # agree: the object's e^{a+λ}/(e^b + Σ e^{a+λ}) and the measurement's e^ν/(1 + Σ_j e^ν).
    a, b = random_weights(np.random.default_rng(10 + seed), J, U)
    lam, nu, p, p_miss, q = run_bp(a, b, iters=300)
    lam2, nu2 = reference._belief_propagation(a, b, 301)
    np.testing.assert_allclose(lam2, lam, atol=1e-13)
    np.testing.assert_allclose(nu2, nu, atol=1e-13)
    meas_side = np.exp(nu) / (1 + np.exp(nu).sum(axis=0, keepdims=True))
    np.testing.assert_allclose(p, meas_side, rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(q + meas_side.sum(axis=0), 1.0, rtol=1e-12)
    np.testing.assert_allclose(p.sum(axis=1) + p_miss, 1.0, rtol=1e-12)


def test_bp_weak_loop_equals_brute_force():
    # A 2 x 2 loop whose fourth edge has weight e^{−40} ≈ 4e−18: both the exact marginals and
    # BP's differ from those of the tree without that edge (where BP is exact) by a few times
    # e^{−40}·e^{6} (the other weights are at most e^3 against e^0), so 1e−12 is generous.
    rng = np.random.default_rng(3)
    a, b = random_weights(rng, 2, 2)
    a[1, 1] = -40.0
    _, _, p, p_miss, q = run_bp(a, b)
    want_p, want_miss, want_q = brute_force(a, b)
    np.testing.assert_allclose(p, want_p, atol=1e-12)
    np.testing.assert_allclose(p_miss, want_miss, atol=1e-12)
    np.testing.assert_allclose(q, want_q, atol=1e-12)


# =============================================================================================
# (a) Relative noise by hand
# =============================================================================================

HAND = dict(
    dt=0.5,
    meas_std_pos=2.0,
    meas_std_size=3.0,
    meas_rel_pos=0.1,
    meas_rel_size=0.2,
    accel_std_pos=1.0,
    accel_std_size=0.5,
    accel_rel_pos=0.05,
    accel_rel_size=0.02,
    init_vel_std=4.0,
    init_vel_rel=0.25,
)


def test_relative_noise_variances_by_hand():
    cv = reference._ConstantVelocity(reference._params_dict(spec_values(**HAND)))
    box = np.array([100.0, 200.0, 30.0, 50.0])  # s = (30, 50, 30, 50)
    # R: 2² + (0.1·30)², 2² + (0.1·50)², 3² + (0.2·30)², 3² + (0.2·50)²
    np.testing.assert_allclose(cv.meas_noise(box), np.diag([13.0, 29.0, 45.0, 109.0]), rtol=1e-15)
    # Q: σ_a² = 1 + (0.05·30)², 1 + (0.05·50)², 0.25 + (0.02·30)², 0.25 + (0.02·50)²
    var_a = np.array([3.25, 7.25, 0.61, 1.25])
    mu = np.concatenate([box, [1.0, -2.0, 0.5, 0.1]])
    Q = cv.process_noise(mu)
    np.testing.assert_allclose(np.diag(Q)[:4], var_a * 0.5**4 / 4, rtol=1e-14)
    np.testing.assert_allclose(np.diag(Q)[4:], var_a * 0.5**2, rtol=1e-14)
    np.testing.assert_allclose(np.diag(Q, 4), var_a * 0.5**3 / 2, rtol=1e-14)
    assert np.count_nonzero(Q) == 16
    # Birth: the measurement variances at the box, velocities 4² + (0.25·s)²
    mean, P0 = cv.birth(box)
    np.testing.assert_array_equal(mean, np.concatenate([box, np.zeros(4)]))
    np.testing.assert_allclose(
        P0, np.diag([13.0, 29.0, 45.0, 109.0, 72.25, 172.25, 72.25, 172.25]), rtol=1e-15
    )
    # Sizes below 1 px (and negative sizes of a state) count as 1 px.
    tiny = np.array([10.0, 10.0, 0.5, -3.0])
    np.testing.assert_allclose(np.diag(cv.meas_noise(tiny)), [4.01, 4.01, 9.04, 9.04], rtol=1e-15)


def test_zero_relative_noise_is_spec_noise_exactly():
    # With every ρ = 0 the matrices are those of SPEC §2, bit for bit, at any box.
    v = spec_values(dt=0.7, **{f: 0.0 for f in REL_FIELDS})
    cv = reference._ConstantVelocity(reference._params_dict(v))
    var_r = np.array([v["meas_std_pos"]] * 2 + [v["meas_std_size"]] * 2) ** 2
    var_a = np.array([v["accel_std_pos"]] * 2 + [v["accel_std_size"]] * 2) ** 2
    dt = 0.7
    for box in ([100.0, 50.0, 40.0, 80.0], [3.0, 4.0, 0.1, 1e4]):
        box = np.array(box)
        np.testing.assert_array_equal(cv.meas_noise(box), np.diag(var_r))
        Q = cv.process_noise(np.concatenate([box, np.ones(4)]))
        np.testing.assert_array_equal(np.diag(Q)[:4], var_a * dt**4 / 4)
        np.testing.assert_array_equal(np.diag(Q, 4), var_a * dt**3 / 2)
        np.testing.assert_array_equal(np.diag(Q)[4:], var_a * dt**2)
        _, P0 = cv.birth(box)
        np.testing.assert_array_equal(
            P0, np.diag(np.concatenate([var_r, np.full(4, v["init_vel_std"] ** 2)]))
        )


def textbook_per_coordinate(boxes: np.ndarray, v: dict, init_box=None):
    """Four independent (position, velocity) Kalman filters with size-dependent noise.

    Written from DESIGN.md without the reference: s = (w, h, w, h) ≥ 1; Q at the prior mean's
    box, R at the predicted box, birth at the detection box (or at ``init_box`` at frame 0,
    whose detection is then not used). Returns (boxes [T, 4], position variances [T, 4]).
    """
    dt = v["dt"]
    abs_r = np.array([v["meas_std_pos"]] * 2 + [v["meas_std_size"]] * 2)
    rel_r = np.array([v["meas_rel_pos"]] * 2 + [v["meas_rel_size"]] * 2)
    abs_a = np.array([v["accel_std_pos"]] * 2 + [v["accel_std_size"]] * 2)
    rel_a = np.array([v["accel_rel_pos"]] * 2 + [v["accel_rel_size"]] * 2)

    def size(pos):  # pos = (cx, cy, w, h)
        return np.maximum([pos[2], pos[3], pos[2], pos[3]], 1.0)

    first = np.asarray(init_box if init_box is not None else boxes[0], float)
    s0 = size(first)
    x = [np.array([first[j], 0.0]) for j in range(4)]
    P = [
        np.diag(
            [
                abs_r[j] ** 2 + (rel_r[j] * s0[j]) ** 2,
                v["init_vel_std"] ** 2 + (v["init_vel_rel"] * s0[j]) ** 2,
            ]
        )
        for j in range(4)
    ]
    F = np.array([[1.0, dt], [0.0, 1.0]])
    G = np.array([[dt**4 / 4, dt**3 / 2], [dt**3 / 2, dt**2]])
    Hm = np.array([[1.0, 0.0]])
    out_box, out_var = [first.copy()], [np.array([P[j][0, 0] for j in range(4)])]
    for t in range(1, len(boxes)):
        s_prior = size([x[j][0] for j in range(4)])
        xb = [F @ x[j] for j in range(4)]
        Pb = [F @ P[j] @ F.T + (abs_a[j] ** 2 + (rel_a[j] * s_prior[j]) ** 2) * G for j in range(4)]
        s_pred = size([xb[j][0] for j in range(4)])
        for j in range(4):
            r = abs_r[j] ** 2 + (rel_r[j] * s_pred[j]) ** 2
            S = Pb[j][0, 0] + r
            K = Pb[j][:, :1] / S
            x[j] = xb[j] + K[:, 0] * (boxes[t, j] - xb[j][0])
            IKH = np.eye(2) - K @ Hm
            P[j] = IKH @ Pb[j] @ IKH.T + r * (K @ K.T)
        out_box.append(np.array([x[j][0] for j in range(4)]))
        out_var.append(np.array([P[j][0, 0] for j in range(4)]))
    return np.array(out_box), np.array(out_var)


REL_CASES = [
    dict(
        meas_rel_pos=0.05,
        meas_rel_size=0.1,
        accel_rel_pos=0.2,
        accel_rel_size=0.1,
        init_vel_rel=0.5,
    ),
    dict(
        meas_rel_pos=0.0,
        meas_rel_size=0.3,
        accel_rel_pos=0.0,
        accel_rel_size=0.0,
        init_vel_rel=0.0,
        dt=1.0,
    ),
    dict(
        meas_rel_pos=0.1,
        meas_rel_size=0.1,
        accel_rel_pos=3.0,
        accel_rel_size=1.0,
        init_vel_rel=0.5,
        dt=1 / 30,
        meas_std_pos=1.0,
        meas_std_size=1.0,
        accel_std_pos=0.0,
        accel_std_size=0.0,
        init_vel_std=0.0,
    ),
]


@pytest.mark.parametrize("case", range(len(REL_CASES)))
@pytest.mark.parametrize("init", [False, True])
def test_relative_noise_matches_per_coordinate_kalman(case, init):
    # SPEC §6 property 2 with size-dependent noise: capacity 1, score 1, "pda".
    dets, boxes = clean_sequence(25, seed=case)
    v = spec_values(**REL_CASES[case])
    init_box = boxes[0] + np.array([3.0, -2.0, 4.0, -5.0]) if init else None
    want_box, want_var = textbook_per_coordinate(boxes, v, init_box)
    got = reference.track(dets, v, capacity=1, init_box=init_box, context=0)
    np.testing.assert_allclose(got.map_box, want_box, rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(np.diagonal(got.map_cov, axis1=1, axis2=2), want_var, rtol=1e-10)
    off = got.map_cov - np.einsum("tj,jk->tjk", want_var, np.eye(4))
    np.testing.assert_allclose(off, 0.0, atol=1e-9)


# =============================================================================================
# (a) Context objects in the reference
# =============================================================================================

A = np.array([200.0, 200.0, 40.0, 80.0])  # the target
B = np.array([450.0, 300.0, 40.0, 80.0])  # a look-alike far away


def frames_dets(frames, M=3):
    """Detections from a list of frames, each a list of (box, score)."""
    T = len(frames)
    boxes = np.zeros((T, M, 4))
    scores = np.zeros((T, M))
    valid = np.zeros((T, M), bool)
    for t, frame in enumerate(frames):
        for i, (box, score) in enumerate(frame):
            boxes[t, i], scores[t, i], valid[t, i] = box, score, True
    return Detections.from_arrays(boxes, scores, valid, image_size=IMAGE)


CTX = dict(
    detect_prob=0.9,
    context_survival=0.95,
    context_birth=0.5,
    context_birth_threshold=0.5,
    context_death=0.05,
)


def test_context_object_existence_by_hand():
    # Frame 0: the target at A (init_box). Frame 1: detections at A and B; the gate cuts
    # target–B and context–A, so B is no object's (q = 1) and a context object is born at B
    # with r = context_birth. Frame 2: A and B again, exactly at the predictions; the context
    # object's only edge is B: p = e^a / (e^a + e^b). Then frames without detections: p∅ = 1.
    v = spec_values(gate=25.0, **HAND, **CTX)
    sA, sB = 0.9, 0.8
    frames = [[(A, sA)], [(A, sA), (B, sB)], [(A, sA), (B, sB)]] + [[]] * 12
    dets = frames_dets(frames)
    out = reference.track(dets, v, capacity=4, init_box=A, context=2)
    box, exist = context_box(out), context_exist(out)
    assert box.shape == (15, 2, 4) and exist.shape == (15, 2)

    # frame 0 (init_box): no context objects
    assert np.all(np.isnan(box[0])) and np.all(exist[0] == 0)
    # frame 1: born at B in slot 0 (A belongs to the target: q_A ≪ 0.5)
    np.testing.assert_array_equal(box[1, 0], B)
    assert exist[1, 0] == 0.5 and exist[1, 1] == 0 and np.all(np.isnan(box[1, 1]))

    # frame 2 by hand, coordinate by coordinate (zero velocity: prediction = B)
    s = np.array([40.0, 80.0, 40.0, 80.0])
    dt = HAND["dt"]
    var_r = np.array([2.0, 2.0, 3.0, 3.0]) ** 2 + (np.array([0.1, 0.1, 0.2, 0.2]) * s) ** 2
    var_v = 4.0**2 + (0.25 * s) ** 2
    var_a = np.array([1.0, 1.0, 0.5, 0.5]) ** 2 + (np.array([0.05, 0.05, 0.02, 0.02]) * s) ** 2
    S = var_r + dt**2 * var_v + var_a * dt**4 / 4 + var_r  # Σ̄_pp + R
    log_n = -0.5 * np.sum(np.log(2 * np.pi * S))  # ν = 0
    r_bar = 0.95 * 0.5
    a = (
        math.log(r_bar)
        + math.log(0.9)
        + math.log(sB / (1 - sB))
        + log_n
        - math.log(v["clutter_density"])
    )
    b = math.log(1 - r_bar * 0.9)
    p_miss = math.exp(b) / (math.exp(a) + math.exp(b))
    r2 = (1 - p_miss) + p_miss * r_bar * 0.1 / (1 - r_bar * 0.9)
    np.testing.assert_allclose(box[2, 0], B, rtol=1e-12)  # updated with ν = 0
    assert exist[2, 0] == pytest.approx(r2, rel=1e-12)
    assert exist[2, 1] == 0  # q_A small, q_B = p∅ < 0.5: no birth

    # frames 3..: missed, r ← r̄(1 − P_D)/(1 − r̄ P_D), deleted once below 0.05
    r = r2
    for t in range(3, 15):
        r_bar = 0.95 * r
        r = r_bar * 0.1 / (1 - r_bar * 0.9)
        if r < 0.05:
            assert exist[t, 0] == 0 and np.all(np.isnan(box[t, 0])), t
            r = 0.0
            break
        assert exist[t, 0] == pytest.approx(r, rel=1e-12), t
        np.testing.assert_allclose(box[t, 0], B, rtol=1e-12)
    else:
        pytest.fail("the context object was never deleted")
    assert np.all(exist[t:] == 0)

    # The gate isolates the two: the target's outputs are those of context=0.
    plain = reference.track(dets, v, capacity=4, init_box=A, context=0)
    for name in TARGET_FIELDS:
        np.testing.assert_array_equal(getattr(out, name), getattr(plain, name), err_msg=name)


def test_context_patience_lets_an_old_object_wait_longer():
    # DESIGN "Objects that wait": B is detected for `seen` frames, then never again; the
    # reference's existence through the misses by hand, g = 1 / (1 + a·dt/τ) at the age a
    # before each frame, and the frame of its deletion; older objects wait longer.
    v = spec_values(gate=25.0, **HAND, **CTX)
    tau = 4.0 * HAND["dt"]

    def misses_survived(seen, patience):
        frames = [[(A, 0.9)]] + [[(A, 0.9), (B, 0.8)]] * seen + [[(A, 0.9)]] * 40
        out = reference.track(frames_dets(frames), {**v, "context_patience": patience},
                              capacity=4, init_box=A, context=1)  # fmt: skip
        exist, age = out.context_exist[:, 0], out.context_age[:, 0]
        last = seen  # B's last detection: frame `seen` (frame 0 is the init)
        r, a = exist[last], age[last]
        for t in range(last + 1, len(frames)):
            g = 1.0 / (1.0 + a * HAND["dt"] / patience)
            r_bar = (1 - (1 - 0.95) * g) * r
            odds = r_bar / (1 - r_bar) * (1 - 0.9) ** g
            r, a = odds / (1 + odds), a + 1
            if r < 0.05:
                assert exist[t] == 0 and age[t] == -1, t
                return t - last - 1
            assert exist[t] == pytest.approx(r, rel=1e-10), t
            assert age[t] == a, t
        pytest.fail("never deleted")

    plain = [misses_survived(seen, math.inf) for seen in (2, 10)]
    assert plain[0] == plain[1]  # without patience the age does not matter
    young, old = (misses_survived(seen, tau) for seen in (2, 10))
    assert plain[1] <= young < old


def test_context_lowers_the_target_weight_of_a_lookalike_detection():
    # Without a gate the target's child updated with the look-alike's detection B gets
    # + λ_B0 = −log(1 + e^{ν_1B}) < 0 once a context object sits at B (frame 2 on).
    v = spec_values(**CTX)
    B_near = A + np.array([35.0, 5.0, 0, 0])  # d² ≈ 6 from the target's prediction
    frames = [[(A, 0.9)]] + [[(A, 0.9), (B_near, 0.9)]] * 3
    dets = frames_dets(frames)
    with_ctx = reference.track(dets, v, capacity=8, init_box=A, context=1, assoc="pda")
    plain = reference.track(dets, v, capacity=8, init_box=A, assoc="pda", context=0)
    np.testing.assert_allclose(context_box(with_ctx)[1, 0], B_near)  # born at frame 1
    # frame 1 is identical (no context object yet) ...
    for name in TARGET_FIELDS:
        np.testing.assert_array_equal(getattr(with_ctx, name)[1], getattr(plain, name)[1])

    # ... at frame 2 the hypotheses updated with B (det slot 1) lose weight
    def weight_on(out, t, slot):
        return float(out.weights[t][out.det_index[t] == slot].sum())

    assert weight_on(with_ctx, 2, 1) < weight_on(plain, 2, 1)


def test_context_birth_order_and_free_slots():
    # The target (init far away, gate 1) claims no detection, so every used detection has
    # q = 1 exactly (log q = −0, a tie): births go in detection-slot order into slots 0, 1,
    # ...; an unused (below threshold) detection is no candidate; extra candidates wait for a
    # free slot.
    v = spec_values(gate=1.0, **CTX)
    far = np.array([620.0, 20.0, 10.0, 10.0])
    boxes = [A, B, np.array([500.0, 420.0, 30.0, 60.0]), np.array([80.0, 60.0, 50.0, 90.0])]
    frames = [[], [(boxes[0], 0.1), (boxes[1], 0.9), (boxes[2], 0.8), (boxes[3], 0.7)]]
    dets = frames_dets(frames, M=4)
    out = reference.track(dets, v, capacity=4, context=2, init_box=far)
    np.testing.assert_array_equal(context_box(out)[1], [boxes[1], boxes[2]])
    np.testing.assert_array_equal(context_exist(out)[1], [0.5, 0.5])
    out = reference.track(dets, v, capacity=4, context=5, init_box=far)
    np.testing.assert_array_equal(context_box(out)[1, :3], boxes[1:])
    assert np.all(np.isnan(context_box(out)[1, 3:]))
    np.testing.assert_array_equal(context_exist(out)[1], [0.5, 0.5, 0.5, 0, 0])


def test_no_context_births_while_the_target_is_born():
    # Without init_box the target is born on frame 0 from every detection; none of them
    # becomes a context object that frame (it would be a copy of the target), they do later.
    v = spec_values(**CTX)
    frames = [[(A, 0.9), (B, 0.8)]] * 3
    out = reference.track(frames_dets(frames), v, capacity=4, context=2)
    assert np.all(context_exist(out)[0] == 0)
    assert np.any(context_exist(out)[1] > 0)


def test_context_births_ranked_by_q():
    # The target at A claims nearby detections: the farther from its prediction, the larger
    # q_i = P(no object's). Candidates enter free slots in decreasing q.
    v = spec_values(
        context_birth_threshold=0.0, **{k: CTX[k] for k in CTX if k != "context_birth_threshold"}
    )
    near, mid, far = A + [2.0, 1.0, 0, 0], A + [25.0, 0.0, 0, 0], A + [300.0, 100.0, 0, 0]
    frames = [[(A, 0.9)], [(near, 0.9), (mid, 0.9), (far, 0.9)]]
    dets = frames_dets(frames)
    out = reference.track(dets, v, capacity=8, init_box=A, context=3)
    np.testing.assert_allclose(context_box(out)[1], [far, mid, near])


def test_context_births_rank_in_log_space():
    # q_i = 1 − ε with ε below float64's resolution at 1 rounds to 1.0 for every isolated
    # detection; they are not ties: the ranking uses log q_i (exact ties, such as −0 for a
    # detection with no edge at all, go to the lower slot). Threshold 0.5: log 0.5 ≈ −0.69.
    p = reference._params_dict(spec_values(**CTX))
    lin = reference._ConstantVelocity(p)
    boxes = [A + [10.0 * i, 0, 0, 0] for i in range(5)]
    used = [reference._Used(i, boxes[i], math.log(0.9), math.log(0.1)) for i in range(5)]
    log_q = np.array([-1e-40, -0.0, -1e-200, -0.0, -0.7])  # slot 4: q = 0.497 < 0.5
    assert np.all(np.exp(log_q[:4]) == 1.0)
    ctx = reference._context_births(reference._empty_context(5, 8), used, log_q, lin, p)
    np.testing.assert_array_equal(ctx.mean[:4, :4], [boxes[1], boxes[3], boxes[2], boxes[0]])
    np.testing.assert_array_equal(ctx.exist, [0.5, 0.5, 0.5, 0.5, 0.0])


def test_reset_keeps_context_objects():
    # max_misses = 2 empties the target's slots once A has vanished for two frames; the
    # context object at B, born at frame 1, carries on through the reset.
    v = spec_values(max_misses=2.0, gate=16.0, **CTX)
    frames = [[(A, 0.9), (B, 0.8)]] * 3 + [[(B, 0.8)]] * 2 + [[(A, 0.9), (B, 0.8)]] * 3
    out = reference.track(frames_dets(frames), v, capacity=4, init_box=A, context=2)
    assert out.parent[4][0] >= 0 and out.parent[5][0] == -1  # reset after frame 4, reborn
    assert context_exist(out)[1, 0] == 0.5 and np.all(context_exist(out)[2:, 0] > 0.9)
    np.testing.assert_allclose(context_box(out)[1:, 0], np.broadcast_to(B, (7, 4)), rtol=1e-12)


def test_context_age_restarts_for_a_new_object_in_a_reused_slot():
    # One context slot. B (born at frame 1, r = 0.5, then r ≈ 1 while detected) vanishes after
    # frame 3; missed, r_j = r̄ (1 − P_D) / (1 − r̄ P_D) with r̄ = 0.95 r gives r ≈ 0.655,
    # 0.141, then 0.015 < 0.05 at frame 6, where it is deleted. C, far from A and B, appears
    # at frame 6 (same frame: deleted, then C is born into the freed slot) or at frame 8.
    v = spec_values(gate=16.0, **CTX)
    C = np.array([100.0, 420.0, 40.0, 80.0])
    head = [[(A, 0.9)]] + [[(A, 0.9), (B, 0.8)]] * 3 + [[(A, 0.9)]] * 2
    same = head + [[(A, 0.9), (C, 0.8)]] * 2
    out = reference.track(frames_dets(same), v, capacity=4, init_box=A, context=1)
    np.testing.assert_array_equal(out.context_age[:, 0], [-1, 0, 1, 2, 3, 4, 0, 1])
    np.testing.assert_allclose(out.context_box[6, 0], C)
    # the detection slot taken: B's (1) while seen, none (-1) while missed, C's (1) at birth
    np.testing.assert_array_equal(out.context_det[:, 0], [-1, 1, 1, 1, -1, -1, 1, 1])
    later = head + [[(A, 0.9)]] * 2 + [[(A, 0.9), (C, 0.8)]]
    out = reference.track(frames_dets(later), v, capacity=4, init_box=A, context=1)
    np.testing.assert_array_equal(out.context_age[:, 0], [-1, 0, 1, 2, 3, 4, -1, -1, 0])
    assert out.context_exist[6, 0] == 0 and out.context_exist[8, 0] == 0.5


def test_context_without_births_is_the_plain_filter_bit_for_bit():
    # context_birth_threshold > 1: no context object is ever born, every λ_i0 is
    # −log(1 + 0) = −0, and the target's outputs are those of context=0 exactly.
    v = spec_values(prune_threshold=1e-5, gate=40.0, max_misses=4.0, context_birth_threshold=2.0)
    for seed, assoc, init in [(0, "pda", False), (1, "paper", True), (2, "pda", True)]:
        dets, gt = random_dets(seed, num_frames=15, num_det=5)
        kw = dict(capacity=8, assoc=assoc, init_box=gt[0] if init else None)
        plain = reference.track(dets, v, context=0, **kw)
        ctx = reference.track(dets, v, context=3, **kw)
        for name in TARGET_FIELDS:
            np.testing.assert_array_equal(getattr(ctx, name), getattr(plain, name), err_msg=name)
        assert np.all(np.isnan(context_box(ctx))) and np.all(context_exist(ctx) == 0)


def test_context_zero_outputs():
    dets, _ = random_dets(4, num_frames=6, num_det=3)
    out = reference.track(dets, spec_values(), capacity=4, context=0)
    assert type(out) is Track
    assert context_box(out) is None and context_exist(out) is None
    out = reference.track(dets, spec_values(), capacity=4, context=2)
    assert isinstance(out, Track)
    assert context_box(out).shape == (6, 2, 4) and context_exist(out).shape == (6, 2)
    empty = reference.track(dets.slice_frames(0, 0), spec_values(), capacity=4, context=2)
    assert context_box(empty).shape == (0, 2, 4) and context_exist(empty).shape == (0, 2)


def test_context_invariants_on_crossings():
    # Existence in (0, 1] for live slots, 0 for empty ones with NaN boxes; the target's
    # weights still sum to 1; nothing NaN on tracking frames.
    for seed in range(3):
        dets, _ = crossing_dets(seed)
        out = reference.track(dets, spec_values(**CTX), capacity=8, context=3)
        live = context_exist(out) > 0
        assert np.all(context_exist(out) <= 1 + 1e-12)
        assert np.all(np.isnan(context_box(out)[~live])) and np.all(
            np.isfinite(context_box(out)[live])
        )
        assert np.all(context_exist(out)[live] >= CTX["context_death"])
        np.testing.assert_allclose(out.weights[out.tracking].sum(axis=1), 1.0, rtol=1e-12)
        assert np.all(np.isfinite(out.map_box[out.tracking]))


@pytest.mark.parametrize(
    "bad",
    [dict(context=-1), dict(context=1.5), dict(context=True), dict(context=2, context_iters=0)],
)
def test_context_arguments_are_checked(bad):
    dets, _ = random_dets(0, num_frames=2, num_det=1)
    with pytest.raises(ValueError, match="context"):
        reference.track(dets, spec_values(), **bad)


# =============================================================================================
# (b) The jitted filter against the reference, float64
# =============================================================================================


def crossing_dets(seed: int, num_frames: int = 30, num_objects: int = 3, num_clutter: int = 2):
    """Look-alikes moving in straight lines that cross near the image centre, plus clutter.

    Each object is missed with probability 0.1; clutter has lower scores. Slots are shuffled.
    Returns (detections, true boxes [num_objects, T, 4]); object 0 is the target.
    """
    rng = np.random.default_rng(seed)
    W, H = IMAGE
    t = np.arange(num_frames)
    centre = np.array([W / 2, H / 2]) + rng.normal(0, 15, 2)
    gt = np.zeros((num_objects, num_frames, 4))
    for k in range(num_objects):
        angle = rng.uniform(0, 2 * np.pi)
        speed = rng.uniform(3, 8)
        t_cross = num_frames / 2 + rng.normal(0, 2)
        w = rng.uniform(30, 50)
        gt[k, :, 0] = centre[0] + np.cos(angle) * speed * (t - t_cross)
        gt[k, :, 1] = centre[1] + np.sin(angle) * speed * (t - t_cross)
        gt[k, :, 2] = w
        gt[k, :, 3] = w * rng.uniform(1.8, 2.4)
    M = num_objects + num_clutter
    boxes = np.zeros((num_frames, M, 4))
    scores = np.zeros((num_frames, M))
    valid = np.zeros((num_frames, M), bool)
    for f in range(num_frames):
        rows = []
        for k in range(num_objects):
            if rng.uniform() < 0.9:
                noise = np.concatenate([rng.normal(0, 2, 2), rng.normal(0, 1, 2)])
                rows.append((gt[k, f] + noise, rng.beta(8, 2)))
        for _ in range(rng.integers(0, num_clutter + 1)):
            box = [rng.uniform(0, W), rng.uniform(0, H), rng.uniform(20, 60), rng.uniform(40, 120)]
            rows.append((np.array(box), rng.uniform(0.0, 0.7)))
        order = rng.permutation(len(rows))
        for slot, r in enumerate(order):
            boxes[f, slot], scores[f, slot], valid[f, slot] = rows[r][0], rows[r][1], True
    return Detections.from_arrays(boxes, scores, valid, image_size=IMAGE), gt


def compare(dets, params, *, tol=1e-8, **kw):
    """mk.track against reference.track, every output (context ones when present)."""
    got = mk.track(dets, params, **kw)
    want = reference.track(dets, params, **kw)
    exact = ["tracking", "n_active", "parent", "det_index"]
    if kw.get("context", 0):
        exact += ["context_age", "context_det"]
    for name in exact:
        np.testing.assert_array_equal(
            np.asarray(getattr(got, name)), getattr(want, name), err_msg=name
        )
    names = ["map_box", "map_cov", "mixture_box", "mixture_cov", "weights", "log_evidence"]
    if kw.get("context", 0):
        names += ["context_box", "context_exist"]
    for name in names:
        np.testing.assert_allclose(
            np.asarray(getattr(got, name)),
            getattr(want, name),
            rtol=tol,
            atol=tol,
            equal_nan=True,
            err_msg=name,
        )
    return got, want


def rel_params(**over):
    rel = dict(
        meas_rel_pos=0.05,
        meas_rel_size=0.1,
        accel_rel_pos=0.3,
        accel_rel_size=0.1,
        init_vel_rel=0.4,
    )
    return jax_params(prune_threshold=1e-5, **{**rel, **over})


@needs_jax_rel
@pytest.mark.parametrize("assoc", ["pda", "paper"])
@pytest.mark.parametrize("separable", [True, False])
@pytest.mark.parametrize("init", [False, True])
def test_jax_relative_noise_matches_reference(x64, assoc, separable, init):
    dets, gt = random_dets(60 + init, num_frames=15, num_det=5)
    p = rel_params(dt=1 / 30 if init else 1.0, gate=40.0 if separable else np.inf)
    model = mk.models.constant_velocity(separable=separable)
    kw = dict(capacity=8, assoc=assoc, init_box=gt[0] if init else None, context=0)
    if not JAX_HAS_CONTEXT:
        kw.pop("context")
    got, _ = compare(dets, p, model=model, **kw)
    # The dense JAX layout against the reference's own NumPy noise (model=None): the
    # relative variances are then not the JAX model's functions evaluated twice.
    want = reference.track(dets, p, **kw)
    for name in ("map_box", "map_cov", "weights", "log_evidence"):
        np.testing.assert_allclose(
            np.asarray(getattr(got, name)),
            getattr(want, name),
            rtol=1e-8,
            atol=1e-8,
            equal_nan=True,
        )


@needs_jax_rel
@pytest.mark.parametrize("case", [0, 2])
def test_jax_relative_noise_matches_per_coordinate_kalman(x64, case):
    dets, boxes = clean_sequence(25, seed=case)
    p = jax_params(**REL_CASES[case])
    kw = dict(context=0) if JAX_HAS_CONTEXT else {}
    got = mk.track(dets, p, capacity=1, **kw)
    want_box, want_var = textbook_per_coordinate(
        boxes, {k: float(x) for k, x in p._asdict().items()}
    )
    np.testing.assert_allclose(np.asarray(got.map_box), want_box, rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(
        np.diagonal(np.asarray(got.map_cov), axis1=1, axis2=2), want_var, rtol=1e-10
    )


CONTEXT_CASES = [
    # (seed, K, capacity, assoc, init_box, extra params)
    (0, 1, 8, "pda", True, {}),
    (1, 3, 16, "pda", True, dict(gate=50.0)),
    (2, 3, 16, "paper", False, {}),
    (3, 2, 8, "pda", False, dict(max_misses=3.0, context_birth_threshold=0.3)),
    (4, 4, 8, "paper", True, dict(detect_prob=0.7, context_survival=0.9, context_death=0.1)),
    # objects that wait (τ in frames: dt = 1), the shapes of the cases above
    (1, 3, 16, "pda", True, dict(gate=50.0, context_patience=5.0)),
    (2, 3, 16, "paper", False, dict(context_patience=2.0, context_death=0.1)),
]


@needs_jax_context
@pytest.mark.parametrize(
    "case",
    CONTEXT_CASES,
    ids=[
        f"seed{c[0]}-K{c[1]}-{c[3]}" + ("-wait" if "context_patience" in c[5] else "")
        for c in CONTEXT_CASES
    ],
)
def test_jax_context_matches_reference_on_crossings(x64, case):
    seed, K, capacity, assoc, init, extra = case
    dets, gt = crossing_dets(seed)
    p = jax_params(prune_threshold=1e-4, max_hypotheses=8.0, **{**CTX, **extra})
    _, want = compare(
        dets, p, capacity=capacity, assoc=assoc, init_box=gt[0, 0] if init else None, context=K
    )
    assert np.any(want.context_exist > 0)  # the case exercises context objects


@needs_jax_context
@needs_jax_rel
@pytest.mark.parametrize("patience", [math.inf, 0.1])
def test_jax_context_with_relative_noise_and_seconds(x64, patience):
    dets, gt = crossing_dets(7, num_frames=25)
    p = rel_params(dt=1 / 30, accel_rel_pos=3.0, accel_rel_size=1.0, **CTX)
    _, want = compare(dets, p.replace(context_patience=patience), capacity=8,
                      init_box=gt[0, 0], context=3)  # fmt: skip
    if math.isfinite(patience):  # the case exercises the rule: it changes the existences
        plain = reference.track(dets, p, capacity=8, init_box=gt[0, 0], context=3)
        assert not np.allclose(want.context_exist, plain.context_exist, atol=1e-3)


@needs_jax_context
def test_jax_context_age_matches_reference_in_a_reused_slot(x64):
    v = jax_params(gate=16.0, **CTX)
    C = np.array([100.0, 420.0, 40.0, 80.0])
    frames = [[(A, 0.9)]] + [[(A, 0.9), (B, 0.8)]] * 3 + [[(A, 0.9)]] * 2
    frames += [[(A, 0.9), (C, 0.8)]] * 2
    got, _ = compare(frames_dets(frames), v, capacity=4, init_box=A, context=1)
    np.testing.assert_array_equal(np.asarray(got.context_age[:, 0]), [-1, 0, 1, 2, 3, 4, 0, 1])


@needs_jax_context
def test_jax_context_on_distractor_scenario(x64):
    dets, gt = mk.synthetic.make_scenario("distractors", 1, num_frames=30)
    p = jax_params(prune_threshold=1e-4, max_hypotheses=16.0, **CTX).replace(
        clutter_density=1.0 / (dets.image_size[0] * dets.image_size[1]) ** 2
    )
    compare(dets, p, capacity=16, init_box=gt[0], context=4)


@needs_jax_context
def test_jax_context_with_calibrated_defaults(x64):
    # Params.default as it stands (relative noise, seconds, its clutter model) with context.
    dets, gt = crossing_dets(9, num_frames=20)
    compare(dets, Params.default(IMAGE), capacity=8, init_box=gt[0, 0], context=3)


@needs_jax_context
def test_jax_context_zero_is_unchanged(x64):
    dets, gt = random_dets(11, num_frames=12, num_det=4)
    p = jax_params(prune_threshold=1e-5)
    got, want = compare(dets, p, capacity=8, context=0)
    assert got.context_box is None and got.context_exist is None
    assert want.context_box is None and want.context_exist is None


@needs_jax_context
def test_jax_context_with_appearance_and_n_scan(x64):
    # a_0i carries the appearance term A_ki; N-scan prunes after the λ_i0 are added.
    dets, gt = crossing_dets(12, num_frames=20)
    emb = np.random.default_rng(12).normal(size=(*dets.boxes.shape[:2], 6))
    dets = dets.with_embeddings(np.where(dets.valid[..., None], emb, 0.0))
    p = jax_params(prune_threshold=1e-4, appearance_weight=1.5, **CTX)
    compare(dets, p, capacity=8, init_box=gt[0, 0], context=2, n_scan=2)


@needs_jax_context
def test_jax_context_with_log_size_model(x64):
    # The reference's JAX-evaluated model path (_JaxModel): f, h, Q, R and birth of log_size.
    dets, gt = crossing_dets(13, num_frames=15)
    p = jax_params(prune_threshold=1e-4, **CTX)
    compare(dets, p, capacity=8, init_box=gt[0, 0], context=2, model=mk.models.log_size())


@needs_jax_context
def test_jax_context_with_detector_bias_model(x64):
    # The 12-state model of a persistent detector error through the reference's _JaxModel
    # (its fixed noise Q₀ added after the regimes' scaling, here R = 1).
    dets, gt = crossing_dets(14, num_frames=15)
    p = jax_params(prune_threshold=1e-4, **CTX)
    compare(
        dets, p, capacity=8, init_box=gt[0, 0], context=2,
        model=mk.models.detector_bias(frac=0.4, time=2.0),
    )  # fmt: skip


@needs_jax_context
def test_jax_context_with_detector_bias_model_and_regimes(x64):
    # the regimes scale the motion's Q only, in both filters
    dets, gt = crossing_dets(15, num_frames=15)
    p = jax_params(prune_threshold=1e-4, **CTX).replace(regime_switch=0.3)
    compare(
        dets, p, capacity=8, init_box=gt[0, 0], context=2, regimes=(0.5, 1.0, 2.0),
        model=mk.models.detector_bias(frac=0.4, time=2.0),
    )  # fmt: skip
