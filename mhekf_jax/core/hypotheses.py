"""Hypothesis bookkeeping in fixed-size arrays (SPEC §3 steps 3–5, birth; §7 ordering).

Knows log-weights, flat child indices and slots; knows nothing of Gaussians, files or video.
Children are flattened parent-major (the parents are the H slots, or with R motion
regimes the H·R virtual parents of `mhekf_jax.core.filter`). Birth children (one per
detection, only when no slot is active) are appended after the regular children; the two
sets are never alive together, so one `top_k` serves both and each keeps its SPEC order.

N-scan pruning (paper Fig. 4; off unless ``FilterConfig.n_scan`` = N > 0): every slot carries
its ancestor slot ids for the last N frames, ``ancestors`` [H, N] (newest first, -1 before its
trajectory began). Before the top-k, the candidates whose ancestor N frames back differs from
the best candidate's are dropped (`n_scan_allowed`); the rest are pruned as usual and
renormalised, so the freed capacity goes to the best hypothesis's family.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from mhekf_jax.core.reductions import by_batching, max_along, sum_along
from mhekf_jax.core.topk import top_k

NEG_INF = -jnp.inf


def children_per_parent(num_det: int, assoc: str) -> int:
    """B: pda → M updated + 1 predict-only; paper → M (true, false) pairs + 1 "none"."""
    return num_det + 1 if assoc == "pda" else 2 * num_det + 1


def score_terms(scores):
    """log γ and log(1 − γ), γ = clip(s, 1e−6, 1 − 1e−6) (SPEC §3 step 3)."""
    gamma = jnp.clip(scores, 1e-6, 1 - 1e-6)
    return jnp.log(gamma), jnp.log1p(-gamma)


def child_log_weights(
    log_w, log_lik, d2, used, scores, gate, log_clutter, assoc: str, appearance=None
):
    """Unnormalised log-weights of all regular children, flat [H·B], parent-major.

    Args:
        log_w: [H] parent log-weights (−inf for empty slots).
        log_lik: [H, M] log N(y_i; ŷ_k, S_k).
        d2: [H, M] Mahalanobis² of each (parent, detection).
        used: [M] detection used (valid and above threshold).
        scores: [M] raw scores.
        gate: scalar gate on d²; log_clutter: log κ, a scalar or per detection [M] (the
            effective clutter of docs/DESIGN.md "Other instances" step 5).
        assoc: "pda" or "paper" (static).
        appearance: optional [H, M] term added to every updated child's log-weight
            (λ·cos(template_k, e_i), see `appearance_scores`); None adds nothing.
    """
    num_h, num_m = log_lik.shape
    log_g, log_1mg = score_terms(scores)
    parent = log_w[:, None]
    if assoc == "pda":
        upd = pda_updated(log_w, log_lik, d2, used, scores, gate, log_clutter, appearance)
        return pda_children(upd, log_w)
    lik_ratio, ok = _lik_ratio(log_lik, d2, used, gate, log_clutter, appearance)
    true = jnp.where(ok, parent + log_g[None, :] + lik_ratio, NEG_INF)
    false = jnp.where(used[None, :], parent + log_1mg[None, :], NEG_INF)
    pairs = jnp.stack([true, false], axis=-1).reshape(num_h, 2 * num_m)
    none = jnp.where(jnp.any(used), NEG_INF, parent)
    return jnp.concatenate([pairs, none], axis=1).reshape(-1)


def _lik_ratio(log_lik, d2, used, gate, log_clutter, appearance):
    """L_ki (+ the appearance term) [H, M] and which (parent, detection) pairs may update."""
    lik_ratio = log_lik - log_clutter  # L_ki
    if appearance is not None:
        lik_ratio = lik_ratio + appearance
    return lik_ratio, used[None, :] & ~(d2 > gate)


def pda_children(updated, log_w):
    """The flat ``"pda"`` children [H·(M + 1)], parent-major: each parent's M updated
    children ``updated`` [H, M], then its missed child (ℓ_k itself)."""
    return jnp.concatenate([updated, log_w[:, None]], axis=1).reshape(-1)


def pda_updated(log_w, log_lik, d2, used, scores, gate, log_clutter, appearance):
    """[H, M] log-weights of the ``"pda"`` updated children: ℓ_k + o_i + L_ki (−inf if gated)."""
    log_g, log_1mg = score_terms(scores)
    lik_ratio, ok = _lik_ratio(log_lik, d2, used, gate, log_clutter, appearance)
    return jnp.where(ok, log_w[:, None] + (log_g - log_1mg)[None, :] + lik_ratio, NEG_INF)


@functools.partial(jax.custom_jvp, nondiff_argnums=(1,))
def logsumexp(x, axis):
    """logsumexp along ``axis``; −∞ (not NaN, with finite gradients) where every entry is −∞.

    Unbatched, its maximum and sum are `mhekf_jax.core.reductions`' folded ones (one kernel
    each on XLA:CPU over an axis longer than 32, the 48 virtual parents of three regimes);
    under `jax.vmap` (a sweep's settings) the plain reductions, which XLA:CPU does not rewrite
    there and which run faster than the folded slices of a batched array
    (docs/performance.md). Its derivative is Σ_i e^{x_i − out} dx_i (0 where out = −∞)."""
    axis = axis % x.ndim
    plain = functools.partial(_logsumexp, sum_fn=jnp.sum, max_fn=jnp.max)
    folded = functools.partial(_logsumexp, sum_fn=sum_along, max_fn=max_along)
    return by_batching(lambda v: folded(v, axis), lambda v: plain(v, axis + 1))(x)


def _logsumexp(x, axis, sum_fn, max_fn):
    m = max_fn(x, axis, keepdims=True)
    m = jnp.where(jnp.isfinite(m), m, 0.0)
    s = sum_fn(jnp.exp(x - m), axis, keepdims=True)
    pos = s > 0
    out = jnp.where(pos, jnp.log(jnp.where(pos, s, 1.0)) + m, NEG_INF)
    return jnp.squeeze(out, axis)


def _lse_tangent(x, dx, out, axis=None):
    """The tangent of a logsumexp ``out`` of ``x`` along ``axis`` (None: every entry):
    Σ_i e^{x_i − out} dx_i, the softmax, 0 where every entry is −∞ (never NaN)."""
    o = out if axis is None else jnp.expand_dims(out, axis)
    fin = jnp.isfinite(o)
    w = jnp.where(fin, jnp.exp(x - jnp.where(fin, o, 0.0)), 0.0)
    return jnp.sum(w * dx, axis)


@logsumexp.defjvp
def _logsumexp_jvp(axis, primals, tangents):
    (x,), (dx,) = primals, tangents
    out = logsumexp(x, axis)
    return out, _lse_tangent(x, dx, out, axis)


def unit(x, axis=-1):
    """x / ‖x‖ along ``axis``; exactly 0 where ‖x‖ = 0, and its gradient there 0 (never NaN:
    the square root only sees positive sums)."""
    sq = jnp.sum(x * x, axis=axis, keepdims=True)
    ok = sq > 0
    return jnp.where(ok, x / jnp.sqrt(jnp.where(ok, sq, 1.0)), 0.0)


def appearance_scores(template, emb, weight):
    """[H, M] λ·cos(template_k, ê_i) for unit (or zero) templates [H, D] and embeddings [M, D].

    A zero template or embedding has cosine 0 (the term is then 0, not NaN).
    """
    return weight * (template @ emb.T)


def update_template(template, emb, rate):
    """normalise((1 − ρ)·template + ρ·ê) row by row ([..., D]; a zero template gives ê)."""
    return unit((1 - rate) * template + rate * emb)


def children_log_total(a_det, lam, log_w, born_c):
    """Z = logsumexp of every ``"pda"`` child from per-detection sums, without the flat
    [V·(M + 1) + M] candidate vector: the children updated with detection i sum to
    e^{a_0i + λ_i0} (``a_det``: the target's association row a_0i, the logsumexp over the
    parents of `pda_updated`, whose terms are the children's less the target's message
    λ_i0, DESIGN "Other instances" steps 3 and 5), the missed children are the parents' ℓ_k,
    the births ``born_c``. M + V + M exponentials instead of V·(M + 1) + M; the same Z up
    to rounding."""
    return safe_logsumexp(jnp.concatenate([a_det + lam, log_w, born_c]))


def birth_log_weights(used, scores, any_active):
    """[M] birth children: log γ_i of used detections, only while no slot is active."""
    log_g, _ = score_terms(scores)
    return jnp.where(used & ~any_active, log_g, NEG_INF)


@jax.custom_jvp
def safe_logsumexp(x):
    """logsumexp that returns −inf (not NaN) when every entry is −inf, with the softmax as
    its derivative there too (0, where log 0's own derivative would give NaN)."""
    m = jnp.max(x, initial=NEG_INF)
    m_safe = jnp.where(jnp.isfinite(m), m, 0.0)
    return jnp.log(jnp.sum(jnp.exp(x - m_safe))) + m_safe


@safe_logsumexp.defjvp
def _safe_logsumexp_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    out = safe_logsumexp(x)
    return out, _lse_tangent(x, dx, out)


class Selection(NamedTuple):
    log_weight: jnp.ndarray  # [H] renormalised survivors, −inf for empty
    index: jnp.ndarray  # [H] flat child index of each survivor
    keep: jnp.ndarray  # [H] bool
    log_evidence: jnp.ndarray  # Z = logsumexp of all children (−inf if none)


def normalise_and_prune(
    c,
    capacity: int,
    max_hypotheses,
    prune_threshold,
    allowed=None,
    topk: str = "xla",
    log_total=None,
) -> Selection:
    """SPEC §3 steps 4–5: normalise, top-k, threshold (always keep the best), renormalise.

    `top_k` (``lax.top_k``'s result by the static backend ``topk``, see `mhekf_jax.core.topk`)
    puts the lower index first among equal values, which is the SPEC's tie rule.
    ``allowed`` (optional [K] bool, the N-scan mask) drops candidates after the normalisation:
    Z and the thresholded c̃ = c − Z are those of all candidates, the survivors are
    renormalised among themselves. ``log_total``: Z = logsumexp(c) when the caller has it
    from sums it already made (`children_log_total`); None computes it from ``c``.
    """
    z = safe_logsumexp(c) if log_total is None else log_total
    c_norm = c - jnp.where(jnp.isfinite(z), z, 0.0)
    if allowed is not None:
        c_norm = jnp.where(allowed, c_norm, NEG_INF)
    if c.shape[0] < capacity:  # a caller with fewer candidates than slots (`step` never is)
        c_norm = jnp.concatenate([c_norm, jnp.full((capacity - c.shape[0],), NEG_INF, c.dtype)])
    vals, idx = top_k(c_norm, capacity, topk)
    rank = jnp.arange(capacity)
    k = jnp.floor(jnp.clip(max_hypotheses, 1, capacity))
    above = vals >= jnp.log(prune_threshold)
    keep = (rank < k) & (above | (rank == 0)) & jnp.isfinite(vals)
    kept = jnp.where(keep, vals, NEG_INF)
    total = safe_logsumexp(kept)
    log_w = jnp.where(keep, kept - jnp.where(jnp.isfinite(total), total, 0.0), NEG_INF)
    return Selection(log_w, idx, keep, z)


class Origin(NamedTuple):
    parent: jnp.ndarray  # [H] parent (slot, or virtual parent k·R + r with regimes; clipped)
    det: jnp.ndarray  # [H] detection slot (clipped to [0, M−1] for gathers)
    updated: jnp.ndarray  # [H] child absorbed detection `det` (a regular child)
    born: jnp.ndarray  # [H] birth child of detection `det`


def decode(index, num_h: int, num_m: int, assoc: str) -> Origin:
    """Map flat child indices back to (parent slot, detection slot, kind)."""
    b = children_per_parent(num_m, assoc)
    n_regular = num_h * b
    born = index >= n_regular
    parent = jnp.where(born, 0, index // b)
    j = index % b
    if assoc == "pda":
        updated = (j < num_m) & ~born
        det = j
    else:
        updated = (j < 2 * num_m) & (j % 2 == 0) & ~born
        det = j // 2
    det = jnp.where(born, index - n_regular, det)
    det = jnp.clip(det, 0, max(num_m - 1, 0))
    return Origin(parent, det, updated, born)


# -- N-scan pruning -----------------------------------------------------------------------------


def empty_ancestors(capacity: int, n_scan: int):
    """[H, N] ancestor ids of empty (or just born / initialised) slots: all −1."""
    return jnp.full((capacity, n_scan), -1, jnp.int32)


def candidate_ancestors(ancestors, children_per_parent: int, num_birth: int):
    """The slot N frames back that each candidate descends from, flat [H·B + M].

    A child of parent slot k (frame t−1) descends at frame t−N from ``k`` itself when N = 1,
    else from ``ancestors[k, N−2]``. Births have no ancestor (−1, shared by all of them).

    Args:
        ancestors: [H, N] the parents' ancestor ids, newest first (N ≥ 1).
        children_per_parent: B.
        num_birth: M, the number of birth candidates appended after the regular ones.
    """
    num_h, n = ancestors.shape
    back = jnp.arange(num_h, dtype=jnp.int32) if n == 1 else ancestors[:, n - 2]
    return jnp.concatenate(
        [jnp.repeat(back, children_per_parent), jnp.full((num_birth,), -1, jnp.int32)]
    )


def n_scan_allowed(c, cand_ancestor):
    """N-scan mask: candidates sharing the best candidate's ancestor N frames back.

    best = argmax c (first index among ties, the SPEC §7 rule), allowed_j = (a_j = a_best).
    The best candidate itself is always allowed.

    Example:
        >>> c = jnp.array([-1.0, 0.0, -0.5, -jnp.inf])
        >>> n_scan_allowed(c, jnp.array([2, 0, 0, 2])).tolist()
        [False, True, True, False]
    """
    return cand_ancestor == cand_ancestor[jnp.argmax(c)]


def shift_ancestors(ancestors, parent, born, keep):
    """The survivors' ancestor ids: (parent, parent's ids[: N−1]); −1 for births and empties.

    Args:
        ancestors: [H, N] of the previous frame's slots.
        parent: [H] parent slot of each survivor (any valid slot for births).
        born: [H] the survivor is a birth child.
        keep: [H] the slot holds a survivor.
    """
    n = ancestors.shape[1]
    if n == 0:
        return ancestors
    new = jnp.concatenate([parent[:, None].astype(jnp.int32), ancestors[parent, : n - 1]], 1)
    return jnp.where((keep & ~born)[:, None], new, -1)
