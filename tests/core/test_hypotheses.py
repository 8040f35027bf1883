"""Hypothesis bookkeeping against HAND-COMPUTED numbers (SPEC §3 steps 3–5, birth; §7).

Every expected value below is a numeric literal, computed outside the library with plain
arithmetic (math.log / math.exp) from the SPEC formulas, so that dropping a term (e.g. the
−log(1 − γ) of the pda updated child) or the clip of γ fails the test.

Frame used in the `child_log_weights` cases: two parents ℓ = (log 0.7, log 0.3), three
detection slots with scores (0.9, 0.4, 0.8), the third unused, log N = [[−5, −9, −1],
[−7, −6, −2]], log κ = −20.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mhekf_jax
from mhekf_jax.core import hypotheses as hyp

NEG = -math.inf
LOG_W = [math.log(0.7), math.log(0.3)]
SCORES = [0.9, 0.4, 0.8]
USED = [True, True, False]
LOG_LIK = [[-5.0, -9.0, -1.0], [-7.0, -6.0, -2.0]]
D2 = [[2.0, 10.0, 0.5], [4.0, 3.0, 1.0]]
LOG_KAPPA = -20.0

# pda: updated = ℓ_k + log γ_i − log(1 − γ_i) + log N_ki − log κ; predict-only = ℓ_k
PDA = [
    16.840549633397487,
    10.237859947953103,
    NEG,
    -0.35667494393873245,
    13.993251773010282,
    12.3905620875659,
    NEG,
    -1.2039728043259361,
]
# paper: (true, false) per detection: ℓ_k + log γ_i + L_ki, ℓ_k + log(1 − γ_i); none = −∞
PAPER = [
    14.537964540403442,
    -2.6592600369327783,
    9.727034324187112,
    -0.8675005677047232,
    NEG,
    NEG,
    NEG,
    11.690666680016237,
    -3.506557897319982,
    11.879736463799908,
    -1.7147984280919268,
    NEG,
    NEG,
    NEG,
]


def _cw(assoc, *, gate=math.inf, used=USED, scores=SCORES, log_w=LOG_W, log_lik=LOG_LIK, d2=D2):
    return np.asarray(
        hyp.child_log_weights(
            jnp.asarray(log_w),
            jnp.asarray(log_lik),
            jnp.asarray(d2),
            jnp.asarray(used),
            jnp.asarray(scores),
            jnp.asarray(gate),
            jnp.asarray(LOG_KAPPA),
            assoc,
        )
    )


def test_children_per_parent():
    assert hyp.children_per_parent(3, "pda") == 4
    assert hyp.children_per_parent(3, "paper") == 7
    assert hyp.children_per_parent(0, "pda") == 1
    assert hyp.children_per_parent(0, "paper") == 1


def test_pda_child_log_weights(x64):
    np.testing.assert_allclose(_cw("pda"), PDA, rtol=1e-13)


def test_paper_child_log_weights(x64):
    np.testing.assert_allclose(_cw("paper"), PAPER, rtol=1e-13)


def test_paper_without_used_detection_has_only_the_none_child(x64):
    got = _cw("paper", used=[False, False, False])
    want = [NEG] * 6 + [-0.35667494393873245] + [NEG] * 6 + [-1.2039728043259361]
    np.testing.assert_allclose(got, want, rtol=1e-13)
    # pda without used detection: only the predict-only child ℓ_k
    got = _cw("pda", used=[False, False, False])
    np.testing.assert_allclose(
        got, [NEG, NEG, NEG, -0.35667494393873245, NEG, NEG, NEG, -1.2039728043259361], rtol=1e-13
    )


def test_gating_sets_updated_children_beyond_the_gate_to_minus_inf(x64):
    # gate 3.5: d² = 10 (k0, i1) and 4 (k1, i0) are beyond; 3 (k1, i1) and 2 (k0, i0) pass
    got = _cw("pda", gate=3.5)
    want = [
        16.840549633397487,
        NEG,
        NEG,
        -0.35667494393873245,
        NEG,
        12.3905620875659,
        NEG,
        -1.2039728043259361,
    ]
    np.testing.assert_allclose(got, want, rtol=1e-13)
    # paper: the gate removes the true child only; the false-positive child stays
    got = _cw("paper", gate=3.5)
    want = list(PAPER)
    want[2] = NEG  # (k0, i1) true
    want[7] = NEG  # (k1, i0) true
    np.testing.assert_allclose(got, want, rtol=1e-13)
    # d² exactly on the gate passes (only d² > gate is gated)
    got = _cw("pda", gate=2.0)
    assert got[0] == pytest.approx(16.840549633397487, rel=1e-13)


def test_scores_are_clipped_to_open_interval(x64):
    # one parent (ℓ = 0), one detection, log N = −5: γ = 1 → 1 − 1e−6, γ = 0 → 1e−6
    def one_child(score, assoc):
        args = ([0.0], [[-5.0]], [[1.0]], [True], [score], math.inf, LOG_KAPPA)
        return np.asarray(hyp.child_log_weights(*map(jnp.asarray, args), assoc))

    got = one_child(1.0, "pda")
    # (1 − 1e−6 is not exact in binary: a relative tolerance of 1e−9 absorbs its rounding)
    np.testing.assert_allclose(got, [28.81550955796377, 0.0], rtol=1e-9)
    got = one_child(0.0, "pda")
    np.testing.assert_allclose(got, [1.1844904420362283, 0.0], rtol=1e-9)
    got = one_child(1.0, "paper")
    np.testing.assert_allclose(got, [14.9999989999995, -13.815510557964274, NEG], rtol=1e-9)
    lg, l1mg = hyp.score_terms(jnp.asarray([0.0, 1.0]))
    np.testing.assert_allclose(
        np.asarray(lg), [-13.815510557964274, -1.000000500029089e-06], rtol=1e-9
    )
    np.testing.assert_allclose(
        np.asarray(l1mg), [-1.000000500029089e-06, -13.815510557964274], rtol=1e-9
    )


def test_empty_parents_have_no_children(x64):
    got = _cw("pda", log_w=[math.log(0.7), NEG])
    np.testing.assert_allclose(got[:4], PDA[:4], rtol=1e-13)
    assert np.all(got[4:] == NEG)


def test_birth_log_weights(x64):
    used = jnp.asarray([True, False, True])
    scores = jnp.asarray([0.5, 0.9, 1.0])
    got = np.asarray(hyp.birth_log_weights(used, scores, jnp.asarray(False)))
    np.testing.assert_allclose(got, [-0.6931471805599453, NEG, -1.000000500029089e-06], rtol=1e-12)
    got = np.asarray(hyp.birth_log_weights(used, scores, jnp.asarray(True)))
    assert np.all(got == NEG)


def test_safe_logsumexp(x64):
    assert float(hyp.safe_logsumexp(jnp.asarray([NEG, NEG]))) == NEG
    # its derivative: the softmax, and 0 (not NaN) where every entry is −∞
    assert np.asarray(jax.grad(hyp.safe_logsumexp)(jnp.asarray([NEG, NEG]))).tolist() == [0, 0]
    np.testing.assert_allclose(
        np.asarray(jax.grad(hyp.safe_logsumexp)(jnp.asarray([0.0, math.log(3.0), NEG]))),
        [0.25, 0.75, 0.0],
        rtol=1e-14,
    )
    np.testing.assert_allclose(
        float(hyp.safe_logsumexp(jnp.asarray([2.0, -1.0, 0.5, NEG, 0.5, -6.0]))),
        2.403050763450664,
        rtol=1e-14,
    )


def test_children_log_total_is_the_log_sum_of_every_child(x64):
    # the module's frame with the target's messages λ = (−0.5, −1.2, 0) and no birth (a slot
    # is active): Z by plain arithmetic over the four updated and two missed children, the
    # clutter of detection i being κ e^{−λ_i} (DESIGN "Other instances" step 5)
    lam = [-0.5, -1.2, 0.0]
    terms = [math.exp(w) for w in LOG_W]
    for k, w in enumerate(LOG_W):
        for i in (0, 1):  # the used detections
            g = SCORES[i]
            terms.append(math.exp(w + math.log(g / (1 - g)) + LOG_LIK[k][i] - LOG_KAPPA + lam[i]))
    want = math.log(sum(terms))
    args = (jnp.asarray(LOG_W), jnp.asarray(LOG_LIK), jnp.asarray(D2), jnp.asarray(USED))
    upd = hyp.pda_updated(*args, jnp.asarray(SCORES), jnp.inf, LOG_KAPPA, None)
    born = jnp.full((3,), NEG)
    got = hyp.children_log_total(hyp.logsumexp(upd, 0), jnp.asarray(lam), args[0], born)
    assert float(got) == pytest.approx(want, rel=1e-13)
    # and the Z that normalise_and_prune takes from the flat candidates of the same frame
    flat = hyp.child_log_weights(
        *args, jnp.asarray(SCORES), jnp.inf, LOG_KAPPA - jnp.asarray(lam), "pda"
    )
    assert float(hyp.safe_logsumexp(flat)) == pytest.approx(want, rel=1e-13)
    # a birth frame (no parent active): the births' log γ_i + λ_i alone
    none = jnp.full((2,), NEG)
    born_b = jnp.asarray([math.log(0.9) - 0.5, math.log(0.4) - 1.2, NEG])
    no_upd = hyp.pda_updated(none, *args[1:], jnp.asarray(SCORES), jnp.inf, LOG_KAPPA, None)
    got_b = hyp.children_log_total(hyp.logsumexp(no_upd, 0), jnp.asarray(lam), none, born_b)
    assert float(got_b) == pytest.approx(math.log(0.9 * math.exp(-0.5) + 0.4 * math.exp(-1.2)))
    # no parent and no birth: −∞, not NaN
    assert (
        float(hyp.children_log_total(hyp.logsumexp(no_upd, 0), jnp.asarray(lam), none, born)) == NEG
    )


# -- normalise and prune -------------------------------------------------------------------------
# c = (2, −1, 0.5, −∞, 0.5, −6): Z = 2.403050763450664, normalised weights
# (0.66828, 0.03327, 0.14911, 0, 0.14911, 0.00022).
C = [2.0, -1.0, 0.5, NEG, 0.5, -6.0]
Z_C = 2.403050763450664


def _prune(c, capacity, max_h=math.inf, thr=1e-4):
    sel = hyp.normalise_and_prune(
        jnp.asarray(c), capacity, jnp.asarray(float(max_h)), jnp.asarray(thr), topk="xla"
    )
    keep = np.asarray(sel.keep)
    return (
        np.asarray(sel.log_weight),
        np.asarray(sel.index)[keep].tolist(),
        keep,
        float(sel.log_evidence),
    )


def test_normalise_and_prune_top_k_with_ties(x64):
    lw, idx, keep, z = _prune(C, 4)
    assert z == pytest.approx(Z_C, rel=1e-14)
    assert idx == [0, 2, 4, 1]  # the tie 0.5 = 0.5: the lower flat index (2) first
    np.testing.assert_allclose(
        lw,
        [-0.4028265559655049, -1.9028265559655049, -1.9028265559655049, -3.402826555965505],
        rtol=1e-13,
    )
    assert math.isclose(np.exp(lw).sum(), 1.0, rel_tol=1e-14)


def test_ties_lower_flat_index_first(x64):
    _, idx, _, _ = _prune([1.0, 3.0, 1.0, 3.0, 1.0], 3)
    assert idx == [1, 3, 0]


@pytest.mark.parametrize(
    "max_h, want_idx, want_lw",
    [
        (3, [0, 2, 4], [-0.3689811354013157, -1.8689811354013157, -1.8689811354013157]),
        (2.7, [0, 2], [-0.20141327798275244, -1.7014132779827524]),  # floor
        (0, [0], [0.0]),  # clipped up to 1
        (-5, [0], [0.0]),
        (
            100,
            [0, 2, 4, 1],
            [-0.4028265559655049, -1.9028265559655049, -1.9028265559655049, -3.402826555965505],
        ),  # clipped down to the capacity
        (
            math.inf,
            [0, 2, 4, 1],
            [-0.4028265559655049, -1.9028265559655049, -1.9028265559655049, -3.402826555965505],
        ),
    ],
)
def test_max_hypotheses_clipped_to_one_and_capacity(x64, max_h, want_idx, want_lw):
    lw, idx, keep, z = _prune(C, 4, max_h=max_h)
    assert idx == want_idx
    assert z == pytest.approx(Z_C, rel=1e-14)  # Z is of all children, before pruning
    np.testing.assert_allclose(lw[: len(want_lw)], want_lw, rtol=1e-13, atol=1e-15)
    assert np.all(lw[len(want_lw) :] == NEG)
    assert keep.sum() == len(want_idx)


def test_prune_threshold(x64):
    # 0.1 drops the weight 0.033 child (and everything smaller)
    lw, idx, _, _ = _prune(C, 4, thr=0.1)
    assert idx == [0, 2, 4]
    np.testing.assert_allclose(
        lw[:3], [-0.3689811354013157, -1.8689811354013157, -1.8689811354013157], rtol=1e-13
    )
    # 0.9: nobody reaches it, the best is always kept, with weight 1
    lw, idx, _, _ = _prune(C, 4, thr=0.9)
    assert idx == [0] and lw[0] == 0.0 and np.all(lw[1:] == NEG)
    # threshold 0: every finite child is kept, the −∞ one never
    lw, idx, keep, _ = _prune(C, 6, thr=0.0)
    assert idx == [0, 2, 4, 1, 5]
    assert not keep[5]
    np.testing.assert_allclose(
        lw[:5],
        [
            -0.40305076345066393,
            -1.903050763450664,
            -1.903050763450664,
            -3.403050763450664,
            -8.403050763450665,
        ],
        rtol=1e-13,
    )
    assert lw[5] == NEG


def test_prune_all_minus_inf_keeps_nothing(x64):
    lw, idx, keep, z = _prune([NEG, NEG, NEG], 2, thr=0.0)
    assert idx == [] and not keep.any() and np.all(lw == NEG) and z == NEG


def test_normalise_and_prune_with_fewer_candidates_than_capacity(x64):
    lw, idx, keep, _ = _prune([0.0, math.log(3.0)], 4)
    assert idx == [1, 0]
    np.testing.assert_allclose(lw[:2], [math.log(0.75), math.log(0.25)], rtol=1e-13)
    assert keep.tolist() == [True, True, False, False]


# -- decode ------------------------------------------------------------------------------------


def test_decode_pda():
    # H = 2, M = 3, B = 4: regular children 0..7, births 8..10
    org = hyp.decode(jnp.asarray([0, 5, 7, 3, 9, 10]), 2, 3, "pda")
    assert np.asarray(org.parent).tolist() == [0, 1, 1, 0, 0, 0]
    assert np.asarray(org.det).tolist() == [0, 1, 2, 2, 1, 2]  # predict-only: det clipped
    assert np.asarray(org.updated).tolist() == [True, True, False, False, False, False]
    assert np.asarray(org.born).tolist() == [False, False, False, False, True, True]


def test_decode_paper():
    # H = 2, M = 3, B = 7: per parent (t0, f0, t1, f1, t2, f2, none); births 14..16
    org = hyp.decode(jnp.asarray([0, 1, 9, 10, 13, 15, 6]), 2, 3, "paper")
    assert np.asarray(org.parent).tolist() == [0, 0, 1, 1, 1, 0, 0]
    assert np.asarray(org.det).tolist() == [0, 0, 1, 1, 2, 1, 2]
    assert np.asarray(org.updated).tolist() == [True, False, True, False, False, False, False]
    assert np.asarray(org.born).tolist() == [False, False, False, False, False, True, False]


def test_decode_no_detections():
    org = hyp.decode(jnp.asarray([0, 1]), 2, 0, "pda")
    assert np.asarray(org.parent).tolist() == [0, 1]
    assert np.asarray(org.det).tolist() == [0, 0]
    assert not np.asarray(org.updated).any()


# -- one step end to end -----------------------------------------------------------------------
# Params: dt = 1, all stds 1, κ = 1e−3. init_box (100, 100, 20, 30): P0 = I₈. Predict: per
# coordinate a = 1 + 1 + 1/4 = 2.25, b = 1.5, c = 2; S = a + r = 3.25 (isotropic).
# Detections y1 = (101, 99, 21, 30) s = 0.9 (ν = (1, −1, 1, 0), d² = 3/3.25),
# y2 = (104, 100, 20, 32) s = 0.6 (ν = (4, 0, 0, 2), d² = 20/3.25), plus one unused (s = 0.1).
# log N = −½ d² − 2 log(2π · 3.25): (−6.494602587040445, −9.10998720242506).
BOX0 = [100.0, 100.0, 20.0, 30.0]
FRAME = (
    [[101.0, 99.0, 21.0, 30.0], [104.0, 100.0, 20.0, 32.0], [300.0, 300.0, 10.0, 10.0]],
    [0.9, 0.6, 0.1],
)


def _params(**kw):
    return mhekf_jax.Params.spec_default((640, 480)).replace(
        dt=1.0,
        accel_std_pos=1.0,
        accel_std_size=1.0,
        meas_std_pos=1.0,
        meas_std_size=1.0,
        init_vel_std=1.0,
        clutter_density=1e-3,
        **kw,
    )


@functools.partial(jax.jit, static_argnames=("assoc", "capacity"))
def _jitted_step(params, init_box, assoc, capacity):
    cfg = mhekf_jax.make_config(capacity, assoc, topk="xla")
    state = mhekf_jax.init(params, cfg, init_box=init_box)
    frame = mhekf_jax.Frame(
        jnp.asarray(FRAME[0]), jnp.asarray(FRAME[1]), jnp.asarray([True, True, True])
    )
    return mhekf_jax.step(state, frame, params, cfg)


def _step(assoc, capacity, params, init_box=BOX0):
    """`init` then one `step` on FRAME, in one jitted call (one program per configuration,
    where running them op by op compiles every operation's own)."""
    box = None if init_box is None else jnp.asarray(init_box)
    return _jitted_step(params, box, assoc=assoc, capacity=capacity)


def test_step_pda_from_init_box(x64):
    state, info = _step("pda", 4, _params())
    # children: c0 = log 9 + L1 = 2.610377269277911, c1 = log 1.5 + L2 = −1.7967668153347596,
    # predict-only 0; Z = 2.692599214944639
    assert float(info.log_evidence) == pytest.approx(2.692599214944639, rel=1e-12)
    np.testing.assert_allclose(
        np.asarray(info.weights),
        [0.9210675090664319, 0.06770473132019464, 0.011227759613373753, 0.0],
        rtol=1e-11,
    )
    assert np.asarray(info.parent).tolist() == [0, 0, 0, -1]
    assert np.asarray(info.det_index).tolist() == [0, -1, 1, -1]
    assert int(info.n_active) == 3 and bool(info.tracking)
    # MAP: updated with y1, K_p = 2.25 / 3.25; posterior variance 2.25 − 2.25²/3.25
    np.testing.assert_allclose(
        np.asarray(info.map_box),
        [100.6923076923077, 99.3076923076923, 20.692307692307693, 30.0],
        rtol=1e-13,
    )
    np.testing.assert_allclose(
        np.asarray(info.map_cov), 0.6923076923076923 * np.eye(4), rtol=1e-12, atol=1e-15
    )
    np.testing.assert_allclose(
        np.asarray(state.mean[0, 4:]),
        [0.46153846153846156, -0.46153846153846156, 0.46153846153846156, 0.0],
        rtol=1e-12,
        atol=1e-15,
    )
    # predict-only child: the predicted mean (the init box, zero velocity)
    np.testing.assert_allclose(np.asarray(state.mean[1]), BOX0 + [0.0] * 4)


def test_step_pda_max_hypotheses_and_gate(x64):
    # max_hypotheses = 2 keeps c0 and the predict-only child, renormalised
    _, info = _step("pda", 4, _params(max_hypotheses=2.0))
    np.testing.assert_allclose(
        np.asarray(info.weights)[:2], [0.9315264642808733, 0.06847353571912675], rtol=1e-11
    )
    assert np.asarray(info.det_index).tolist() == [0, -1, -1, -1]
    assert float(info.log_evidence) == pytest.approx(2.692599214944639, rel=1e-12)
    # gate 5 removes y2 (d² = 6.15); Z = log(e^c0 + 1) = 2.6813079482291937
    _, info = _step("pda", 4, _params(gate=5.0))
    np.testing.assert_allclose(
        np.asarray(info.weights)[:2], [0.9315264642808733, 0.06847353571912675], rtol=1e-11
    )
    assert float(info.log_evidence) == pytest.approx(2.6813079482291937, rel=1e-12)


def test_step_paper_from_init_box(x64):
    state, info = _step("paper", 4, _params())
    # true0 = log .9 + L1, false0 = log .1, true1 = log .6 + L2, false1 = log .4 (none: −∞)
    assert float(info.log_evidence) == pytest.approx(0.6558356371727124, rel=1e-12)
    np.testing.assert_allclose(
        np.asarray(info.weights),
        [0.7060681891964579, 0.20760327152017538, 0.051900817880043845, 0.034427721403322925],
        rtol=1e-11,
    )
    assert np.asarray(info.parent).tolist() == [0, 0, 0, 0]
    assert np.asarray(info.det_index).tolist() == [0, -1, -1, 1]
    # the two false-positive children are identical predict-only states
    np.testing.assert_array_equal(np.asarray(state.mean[1]), np.asarray(state.mean[2]))
    np.testing.assert_allclose(np.asarray(state.mean[1]), BOX0 + [0.0] * 4)


def test_step_birth_normalises_scores(x64):
    state, info = _step("pda", 4, _params(), init_box=None)
    # birth: log γ of the used detections, normalised: 0.9/1.5, 0.6/1.5; Z = 0
    np.testing.assert_allclose(np.asarray(info.weights), [0.6, 0.4, 0.0, 0.0], rtol=1e-13)
    assert np.asarray(info.parent).tolist() == [-1, -1, -1, -1]
    assert np.asarray(info.det_index).tolist() == [0, 1, -1, -1]
    assert float(info.log_evidence) == 0.0
    np.testing.assert_allclose(np.asarray(info.map_box), FRAME[0][0])
