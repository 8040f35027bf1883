"""Gradient tuning of the noise parameters: maximise the log evidence by `jax.grad` of the scan.

The filter's per-frame log normaliser Z_t (SPEC §3 step 4) sums to the sequence's log evidence
log p(y_1:T | θ) under the model (up to the pruned hypotheses). `fit` maximises it with respect
to chosen `Params` fields, optionally adding a differentiable tracking loss against ground
truth, by Adam (written out below, optax-style ``init``/``update``) on θ = log(field), so every
tuned value stays positive:

    loss(θ) = − w_ev · Σ_s Σ_t E_t,s / Σ_s T_s  +  w_gt · mean_s ℓ_s,
    E_t     = Track.frame_log_evidence (docs/DESIGN.md, "The frame's evidence"),
    ℓ_s     = mean over frames with ground truth of  ρ(‖c_t − c*_t‖ / d*_t) + 1 − IoU(b_t, b*_t),
    ρ(x)    = √(x² + ε²) − ε  (ε = 0.01, a smooth |x|).

E_t is the log-likelihood of frame t's used detections under every object and clutter: the
filter's own clutter density κ_i = κ + κ_rel / (w_i h_i)² and score terms (1 − γ_i) of every
detection as false, plus the association's log partition function. With ``context=0`` that is
Z_t of SPEC §3 (the "pda" model's exact evidence); with context objects (``context`` > 0, the
default) it is the Bethe approximation of the joint evidence of the target and the context
objects at the belief-propagation messages, so a setting that lets the target hop onto
another person is charged for the person's own worse fit (issue 22).
The ``init_box`` frame contributes 0. The clutter
density κ itself cannot be fitted by the evidence: it is the normaliser of the clutter
distribution (1/V of the box space, SPEC §3), the evidence is unbounded in it (Z_t alone grows
as κ → 0, E_t as κ → ∞), and `fit` refuses it unless the evidence weight is 0.

With b_t the mixture box (or the MAP box), c its centre, b*_t the ground truth, c* its centre
and d* its diagonal. The gradient flows through the Kalman recursions and through the
weights of the surviving hypotheses; the discrete choices (top-k, which child survives) are
piecewise constant and contribute no gradient, as usual for differentiable filters.

Several sequences (e.g. the five targets of one video) are fitted jointly: they are padded to
a common (T, M) (appended frames are empty and excluded) and the filter is vmapped over them.
One evaluation of the loss and its gradient is one forward and one backward pass of the
filter per sequence; `FitResult` records how many there were.

Example: see `fit` (its docstring example runs a small fit against ground truth).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mhekf_jax.analysis.multi import pad_arrays
from mhekf_jax.core.detections import Detections, bucket_size, frame_bucket
from mhekf_jax.core.filter import DEFAULT_CONTEXT
from mhekf_jax.core.models import get_model
from mhekf_jax.core.params import Params, live_regimes, resolve_regimes
from mhekf_jax.eval.metrics import iou
from mhekf_jax.progress import Bar

__all__ = [
    "DEFAULT_FIELDS",
    "RELATIVE_FIELDS",
    "default_fields",
    "AdamState",
    "FitResult",
    "adam_init",
    "adam_update",
    "fit",
    "tracking_loss",
]

DEFAULT_FIELDS = ("accel_std_pos", "accel_std_size", "meas_std_pos", "meas_std_size")
"""The absolute noise stds (SPEC §5): what `fit` tunes when the relative ones are off."""
# With box-relative noise (`Params.default`) the noise lives in these instead:
RELATIVE_FIELDS = ("accel_rel_pos", "accel_rel_size", "meas_rel_pos", "meas_rel_size")
"""The box-relative noise fields: what `fit` tunes when they are all positive."""


def default_fields(params: Params) -> tuple[str, ...]:
    """The noise fields `fit` tunes by default: the relative ones when they are all positive
    in ``params`` (the calibrated `Params.default`), else the absolute ones (SPEC §5)."""
    if all(float(getattr(params, k)) > 0 for k in RELATIVE_FIELDS):
        return RELATIVE_FIELDS
    return DEFAULT_FIELDS


_EPS = 0.01
_OUTPUTS = ("map_box", "mixture_box", "tracking", "frame_log_evidence")


# -- Adam --------------------------------------------------------------------------------------


class AdamState(NamedTuple):
    """First and second moment estimates and the step count."""

    mu: Any
    nu: Any
    count: jax.Array


def adam_init(x) -> AdamState:
    """Zero moments shaped like the pytree ``x``."""
    zeros = jax.tree.map(jnp.zeros_like, x)
    return AdamState(zeros, zeros, jnp.zeros((), jnp.int32))


def adam_update(grad, state: AdamState, learning_rate, b1=0.9, b2=0.999, eps=1e-8):
    """One Adam step (Kingma & Ba): returns (updates to add, new state).

    m ← b1 m + (1 − b1) g,  v ← b2 v + (1 − b2) g²,
    Δ = −lr · m̂ / (√v̂ + ε) with m̂ = m / (1 − b1ᵏ), v̂ = v / (1 − b2ᵏ).

    Example:
        >>> x = {"a": jnp.array(1.0)}
        >>> d, s = adam_update({"a": jnp.array(2.0)}, adam_init(x), 0.1)
        >>> round(float(d["a"]), 4)
        -0.1
    """
    count = state.count + 1
    mu = jax.tree.map(lambda m, g: b1 * m + (1 - b1) * g, state.mu, grad)
    nu = jax.tree.map(lambda v, g: b2 * v + (1 - b2) * g * g, state.nu, grad)
    c1 = 1 - b1 ** count.astype(jnp.result_type(float))
    c2 = 1 - b2 ** count.astype(jnp.result_type(float))
    updates = jax.tree.map(
        lambda m, v: -learning_rate * (m / c1) / (jnp.sqrt(v / c2) + eps), mu, nu
    )
    return updates, AdamState(mu, nu, count)


# -- losses ------------------------------------------------------------------------------------


def tracking_loss(box, gt, mask=None):
    """Smooth, differentiable tracking loss of boxes [T, 4] against ground truth [T, 4].

    ℓ = mean over counted frames of ρ(‖c − c*‖ / d*) + 1 − IoU(b, b*), ρ(x) = √(x² + ε²) − ε.
    Counted: ground truth finite, the box finite and ``mask`` (optional [T] bool). Returns
    (ℓ, number of counted frames); ℓ = 0 when none count.

    Example:
        >>> gt = jnp.array([[50., 50, 20, 20]])
        >>> float(tracking_loss(gt, gt)[0])
        0.0
    """
    box, gt = jnp.asarray(box), jnp.asarray(gt)
    ok = jnp.all(jnp.isfinite(gt), -1) & jnp.all(jnp.isfinite(box), -1)
    if mask is not None:
        ok = ok & mask
    dummy = jnp.array([0.0, 0.0, 1.0, 1.0], box.dtype)
    b = jnp.where(ok[:, None], box, dummy)  # no NaN reaches the arithmetic or the gradient
    g = jnp.where(ok[:, None], gt, dummy)
    diag = jnp.sqrt(g[:, 2] ** 2 + g[:, 3] ** 2) + 1e-6
    d = (b[:, :2] - g[:, :2]) / diag[:, None]
    x2 = jnp.sum(d * d, -1)
    rho = jnp.sqrt(x2 + _EPS**2) - _EPS
    per = rho + 1.0 - iou(b, g)
    n = jnp.sum(ok)
    return jnp.sum(jnp.where(ok, per, 0.0)) / jnp.maximum(n, 1), n


def _objective(
    theta,
    base,
    data,
    w_ev,
    w_gt,
    *,
    fields,
    image_size,
    capacity,
    assoc,
    model,
    n_scan,
    context,
    regimes=None,
    has_init,
    has_gt,
    use_map,
):
    from mhekf_jax.core.filter import track

    params = base.replace(**{k: jnp.exp(theta[k]) for k in fields})
    boxes, scores, valid, frame_mask, init_boxes, gt = data

    def one(b, s, v, m, box, g):
        out = track(
            Detections(b, s, v, image_size),
            params,
            capacity=capacity,
            assoc=assoc,
            model=model,
            outputs=_OUTPUTS,
            n_scan=n_scan,
            context=context,
            regimes=regimes,
            init_box=box if has_init else None,
        )
        # the frame's evidence E_t: every object counts (docs/DESIGN.md, "The frame's evidence")
        ev = jnp.sum(jnp.where(m, out.frame_log_evidence, 0.0))
        if has_gt:
            pred = out.map_box if use_map else out.mixture_box
            tl, n = tracking_loss(pred, g, m & out.tracking)
        else:
            tl, n = jnp.zeros((), ev.dtype), jnp.zeros((), jnp.int32)
        return ev, tl, n

    ev, tl, n = jax.vmap(one)(boxes, scores, valid, frame_mask, init_boxes, gt)
    ev_frame = jnp.sum(ev) / jnp.maximum(jnp.sum(frame_mask), 1)
    has = n > 0
    tl_mean = jnp.sum(jnp.where(has, tl, 0.0)) / jnp.maximum(jnp.sum(has), 1)
    loss = -w_ev * ev_frame + (w_gt * tl_mean if has_gt else 0.0)
    return loss, (ev_frame, tl_mean)


_STATIC = (
    "fields",
    "image_size",
    "capacity",
    "assoc",
    "model",
    "n_scan",
    "context",
    "regimes",
    "has_init",
    "has_gt",
    "use_map",
)
_value_and_grad = jax.jit(jax.value_and_grad(_objective, has_aux=True), static_argnames=_STATIC)
_value = jax.jit(_objective, static_argnames=_STATIC)


@jax.jit
def _adam_step(theta, grad, state, learning_rate):
    grad = jax.tree.map(lambda g: jnp.where(jnp.isfinite(g), g, 0.0), grad)
    updates, state = adam_update(grad, state, learning_rate)
    return jax.tree.map(jnp.add, theta, updates), state


# -- public entry point ------------------------------------------------------------------------


class FitResult(NamedTuple):
    """What `fit` found and how it got there.

    Attributes:
        params: the best iterate (lowest loss seen), a full `Params`.
        final_params: the last iterate.
        loss: [steps + 1] loss at θ_0 (the start) … θ_steps.
        log_evidence: [steps + 1] log evidence per frame, Σ E_t / Σ T.
        tracking_loss: [steps + 1] the ground-truth loss (NaN without ``gt``).
        history: field -> [steps + 1] its value at each iterate.
        grad_norm: [steps] ‖∂loss/∂θ‖ at θ_0 … θ_steps−1.
        best_step: index of ``params`` in the history.
        num_evaluations: loss evaluations (steps with a gradient, plus the last iterate's).
        filter_runs: forward filter passes over one sequence: num_evaluations × sequences
            (each of the ``steps`` also ran the backward pass).
        timing: ``compile_s`` (first gradient evaluation, compile included) and ``total_s``.
    """

    params: Params
    final_params: Params
    loss: np.ndarray
    log_evidence: np.ndarray
    tracking_loss: np.ndarray
    history: dict
    grad_norm: np.ndarray
    best_step: int
    num_evaluations: int
    filter_runs: int
    timing: dict


def _as_list(x, n, what):
    if x is None:
        return None
    if n == 1 and not isinstance(x, list | tuple):
        return [x]
    x = list(x)
    if len(x) != n:
        raise ValueError(f"{what}: {len(x)} given for {n} sequences")
    return x


def fit(
    dets: Detections | Sequence[Detections],
    params: Params | None = None,
    *,
    steps: int = 100,
    learning_rate: float = 0.05,
    capacity: int = 16,
    assoc: str = "pda",
    init_box=None,
    gt=None,
    fields: Sequence[str] | None = None,
    model=None,
    n_scan: int = 0,
    context: int | None = None,
    regimes=None,
    evidence_weight: float | None = None,
    gt_weight: float = 1.0,
    box: str = "mixture",
    schedule: str = "constant",
    progress: bool | None = None,
    pad_frames: bool = False,
) -> FitResult:
    """Tune ``fields`` of ``params`` by Adam on their logarithms, through the jitted filter.

    Args:
        dets: one `Detections` or a list of them (fitted jointly, equal weight per frame).
        params: the start (default ``Params.default(image_size, fps)`` of the first
            sequence); must be unbatched.
        steps: Adam steps (each one loss-and-gradient evaluation).
        learning_rate: Adam step size in log space (0.05 ≈ 5 % per step at most).
        capacity: hypothesis slots H (static, as for `mhekf_jax.track`).
        assoc: "pda" or "paper" branching (static, as for `mhekf_jax.track`).
        model: the model or its name (static, as for `mhekf_jax.track`).
        n_scan: N-scan pruning depth (static, as for `mhekf_jax.track`).
        context: context objects K (static, as for `mhekf_jax.track`; None: its default).
            With K > 0 the evidence is the joint (Bethe) evidence of the target and the
            context objects (see the module docstring); K = 0 gives SPEC §3's exact one.
        regimes: the motion regimes, as for `mhekf_jax.track` (static; None: its default;
            the nominal one alone runs when ``regime_switch`` is 0, `live_regimes`).
        init_box: the init box (cx, cy, w, h), or one per sequence, or None.
        gt: ground truth [T, 4] (NaN where absent), or one per sequence; adds the tracking
            loss (see the module docstring).
        fields: the `Params` fields to tune; each must start finite and positive (default
            `default_fields`: the four relative noise stds, or the four absolute ones).
        evidence_weight: w_ev; default 1 without ``gt`` and 0 with it (pure tracking loss).
        gt_weight: w_gt.
        box: "mixture" (default) or "map": which box the tracking loss scores.
        schedule: "constant" (default) or "cosine": step i uses
            lr · ½ (1 + cos(π i / steps)), large moves first, then settling.
        progress: progress on stderr, one count per step with the loss it evaluated,
            "compiling" during the first (`mhekf_jax.progress.Bar`): None, a bar only on a
            terminal; True, also a summary line elsewhere; False, nothing.
        pad_frames: run the frame axis at `mhekf_jax.core.detections.frame_bucket` of the
            longest sequence (at most 12.5 % more frames), so that fits of sequences of nearby
            lengths share one compiled objective. The added frames are empty and, like those
            that pad a shorter sequence to the longest, count in neither the evidence nor the
            tracking loss: the same losses to float rounding, at the added frames' run time,
            so off by default. (M is always padded to its `bucket_size`, as `track` pads it.)

    Returns:
        A `FitResult`; ``params`` is the best iterate.

    Raises:
        ValueError: unknown or non-positive fields, a batched ``params``, bad lengths, or
            no sequence with a frame holding a valid detection (nothing to fit).

    Example:
        >>> import mhekf_jax as mk
        >>> dets, gt = mk.synthetic.make_scenario("easy", seed=2, num_frames=25)
        >>> res = fit(dets, steps=3, capacity=4, init_box=gt[0], gt=gt, fields=["meas_std_pos"])
        >>> sorted(res.history), len(res.loss)
        (['meas_std_pos'], 4)
    """
    seqs = [dets] if isinstance(dets, Detections) else list(dets)
    if not seqs or not all(isinstance(d, Detections) for d in seqs):
        raise TypeError("dets must be a Detections or a non-empty list of Detections")
    if not any(d.num_frames and np.asarray(d.valid).any() for d in seqs):
        # the loss would be constant (no frame, or nothing to associate): refuse to "fit"
        raise ValueError("nothing to fit: no sequence has a frame with a detection")
    n_seq = len(seqs)
    sizes = {tuple(d.image_size) for d in seqs}
    if len(sizes) > 1:
        raise ValueError(f"all sequences must share one image size, got {sorted(sizes)}")
    image_size = tuple(seqs[0].image_size)
    if params is None:
        params = Params.default(image_size, fps=seqs[0].fps)
    if not isinstance(params, Params) or params.batch_shape != ():
        raise ValueError("params must be one unbatched mhekf_jax.Params")
    fields = default_fields(params) if fields is None else tuple(fields)
    for k in fields:
        if k not in Params._fields:
            raise ValueError(f"unknown Params field {k!r}; known: {list(Params._fields)}")
        v = float(getattr(params, k))
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"field {k!r} must start finite and positive to fit its log, got {v}")
    if schedule not in ("constant", "cosine"):
        raise ValueError(f"schedule must be 'constant' or 'cosine', got {schedule!r}")
    if box not in ("mixture", "map"):
        raise ValueError(f"box must be 'mixture' or 'map', got {box!r}")
    if int(steps) < 0:
        raise ValueError(f"steps must be >= 0, got {steps}")
    inits = _as_list(init_box, n_seq, "init_box")
    gts = _as_list(gt, n_seq, "gt")
    dtype = jnp.result_type(params.dt)

    t_run = frame_bucket(max(d.num_frames for d in seqs)) if pad_frames else None
    m_run = bucket_size(max(d.max_detections for d in seqs))  # what `track` pads M to anyway
    boxes, scores, valid, lengths = pad_arrays(seqs, num_frames=t_run, max_detections=m_run)
    t_len = boxes.shape[1]
    frame_mask = np.arange(t_len)[None, :] < np.asarray(lengths)[:, None]
    init_arr = (
        np.zeros((n_seq, 4))
        if inits is None
        else np.stack([np.asarray(b, np.float64).reshape(4) for b in inits])
    )
    gt_arr = np.full((n_seq, t_len, 4), np.nan)
    if gts is not None:
        for i, g in enumerate(gts):
            g = np.asarray(g, np.float64)
            if g.shape != (lengths[i], 4):
                raise ValueError(
                    f"gt of sequence {i} must be [{lengths[i]}, 4], got {list(g.shape)}"
                )
            gt_arr[i, : lengths[i]] = g
    data = (
        jnp.asarray(boxes, dtype),
        jnp.asarray(scores, dtype),
        jnp.asarray(valid),
        jnp.asarray(frame_mask),
        jnp.asarray(init_arr, dtype),
        jnp.asarray(gt_arr, dtype),
    )
    w_ev = (1.0 if gts is None else 0.0) if evidence_weight is None else float(evidence_weight)
    if w_ev != 0 and ("clutter_density" in fields or "clutter_rel" in fields):
        raise ValueError(
            "clutter_density (and clutter_rel) cannot be fitted by the evidence: κ is the "
            "normaliser of the "
            "clutter distribution (1/V of the box space), and the evidence is unbounded in it; "
            "fit it with gt= and evidence_weight=0"
        )
    static = dict(
        fields=fields,
        image_size=image_size,
        capacity=int(capacity),
        assoc=assoc,
        model=get_model(model),
        n_scan=int(n_scan),
        context=DEFAULT_CONTEXT if context is None else int(context),
        # a fitted field starts positive, so a switch of 0 is not fitted and stays 0 at every
        # step: the nominal regime alone gives the same losses and gradients, to rounding
        regimes=live_regimes(resolve_regimes(regimes), params),
        has_init=inits is not None,
        has_gt=gts is not None,
        use_map=box == "map",
    )
    weights = (jnp.asarray(w_ev, dtype), jnp.asarray(gt_weight, dtype))

    theta = {k: jnp.log(jnp.asarray(getattr(params, k), dtype)) for k in fields}
    state = adam_init(theta)
    thetas, losses, evs, tls, gnorms = [], [], [], [], []
    t0 = time.perf_counter()
    compile_s = 0.0
    bar = Bar(int(steps), "fit (compiling)" if steps else "fit", unit="steps", progress=progress)
    with bar:
        for i in range(int(steps)):
            (loss, (ev, tl)), grad = _value_and_grad(theta, params, data, *weights, **static)
            thetas.append(theta)
            losses.append(loss), evs.append(ev), tls.append(tl)
            gnorms.append(jnp.sqrt(sum(jnp.sum(g * g) for g in grad.values())))
            lr = learning_rate
            if schedule == "cosine":
                lr = learning_rate * 0.5 * (1 + math.cos(math.pi * i / steps))
            theta, state = _adam_step(theta, grad, state, jnp.asarray(lr, dtype))
            if i == 0:
                jax.block_until_ready(theta)
                compile_s = time.perf_counter() - t0
                bar.set_description("fit")
            if bar.active:  # the loss waits for the step: only when it is shown
                bar.set_postfix(loss=float(loss))
            bar.update()
    loss, (ev, tl) = _value(theta, params, data, *weights, **static)
    thetas.append(theta)
    losses.append(loss), evs.append(ev), tls.append(tl)

    loss_np = np.asarray([float(v) for v in losses])
    finite = np.where(np.isfinite(loss_np), loss_np, np.inf)
    best = int(np.argmin(finite))
    to_params = lambda th: params.replace(**{k: jnp.exp(th[k]) for k in fields})  # noqa: E731
    tl_np = np.asarray([float(v) for v in tls]) if gts is not None else np.full(len(losses), np.nan)
    n_eval = len(losses)
    return FitResult(
        params=to_params(thetas[best]),
        final_params=to_params(thetas[-1]),
        loss=loss_np,
        log_evidence=np.asarray([float(v) for v in evs]),
        tracking_loss=tl_np,
        history={k: np.exp(np.asarray([float(th[k]) for th in thetas])) for k in fields},
        grad_norm=np.asarray([float(g) for g in gnorms]),
        best_step=best,
        num_evaluations=n_eval,
        filter_runs=n_eval * n_seq,
        timing={"compile_s": compile_s, "total_s": time.perf_counter() - t0},
    )
