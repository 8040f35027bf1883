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

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, Int

from mhekf_jax.core.hypotheses import appearance_scores, logsumexp, update_template
from mhekf_jax.core.models import floor_size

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


def loo_lse(x, axis):
    """Leave-one-out logsumexp: entry i is the logsumexp of every other entry along ``axis``.

    m + log(S − e_i) with m the largest entry, e = exp(x − m) and S = Σ e: one max, one sum.
    The subtraction is exact except at the largest entry itself, where S − 1 loses the others'
    share below the float resolution at 1 (≈ 1e−7 in float32): the result is then −∞ or
    slightly off, where the true value is below m − 16. In the messages of `propagate` it is
    always added to b_j ≥ log(1 − P_D) or to 0, next to which such a term is invisible.
    −∞ where every other entry is −∞.

    Example:
        >>> import numpy as np
        >>> np.round(np.exp(loo_lse(jnp.log(jnp.array([1.0, 2.0, 3.0])), 0)), 5).tolist()
        [5.0, 4.0, 3.0]
    """
    m = _finite_or_zero(jax.lax.stop_gradient(jnp.max(x, axis, keepdims=True)))
    e = jnp.exp(x - m)
    rest = jnp.sum(e, axis, keepdims=True) - e
    pos = rest > 0
    return jnp.where(pos, jnp.log(jnp.where(pos, rest, 1.0)) + m, NEG_INF)


def _finite_or_zero(m):
    return jnp.where(jnp.isfinite(m), m, 0.0)


def propagate(a, b, iters: int):
    """Loopy belief propagation for the association marginals (DESIGN "Other instances" step 4).

    Args:
        a: [J, M] log association weights of object j and detection i (ratios to clutter).
        b: [J] log weight of object j taking no detection (finite).
        iters: N, the number of iterations (static).

    Returns:
        ``(lam, log_p, log_q)``: the measurement-to-object log-messages λ [J, M] (the filter
        uses row 0, the target's), the objects' log marginals [J, M + 1] (detections, then the
        missed state last), and log q [M], the log probability that detection i is no object's.
    """
    num_j, num_m = a.shape
    lam0 = jnp.zeros_like(a)
    if num_m == 0:
        log_p = jnp.zeros((num_j, 1), a.dtype)
        return lam0, log_p, jnp.zeros((0,), a.dtype)
    b_col = b[:, None]

    def messages(lam):
        nu = a - jnp.logaddexp(b_col, loo_lse(a + lam, 1))  # object → measurement
        lam = -jnp.logaddexp(0.0, loo_lse(nu, 0))  # measurement → object
        return nu, lam

    def body(_, carry):
        return messages(carry[1])

    nu, lam = jax.lax.fori_loop(0, iters, body, (jnp.full_like(a, NEG_INF), lam0))
    x = a + lam
    total = jnp.logaddexp(b, logsumexp(x, 1))[:, None]
    log_p = jnp.concatenate([x - total, b_col - total], 1)
    log_q = -jnp.logaddexp(0.0, logsumexp(nu, 0))
    return lam, log_p, log_q


