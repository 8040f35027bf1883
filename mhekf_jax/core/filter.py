"""The MHEKF as pure functions: `init`, `step`, the `run` driver, and the public `track`.

``step(state, frame, params, config) -> (state, info)`` is one frame of SPEC §3, written
once for every model: predict every slot, innovate once per parent, branch on every used
detection, normalise, prune to the capacity with one `top_k`, gather the survivors. The
model (`mhekf_jax.core.models.Model`) owns the covariance layout — dense matrices or the
constant-velocity model's exact 2x2 blocks — behind the small interface `step` calls
(``empty``, ``birth``, ``predict``, ``innovate``, ``log_likelihood``, ``update_mean``,
``observe``); the hypothesis bookkeeping is `mhekf_jax.core.hypotheses`. `run` drives `step`
with `lax.scan`; `track` is the jitted entry point on a `Detections`.

Example:
    >>> import mhekf_jax as mk
    >>> dets, gt = mk.synthetic.make_scenario("easy", seed=0)
    >>> out = mk.track(dets, capacity=16)
    >>> out.map_box.shape
    (150, 4)
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mhekf_jax.core import context as ctx_lib
from mhekf_jax.core import gaussian, hypotheses, memory
from mhekf_jax.core.detections import Detections, trim_frames
from mhekf_jax.core.models import floor_size, get_model
from mhekf_jax.core.params import (
    FilterConfig,
    Params,
    default_regimes,
    live_regimes,
    nominal_regime,
    resolve_regimes,
)
from mhekf_jax.core.reductions import any_along
from mhekf_jax.core.toplevel import TopLevel
from mhekf_jax.core.types import FilterState, Frame, Track

__all__ = [
    "init",
    "step",
    "run",
    "track",
    "make_config",
    "state_covariances",
    "DEFAULT_CONTEXT",
    "DEFAULT_REGIMES",
]

DEFAULT_CONTEXT = 16  # context objects of `track` (docs/DESIGN.md, "Other instances")
"""The context objects K of `track` by default (docs/DESIGN.md, "Other instances")."""

DEFAULT_REGIMES = default_regimes()
"""The motion regimes of `track` by default: multipliers of the process-noise standard
deviations, one of them 1.0 (docs/DESIGN.md, "Motion regimes"; the calibrated value in
``mhekf_jax/core/default_params.json``)."""


def make_config(
    capacity: int = 64,
    assoc: str = "pda",
    model=None,
    n_scan: int = 0,
    topk: str = "auto",
    context: int = 0,
    target: bool = True,
    regimes=(1.0,),
) -> FilterConfig:
    """The static configuration (hashable, so jit caches on it)."""
    return FilterConfig(
        capacity=capacity,
        assoc=assoc,
        model=get_model(model),
        n_scan=n_scan,
        topk=topk,
        context=context,
        target=target,
        regimes=tuple(regimes),
    )


def _dtype_of(params: Params):
    return jnp.result_type(params.dt)


def init(
    params: Params, config: FilterConfig, init_box=None, emb_dim=None, init_template=None
) -> FilterState:
    """Initial state: all slots empty, or one hypothesis of weight 1 at ``init_box`` (cxcywh).

    ``emb_dim`` D (detections with embeddings only) adds all-zero appearance templates [H, D];
    the ``init_box`` slot's template is also zero, so its first update sets it to that
    detection's (unit) embedding, and its first updated children get no appearance term —
    unless ``init_template`` [D] (the target's own embedding, e.g. of the init box's crop:
    `mhekf_jax.appearance.init_embedding`) is given, which becomes slot 0's unit template.

    ``cov`` is in the model's layout: per-coordinate 2x2 blocks [H, 4, 3] for
    `constant_velocity` and `log_size` (`mhekf_jax.core.blocks`), 3x3 blocks [H, 4, 6] for
    `detector_bias` (`mhekf_jax.core.bias_blocks`), full matrices [H, n, n] otherwise.

    Example:
        >>> s = init(Params.default(), make_config(4), init_box=jnp.array([50., 50, 10, 10]))
        >>> s.log_weight.tolist()
        [0.0, -inf, -inf, -inf]
    """
    dtype = _dtype_of(params)
    mean, cov = config.model.empty(config.capacity, dtype)
    log_w = jnp.full((config.capacity,), -jnp.inf, dtype)
    if init_box is not None:
        mu0, p0 = config.model.birth(jnp.asarray(init_box, dtype), params)
        mean = mean.at[0].set(mu0.astype(dtype))
        cov = cov.at[0].set(p0.astype(dtype))
        log_w = log_w.at[0].set(0.0)
    template = None if emb_dim is None else jnp.zeros((config.capacity, emb_dim), dtype)
    if template is not None and init_template is not None and init_box is not None:
        # the target's own appearance, e.g. the embedding of the init box's crop
        template = template.at[0].set(hypotheses.unit(jnp.asarray(init_template, dtype)))
    ctx = None
    if config.context > 0:
        ctx = ctx_lib.empty(config.model, config.context, dtype, emb_dim)
    regime = None
    if len(config.regimes) > 1:  # every slot, the init one included, in the nominal regime
        regime = jnp.full((config.capacity,), nominal_regime(config.regimes), jnp.int32)
    return FilterState(
        mean,
        cov,
        log_w,
        jnp.zeros((config.capacity,), jnp.int32),
        hypotheses.empty_ancestors(config.capacity, config.n_scan),
        template,
        ctx,
        regime,
        jnp.asarray(False),
    )


def state_covariances(state: FilterState, config: FilterConfig):
    """Full [H, n, n] covariances of a state, whichever layout its model stores."""
    return config.model.to_dense(state.cov)


def _outputs(
    state: FilterState, config: FilterConfig, parent, det_index, log_evidence, frame_evidence
) -> Track:
    """SPEC §3 step 6 and §4 for one frame, from the (pruned, sorted) state.

    Reported boxes keep a positive size (`mhekf_jax.core.models.floor_size`; docs/DESIGN.md
    "Lost and found"); ``lost`` is that of the state (`_finish` decides it, with the frame's
    reset, before the outputs).
    """
    boxes, box_covs = config.model.observe(state.mean, state.cov)
    alive = jnp.isfinite(state.log_weight)
    tracking = alive[0]
    w = jnp.where(alive, jnp.exp(state.log_weight), 0.0)
    mix = jnp.sum(w[:, None] * boxes, axis=0)
    dev = boxes - mix
    mix_cov = jnp.sum(w[:, None, None] * (box_covs + dev[:, :, None] * dev[:, None, :]), axis=0)
    nan = jnp.asarray(jnp.nan, boxes.dtype)
    ctx_box = ctx_exist = ctx_age = ctx_det = None
    if state.context is not None:
        ctx_box, ctx_exist, ctx_age, ctx_det = ctx_lib.outputs(state.context, config.model)
    regime_prob = regime = None
    if state.regime is not None:
        one_hot = jax.nn.one_hot(state.regime, len(config.regimes), dtype=w.dtype)
        regime_prob = w @ one_hot
        regime = jnp.where(alive, state.regime, -1).astype(jnp.int32)
    lost = jnp.asarray(False) if state.lost is None else state.lost
    return Track(
        map_box=jnp.where(tracking, floor_size(boxes[0]), nan),
        map_cov=jnp.where(tracking, box_covs[0], nan),
        mixture_box=jnp.where(tracking, floor_size(mix), nan),
        mixture_cov=jnp.where(tracking, gaussian.symmetrize(mix_cov), nan),
        tracking=tracking,
        n_active=jnp.sum(alive).astype(jnp.int32),
        weights=w,
        parent=jnp.where(alive, parent, -1).astype(jnp.int32),
        det_index=jnp.where(alive, det_index, -1).astype(jnp.int32),
        log_evidence=jnp.where(tracking, log_evidence, 0.0).astype(boxes.dtype),
        context_box=ctx_box,
        context_exist=ctx_exist,
        context_age=ctx_age,
        context_det=ctx_det,
        regime_prob=regime_prob,
        frame_log_evidence=frame_evidence.astype(boxes.dtype),
        lost=lost,
        regime=regime,
    )


def initial_outputs(state: FilterState, config: FilterConfig) -> Track:
    """Outputs of the ``init_box`` frame: the initial hypothesis, Z = 0 (SPEC §7), E = 0."""
    minus = jnp.full((config.capacity,), -1, jnp.int32)
    zero = jnp.zeros((), state.mean.dtype)
    return _outputs(state, config, minus, minus, zero, zero)


def _appearance(template, emb, params):
    """[V, M] appearance term of the updated children, or None without appearance."""
    if emb is None or template is None:
        return None
    return hypotheses.appearance_scores(template, emb, params.appearance_weight)


class _Parents(NamedTuple):
    """The parents of a frame's children: the H slots, or the H·R virtual parents
    v = k·R + r (slot k predicted in regime r; docs/DESIGN.md, "Motion regimes")."""

    log_weight: jnp.ndarray  # [V] ℓ_k (+ log T(r_k → r))
    mean: jnp.ndarray  # [V, n] predicted means μ̄
    cov: jnp.ndarray  # [V, ...] predicted covariances Σ̄ (model layout)
    template: jnp.ndarray | None  # [V, D] the slot's appearance template
    regime: jnp.ndarray | None  # [V] the regime each is predicted in (None: R = 1)


def _log_transition(params, config, dtype):
    """[R, R] log T(r → r′): 1 − p to stay, p / (R − 1) to each other regime, with
    p = 1 − exp(−regime_switch · dt) (−∞ where p = 0, with zero gradient)."""
    num_r = len(config.regimes)
    rate_dt = (params.regime_switch * params.dt).astype(dtype)
    p = -jnp.expm1(-rate_dt)
    pos = p > 0
    log_move = jnp.where(pos, jnp.log(jnp.where(pos, p, 1.0)) - math.log(num_r - 1), -jnp.inf)
    eye = jnp.eye(num_r, dtype=bool)
    return jnp.where(eye, -rate_dt, log_move).astype(dtype)  # log(1 − p) = −rate·dt exactly


def _parents(state: FilterState, params: Params, config: FilterConfig) -> _Parents:
    """Predict every slot (SPEC §3 step 1), in every regime when there are several."""
    model = config.model
    num_r = len(config.regimes)
    if num_r == 1:
        mean_bar, cov_bar = model.predict(state.mean, state.cov, params)
        return _Parents(state.log_weight, mean_bar, cov_bar, state.template, None)
    dtype = state.mean.dtype
    rep = lambda a: jnp.repeat(a, num_r, axis=0)  # noqa: E731  [H, ...] -> [H·R, ...]
    num_v = state.log_weight.shape[0] * num_r
    regime = jnp.tile(jnp.arange(num_r, dtype=jnp.int32), num_v // num_r)
    scale = jnp.asarray(config.regimes, dtype) ** 2
    log_t = _log_transition(params, config, dtype)
    log_w = rep(state.log_weight) + log_t[rep(state.regime), regime]
    log_w = jnp.where(jnp.isfinite(rep(state.log_weight)), log_w, -jnp.inf)
    mean_bar, cov_bar = model.predict(rep(state.mean), rep(state.cov), params, scale[regime])
    template = None if state.template is None else rep(state.template)
    return _Parents(log_w, mean_bar, cov_bar, template, regime)


class _TargetRow(NamedTuple):
    """The target's row of the context path (docs/DESIGN.md, "Other instances" step 3): its
    ``"pda"`` updated children ℓ_k + o_i + L_ki before the message λ_i0 [V, M] (−inf where
    gated, for unused detections and for empty parents), and a_0i [M], their logsumexp over
    the (virtual) parents."""

    updated: jnp.ndarray
    log_weight: jnp.ndarray


def _branch_and_prune(
    parents,
    ancestors,
    used,
    starts,
    scores,
    log_lik,
    d2,
    params,
    config,
    log_clutter,
    app,
    lam0,
    row: _TargetRow | None = None,
):
    """SPEC §3 steps 3–5 plus birth: one candidate vector, one top_k.

    The parents are the V = H·R (virtual) parents of `_parents`. With appearance (``app``
    [V, M]), every updated child of parent k and detection i gets
    + appearance_weight · cos(template_k, ê_i). ``lam0`` [M] (context objects only, else
    None) is the target's message λ_i0, added to every child updated with, and every birth
    child of, detection i (docs/DESIGN.md, "Other instances" step 5). Only the detections
    that ``starts`` [M] (not the second stage's low-score ones) have birth children.
    ``row`` (with ``lam0``): the target's `_TargetRow` of the context path. Its children,
    plus λ_i0, are the ``"pda"`` updated children (not computed a second time), and its
    a_0i give their Z as a sum over M + V + M terms (`hypotheses.children_log_total`)
    instead of over all V·(M + 1) + M candidates.
    """
    num_m = used.shape[0]
    num_v = parents.log_weight.shape[0]
    num_r = num_v // config.capacity
    any_active = jnp.any(jnp.isfinite(parents.log_weight))
    shared = row is not None and config.assoc == "pda"
    if shared:  # ℓ_k + o_i + L_ki + λ_i0: `hypotheses.child_log_weights` with κ_i e^{−λ_i0}
        c = hypotheses.pda_children(row.updated + lam0[None, :], parents.log_weight)
    else:
        eff_clutter = log_clutter if lam0 is None else log_clutter - lam0
        c = hypotheses.child_log_weights(
            parents.log_weight,
            log_lik,
            d2,
            used,
            scores,
            params.gate,
            eff_clutter,
            config.assoc,
            app,
        )
    born_c = hypotheses.birth_log_weights(starts, scores, any_active)
    if lam0 is not None:
        born_c = born_c + lam0
    cands = jnp.concatenate([c, born_c])
    allowed = None
    if config.n_scan > 0:  # N-scan (paper Fig. 4): keep only the best's family
        b = hypotheses.children_per_parent(num_m, config.assoc)
        # the children of slot k (all its regimes) are one contiguous block of R·B
        anc = hypotheses.candidate_ancestors(ancestors, b * num_r, num_m)
        allowed = hypotheses.n_scan_allowed(cands, anc)
    log_total = None
    if shared:
        log_total = hypotheses.children_log_total(row.log_weight, lam0, parents.log_weight, born_c)
    sel = hypotheses.normalise_and_prune(
        cands,
        config.capacity,
        params.max_hypotheses,
        params.prune_threshold,
        allowed,
        config.topk,
        log_total,
    )
    org = hypotheses.decode(sel.index, num_v, num_m, config.assoc)
    z = jnp.where(any_active, sel.log_evidence, 0.0)
    return sel, org, z


def _survivor_templates(template, org, emb, params, num_h):
    """Templates of the survivors: updated → normalise((1−ρ)·T_k + ρ·ê_i), born → ê_i,
    predict-only → T_k (None without appearance)."""
    if template is None:
        return None
    dtype = template.dtype
    if emb is None or emb.shape[0] == 0:  # no embeddings this frame: as zero vectors
        e = jnp.zeros((num_h, template.shape[1]), dtype)
    else:
        e = emb[org.det]
    parent_t = template[org.parent]
    upd = hypotheses.update_template(parent_t, e, params.template_rate.astype(dtype))
    t = jnp.where(org.updated[:, None], upd, parent_t)
    return jnp.where(org.born[:, None], e, t)


def _finish(state, sel, org, mean, cov, z, ev, params, config, template=None, ctx=None, vreg=None):
    """Assemble the pruned state, write the frame's outputs, then apply the reset.

    ``org.parent`` indexes the (virtual) parents; ``vreg`` [V] is their regimes (None: R = 1).
    """
    dtype = state.mean.dtype
    num_r = len(config.regimes)
    slot = org.parent if num_r == 1 else org.parent // num_r  # the parent's slot k
    fresh = org.updated | org.born
    empty_mean, empty_cov = config.model.empty(config.capacity, dtype)
    keep = sel.keep
    cov_keep = keep.reshape((-1,) + (1,) * (cov.ndim - 1))
    ancestors = state.ancestors
    if config.n_scan > 0:
        ancestors = hypotheses.shift_ancestors(_ancestors(state, config), slot, org.born, keep)
    regime = None
    if vreg is not None:  # a survivor is in its virtual parent's regime, a birth nominal
        nominal = nominal_regime(config.regimes)
        regime = jnp.where(keep & ~org.born, vreg[org.parent], nominal).astype(jnp.int32)
    misses = jnp.where(keep, jnp.where(fresh, 0, state.misses[slot] + 1), 0).astype(jnp.int32)
    # Reset (SPEC §7, and "Lost and found"), decided now, applied after the outputs: the MAP
    # slot (slot 0, tracking iff kept) has missed max_misses frames or coasted max_coast.
    tracking = keep[0]
    coasted = misses[0].astype(dtype) * params.dt > params.max_coast
    reset = tracking & ((misses[0] >= params.max_misses) | coasted)
    was_lost = jnp.asarray(False) if state.lost is None else state.lost
    lost = reset | (was_lost & ~tracking)
    new = FilterState(
        mean=jnp.where(keep[:, None], mean, empty_mean),
        cov=jnp.where(cov_keep, cov, empty_cov),
        log_weight=sel.log_weight,
        misses=misses,
        ancestors=ancestors,
        template=None if template is None else jnp.where(keep[:, None], template, 0.0),
        context=ctx,
        regime=regime,
        lost=lost,
    )
    parent = jnp.where(org.born, -1, slot)
    det_index = jnp.where(fresh, org.det, -1)
    info = _outputs(new, config, parent, det_index, z, ev)

    # The reset: after the outputs are written, empty every slot.
    if regime is not None:
        regime = jnp.where(reset, nominal_regime(config.regimes), regime)
    new = FilterState(
        mean=jnp.where(reset, empty_mean, new.mean),
        cov=jnp.where(reset, empty_cov, new.cov),
        log_weight=jnp.where(reset, -jnp.inf, new.log_weight),
        misses=jnp.where(reset, 0, new.misses),
        ancestors=None if ancestors is None else jnp.where(reset, -1, ancestors),
        template=None if new.template is None else jnp.where(reset, 0.0, new.template),
        context=ctx,  # the reset empties the target's slots only
        regime=regime,
        lost=lost,
    )
    return new, info


def _ancestors(state: FilterState, config: FilterConfig):
    """The state's [H, N] ancestor ids (a state built without them has none yet: all −1)."""
    if state.ancestors is None:
        return hypotheses.empty_ancestors(config.capacity, config.n_scan)
    return state.ancestors


def _frame_inputs(frame: Frame, params: Params, dtype):
    """``used`` [M] (valid, score ≥ min(low_score_threshold, score_threshold)), ``starts``
    [M] (used and score ≥ score_threshold: may start an object), boxes and scores."""
    low = jnp.minimum(params.low_score_threshold, params.score_threshold)
    used = frame.valid & (frame.scores >= low)
    starts = used & (frame.scores >= params.score_threshold)
    # Padding and unused slots must not reach any arithmetic (SPEC §1).
    y = jnp.where(used[:, None], frame.boxes.astype(dtype), 0.0)
    scores = jnp.where(used, frame.scores.astype(dtype), 0.5)
    return used, starts, y, scores


def _log_clutter(y, used, params):
    """log κ_i = log(κ + κ_rel / (w_i h_i)²) per detection [M] (w, h floored at 1 px).

    With ``clutter_rel`` = 0 this is exactly log κ of SPEC §3 (κ + 0 is κ).
    """
    wh = jnp.maximum(y[:, 2:4], 1.0)
    area = wh[:, 0] * wh[:, 1]
    kappa = params.clutter_density + params.clutter_rel / area**2
    return jnp.where(used, jnp.log(kappa), 0.0)


def _frame_embeddings(frame: Frame, used, dtype):
    """Unit embeddings [M, D] of the used detections (zeros elsewhere); None without them."""
    if frame.embeddings is None:
        return None
    e = jnp.where(used[:, None], frame.embeddings.astype(dtype), 0.0)
    return jnp.where(used[:, None], hypotheses.unit(e), 0.0)


def _gather_y(y, org, num_h, dtype):
    if y.shape[0] == 0:
        return jnp.zeros((num_h, 4), dtype)
    return y[org.det]


def step(state: FilterState, frame: Frame, params: Params, config: FilterConfig):
    """One frame of SPEC §3. Returns ``(new_state, info)`` with ``info`` a per-frame `Track`.

    Every model runs this one function; ``config.model`` supplies the Gaussian maths in its
    covariance layout (`mhekf_jax.core.models.Model`).

    Example:
        >>> cfg = make_config(4)
        >>> p = Params.default()
        >>> fr = Frame(jnp.array([[50., 50, 10, 10]]), jnp.array([0.9]), jnp.array([True]))
        >>> s, info = step(init(p, cfg), fr, p, cfg)
        >>> bool(info.tracking), int(info.n_active)
        (True, 1)
    """
    model = config.model
    dtype = state.mean.dtype
    used, starts, y, scores = _frame_inputs(frame, params, dtype)
    log_clutter = _log_clutter(y, used, params)
    clutter_ev = _clutter_evidence(log_clutter, used, scores)
    emb = _frame_embeddings(frame, used, dtype)
    if not config.target:  # objects only (docs/DESIGN.md "Every instance")
        return _objects_only_step(state, used, starts, y, scores, log_clutter, params, config, emb)

    # 1. predict (in every regime), 2. innovate once per parent, 3. score every pair
    parents = _parents(state, params, config)
    mean_bar, cov_bar = parents.mean, parents.cov
    innov = model.innovate(mean_bar, cov_bar, params)
    log_lik, d2 = model.log_likelihood(innov, y)  # [V, M]

    app = _appearance(parents.template, emb, params)

    # Context objects compete for the detections (docs/DESIGN.md, "Other instances")
    lam0 = ctx = row = None
    if config.context > 0:
        lam0, ctx, bethe, row = _context_frame(
            parents.log_weight, state.context, used, starts, y, scores, log_lik, d2,
            log_clutter, app, params, config, emb,
        )  # fmt: skip

    # 3.–5. branch, normalise, prune (births included)
    sel, org, z = _branch_and_prune(
        parents, _ancestors(state, config), used, starts, scores, log_lik, d2, params, config,
        log_clutter, app, lam0, row,
    )  # fmt: skip
    template = _survivor_templates(parents.template, org, emb, params, config.capacity)
    # the frame's evidence (docs/DESIGN.md, "The frame's evidence")
    ev = clutter_ev + (z if config.context == 0 else bethe)

    # The survivors' Gaussians: born, updated with their detection, or predict-only.
    y_sel = _gather_y(y, org, config.capacity, dtype)
    p = org.parent
    prior_mean, prior_cov = mean_bar[p], cov_bar[p]
    innov_p = jax.tree.map(lambda a: a[p], innov)
    upd_mean = model.update_mean(prior_mean, innov_p, y_sel)
    born_mean, born_cov = model.birth(y_sel, params)
    upd, born = org.updated[:, None], org.born[:, None]
    cov_upd, cov_born = _expand(org.updated, cov_bar), _expand(org.born, cov_bar)
    mean = jnp.where(born, born_mean, jnp.where(upd, upd_mean, prior_mean))
    cov = jnp.where(cov_born, born_cov, jnp.where(cov_upd, innov_p.cov_post, prior_cov))
    return _finish(state, sel, org, mean, cov, z, ev, params, config, template, ctx, parents.regime)


def _context_frame(
    log_w, ctx, used, starts, y, scores, log_lik, d2, log_clutter, app, params, config, emb
):
    """Steps 1–4, 6 and 7 of docs/DESIGN.md "Other instances": the target's message λ_i0 [M],
    the updated context objects, the Bethe evidence and the target's `_TargetRow`, for the
    (virtual) parents ``log_w``."""
    upd = hypotheses.pda_updated(log_w, log_lik, d2, used, scores, params.gate, log_clutter, app)
    a_tgt = hypotheses.logsumexp(upd, 0)  # a_0i: −inf for unused detections, or no parent
    # folded (`mhekf_jax.core.reductions`): over the 48 virtual parents of three regimes
    # a plain `jnp.any` is a windowed reduction and two more kernels on one sequence
    target_active = any_along(jnp.isfinite(log_w))
    lam0, new_ctx, bethe = _context_objects(
        ctx, used, starts, y, scores, log_clutter, params, config, a_tgt, target_active, emb
    )
    return lam0, new_ctx, bethe, _TargetRow(upd, a_tgt)


_SPLIT_ROWS_DIM = 128
"""Embeddings of at least this many dimensions: without a target, `_context_objects` hands
`context.messages` its rows as two blocks too (the first, the rest), which gives the same
messages. With the [K, M] appearance product as an input, XLA:CPU otherwise computes the
rows' exponentials in place over the product's buffer and that kernel runs its scalar loop:
`track_objects` at K = 32, M = 32 takes 0.48x / 0.68x the time per frame at D = 128 / 512
(the colour histograms'). Below it the rows stay one block: at D = 32 and 64 the two buffers
are apart anyway and the extra concatenation would cost more than it saves
(benchmarks/results/appearance_cost.md). A performance choice only."""


def _context_objects(
    ctx, used, starts, y, scores, log_clutter, params, config, a_tgt, births, emb=None
):
    """Predict, associate (beside the target's row ``a_tgt`` [M], if any), update and give
    birth to the context objects, with their appearance templates when ``emb`` [M, D] is
    given (issue 23). Returns ``(λ_i0 [M] or None, new ContextState, the Bethe log evidence
    of the association)``."""
    model = config.model
    ctx_bar = ctx_lib.predict(ctx, model, params)
    c_innov = model.innovate(ctx_bar.mean, ctx_bar.cov, params)
    log_g, log_1mg = hypotheses.score_terms(scores)
    app = None
    if emb is not None and ctx_bar.template is not None:
        app = hypotheses.appearance_scores(ctx_bar.template, emb, params.appearance_weight)
    # the blocks layout's likelihood is elementwise: computed inside `associate`
    lik = None if model.blockwise else model.log_likelihood(c_innov, y)
    split = a_tgt is None and emb is not None and emb.shape[1] >= _SPLIT_ROWS_DIM

    def weights(log_exist, innov, lik, y, used, log_odds, log_clutter, p_d, gate, app, a_tgt):
        c_lik, c_d2 = model.log_likelihood(innov, y) if lik is None else lik
        a, b = ctx_lib.association_weights(
            log_exist, c_lik, c_d2, used, log_odds, log_clutter, p_d, gate, app
        )
        if a_tgt is not None:  # the target is object 0; b_0 = 0 (SPEC's own missed child)
            return (a_tgt[None, :], a), (jnp.zeros_like(b[:1]), b)  # row blocks: `messages`
        if split and a.shape[0] > 1:  # the same messages, faster (`_SPLIT_ROWS_DIM`)
            return (a[:1], a[1:]), (b[:1], b[1:])
        return a, b

    args = (
        ctx_bar.log_exist, c_innov, lik, y, used, log_g - log_1mg, log_clutter,
        params.detect_prob, params.gate, app, a_tgt,
    )  # fmt: skip
    # the choices, λ_i0 and the evidence
    assoc = ctx_lib.associate(weights, args, used, config.context_iters)
    first = 0 if a_tgt is None else 1
    choice = jax.tree.map(lambda v: v[first:], assoc.choice)
    new_ctx = ctx_lib.update(
        ctx_bar, c_innov, y, starts, choice, assoc.log_q, model, params, births=births, emb=emb
    )
    lam0 = None if a_tgt is None else assoc.lam0  # the target's λ_i0
    return lam0, new_ctx, assoc.bethe


def _objects_only_step(state, used, starts, y, scores, log_clutter, params, config, emb):
    """A frame without a target (``config.target`` False): the context objects alone share
    the detections, births on every frame; the hypotheses stay empty (tracking False)."""
    _, ctx, bethe = _context_objects(
        state.context, used, starts, y, scores, log_clutter, params, config, None,
        jnp.asarray(True), emb,
    )  # fmt: skip
    new = state._replace(context=ctx)
    minus = jnp.full((config.capacity,), -1, jnp.int32)
    zero = jnp.zeros((), state.mean.dtype)
    ev = _clutter_evidence(log_clutter, used, scores) + bethe
    return new, _outputs(new, config, minus, minus, zero, ev)


def _clutter_evidence(log_clutter, used, scores):
    """Σ_i log((1 − γ_i) κ_i) over the used detections: all of them false (docs/DESIGN.md,
    "The frame's evidence"; the association terms are ratios to this)."""
    _, log_1mg = hypotheses.score_terms(scores)
    return jnp.sum(jnp.where(used, log_clutter + log_1mg, 0.0))


def _expand(mask, like):
    """[H] mask broadcastable against ``like`` [H, ...]."""
    return mask.reshape((-1,) + (1,) * (like.ndim - 1))


def select_outputs(info: Track, outputs) -> Track:
    """Keep only the named Track fields; the others become None (nothing is stored for them)."""
    if outputs is None:
        return info
    return info._replace(**{f: None for f in Track._fields if f not in outputs})


def run(state: FilterState, frames: Frame, params: Params, config: FilterConfig, outputs=None):
    """Scan `step` over frames [T, ...]. Returns ``(final_state, Track)``.

    ``outputs`` (a tuple of Track field names, default all) chooses what is stacked per
    frame; XLA then never computes or stores the rest.
    """

    def body(s, fr):
        s, info = step(s, fr, params, config)
        return s, select_outputs(info, outputs)

    return jax.lax.scan(body, state, frames)


def _has_context(kwargs) -> bool:
    """`TopLevel`'s ``light`` predicate: the program has context objects."""
    return kwargs["config"].context > 0


def with_regimes(info: Track, regimes) -> Track:
    """The outputs of the filter with the motion regimes ``regimes`` from a run of its
    nominal regime alone, which `mhekf_jax.core.params.live_regimes` allows when nothing
    switches: ``regime_prob`` [T, R] is each frame's summed weights in the nominal column
    and 0 in the others, ``regime`` [T, H] the nominal index on the live slots (the first
    ``n_active``, as slots are sorted by weight) and −1 elsewhere, as the R-regime filter
    reports them; every other field is the run's own. Needs the run's ``weights`` and
    ``n_active``."""
    w = info.weights
    nominal = nominal_regime(regimes)
    prob = jnp.sum(w, -1, keepdims=True) * jax.nn.one_hot(nominal, len(regimes), dtype=w.dtype)
    live = jnp.arange(w.shape[-1]) < info.n_active[..., None]
    regime = jnp.where(live, nominal, -1).astype(jnp.int32)
    return info._replace(regime_prob=prob, regime=regime)


_REGIME_FIELDS = frozenset({"regime_prob", "regime"})


def _reports_regimes(outputs, report_regimes) -> bool:
    """`report_regimes` fills the regime fields in (`with_regimes`)."""
    return report_regimes is not None and (outputs is None or bool(_REGIME_FIELDS & set(outputs)))


def _outputs_for_regimes(outputs, report_regimes):
    """The fields the run keeps: ``outputs``, and what `with_regimes` needs of them."""
    if outputs is None or not _reports_regimes(outputs, report_regimes):
        return outputs
    need = set(outputs) | {"weights", "n_active"}
    return tuple(f for f in Track._fields if f in need)


def _reported(info: Track, outputs, report_regimes) -> Track:
    """The `Track` of a run that kept `_outputs_for_regimes` (``outputs``), with the regime
    fields of ``report_regimes`` filled in (`with_regimes`) and only ``outputs`` kept; the
    run's own when ``report_regimes`` is None or no regime field is asked for."""
    if not _reports_regimes(outputs, report_regimes):
        return info
    return select_outputs(with_regimes(info, report_regimes), outputs)


@functools.partial(
    TopLevel,
    light=_has_context,
    static_argnames=("config", "has_init", "outputs", "report_regimes"),
)
def _track_arrays(
    boxes,
    scores,
    valid,
    params,
    init_box,
    config,
    has_init,
    outputs=None,
    embeddings=None,
    init_template=None,
    report_regimes=None,
):
    """The whole sequence's `Track` (`track` after its checks). ``report_regimes``, when
    given, are the regimes the caller asked for, of which ``config`` runs the nominal one
    alone (`live_regimes`): the outputs are reported for them (`with_regimes`)."""
    run_outputs = _outputs_for_regimes(outputs, report_regimes)
    dtype = _dtype_of(params)
    emb_dim = None
    if embeddings is not None:  # a pytree None: appearance-free calls trace exactly as before
        embeddings = embeddings.astype(dtype)
        emb_dim = embeddings.shape[-1]
    frames = Frame(boxes.astype(dtype), scores.astype(dtype), valid, embeddings)
    if has_init:
        state0 = init(params, config, init_box, emb_dim, init_template)
        first = select_outputs(initial_outputs(state0, config), run_outputs)
        rest = jax.tree.map(lambda a: a[1:], frames)
        _, outs = run(state0, rest, params, config, run_outputs)
        outs = jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), first, outs)
    else:
        _, outs = run(init(params, config, None, emb_dim), frames, params, config, run_outputs)
    return _reported(outs, outputs, report_regimes)


