"""Context objects: the other instances of the query class, and the target's competition with them.

docs/DESIGN.md, "Other instances: context objects", is the specification of this module; its
step numbers are cited below. K context objects live in fixed slots (a slot index is a stable
identity), each one Gaussian in the model's covariance layout with an existence probability.
Per frame the target (object 0, through its hypotheses' association weights) and the context
objects share the detections under mutual exclusion, approximated by loopy belief propagation
(Williams & Lau 2014; Meyer et al. 2018); the target receives one log-message per detection,
λ_i0, which the filter adds to the log-weight of its children updated with detection i.

Knows log-weights, Gaussians through the `Model` interface, and slots; nothing of files.

Example:
    >>> import jax.numpy as jnp
    >>> a = jnp.array([[0.0], [2.0]])  # two objects, one detection
    >>> lam, log_p, log_q = propagate(a, jnp.array([0.0, -1.0]), iters=5)
    >>> bool(lam[0, 0] < 0)  # object 1 explains part of the detection, so object 0 gets less
    True
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from mhekf_jax.core.hypotheses import update_template
from mhekf_jax.core.models import floor_size
from mhekf_jax.core.reductions import batch_last, by_batching

NEG_INF = -jnp.inf
_P_MAX = 1 - 1e-6  # P_D and r are clipped below 1, so log(1 − r P_D) stays finite


class ContextState(NamedTuple):
    """K context objects: mean [K, n], cov in the model layout, log existence [K] (−inf: empty),
    age [K], the frames since the object in the slot was born (0 on its birth frame, −1 for an
    empty slot), so that a slot reused after a deletion is seen to hold a new object, and det
    [K], the detection slot the object took on the latest frame (its update, or the one it was
    born from; −1: missed, or empty). ``template`` [K, D] is each object's unit appearance
    template (zero for an empty slot), present only when the detections carry embeddings
    (issue 23; ``None`` otherwise, so appearance-free runs trace exactly as before)."""

    mean: Float[Array, "K n"]
    cov: Float[Array, "K n n"] | Float[Array, "K 4 3"]
    log_exist: Float[Array, " K"]
    age: Int[Array, " K"]
    det: Int[Array, " K"]
    template: Float[Array, "K D"] | None = None


def empty(model, num: int, dtype, emb_dim: int | None = None) -> ContextState:
    """K empty slots: placeholder mean 0, covariance I, log r = −∞, age −1, det −1, and with
    ``emb_dim`` D zero templates [K, D]."""
    mean, cov = model.empty(num, dtype)
    minus = jnp.full((num,), -1, jnp.int32)
    template = None if emb_dim is None else jnp.zeros((num, emb_dim), dtype)
    return ContextState(mean, cov, jnp.full((num,), NEG_INF, dtype), minus, minus, template)


_ONE_PASS_MINOR = 16
"""The longest minor axis on which `loo_sum` unbatched keeps `_loo_one_pass`: XLA:CPU
vectorises its two-valued reduction there and it is one kernel, where `_loo_masked` is two;
from 24 on it runs 5-10x slower than the plain reductions (docs/performance.md)."""


@functools.partial(jax.custom_jvp, nondiff_argnums=(1,))
def loo_sum(x, axis):
    """Leave-one-out sum of non-negative entries along ``axis``: entry i is the sum of every
    other entry.

    With m the largest entry and r the sum of all but one copy of it, entry i is r where it
    equals m (a tie: the others include the other copies of m) and (r + m) − x_i elsewhere,
    which is at least m ≥ x_i, so no result loses more than M·ε of its own size to
    cancellation (S − x_i directly would lose the small others of a dominant entry). Its
    derivative is that of the sum of the others, Σ_k dx_k − dx_i.

    Two ways to m and r, the same numbers up to the order of the additions, as XLA:CPU runs
    each fast in one setting only (docs/performance.md): under `jax.vmap` (a sweep's
    settings), `_loo_one_pass`'s single two-valued reduction, where plain reductions would go
    to its slower library kernels; unbatched (one sequence), the same on a minor axis of up to
    `_ONE_PASS_MINOR` entries, and beyond it `_loo_masked`'s maximum, then a masked sum and a
    count, plain reductions it vectorises. `jax.custom_batching.custom_vmap` tells the cases
    apart (`mhekf_jax.core.reductions.by_batching`).

    Example:
        >>> loo_sum(jnp.array([1e8, 1.0, 2.0]), 0).tolist()  # 3.0 exactly, not 1e8 + 3 − 1e8
        [3.0, 100000000.0, 100000000.0]
    """
    axis = axis % x.ndim
    plain = _loo_masked if x.shape[-1] > _ONE_PASS_MINOR else _loo_one_pass
    # batched, the batch axis is 0, so ``axis`` moves by 1
    return by_batching(lambda v: plain(v, axis), lambda v: _loo_one_pass(v, axis + 1))(x)


def _loo_masked(x, axis):
    """`loo_sum` by plain reductions: m = max x, then r from the entries below m and the
    number n of copies of m, r = Σ_{x_k < m} x_k + (n − 1) m."""
    top = jnp.max(x, axis, keepdims=True)
    is_top = x == top
    below = jnp.sum(jnp.where(is_top, 0.0, x), axis, keepdims=True)
    rest = below + (jnp.sum(is_top, axis, keepdims=True).astype(x.dtype) - 1) * top
    return jnp.where(is_top, rest, (rest + top) - x)


def _loo_one_pass(x, axis):
    """`loo_sum` in one pass along ``axis``: a reduction whose state is the largest entry so
    far and the sum of the others (combining (m₁, r₁) and (m₂, r₂) gives (max(m₁, m₂),
    r₁ + r₂ + min(m₁, m₂)))."""
    zero = jnp.zeros((), x.dtype)  # (0, 0) is the identity: every entry is non-negative

    def combine(p, q):
        (m1, r1), (m2, r2) = p, q
        return jnp.maximum(m1, m2), r1 + r2 + jnp.minimum(m1, m2)

    top, rest = jax.lax.reduce((x, jnp.zeros_like(x)), (zero, zero), combine, (axis,))
    top, rest = jnp.expand_dims(top, axis), jnp.expand_dims(rest, axis)
    return jnp.where(x == top, rest, (rest + top) - x)


@loo_sum.defjvp
def _loo_sum_jvp(axis, primals, tangents):
    (x,), (dx,) = primals, tangents
    return loo_sum(x, axis), jnp.sum(dx, axis, keepdims=True) - dx


def _scaled_rows(a, b):
    """exp(a − m) [J, M] and exp(b − m) [J] with m_j = max(b_j, max_i a_ji) (b finite): the
    association weights of each object in linear space, scaled so that its largest is 1.
    Every quantity of `propagate` is a ratio within a row, so the scale cancels.

    b_j − m_j is floored at 0.45 · log of the dtype's smallest normal number (−39.3 in
    float32, −319 in float64), so that B_j, every denominator of the messages and its square
    (in their gradients) stay normal numbers. The cost is a dynamic range: a weight more than
    that far above its object's missed state counts as that far, so a message ν saturates at
    e^{39.3} in float32. With `Params.default` the largest m_j − b_j of a frame is 15–20 on
    the MOT15 sequences; only weights beyond the floor differ from the log-space recursion."""
    m = jax.lax.stop_gradient(jnp.maximum(b, jnp.max(a, 1, initial=-jnp.inf)))
    floor = 0.45 * float(np.log(np.finfo(a.dtype).tiny))
    return jnp.exp(a - m[:, None]), jnp.exp(jnp.maximum(b - m, floor)), m


class Messages(NamedTuple):
    """The belief propagation's state in the row-scaled linear space of `propagate`: the
    scaled weights A [J, M] and B [J], the row scales m [J], the last object-to-measurement
    messages ν [J, M] and rest = Σ_{j′≠j} ν_j′i [J, M] (so that l_ij = 1 / (1 + rest_ji))."""

    big_a: Float[Array, "J M"]
    big_b: Float[Array, " J"]
    m: Float[Array, " J"]
    nu: Float[Array, "J M"]
    rest: Float[Array, "J M"]


def _scaled_blocks(a, b):
    """`_scaled_rows` of the row blocks ``a`` = (a¹, a², ...) [J_k, M] and ``b`` = (b¹, b²,
    ...) [J_k], block by block, concatenated: the same numbers as `_scaled_rows` of the
    concatenated rows, since every row is scaled by its own maximum."""
    parts = [_scaled_rows(x, y) for x, y in zip(a, b, strict=True)]
    return tuple(jnp.concatenate(p, 0) for p in zip(*parts, strict=True))


def messages(a, b, iters: int) -> Messages:
    """The N = ``iters`` iterations of `propagate`'s messages on a [J, M] graph.

    ``a`` [J, M] and ``b`` [J], or the same as tuples of row blocks (the filter's target row
    and its objects' rows): the blocks are scaled apart and their exponentials concatenated,
    rather than the concatenated weights exponentiated. The same messages; one sequence at
    K = 16 and M = 32 takes 0.87x the time (benchmarks/results/bench_context_same_vs_b847ae0.md).

    The first iteration is written out (its l⁽⁰⁾ = 1 needs no division: A · 1 is A), the
    other N − 1 run in a `jax.lax.fori_loop`; N = 0, or a frame without detections (M = 0),
    leaves ν = 0 and l = 1."""
    return _messages(a, b, iters, loo_sum)


def _messages(a, b, iters: int, loo) -> Messages:
    """`messages` with the leave-one-out sum ``loo`` (`loo_sum`, or `_loo_one_pass` on the
    settings-minor arrays of `associate`). Objects are axis 0 and detections axis 1 of every
    [J, M] array; trailing axes, if any, are a batch."""
    big_a, big_b, m = (_scaled_blocks if isinstance(a, tuple) else _scaled_rows)(a, b)
    if iters < 1 or big_a.shape[1] == 0:
        return Messages(big_a, big_b, m, jnp.zeros_like(big_a), jnp.zeros_like(big_a))
    b_col = big_b[:, None]

    def one(x):  # x = A · l: the object → measurement messages, then the rest of each column
        nu = big_a / (b_col + loo(x, 1))
        return nu, loo(nu, 0)

    nu, rest = one(big_a)
    nu, rest = jax.lax.fori_loop(
        1, iters, lambda _, c: one(big_a * (1.0 / (1.0 + c[1]))), (nu, rest)
    )
    return Messages(big_a, big_b, m, nu, rest)


def propagate(a, b, iters: int):
    """Loopy belief propagation for the association marginals (DESIGN "Other instances" step 4).

    The messages of DESIGN step 4 in linear space (Williams & Lau 2014's own form): with
    A_ji = exp(a_ji − m_j) and B_j = exp(b_j − m_j), m_j the row's largest weight,
    ν_ji = A_ji / (B_j + Σ_{i′≠i} A_ji′ l_i′j) and l_ij = 1 / (1 + Σ_{j′≠j} ν_j′i), l⁽⁰⁾ = 1;
    λ = log l. The same numbers as the log-space recursion (ν = exp(ν_log − ...) is invariant
    to the row scale), but an iteration has no exponential or logarithm, which made BP most of
    a context object's cost; the leave-one-out sums are `loo_sum`. Every denominator is at
    least B_j, which `_scaled_rows` keeps a normal number, so messages stay finite.

    Args:
        a: [J, M] log association weights of object j and detection i (ratios to clutter).
        b: [J] log weight of object j taking no detection (finite).
        iters: N, the number of iterations (static).

    Returns:
        ``(lam, log_p, log_q)``: the measurement-to-object log-messages λ [J, M] (the filter
        uses row 0, the target's), the objects' log marginals [J, M + 1] (detections, then the
        missed state last), and log q [M], the log probability that detection i is no object's.
    """
    return marginals(a, b, messages(a, b, iters))


def beliefs(msg: Messages):
    """``(x, z)``: x = A·l [J, M] and z = B + Σ_i x_ji [J] at the messages ``msg``, object j's
    association beliefs in the row-scaled linear space of `propagate` (p_ji = x_ji / z_j, its
    missed state B_j / z_j)."""
    return _beliefs(msg.big_a, msg.big_b, 1.0 / (1.0 + msg.rest))


def _beliefs(big_a, big_b, lin):
    """`beliefs` from the scaled weights and the measurement-to-object messages l [J, M]."""
    x = big_a * lin
    return x, big_b + jnp.sum(x, 1)


def log_messages(rest):
    """λ = log l = −log(1 + rest) of `Messages`' ``rest``, or of any rows of it (the filter
    needs only the target's, row 0)."""
    return -jnp.log1p(rest)


def log_unexplained(msg: Messages):
    """log q [M] = −log(1 + Σ_j ν_ji): the log probability that detection i is no object's."""
    return -jnp.log1p(jnp.sum(msg.nu, 0))


def marginals(a, b, msg: Messages):
    """`propagate`'s outputs ``(lam, log_p, log_q)`` from its `messages`."""
    lam = log_messages(msg.rest)
    log_total = jnp.log(beliefs(msg)[1])[:, None]
    m = msg.m[:, None]  # log A_ji = a_ji − m_j and log B_j = b_j − m_j, exactly
    log_p = jnp.concatenate([a - m + lam - log_total, b[:, None] - m - log_total], 1)
    return lam, log_p, log_unexplained(msg)


class Choice(NamedTuple):
    """Each object's hard association (DESIGN "Other instances" step 6): ``det`` [J], its most
    probable detection (the first among ties; M, the missed state, only where that is more
    probable than every detection), and ``p_miss`` [J], the probability that it took none."""

    det: Int[Array, " J"]
    p_miss: Float[Array, " J"]


def choose(msg: Messages) -> Choice:
    """The `Choice` of every object at the messages ``msg``: the argmax of its marginals
    (`marginals`' log p_j, missed last), taken on the `beliefs` x_j and B_j, which are
    e^{m_j + log z_j} times them (no logarithm per edge, and a first index by a minimum rather
    than an argmax's two-valued reduction)."""
    x, z = beliefs(msg)
    num_m = x.shape[1]
    if num_m == 0:
        return Choice(jnp.zeros(z.shape, jnp.int32), msg.big_b / z)
    top = jnp.max(x, 1)
    slot = jnp.arange(num_m).reshape((num_m,) + (1,) * (x.ndim - 2))  # axis 1 of x
    first = jnp.min(jnp.where(x == top[:, None], slot, num_m), 1)
    return Choice(jnp.where(top >= msg.big_b, first, num_m), msg.big_b / z)


def bethe_log_evidence(a, b, lam, log_q, used):
    """The Bethe log partition function of the association at the messages λ (issue 22).

    docs/DESIGN.md, "The frame's evidence": Σ_j log z_j + Σ_i log z_i + Σ_j Σ_i (D_ji − log z_j)
    over the used detections i, with log z_j = logaddexp(b_j, LSE_i(a_ji + λ_ij)),
    log z_i = −log q_i and D_ji = logaddexp(b_j, LSE_{i′≠i}(a_ji′ + λ_i′j)) (so that
    D_ji − log z_j = log(1 − p_ji) without cancellation: the ratio of two sums of `loo_sum`
    in the linear, row-scaled space of `propagate`). Exact on a tree.

    Args:
        a: [J, M] log association weights; b: [J] log weights of the missed state.
        lam: [J, M] the measurement-to-object log-messages of `propagate`.
        log_q: [M] of `propagate`; used: [M] bool.

    Example:
        >>> a, b = jnp.array([[1.0]]), jnp.array([0.5])
        >>> lam, _, log_q = propagate(a, b, iters=3)
        >>> e = bethe_log_evidence(a, b, lam, log_q, jnp.array([True]))
        >>> abs(float(e) - float(jnp.logaddexp(1.0, 0.5))) < 1e-6  # exact: e^a + e^b
        True
    """
    if a.shape[1] == 0:
        return jnp.sum(b)  # every object misses
    big_a, big_b, m = _scaled_rows(a, b)  # in linear space, as `propagate`
    return _bethe(*_beliefs(big_a, big_b, jnp.exp(lam)), big_b, m, log_q, used)


def bethe_of_messages(a, b, msg: Messages, log_q, used, loo=loo_sum):
    """`bethe_log_evidence` at `messages` ``msg`` (``log_q`` of `log_unexplained`), from their
    `beliefs` rather than from λ: no second scaling of the rows and no exponential per edge.
    ``loo``: the leave-one-out sum (`_loo_one_pass` on the settings-minor arrays of
    `associate`, whose trailing axes are a batch)."""
    if a.shape[1] == 0:
        return jnp.sum(b, 0)
    return _bethe(*beliefs(msg), msg.big_b, msg.m, log_q, used, loo)


def _bethe(x, z, big_b, m, log_q, used, loo=loo_sum):
    """The sums of `bethe_log_evidence` from the `beliefs` x, z (row-scaled linear space).

    Row j's terms log z_j + Σ_i log(1 − p_ji) are one logarithm of z_j Π_i (1 − p_ji), not
    M + 1: the product cannot underflow, since at most one p_ji exceeds ½ (Σ_i p_ji ≤ 1), so
    the others keep Π ≥ e^{−2} (log(1 − p) ≥ −2p there), and that one's 1 − p_ji =
    (z_j − x_ji) / z_j ≥ B_j / z_j, with B_j ≥ e^{−39.3} (`_scaled_rows`); z_j Π_i (1 − p_ji)
    ≥ e^{−41.3}, a normal number in float32."""
    rest = big_b[:, None] + loo(x, 1)  # z_j − x_ji = z_j (1 − p_ji), without cancellation
    keep = jnp.prod(jnp.where(used[None, :], rest / z[:, None], 1.0), 1)
    log_z = jnp.sum(m, 0) + jnp.sum(jnp.log(z * keep), 0)
    return log_z + jnp.sum(jnp.where(used, -log_q, 0.0), 0)


class Association(NamedTuple):
    """What a frame's filter takes from the belief propagation (`associate`): λ of row 0
    [M] (the target's λ_i0 when row 0 is the target), log q [M] (`log_unexplained`), the
    Bethe log evidence (`bethe_of_messages`) and every row's `Choice`."""

    lam0: Float[Array, " M"]
    log_q: Float[Array, " M"]
    bethe: Float[Array, ""]
    choice: Choice


def associate(weights, args, used, iters: int) -> Association:
    """The frame's `Association`: the `messages` of the rows ``(a, b) = weights(*args)``
    (a [J, M] and b [J], or tuples of row blocks of them), then log q, the Bethe evidence,
    the choices and λ of row 0.

    Two ways to the same numbers, up to the order of the additions
    (`mhekf_jax.core.reductions.batch_last`): on one sequence as written; under `jax.vmap`
    (a sweep's settings) with the settings as the last axis of every array, ``weights``
    included, so that the rows' sums, along the detections and along the objects, run
    across settings in vector lanes rather than along rows of 16 entries, and the weights
    are computed where they are used rather than transposed (a sweep at K = 16 takes 0.80x
    the time per setting-frame, docs/performance.md). So ``weights`` must work on arrays
    with trailing batch axes: elementwise maths that broadcasts from the right, as
    `association_weights` and `mhekf_jax.core.blocks.log_likelihood` do. ``iters`` and
    ``weights`` are static."""
    return _associate(weights, tuple(args), used, iters)


def _associate_rows(weights, args, used, iters: int, loo) -> Association:
    """`associate` with the leave-one-out sum ``loo``."""
    a, b = weights(*args)
    msg = _messages(a, b, iters, loo)
    log_q = log_unexplained(msg)
    b_all = jnp.concatenate(b, 0) if isinstance(b, tuple) else b
    bethe = bethe_of_messages(msg.big_a, b_all, msg, log_q, used, loo)
    return Association(log_messages(msg.rest[0]), log_q, bethe, choose(msg))


_MINOR_SETTINGS = 32
"""The fewest settings of one `jax.vmap` that `associate` runs as the minor axis: a sweep of
32 and more gains (K = 16, M = 16: 0.84x at 32, 0.78x at 64, 0.80x at 256 settings), 16 are
level (0.99x) and the 18 of the sequence-level choice lost in `track_objects_adaptive`
(K = 32: 1.19x), which so keeps the settings leading (docs/performance.md). A performance
choice only: both ways give the same numbers up to the order of the additions."""


def _rows_with(weights, iters: int, loo):
    return functools.partial(_associate_rows, weights, iters=iters, loo=loo)


@functools.partial(jax.custom_jvp, nondiff_argnums=(0, 3))
def _associate(weights, args, used, iters: int) -> Association:
    one, minor = _rows_with(weights, iters, loo_sum), _rows_with(weights, iters, _loo_one_pass)
    return batch_last(one, minor, _MINOR_SETTINGS)(args, used)


@_associate.defjvp
def _associate_jvp(weights, iters, primals, tangents):  # the plain path's derivative
    return jax.jvp(_rows_with(weights, iters, loo_sum), primals, tangents)


def association_weights(
    log_exist, log_lik, d2, used, log_odds, log_clutter, detect_prob, gate, app=None
):
    """a_ji and b_j of the context objects (DESIGN "Other instances" step 3).

    Elementwise with broadcasting from the right, so that it runs on arrays with trailing
    batch axes too (`associate`).

    Args:
        log_exist: [K] the *predicted* objects' log existence (log r̄, already times P_S).
        log_lik, d2: [K, M] log N_ji and d²_ji.
        used: [M]; log_odds: [M] o_i = log γ_i − log(1 − γ_i); log_clutter: [M] log κ_i.
        detect_prob, gate: `Params`' P_D and gate.
        app: [K, M] the appearance term A_ji = ``appearance_weight`` · cos(T_j, ê_i) of
            objects with templates (`appearance_scores`; 0 for a zero template or
            embedding), added to a_ji as the target's children get it; None adds nothing.
    """
    p_d = jnp.clip(detect_prob, 0.0, _P_MAX)
    r = jnp.minimum(jnp.exp(log_exist), _P_MAX)
    ok = used[None, :] & ~(d2 > gate) & jnp.isfinite(log_exist)[:, None]
    a = log_exist[:, None] + jnp.log(p_d) + log_odds + log_lik - log_clutter
    if app is not None:
        a = a + app
    return jnp.where(ok, a, NEG_INF), jnp.log1p(-r * p_d)


def patience_factor(age, params):
    """g(a) = 1 / (1 + a·dt / τ), τ = ``context_patience``, of each object's age a [K] (frames
    since birth before this frame; an empty slot's −1 counts as 0): the factor by which the
    two per-frame erosions of a context object's existence shrink with its age (DESIGN
    "Objects that wait"). 1 for a newborn (a = 0) and for every age when τ = inf."""
    a = jnp.maximum(age, 0).astype(params.dt.dtype)
    return 1.0 / (1.0 + a * params.dt / params.context_patience)


def predict(ctx: ContextState, model, params):
    """Step 1: predict every slot with the model; log r̄ = log P_S(a) + log r, with the
    age-dependent survival P_S(a) = 1 − (1 − P_S)·g(a) of `patience_factor` (exactly P_S
    when ``context_patience`` is inf)."""
    mean, cov = model.predict(ctx.mean, ctx.cov, params)
    p_s = params.context_survival
    g = patience_factor(ctx.age, params)
    log_s = jnp.where(jnp.isinf(params.context_patience), jnp.log(p_s), jnp.log1p(-(1 - p_s) * g))
    log_r = jnp.where(jnp.isfinite(ctx.log_exist), ctx.log_exist + log_s, NEG_INF)
    return ctx._replace(mean=mean, cov=cov, log_exist=log_r)


def update(
    ctx_bar: ContextState,
    innov,
    y,
    starts,
    choice: Choice,
    log_q,
    model,
    params,
    births=True,
    emb=None,
):
    """Steps 6 and 7: each object's hard update, existence, deletion, then births.

    Args:
        ctx_bar: predicted objects; innov: their innovation (leading axis K).
        y: [M, 4] detection boxes (zeros where unused); starts: [M] the used detections
            that may start an object (all used ones but the second stage's low-score ones).
        choice: the objects' `Choice` (leading axis K; `choose`); log_q: [M], the
            detections' `log_unexplained`.
        births: traced bool, False on a frame where the target itself is born (it has no
            active slot, so it claims no detection and every one would look unexplained).
        emb: [M, D] unit embeddings (zeros where unused), or None. With templates: an object
            that takes detection i gets normalise((1 − ρ)·T_j + ρ·ê_i) (ρ = ``template_rate``),
            a missed one keeps T_j, a newborn starts at ê_i, a deleted slot is zeroed.
    """
    num_k = ctx_bar.log_exist.shape[0]
    num_m = y.shape[0]
    dtype = ctx_bar.mean.dtype
    alive = jnp.isfinite(ctx_bar.log_exist)
    empty_mean, empty_cov = model.empty(num_k, dtype)

    # 6. hard update with the most probable association (first among ties, missed last)
    choice, p_miss = choice.det, choice.p_miss
    takes = alive & (choice < num_m)
    if num_m > 0:
        y_sel = y[jnp.clip(choice, 0, num_m - 1)]
    else:
        y_sel = jnp.zeros((num_k, 4), dtype)
    upd_mean = model.update_mean(ctx_bar.mean, innov, y_sel)
    mean = jnp.where(takes[:, None], upd_mean, ctx_bar.mean)
    cov = jnp.where(_expand(takes, ctx_bar.cov), innov.cov_post, ctx_bar.cov)
    # JIPDA existence: r = (1 − p∅) + p∅ · r̄ L / (1 − r̄ + r̄ L), the miss's likelihood ratio
    # L = (1 − P_D)^g(a) (DESIGN "Objects that wait"; with τ = inf, L = 1 − P_D: the form
    # r̄ (1 − P_D) / (1 − r̄ P_D), bit for bit)
    p_d = jnp.clip(params.detect_prob, 0.0, _P_MAX)
    r_bar = jnp.minimum(jnp.exp(ctx_bar.log_exist), _P_MAX)
    lr = jnp.exp(patience_factor(ctx_bar.age, params) * jnp.log1p(-p_d))
    r = (1 - p_miss) + jnp.where(
        jnp.isinf(params.context_patience),
        p_miss * r_bar * (1 - p_d) / (1 - r_bar * p_d),
        p_miss * r_bar * lr / (1 - r_bar + r_bar * lr),
    )
    keep = alive & (r >= params.context_death)
    log_r = jnp.where(keep, jnp.log(jnp.where(keep, r, 1.0)), NEG_INF)
    age = jnp.where(keep, ctx_bar.age + 1, -1)
    det = jnp.where(keep & takes, choice, -1)
    template = ctx_bar.template  # present only with embeddings (`empty`), so emb is given
    has_app = template is not None
    if has_app and num_m > 0:
        rate = params.template_rate.astype(dtype)
        upd = update_template(template, emb[jnp.clip(choice, 0, num_m - 1)], rate)
        template = jnp.where(takes[:, None], upd, template)

    # 7. births: the n-th best unexplained detection fills the n-th free slot
    if num_m > 0:
        free = ~keep
        cand = starts & (log_q >= jnp.log(params.context_birth_threshold))
        # a candidate's place: the candidates with a larger log q_i, or an equal one and a
        # lower slot, come first (a stable descending order, without a sort)
        idx = jnp.arange(num_m)
        ahead = (log_q[None, :] > log_q[:, None]) | (
            (log_q[None, :] == log_q[:, None]) & (idx[None, :] < idx[:, None])
        )  # [i, j]: j is ahead of i
        place = jnp.sum(ahead & cand[None, :], 1)
        n_cand = jnp.sum(cand)
        # the n-th free slot: the free slots up to this one, by a comparison rather than a
        # cumulative sum (a windowed reduction, a kernel of its own on XLA:CPU)
        slot = jnp.arange(num_k)
        rank = jnp.sum(free[None, :] & (slot[None, :] <= slot[:, None]), 1) - 1
        born = free & (rank < n_cand) & births
        match = cand[None, :] & (place[None, :] == rank[:, None])  # at most one per row
        src = jnp.sum(jnp.where(match, idx[None, :], 0), 1)  # [K]: that one, else 0
        born_mean, born_cov = model.birth(y[src], params)
        mean = jnp.where(born[:, None], born_mean, mean)
        cov = jnp.where(_expand(born, cov), born_cov, cov)
        log_r = jnp.where(born, jnp.log(params.context_birth).astype(dtype), log_r)
        age = jnp.where(born, 0, age)
        det = jnp.where(born, src, det)
        if has_app:
            template = jnp.where(born[:, None], emb[src], template)
        keep = keep | born
    mean = jnp.where(keep[:, None], mean, empty_mean)
    cov = jnp.where(_expand(keep, cov), cov, empty_cov)
    if has_app:
        template = jnp.where(keep[:, None], template, 0.0)
    return ContextState(mean, cov, log_r, age.astype(jnp.int32), det.astype(jnp.int32), template)


def outputs(ctx: ContextState, model):
    """Step 8: boxes h(μ_j) [K, 4] (NaN for empty slots), existence r_j [K] (0 if empty),
    age [K] and det [K] (−1 if empty)."""
    boxes, _ = model.observe(ctx.mean, ctx.cov)
    boxes = floor_size(boxes)  # a reported box keeps a positive size
    alive = jnp.isfinite(ctx.log_exist)
    nan = jnp.asarray(jnp.nan, boxes.dtype)
    exist = jnp.where(alive, jnp.exp(ctx.log_exist), 0.0)
    age = jnp.where(alive, ctx.age, -1)
    return jnp.where(alive[:, None], boxes, nan), exist, age, jnp.where(alive, ctx.det, -1)


def _expand(mask, like):
    return mask.reshape((-1,) + (1,) * (like.ndim - 1))