def bethe_log_evidence(a, b, lam, log_q, used):
    """The Bethe log partition function of the association at the messages λ (issue 22).

    docs/DESIGN.md, "The frame's evidence": Σ_j log z_j + Σ_i log z_i + Σ_j Σ_i (D_ji − log z_j)
    over the used detections i, with log z_j = logaddexp(b_j, LSE_i(a_ji + λ_ij)),
    log z_i = −log q_i and D_ji = logaddexp(b_j, LSE_{i′≠i}(a_ji′ + λ_i′j)) (so that
    D_ji − log z_j = log(1 − p_ji) without cancellation). Exact on a tree.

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
    x = a + lam
    log_zj = jnp.logaddexp(b, logsumexp(x, 1))  # [J]
    d = jnp.logaddexp(b[:, None], loo_lse(x, 1))  # [J, M]
    per_edge = jnp.where(used[None, :], d - log_zj[:, None], 0.0)
    return jnp.sum(log_zj) + jnp.sum(jnp.where(used, -log_q, 0.0)) + jnp.sum(per_edge)


def association_weights(
    ctx: ContextState, log_lik, d2, used, log_odds, log_clutter, params, emb=None
):
    """a_ji and b_j of the context objects (DESIGN "Other instances" step 3).

    Args:
        ctx: the *predicted* context objects (log existence r̄ already times P_S).
        log_lik, d2: [K, M] log N_ji and d²_ji.
        used: [M]; log_odds: [M] o_i = log γ_i − log(1 − γ_i); log_clutter: [M] log κ_i.
        emb: [M, D] unit embeddings of the used detections (zeros elsewhere), or None. With
            templates, a_ji gains the appearance term A_ji = ``appearance_weight`` ·
            cos(T_j, ê_i), as the target's children do (0 for a zero template or embedding).
    """
    p_d = jnp.clip(params.detect_prob, 0.0, _P_MAX)
    r = jnp.minimum(jnp.exp(ctx.log_exist), _P_MAX)
    ok = used[None, :] & ~(d2 > params.gate) & jnp.isfinite(ctx.log_exist)[:, None]
    a = ctx.log_exist[:, None] + jnp.log(p_d) + log_odds + log_lik - log_clutter
    if emb is not None and ctx.template is not None:
        a = a + appearance_scores(ctx.template, emb, params.appearance_weight)
    return jnp.where(ok, a, NEG_INF), jnp.log1p(-r * p_d)


def predict(ctx: ContextState, model, params):
    """Step 1: predict every slot with the model; log r̄ = log P_S + log r."""
    mean, cov = model.predict(ctx.mean, ctx.cov, params)
    log_r = jnp.where(
        jnp.isfinite(ctx.log_exist), ctx.log_exist + jnp.log(params.context_survival), NEG_INF
    )
    return ctx._replace(mean=mean, cov=cov, log_exist=log_r)


def update(
    ctx_bar: ContextState, innov, y, starts, log_p, log_q, model, params, births=True, emb=None
):
    """Steps 6 and 7: each object's hard update, existence, deletion, then births.

    Args:
        ctx_bar: predicted objects; innov: their innovation (leading axis K).
        y: [M, 4] detection boxes (zeros where unused); starts: [M] the used detections
            that may start an object (all used ones but the second stage's low-score ones).
        log_p: [K, M + 1] context marginals (missed last); log_q: [M].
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
    choice = jnp.argmax(log_p, axis=1)
    takes = alive & (choice < num_m)
    if num_m > 0:
        y_sel = y[jnp.clip(choice, 0, num_m - 1)]
    else:
        y_sel = jnp.zeros((num_k, 4), dtype)
    upd_mean = model.update_mean(ctx_bar.mean, innov, y_sel)
    mean = jnp.where(takes[:, None], upd_mean, ctx_bar.mean)
    cov = jnp.where(_expand(takes, ctx_bar.cov), innov.cov_post, ctx_bar.cov)
    # JIPDA existence: r = (1 − p∅) + p∅ · r̄ (1 − P_D) / (1 − r̄ P_D)
    p_d = jnp.clip(params.detect_prob, 0.0, _P_MAX)
    r_bar = jnp.minimum(jnp.exp(ctx_bar.log_exist), _P_MAX)
    p_miss = jnp.exp(log_p[:, -1])
    r = (1 - p_miss) + p_miss * r_bar * (1 - p_d) / (1 - r_bar * p_d)
    keep = alive & (r >= params.context_death)
    log_r = jnp.where(keep, jnp.log(jnp.where(keep, r, 1.0)), NEG_INF)
    age = jnp.where(keep, ctx_bar.age + 1, -1)
    det = jnp.where(keep & takes, choice, -1)
    template = ctx_bar.template
    has_app = template is not None
    if has_app:
        e = emb if emb is not None and num_m > 0 else jnp.zeros((num_m, template.shape[1]), dtype)
        if num_m > 0:
            e_sel = e[jnp.clip(choice, 0, num_m - 1)]
            rate = params.template_rate.astype(dtype)
            template = jnp.where(takes[:, None], update_template(template, e_sel, rate), template)

    # 7. births: the n-th best unexplained detection fills the n-th free slot
    if num_m > 0:
        free = ~keep
        cand = starts & (log_q >= jnp.log(params.context_birth_threshold))
        key = jnp.where(cand, log_q, NEG_INF)
        order = jnp.argsort(-key, stable=True)
        n_cand = jnp.sum(cand)
        rank = jnp.cumsum(free) - 1
        born = free & (rank < n_cand) & births
        y_born = y[order[jnp.clip(rank, 0, num_m - 1)]]
        born_mean, born_cov = model.birth(y_born, params)
        mean = jnp.where(born[:, None], born_mean, mean)
        cov = jnp.where(_expand(born, cov), born_cov, cov)
        log_r = jnp.where(born, jnp.log(params.context_birth).astype(dtype), log_r)
        age = jnp.where(born, 0, age)
        src = order[jnp.clip(rank, 0, num_m - 1)]
        det = jnp.where(born, src, det)
        if has_app:
            template = jnp.where(born[:, None], e[src], template)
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