def _check_outputs(outputs):
    if outputs is None:
        return None
    if isinstance(outputs, str):
        outputs = (outputs,)
    outputs = tuple(outputs)
    unknown = [o for o in outputs if o not in Track._fields]
    if unknown:
        raise ValueError(f"unknown Track output(s) {unknown}; known: {list(Track._fields)}")
    return tuple(f for f in Track._fields if f in outputs)


_NO_BOX = np.zeros(4)  # placeholder init box when there is none (a host array: no dispatch)


def _check_params(params, dets: Detections):
    if params is None:
        return Params.default(dets.image_size, fps=dets.fps)
    if not isinstance(params, Params):
        raise TypeError(f"params must be a mhekf_jax.Params, got {type(params).__name__}")
    return params


def _check_init_box(init_box):
    if init_box is None:
        return None
    if isinstance(init_box, jax.core.Tracer):
        return init_box
    b = np.asarray(init_box, dtype=np.float64)
    if b.shape != (4,) or not np.isfinite(b).all() or (b[2:] < 0).any():
        raise ValueError(
            f"init_box must be a finite (cx, cy, w, h) box with w, h >= 0, got {init_box!r}"
        )
    return b


def track(
    dets: Detections,
    params: Params | None = None,
    *,
    capacity: int = 64,
    assoc: str = "pda",
    init_box=None,
    model=None,
    outputs=None,
    n_scan: int = 0,
    topk: str = "auto",
    context: int = DEFAULT_CONTEXT,
    init_embedding=None,
    regimes=None,
    pad_frames: bool = False,
) -> Track:
    """Run the MHEKF over a whole sequence in one jitted `lax.scan`.

    Args:
        dets: validated `Detections` (T frames, M slots; the filter runs with M padded to
            `mhekf_jax.core.detections.bucket_size` of it: the same outputs, floats to
            rounding, and nearby M share one compiled program).
        params: traced `Params` (default ``Params.default(dets.image_size, fps=dets.fps)``);
            may be traced,
            e.g. under ``jax.vmap`` over a batched Params.
        capacity: hypothesis slots H (static).
        assoc: "pda" (default) or "paper" branching (static).
        init_box: optional (cx, cy, w, h) target box at frame 0 (single-object protocol).
        model: a `mhekf_jax.core.models.Model` or its name (default constant velocity).
        outputs: Track field names to keep (default all); the others are None and are
            neither computed nor stored, e.g. ``outputs=("map_box", "tracking")`` for sweeps.
        n_scan: N-scan pruning depth N (static; 0 = off, the default). After each frame only
            hypotheses whose ancestor N frames back is the best hypothesis's survive, then
            top-k, threshold and renormalisation as usual (`mhekf_jax.core.hypotheses`).
        topk: top-k backend of the pruning (static): "auto" (default), "native" or "xla";
            all give the same result (`mhekf_jax.core.params.FilterConfig`).
        context: K, the number of context objects (static; default 16): the other instances
            of the query class, tracked beside the target so that a detection well explained
            by one of them stops being evidence for the target (docs/DESIGN.md, "Other
            instances"); their boxes are ``Track.context_box``. 0 is SPEC §3's filter exactly.
        init_embedding: optional [D] appearance embedding of the target itself (with
            ``init_box`` and detections that carry embeddings of the same D), e.g.
            `mhekf_jax.appearance.init_embedding` of the first frame's crop: the init
            hypothesis starts with it as its template instead of a zero one.
        regimes: the motion regimes (static; default `DEFAULT_REGIMES`): R multipliers of
            the process-noise standard deviations, exactly one of them 1.0. Every hypothesis
            carries one; each parent is predicted in every regime with the switching
            probability of ``params.regime_switch``, and ``Track.regime_prob`` [T, R] is
            their posterior (docs/DESIGN.md, "Motion regimes"). ``(1.0,)`` is the filter
            without regimes; with ``regime_switch`` = 0 (`Params.spec_default`) only the
            nominal regime lives whatever R is, and a call from the host then computes it
            alone and reports the R regimes' outputs from it
            (`mhekf_jax.core.params.live_regimes`).
        pad_frames: run T frames as `mhekf_jax.core.detections.frame_bucket` of T (static;
            default False; the ``mhekf`` command sets it): empty frames are appended and the
            outputs cut back to T, the same bit for bit, so sequences of nearby lengths share
            one compiled program, at the cost of up to 12.5 % more frames and a host copy of
            the outputs on every call (``benchmarks/results/bench_frame_buckets.md``). For a
            loop over many sequences; a call inside a caller's trace runs its T as it is.

    Appearance: when ``dets.embeddings`` is set, each hypothesis carries a unit template and
    an updated child gets + ``params.appearance_weight`` · cos(template, ê_i) in its
    log-weight (templates: ê_i at birth, zero for ``init_box`` until its first update,
    normalise((1 − ρ)·T + ρ·ê_i) on update, ρ = ``params.template_rate``). Without
    embeddings the computation is exactly the appearance-free one.

    Under a caller's ``jax.jit``/``jax.vmap``/``jax.grad`` this is the same computation (to
    rounding: where ``regime_switch`` is traced, the R regimes run even when it is 0):
    `track` is an ordinary jitted function with static ``capacity``, ``assoc``, ``model``,
    ``outputs``, ``n_scan`` and ``topk``. For a vmapped sweep under your own top-level
    ``jax.jit``, ``compiler_options=mhekf_jax.analysis.sweep.CPU_COMPILER_OPTIONS`` makes the
    CPU code faster (docs/DESIGN.md, "Process settings"); `mhekf_jax.sweep` does that itself.

    Returns:
        A `Track` of per-frame outputs with leading axis T.

    Raises:
        mhekf_jax.core.memory.InsufficientMemoryError: (a `MemoryError`) the call would need
            more memory than the device has free, by `mhekf_jax.core.memory.track_memory`;
            raised before anything is allocated (not checked under a caller's jit or vmap).

    Example:
        >>> import mhekf_jax as mk
        >>> dets, gt = mk.synthetic.make_scenario("clutter", seed=1)
        >>> p = mk.Params.default(dets.image_size)
        >>> out = mk.track(dets, p, capacity=16, init_box=gt[0])
        >>> bool(out.tracking.all())
        True
    """
    if not isinstance(dets, Detections):
        raise TypeError(f"dets must be a mhekf_jax.Detections, got {type(dets).__name__}")
    regimes = resolve_regimes(regimes)
    params = _check_params(params, dets)
    run_regimes = live_regimes(regimes, params)  # the nominal one alone if nothing switches
    report = None if run_regimes == regimes else regimes
    config = make_config(capacity, assoc, model, n_scan, topk, context, regimes=run_regimes)
    dets = dets.padded()  # M to its bucket: same outputs, nearby M share one program
    init_box = _check_init_box(init_box)
    has_init = init_box is not None
    if has_init and dets.num_frames == 0:
        has_init = False
    box0 = _NO_BOX if init_box is None else init_box
    outputs = _check_outputs(outputs)
    frames = dets.num_frames
    if not memory.is_traced(dets.boxes, dets.scores, dets.valid, dets.embeddings, params, init_box):
        if pad_frames:
            dets = dets.padded_frames()  # T to its bucket: the same outputs, cut back below
        emb_dim = None if dets.embeddings is None else dets.embeddings.shape[-1]
        need = memory.track_memory(
            dets.num_frames, dets.max_detections, capacity=config.capacity,
            context=config.context, outputs=_outputs_for_regimes(outputs, report),
            has_init=has_init, model=config.model,
            n_scan=n_scan, emb_dim=emb_dim, dtype=_dtype_of(params),
            regimes=len(regimes), computed_regimes=len(run_regimes),
        )  # fmt: skip
        memory.check_memory(need)  # before anything is allocated or compiled
    out = _track_arrays(
        dets.boxes,
        dets.scores,
        dets.valid,
        params,
        box0,
        config=config,
        has_init=has_init,
        outputs=outputs,
        embeddings=dets.embeddings,
        init_template=_check_init_embedding(init_embedding, dets, init_box),
        report_regimes=report,
    )
    return trim_frames(out, frames) if dets.num_frames > frames else out


def _check_init_embedding(emb, dets: Detections, init_box):
    if emb is None:
        return None
    if dets.embeddings is None or init_box is None:
        raise ValueError("init_embedding needs an init_box and detections with embeddings")
    if isinstance(emb, jax.core.Tracer):
        return emb
    e = np.asarray(emb, dtype=np.float64)
    d = dets.embeddings.shape[-1]
    if e.shape != (d,) or not np.isfinite(e).all():
        raise ValueError(f"init_embedding must be a finite vector of length {d}, got {e.shape}")
    return e
