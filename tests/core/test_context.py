"""`core.context`: leave-one-out sums, belief propagation against brute-force enumeration, and
the context objects inside the filter (docs/DESIGN.md, "Other instances")."""

from __future__ import annotations

import functools
import itertools
import math

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import clean_sequence

import mhekf_jax as mk
from mhekf_jax.core import context


def _brute_marginals(a, b):
    """Exact association marginals by enumerating every joint assignment.

    Object j takes detection i (weight e^{a_ji}) or none (e^{b_j}); no detection twice; an
    untaken detection has weight 1. Returns p [J, M + 1] (missed last) and q [M].
    """
    a, b = np.asarray(a, float), np.asarray(b, float)
    num_j, num_m = a.shape
    p = np.zeros((num_j, num_m + 1))
    q = np.zeros(num_m)
    total = 0.0
    for assign in itertools.product(range(-1, num_m), repeat=num_j):
        taken = [i for i in assign if i >= 0]
        if len(taken) != len(set(taken)):
            continue
        w = math.prod(math.exp(b[j]) if i < 0 else math.exp(a[j, i]) for j, i in enumerate(assign))
        total += w
        for j, i in enumerate(assign):
            p[j, i if i >= 0 else num_m] += w
        for i in range(num_m):
            if i not in taken:
                q[i] += w
    return p / total, q / total


def _loo(x, axis, way):
    """`context.loo_sum` unbatched, or under `jax.vmap` over a leading axis of two copies
    (its batched rule: `_loo_one_pass` whatever the width)."""
    if way == "unbatched":
        return np.asarray(context.loo_sum(jnp.asarray(x), axis))
    both = jax.vmap(lambda v: context.loo_sum(v, axis))(jnp.stack([jnp.asarray(x)] * 2))
    return np.asarray(both[1])


@pytest.mark.usefixtures("x64")
class TestLeaveOneOut:
    # width 7: one pass unbatched; width 24 (> `_ONE_PASS_MINOR`): the masked reductions
    @pytest.mark.parametrize("way", ["unbatched", "vmapped"])
    @pytest.mark.parametrize("width", [7, 24])
    def test_against_direct_sums(self, way, width):
        rng = np.random.default_rng(0)
        x = np.exp(rng.normal(0, 3, (5, width)))
        x[1, 3] = 0.0
        x[2, :] = 0.0
        x[3, :-1] = 0.0  # one nonzero entry: its leave-one-out is 0
        x[4, 2] = 1e12  # a dominant entry: the others' sum must survive
        got = _loo(x, 1, way)
        for r in range(5):
            for i in range(width):
                want = np.delete(x[r], i).sum()
                np.testing.assert_allclose(got[r, i], want, rtol=1e-14, atol=0)
        np.testing.assert_allclose(_loo(x.T, 0, way), got.T, rtol=1e-15, atol=0)

    @pytest.mark.parametrize("way", ["unbatched", "vmapped"])
    @pytest.mark.parametrize("pad", [0, 20])  # 20 zeros more: the masked reductions
    def test_tied_largest_entries_each_count_the_other(self, way, pad):
        x = np.array([[5.0, 1.0, 5.0, 0.0], [2.0, 2.0, 2.0, 2.0], [0.0, 0.0, 0.0, 0.0]])
        x = np.concatenate([x, np.zeros((3, pad))], 1)
        got = _loo(x, 1, way)[:, :4]
        np.testing.assert_array_equal(got, [[6, 10, 6, 11], [6, 6, 6, 6], [0, 0, 0, 0]])
        # float32: the small others of a dominant entry survive (1e8 + 3.5 − 1e8 would be 0)
        big = np.concatenate([[1.0, 1e8, 2.0, 0.5], np.zeros(pad)]).astype(np.float32)
        assert float(_loo(big, 0, way)[1]) == 3.5

    @pytest.mark.parametrize("width", [4, 24])
    def test_gradient_is_the_others_ones(self, width):
        x = jnp.zeros(width).at[0].set(0.5).at[2].set(2.0)
        jac = np.asarray(jax.jacobian(lambda v: context.loo_sum(v, 0))(x))
        np.testing.assert_array_equal(jac, 1.0 - np.eye(width))
        batched = jax.vmap(jax.jacobian(lambda v: context.loo_sum(v, 0)))(jnp.stack([x, x]))
        np.testing.assert_array_equal(np.asarray(batched[1]), 1.0 - np.eye(width))


@pytest.mark.usefixtures("x64")
class TestPropagate:
    @pytest.mark.parametrize("shape", [(4, 1), (1, 5), (3, 1)])
    def test_exact_on_trees(self, shape):
        # one detection (a star) or one object: the graph is a tree, so LBP is exact
        rng = np.random.default_rng(sum(shape))
        a = rng.normal(0, 2, shape)
        b = np.log(rng.uniform(0.05, 1.0, shape[0]))
        _, log_p, log_q = context.propagate(jnp.asarray(a), jnp.asarray(b), iters=20)
        p, q = _brute_marginals(a, b)
        np.testing.assert_allclose(np.exp(log_p), p, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(np.exp(log_q), q, rtol=1e-9, atol=1e-12)

    def test_loopy_close_to_exact(self):
        # 3 objects x 3 detections has loops: LBP is an approximation, close for this graph
        rng = np.random.default_rng(7)
        a = rng.normal(0, 1.5, (3, 3))
        b = np.log(rng.uniform(0.1, 0.9, 3))
        _, log_p, log_q = context.propagate(jnp.asarray(a), jnp.asarray(b), iters=50)
        p, q = _brute_marginals(a, b)
        np.testing.assert_allclose(np.exp(log_p), p, atol=0.05)
        np.testing.assert_allclose(np.exp(log_q), q, atol=0.05)
        chex.assert_trees_all_close(np.exp(log_p).sum(1), np.ones(3), atol=1e-12)

    def test_choose_is_the_argmax_of_the_marginals(self, x64):
        # `choose` works on the linear beliefs; `marginals`' log p is its reference (first
        # detection among ties, the missed state last), ties and a frame without detections
        rng = np.random.default_rng(2)
        for trial in range(50):
            J, M = int(rng.integers(1, 7)), int(rng.integers(0, 7))
            a = np.round(rng.normal(0, 2, (J, M)), 1)  # rounded: ties within rows happen
            a[rng.random((J, M)) < 0.3] = -np.inf
            b = np.round(np.log(rng.uniform(0.05, 1.0, J)), 1)
            # padded to 6 objects and 6 detections (or none): two compiles for all trials;
            # objects and detections without edges change no one's messages
            pm = 6 if M else 0
            pa, pb = _padded(a, b, (6, pm), np.float64)
            got, log_p = _choose_and_log_p(jnp.asarray(pa), jnp.asarray(pb))
            log_p = np.asarray(log_p)[:J]
            want = np.argmax(np.round(log_p, 12), 1)  # ulp-level ties are ties
            det = np.asarray(got.det)[:J]
            assert np.all((det < M) | (det == pm)), f"trial {trial}: a padded detection"
            det = np.where(det == pm, M, det)
            want = np.where(want == pm, M, want)
            np.testing.assert_array_equal(det, want, err_msg=f"trial {trial}")
            np.testing.assert_allclose(np.asarray(got.p_miss)[:J], np.exp(log_p[:, -1]), rtol=1e-12)

    def test_row_blocks_give_the_messages_of_their_concatenation(self):
        # the filter hands `messages` the target's row and the objects' rows as two blocks;
        # rows with very different maxima (one far above its miss, one far below) and a
        # row of -inf (an empty slot) are scaled apart exactly as in one matrix
        rng = np.random.default_rng(11)
        a = rng.normal(0, 3, (6, 5))
        a[0] += 30.0
        a[3] -= 60.0
        a[4] = -np.inf
        b = np.log(rng.uniform(0.05, 1.0, 6))
        one = context.messages(jnp.asarray(a), jnp.asarray(b), 3)
        two = context.messages((jnp.asarray(a[:1]), jnp.asarray(a[1:])),
                               (jnp.asarray(b[:1]), jnp.asarray(b[1:])), 3)  # fmt: skip
        for got, want, name in zip(two, one, context.Messages._fields, strict=True):
            np.testing.assert_array_equal(np.asarray(got), np.asarray(want), err_msg=name)

    @pytest.mark.usefixtures("x64")
    @pytest.mark.parametrize("settings", [3, context._MINOR_SETTINGS + 1])
    def test_associate_under_vmap_is_each_setting_alone(self, settings):
        # `associate` runs a vmapped batch of at least `_MINOR_SETTINGS` with the settings
        # last (`reductions.batch_last`), a smaller one leading: either way every setting's
        # association is the one it gets alone, under one map or under a map of one member
        # inside it (a sweep's sequence axis), with a row of -inf (an empty slot), an unused
        # detection and a weight function of the setting (as the filter's `weights` of its
        # P_D); and its derivative is the plain one
        rng = np.random.default_rng(5)
        a = rng.normal(0, 3, (settings, 6, 5))
        a[:, 2, :] = -np.inf
        b = np.log(rng.uniform(0.05, 1.0, (settings, 6)))
        used = jnp.array([True, True, False, True, True])

        def weights(a, b, shift):
            return (a[:1] + shift, a[1:]), (b[:1], b[1:])

        def one(a, b, shift):
            return context.associate(weights, (a, b, shift), used, 3)

        shift = jnp.asarray(np.linspace(-2.0, 1.5, settings))
        checked = sorted({0, 1, settings // 2, settings - 1})
        alone = {s: jax.jit(one)(a[s], b[s], shift[s]) for s in checked}
        once = jax.jit(jax.vmap(one))(a, b, shift)
        nested = jax.jit(jax.vmap(jax.vmap(one, in_axes=(0, 0, None))))(
            a[:, None], b[:, None], shift
        )
        pairs = [(_member(once, (s,)), alone[s]) for s in checked]
        pairs += [(_member(nested, (s, 0)), alone[s]) for s in checked]
        for got, want in pairs:
            np.testing.assert_array_equal(np.asarray(got.choice.det), np.asarray(want.choice.det))
            for f in ("lam0", "log_q", "bethe"):
                np.testing.assert_allclose(
                    np.asarray(getattr(got, f)),
                    np.asarray(getattr(want, f)),
                    rtol=1e-12,
                    atol=1e-14,
                )
            np.testing.assert_allclose(
                np.asarray(got.choice.p_miss), np.asarray(want.choice.p_miss), rtol=1e-12
            )
        loss = lambda a, b, s: one(a, b, s).bethe  # noqa: E731
        grad = jax.grad(loss, argnums=(0, 2))
        g = jax.jit(jax.vmap(grad))(a, b, shift)
        for s in checked:
            want = jax.jit(grad)(a[s], b[s], shift[s])
            np.testing.assert_allclose(
                np.asarray(g[0][s]), np.asarray(want[0]), rtol=1e-10, atol=1e-14
            )
            np.testing.assert_allclose(float(g[1][s]), float(want[1]), rtol=1e-10)

    def test_choose_prefers_a_detection_to_an_equal_miss(self):
        # one object alone: A = B = 1 (a = b) is a tie, which the detection wins
        got = context.choose(context.messages(jnp.array([[0.0, -1.0]]), jnp.array([0.0]), 3))
        assert int(got.det[0]) == 0 and float(got.p_miss[0]) == pytest.approx(1 / (2 + np.exp(-1)))

    def test_choose_takes_the_first_of_tied_detections(self):
        # exact ties among detections (the random graphs above rarely tie at the top of a row)
        a = jnp.array([[0.5, 2.0, 2.0, -jnp.inf], [-jnp.inf, -jnp.inf, -jnp.inf, 1.0]])
        got = context.choose(context.messages(a, jnp.array([0.0, 0.0]), 3))
        assert np.asarray(got.det).tolist() == [1, 3]

    def test_no_other_object_means_zero_message(self):
        # only object 0 can take anything: its messages are exactly 0 (nothing changes)
        a = jnp.array([[1.0, -2.0], [-jnp.inf, -jnp.inf]])
        lam, _, _ = context.propagate(a, jnp.array([0.0, 0.0]), iters=10)
        assert np.array_equal(np.asarray(lam[0]), np.zeros(2))

    def test_unused_detection_is_nobodys(self):
        a = jnp.array([[1.0, -jnp.inf], [0.5, -jnp.inf]])
        lam, log_p, log_q = context.propagate(a, jnp.array([0.0, -1.0]), iters=10)
        assert float(log_q[1]) == 0.0
        assert np.asarray(jnp.exp(log_p[:, 1])).max() == 0.0
        assert float(lam[0, 1]) == 0.0


def _member(batch, index):
    """One member of a batched pytree."""
    return jax.tree.map(lambda v: v[index], batch)


# The random-graph tests below run these jitted: one compile per graph shape costs a fraction
# of running the same operations one by one (eagerly, ~1 s a graph at 18 x 33), and graphs
# padded to a few bucket shapes share their compiles.


@jax.jit
def _choose_and_log_p(a, b):
    msg = context.messages(a, b, 3)
    _, log_p, _ = context.marginals(a, b, msg)
    return context.choose(msg), log_p


@jax.jit
def _propagate3_padded(a, b):
    return context.propagate(a, b, iters=3)


def _propagate3(a, b, buckets=((2, 6), (1, 6))):
    """`context.propagate` of a [J, M] graph, run on it padded to the next of ``buckets``
    along each axis (objects and detections without edges, which send and get no messages:
    a few compiles for every trial, and the smallest graphs still run as they are)."""
    (j, m), shape = a.shape, _bucket(a.shape, buckets)
    pm = shape[1]
    pa, pb = _padded(a, b, shape)
    lam, log_p, log_q = _propagate3_padded(pa, pb)
    return lam[:j, :m], jnp.concatenate([log_p[:j, :m], log_p[:j, pm:]], 1), log_q[:m]


@jax.jit
def _bethe3_padded(a, b, used):
    msg = context.messages(a, b, 3)
    return context.bethe_of_messages(a, b, msg, context.log_unexplained(msg), used)


def _bethe3(a, b, buckets=((2, 8, 17), (1, 8, 32))):
    """The Bethe evidence of a [J, M] graph, run on it padded to the next of ``buckets``
    along each axis: objects without edges (missed for sure, a factor of 1) and unused
    detections (a few compiles for every trial)."""
    shape = _bucket(a.shape, buckets)
    pa, pb = _padded(a, b, shape)
    return _bethe3_padded(pa, pb, np.arange(shape[1]) < a.shape[1])


def _bucket(shape, buckets):
    return tuple(next(b for b in bs if b >= n) for n, bs in zip(shape, buckets, strict=True))


def _padded(a, b, shape, dtype=np.float32):
    """``a`` [J, M] and ``b`` [J] padded to ``shape`` with −∞ edges and b = 0, as ``dtype``."""
    pa = np.full(shape, -np.inf, dtype)
    pa[: a.shape[0], : a.shape[1]] = a
    pb = np.zeros(shape[0], dtype)
    pb[: b.shape[0]] = b
    return pa, pb


def _wide_graph(rng, max_j, max_m):
    """A random association graph of 2..max_j − 1 objects and 1..max_m − 1 detections whose
    weights span −10 to 35 nats (30 % of edges absent) above missed states down to −13.8."""
    J, M = int(rng.integers(2, max_j)), int(rng.integers(1, max_m))
    a = rng.uniform(-10, 35, (J, M))
    a[rng.random((J, M)) < 0.3] = -np.inf
    return a, np.log1p(-rng.uniform(0, 1 - 1e-6, J))


class TestFloat32Range:
    """The linear-space messages in float32 (`context._scaled_rows`): the same decisions as
    the log-space reference where weights stay within the float32 range of the row scaling,
    and finite gradients beyond it."""

    def test_decisions_match_the_reference_up_to_35_nats(self):
        from mhekf_jax import reference

        rng = np.random.default_rng(3)
        for trial in range(40):
            a, b = _wide_graph(rng, 6, 6)
            lam, nu = reference._belief_propagation(a, b, 3)
            log_p, log_miss, log_q = reference._association_marginals(a, b, lam, nu)
            _, got_p, got_q = _propagate3(a, b)
            want = np.concatenate([np.exp(log_p), np.exp(log_miss)[:, None]], 1)
            got = np.exp(np.asarray(got_p, np.float64))
            np.testing.assert_allclose(got, want, atol=1e-4, err_msg=f"trial {trial}")
            np.testing.assert_allclose(np.exp(np.asarray(got_q)), np.exp(log_q), atol=1e-4)

    def test_bethe_matches_the_reference_up_to_35_nats(self):
        # the row product of `_bethe` (one logarithm per object) neither underflows nor loses
        # more than float32 rounding where one object is nearly sure of a detection
        from mhekf_jax import reference

        rng = np.random.default_rng(5)
        for trial in range(60):
            a, b = _wide_graph(rng, 18, 33)
            lam, nu = reference._belief_propagation(a, b, 3)
            want = reference._bethe_log_evidence(a, b, lam, nu)
            got = _bethe3(a, b)
            assert float(got) == pytest.approx(want, rel=1e-5, abs=1e-4), f"trial {trial}"

    def test_gradients_stay_finite_at_extreme_weights(self):
        def f(s):
            a = jnp.array([[137.1 * s, -50.6, 41.6], [89.2 * s, -jnp.inf, 101.0 * s]])
            b = jnp.array([-1.8, -0.94])
            lam, log_p, log_q = context.propagate(a, b, iters=5)
            ev = context.bethe_log_evidence(a, b, lam, log_q, jnp.array([True, True, True]))
            return ev + jnp.sum(jnp.exp(log_p)) + jnp.sum(lam) + jnp.sum(log_q)

        value, grad = jax.jit(jax.value_and_grad(f))(jnp.float32(1.0))
        assert np.isfinite(float(value)) and np.isfinite(float(grad))


def _crossing(num_frames=30, gap=(13, 21), seed=0):
    """Target A walks right past a standing look-alike B; A is missed (occluded) in ``gap``."""
    rng = np.random.default_rng(seed)
    t = np.arange(num_frames)
    a = np.stack([100 + 12 * t, 200 + 0 * t, 40 + 0 * t, 90 + 0 * t], -1).astype(float)
    b = np.stack([280 + 0 * t, 200 + 0 * t, 40 + 0 * t, 90 + 0 * t], -1).astype(float)
    boxes = np.stack([a, b], 1) + rng.normal(0, 1.0, (num_frames, 2, 4))
    valid = np.ones((num_frames, 2), bool)
    valid[gap[0] : gap[1], 0] = False  # A occluded by B
    scores = np.full((num_frames, 2), 0.9)
    dets = mk.Detections.from_arrays(boxes, scores, valid, image_size=(640, 480), fps=25)
    return dets, a, b


def _spec(dets):
    return mk.Params.spec_default(dets.image_size).replace(
        meas_std_pos=3.0, meas_std_size=3.0, accel_std_pos=1.0, accel_std_size=0.2,
        init_vel_std=15.0, clutter_density=1e-12,
        detect_prob=0.9, context_birth=0.5, context_birth_threshold=0.5,
    )  # fmt: skip


FD_FIELDS = ("detect_prob", "context_survival", "clutter_rel", "meas_rel_pos")


@functools.cache
def _evidence_and_gradient():
    """The crossing's summed log evidence as a function of the `FD_FIELDS` (float64: the
    callers hold the x64 fixture), their values, and its gradient with respect to all of them
    at once: one backward pass (one compile) serves every field's finite-difference test, and
    each partial derivative is the one a gradient in that field alone gives."""
    dets, a, _ = _crossing()
    base = _spec(dets).replace(clutter_rel=1e-4, meas_rel_pos=0.02)

    def loss(values):
        out = mk.track(dets, base.replace(**values), capacity=8, init_box=a[0], context=3)
        return jnp.sum(out.log_evidence)

    v0 = {f: jnp.asarray(float(getattr(base, f))) for f in FD_FIELDS}
    grad = jax.grad(loss)(v0)
    return loss, v0, {f: float(g) for f, g in grad.items()}


class TestInFilter:
    def test_crossing_look_alike(self):
        # without context the target stops on B during the occlusion; with it, it stays on A
        dets, a, b = _crossing()
        p = _spec(dets)
        plain = np.asarray(mk.track(dets, p, capacity=8, init_box=a[0], context=0).map_box)
        ctx = np.asarray(mk.track(dets, p, capacity=8, init_box=a[0], context=4).map_box)
        assert np.abs(plain[-1, 0] - b[-1, 0]) < 20  # lost to the look-alike
        assert np.abs(ctx[-1, 0] - a[-1, 0]) < 20  # kept

    def test_no_context_object_ever_born_is_the_plain_filter(self):
        # context objects that never exist send messages of exactly 0: bit-identical outputs
        dets, _ = clean_sequence()
        p = _spec(dets).replace(context_birth_threshold=2.0)
        plain = mk.track(dets, p, capacity=8, context=0)
        ctx = mk.track(dets, p, capacity=8, context=3)
        for f in ("map_box", "weights", "log_evidence", "det_index"):
            assert np.array_equal(np.asarray(getattr(plain, f)), np.asarray(getattr(ctx, f))), f
        assert np.all(np.asarray(ctx.context_exist) == 0)
        assert np.isnan(np.asarray(ctx.context_box)).all()
        assert plain.context_box is None and plain.context_exist is None

    def test_outputs_shapes_and_ranges(self):
        dets, a, b = _crossing()
        out = mk.track(dets, _spec(dets), capacity=8, init_box=a[0], context=5)
        chex.assert_shape([out.context_box, out.context_exist], [(30, 5, 4), (30, 5)])
        ex = np.asarray(out.context_exist)
        assert ((ex >= 0) & (ex <= 1)).all()
        alive = ex > 0
        assert np.isfinite(np.asarray(out.context_box)[alive]).all()
        assert np.isnan(np.asarray(out.context_box)[~alive]).all()
        assert not alive[0].any()  # the init_box frame has no context objects
        # B is one context object: some slot follows it closely from frame 1 on
        cb = np.asarray(out.context_box)[5:]
        err = np.nanmin(np.abs(cb[..., 0] - b[5:, None, 0]), axis=1)
        assert (err < 10).all()

    @pytest.mark.parametrize("separable", [True, False])
    def test_vmap_over_context_params_equals_loop(self, separable):
        # under vmap the objects' association runs with the settings last
        # (`context.associate`); the blocks layout computes its likelihood there too, the
        # dense one before it
        dets, a, _ = _crossing()
        base = _spec(dets)
        # 32 settings: the association runs with them last (`context._MINOR_SETTINGS`)
        grid, settings = mk.grid_params(
            base,
            {
                "detect_prob": list(np.linspace(0.5, 0.95, 8)),
                "context_survival": [0.8, 0.9, 0.95, 0.99],
            },
        )
        assert len(settings) >= context._MINOR_SETTINGS
        model = mk.models.constant_velocity(separable)
        fields = ("map_box", "log_evidence", "frame_log_evidence", "context_box")

        def run(p):
            out = mk.track(dets, p, capacity=8, init_box=a[0], context=3, model=model)
            return [getattr(out, f) for f in fields]

        batched = jax.vmap(run)(grid)
        for i in (0, 9, 22, len(settings) - 1):
            one = run(base.replace(**settings[i]))
            for f, got, want in zip(fields, batched, one, strict=True):
                np.testing.assert_allclose(
                    np.asarray(got[i]), np.asarray(want), rtol=1e-5, atol=1e-4, err_msg=f
                )

    @pytest.mark.usefixtures("x64")
    @pytest.mark.parametrize("field", FD_FIELDS)
    def test_gradient_matches_finite_difference(self, field):
        loss, v0, grad = _evidence_and_gradient()
        g, v = grad[field], float(v0[field])
        h = 1e-6 * max(abs(v), 1e-3)
        fd = (float(loss({**v0, field: v + h})) - float(loss({**v0, field: v - h}))) / (2 * h)
        assert np.isfinite(g)
        np.testing.assert_allclose(g, fd, rtol=1e-4, atol=1e-6)


class TestSteps:
    """Steps 1 and 6 of docs/DESIGN.md "Other instances" by hand, one object at a time."""

    def test_predict_multiplies_the_existence_by_the_survival(self):
        model = mk.models.constant_velocity()
        ctx = context.empty(model, 3, jnp.float64 if jax.config.jax_enable_x64 else jnp.float32)
        ctx = ctx._replace(log_exist=jnp.log(jnp.array([0.8, 0.5, 0.0])))
        p = mk.Params.default((640, 480)).replace(context_survival=0.9)
        got = np.exp(np.asarray(context.predict(ctx, model, p).log_exist))
        np.testing.assert_allclose(got, [0.72, 0.45, 0.0], rtol=1e-6)

    def test_a_missed_object_keeps_the_jipda_existence(self):
        # r = (1 − p∅) + p∅ · r̄ (1 − P_D) / (1 − r̄ P_D), here with p∅ = 1 (no detection)
        model = mk.models.constant_velocity()
        ctx = context.empty(model, 1, jnp.float32)
        ctx = ctx._replace(log_exist=jnp.log(jnp.array([0.6])), age=jnp.array([4], jnp.int32))
        p = mk.Params.default((640, 480)).replace(detect_prob=0.8, context_death=0.01)
        innov = model.innovate(ctx.mean, ctx.cov, p)
        y, starts = jnp.zeros((1, 4)), jnp.zeros((1,), bool)
        missed = context.Choice(jnp.array([1]), jnp.array([1.0]))  # missed for sure (det M = 1)
        new = context.update(ctx, innov, y, starts, missed, jnp.zeros((1,)), model, p)
        want = 0.6 * 0.2 / (1 - 0.6 * 0.8)
        np.testing.assert_allclose(np.exp(np.asarray(new.log_exist)), [want], rtol=1e-5)
        assert int(new.age[0]) == 5 and int(new.det[0]) == -1


class TestPatience:
    """DESIGN "Objects that wait": g(a) = 1 / (1 + a·dt/τ) discounts the hazard and the miss."""

    @staticmethod
    def _missed(ages, r, p, dtype=jnp.float32):
        """Objects of these ages and existences, predicted and then missed for sure."""
        model = mk.models.constant_velocity()
        k = len(ages)
        ctx = context.empty(model, k, dtype)
        ctx = ctx._replace(
            log_exist=jnp.log(jnp.asarray(r, dtype)), age=jnp.asarray(ages, jnp.int32)
        )
        bar = context.predict(ctx, model, p)
        innov = model.innovate(bar.mean, bar.cov, p)
        y, starts = jnp.zeros((1, 4), dtype), jnp.zeros((1,), bool)
        missed = context.Choice(jnp.ones((k,), jnp.int32), jnp.ones((k,), dtype))  # for sure
        return bar, context.update(bar, innov, y, starts, missed, jnp.zeros((1,), dtype), model, p)

    def test_one_miss_by_hand(self, x64):
        p = mk.Params.default((640, 480), jnp.float64, fps=10.0).replace(
            context_survival=0.9, detect_prob=0.8, context_death=1e-9, context_patience=2.0
        )
        ages, r = [0, 10, 40], [0.6, 0.6, 0.6]
        bar, new = self._missed(ages, r, p, jnp.float64)
        for j, a in enumerate(ages):
            g = 1 / (1 + a * 0.1 / 2.0)  # t = a·dt, τ = 2 s
            r_bar = (1 - 0.1 * g) * 0.6
            odds = r_bar / (1 - r_bar) * 0.2**g  # the miss: odds × (1 − P_D)^g
            assert math.exp(float(bar.log_exist[j])) == pytest.approx(r_bar, rel=1e-12)
            assert math.exp(float(new.log_exist[j])) == pytest.approx(odds / (1 + odds), rel=1e-12)
        np.testing.assert_array_equal(np.asarray(new.age), [1, 11, 41])

    @staticmethod
    def _misses_survived(ages, p):
        """Consecutive sure misses each object of these ages (r = 1 − 10⁻⁶) outlives."""
        model = mk.models.constant_velocity()
        ctx = context.empty(model, len(ages), jnp.float32)
        ctx = ctx._replace(
            log_exist=jnp.log(jnp.full((len(ages),), 1 - 1e-6)),
            age=jnp.asarray(ages, jnp.int32),
        )
        y, starts = jnp.zeros((1, 4)), jnp.zeros((1,), bool)
        missed = context.Choice(jnp.ones((len(ages),), jnp.int32), jnp.ones((len(ages),)))
        survived = np.zeros(len(ages), int)
        for _ in range(200):
            bar = context.predict(ctx, model, p)
            innov = model.innovate(bar.mean, bar.cov, p)
            ctx = context.update(bar, innov, y, starts, missed, jnp.zeros((1,)), model, p)
            alive = np.isfinite(np.asarray(ctx.log_exist))
            if not alive.any():
                return survived
            survived += alive
        raise AssertionError("never deleted")

    def test_an_old_object_outlives_a_longer_run_of_misses(self):
        p = mk.Params.default((640, 480), fps=30.0)  # P_S 0.97, P_D 0.8, death 0.05
        ages = [0, 30, 300]  # newborn, 1 s, 10 s
        np.testing.assert_array_equal(self._misses_survived(ages, p), [3, 3, 3])
        got = self._misses_survived(ages, p.replace(context_patience=1.0))
        assert got[0] == 3 and got[0] < got[1] < got[2], got
        assert got[2] > 40, got  # a 10 s old object waits about 1.6 s (DESIGN)

    def test_inf_is_the_rule_without_patience_bit_for_bit(self):
        # τ = inf takes the expressions of steps 1 and 6 as they were before the field
        p = mk.Params.default((640, 480), fps=30.0).replace(detect_prob=0.7)
        assert math.isinf(float(p.context_patience))
        r = jnp.asarray([0.3, 0.77, 0.999], jnp.float32)
        bar, new = self._missed([0, 5, 500], r, p)
        want_bar = jnp.log(r) + jnp.log(p.context_survival)
        np.testing.assert_array_equal(np.asarray(bar.log_exist), np.asarray(want_bar))
        p_d = jnp.clip(p.detect_prob, 0.0, 1 - 1e-6)
        r_bar = jnp.minimum(jnp.exp(bar.log_exist), 1 - 1e-6)
        p_miss = jnp.exp(jnp.log(jnp.ones(3)))
        want = (1 - p_miss) + p_miss * r_bar * (1 - p_d) / (1 - r_bar * p_d)
        keep = want >= p.context_death
        got = np.asarray(new.log_exist)
        np.testing.assert_array_equal(got[keep], np.asarray(jnp.log(want))[keep])
        # and a finite but huge τ is the same rule to rounding
        _, far = self._missed([0, 5, 500], r, p.replace(context_patience=1e30))
        np.testing.assert_allclose(np.asarray(far.log_exist), got, rtol=1e-6)


class TestParamsDefaults:
    def test_spec_default_is_the_spec(self):
        p = mk.Params.spec_default((640, 480))
        assert float(p.dt) == 1.0 and float(p.meas_std_pos) == 8.0
        # SPEC §5, D = 800 the image diagonal
        want = dict(accel_std_pos=2.0, accel_std_size=1.0, meas_std_size=16.0,
                    init_vel_std=8.0, score_threshold=0.3, prune_threshold=1e-4)  # fmt: skip
        for f, v in want.items():
            assert float(getattr(p, f)) == pytest.approx(v, rel=1e-6), f
        for f in ("gate", "max_hypotheses", "max_misses"):
            assert math.isinf(float(getattr(p, f))), f
        for f in ("meas_rel_pos", "meas_rel_size", "accel_rel_pos", "accel_rel_size",
                  "init_vel_rel", "clutter_rel"):  # fmt: skip
            assert float(getattr(p, f)) == 0.0

    def test_default_dt_from_fps(self):
        assert float(mk.Params.default((640, 480), fps=7.0).dt) == pytest.approx(1 / 7)
        with pytest.raises(ValueError, match="fps"):
            mk.Params.default((640, 480), fps=0.0)

    def test_default_comes_from_the_calibration_file(self):
        import json

        from mhekf_jax.core.params import DEFAULTS_FILE

        values = json.loads(DEFAULTS_FILE.read_text())["values"]
        p = mk.Params.default((1920, 1080), fps=30.0)
        for k, v in values.items():
            assert float(getattr(p, k)) == pytest.approx(float(v), rel=1e-6), k

    def test_old_saved_settings_load_as_the_spec_filter(self):
        old = {k: v for k, v in mk.Params.spec_default().to_dict().items()}
        for f in ("meas_rel_pos", "clutter_rel", "detect_prob", "context_death"):
            old.pop(f)
        p = mk.Params.from_dict(old)
        assert float(p.meas_rel_pos) == 0.0 and float(p.clutter_rel) == 0.0

    def test_track_without_params_uses_the_detections_fps(self):
        dets, _ = clean_sequence(10)
        d7 = dets.replace(fps=7.0)
        out = mk.track(d7, capacity=4)
        want = mk.track(d7, mk.Params.default(d7.image_size, fps=7.0), capacity=4)
        np.testing.assert_array_equal(np.asarray(out.map_box), np.asarray(want.map_box))
        other = mk.track(d7, mk.Params.default(d7.image_size, fps=30.0), capacity=4)
        assert not np.array_equal(np.asarray(out.map_box), np.asarray(other.map_box))

    def test_bad_context_config(self):
        with pytest.raises(ValueError, match="context"):
            mk.make_config(4, context=-1)
        with pytest.raises(ValueError, match="context"):
            mk.make_config(4, context=True)
