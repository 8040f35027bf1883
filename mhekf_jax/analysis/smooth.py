"""Hindsight trajectories: backtrace the best hypothesis, then a Rauch–Tung–Striebel smoother.

The filter keeps, per frame, each survivor's ``parent`` slot and ``det_index`` (SPEC §4). From
the best hypothesis of the last frame, `backtrace` follows ``parent`` backwards (one reverse
`lax.scan`) to its whole assignment history: per frame, which detection it absorbed (or none)
and where its trajectory began (a birth, or the ``init_box``). `smooth` then runs a Kalman
filter forward over exactly those measurements (predict-only where none) and the RTS pass
backwards, for one smoothed box per frame.

Frames, segments, restarts. A frame with no track gives NaN. A new trajectory starts at every
birth: after a reset (``max_misses``) or a gap with no track, the backtrace continues from the
best hypothesis of the last frame before the birth, and the smoother never passes information
across that boundary. Each segment is smoothed on its own.

Formulas (extended RTS; F_t = ∂f/∂μ at the filtered mean μ_t|t, as in the filter):

    forward:   μ_t+1|t = f(μ_t|t),  P_t+1|t = F_t P_t|t F_tᵀ + Q_t+1,  then the update with y_t+1
               if assigned (K = P Hᵀ S⁻¹, Joseph form), else μ_t+1|t+1 = μ_t+1|t.
    backward:  G_t = P_t|t F_tᵀ P_t+1|t⁻¹,
               μ_t|T = μ_t|t + G_t (μ_t+1|T − μ_t+1|t),
               P_t|T = P_t|t + G_t (P_t+1|T − P_t+1|t) G_tᵀ.

Motion regimes (docs/DESIGN.md, "Motion regimes"): Q_t+1 = m_r² Q with r the regime of the
traced slot at frame t+1 (``Track.regime``, the regime it was predicted into t+1 with), in the
forward prediction and in the backward step alike, so that the forward pass is the filter's own
recursion along the traced hypothesis. A `Track` without ``regime`` (R = 1) is all nominal.

Fixed lag (``lag=L``, static): online with delay L. The output at frame t is computed at frame
s = min(t + L, T − 1) from data up to s only: the best hypothesis *at frame s* is traced back
to t and smoothed over the window [t, s] (the filtered slot states of the window are those of
the filter, recomputed from ``parent``/``det_index``/``regime``). L = 0 gives the filter's own
MAP estimate; L ≥ T − 1 gives the full smoother (tested).

Example:
    >>> import mhekf_jax as mk
    >>> dets, gt = mk.synthetic.make_scenario("clutter", seed=0, num_frames=40)
    >>> p = mk.Params.default(dets.image_size)
    >>> out = mk.track(dets, p, capacity=16, init_box=gt[0])
    >>> res = smooth(out, dets, p, init_box=gt[0])
    >>> res.box.shape, bool(res.tracking.all())
    ((40, 4), True)
    >>> lag5 = smooth(out, dets, p, init_box=gt[0], lag=5)
    >>> lag5.box.shape
    (40, 4)
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.linalg import cho_solve
from jaxtyping import Array, Bool, Float, Int

from mhekf_jax.core import gaussian, memory
from mhekf_jax.core.detections import Detections, trim_frames
from mhekf_jax.core.models import Model, get_model
from mhekf_jax.core.params import Params, resolve_regimes
from mhekf_jax.core.types import Track

__all__ = ["Backtrace", "SmoothResult", "backtrace", "smooth"]


class Backtrace(NamedTuple):
    """The assignment history of one traced hypothesis.

    Attributes:
        slot: [T] the hypothesis slot it occupied at each frame (-1: no track).
        det_index: [T] the detection slot it absorbed (-1: predict-only, init or no track).
        start: [T] the frame where a trajectory begins (a birth or the ``init_box`` frame).
        tracking: [T] whether the frame has a track.
        regime: [T] the regime of that slot (-1: no track), None when the track has none.
    """

    slot: Int[Array, " T"]
    det_index: Int[Array, " T"]
    start: Bool[Array, " T"]
    tracking: Bool[Array, " T"]
    regime: Int[Array, " T"] | None = None


class SmoothResult(NamedTuple):
    """Smoothed trajectory. Boxes (cx, cy, w, h) are NaN on frames with no track.

    Attributes:
        box: [T, 4] smoothed box h(μ_t|T) (fixed lag: h(μ_t|t+L)).
        cov: [T, 4, 4] its covariance H P Hᵀ.
        mean: [T, n] smoothed state.
        state_cov: [T, n, n] smoothed state covariance.
        filtered_box: [T, 4] the forward-filtered box of the same hypothesis, h(μ_t|t).
        det_index: [T] detection slot assigned at each frame (-1: none).
        slot: [T] slot of the traced hypothesis (-1: no track).
        start: [T] first frame of a trajectory (birth or init).
        tracking: [T] the frame has a track.
        regime: [T] regime of the traced hypothesis (-1: no track), None for a track
            without regimes.
    """

    box: Float[Array, "T 4"]
    cov: Float[Array, "T 4 4"]
    mean: Float[Array, "T n"]
    state_cov: Float[Array, "T n n"]
    filtered_box: Float[Array, "T 4"]
    det_index: Int[Array, " T"]
    slot: Int[Array, " T"]
    start: Bool[Array, " T"]
    tracking: Bool[Array, " T"]
    regime: Int[Array, " T"] | None = None


# -- backtrace ---------------------------------------------------------------------------------


def _trace_step(cur, par, det, tr):
    """One frame of the backtrace: (slot at this frame, its det, start flag, slot one back)."""
    # Nothing being traced yet (the end, or just before a birth): take this frame's best.
    cur = jnp.where(tr, jnp.where(cur < 0, 0, cur), -1)
    ok = cur >= 0
    c = jnp.maximum(cur, 0)
    d = jnp.where(ok, det[c], -1)
    p = jnp.where(ok, par[c], -1)
    return cur, d, ok & (p < 0), p


def _slot_regime(cur, reg):
    """The regime of slot ``cur`` (-1 where nothing is traced)."""
    return jnp.where(cur >= 0, reg[jnp.maximum(cur, 0)], -1)


def _noise_scale(reg, scale):
    """m_r² of regime ``reg`` (1 where there is none, reg < 0)."""
    return jnp.where(reg >= 0, scale[jnp.maximum(reg, 0)], jnp.ones((), scale.dtype))


@jax.jit
def backtrace(parent, det_index, tracking, regime=None) -> Backtrace:
    """Trace the best hypothesis of the last frame back to its assignment history.

    One reverse `lax.scan`: k_T−1 = 0 (the MAP slot), k_t−1 = parent[t, k_t]. Where the
    trace ends (a birth or the init, parent = −1) or the frame has no track, the next
    tracking frame back starts again from its own best slot 0.

    Args:
        parent: [T, H] from a `Track`.
        det_index: [T, H] from a `Track`.
        tracking: [T] from a `Track`.
        regime: [T, H] from a `Track` (optional): gathered along the path as ``det_index``.

    Returns:
        A `Backtrace` (``regime`` None without ``regime``).

    Example:
        >>> par = jnp.array([[-1, -1], [1, 0], [0, 1]])
        >>> det = jnp.array([[0, 1], [-1, 0], [2, -1]])
        >>> bt = backtrace(par, det, jnp.array([True, True, True]))
        >>> bt.slot.tolist(), bt.det_index.tolist(), bt.start.tolist()
        ([1, 0, 0], [1, -1, 2], [True, False, False])
    """
    tracking = jnp.asarray(tracking, bool)
    reg = None if regime is None else jnp.asarray(regime, jnp.int32)

    def body(cur, xs):
        par, det, tr, rg = xs
        cur, d, start, p = _trace_step(cur, par, det, tr)
        r = None if rg is None else _slot_regime(cur, rg)
        return p, (cur, d, start, r)

    _, (slot, det, start, reg_path) = jax.lax.scan(
        body,
        jnp.int32(-1),
        (jnp.asarray(parent, jnp.int32), jnp.asarray(det_index, jnp.int32), tracking, reg),
        reverse=True,
    )
    return Backtrace(slot, det, start, tracking, reg_path)


# -- one Gaussian along a chain ----------------------------------------------------------------


def _process_noise(mean, params, model: Model, noise_scale, dtype):
    """`Model.noise` at ``mean`` in ``dtype``: Q times the regime's variance multiplier m_r²
    (None: Q itself), plus the model's fixed noise."""
    scale = None if noise_scale is None else noise_scale.astype(dtype)
    return model.noise(mean, params, scale).astype(dtype)


def _kf_frame(
    prev_mean,
    prev_cov,
    y,
    det,
    start,
    tracking,
    init_state,
    params,
    model: Model,
    noise_scale=None,
):
    """Filtered (μ_t|t, P_t|t) of one hypothesis at one frame, from its state one frame back.

    start & det ≥ 0: birth at y; start & det < 0: the init state; else predict (with Q times
    ``noise_scale``, the m_r² of the regime it was predicted into this frame with; None: Q),
    then update with y when det ≥ 0. Frames with no track get the placeholder (0, I).
    """
    dtype = prev_mean.dtype
    q = _process_noise(prev_mean, params, model, noise_scale, dtype)
    mean_bar, cov_bar = gaussian.predict(prev_mean, prev_cov, model.f, q, params.dt)
    r = model.meas_noise(model.h(mean_bar), params).astype(dtype)  # R at the predicted box
    innov = gaussian.innovate(mean_bar, cov_bar, model.h, r)
    upd_mean = gaussian.update_mean(mean_bar, innov, y)
    born_mean, born_cov = model.init(y, params)
    init_mean, init_cov = init_state
    upd = det >= 0
    mean = jnp.where(upd, upd_mean, mean_bar)
    cov = jnp.where(upd, innov.cov_post, cov_bar)
    mean = jnp.where(start, jnp.where(upd, born_mean.astype(dtype), init_mean), mean)
    cov = jnp.where(start, jnp.where(upd, born_cov.astype(dtype), init_cov), cov)
    n = mean.shape[-1]
    mean = jnp.where(tracking, mean, jnp.zeros_like(mean))
    cov = jnp.where(tracking, cov, jnp.eye(n, dtype=dtype))
    return mean, cov


def _rts_step(mean_f, cov_f, mean_next, cov_next, cont, params, model: Model, noise_scale=None):
    """One backward RTS step; where the next frame does not continue this one, the filter.

    ``noise_scale``: m_r² of the next frame's regime, as in the forward prediction into it.
    """
    dtype = mean_f.dtype
    q = _process_noise(mean_f, params, model, noise_scale, dtype)
    mean_p, cov_p = gaussian.predict(mean_f, cov_f, model.f, q, params.dt)
    jac = jax.jacfwd(model.f)(mean_f, params.dt)
    # G = P_f Fᵀ P_p⁻¹  ⇔  P_p Gᵀ = F P_f
    gain = cho_solve((jnp.linalg.cholesky(cov_p), True), jac @ cov_f).T
    mean_s = mean_f + gain @ (mean_next - mean_p)
    cov_s = gaussian.symmetrize(cov_f + gain @ (cov_next - cov_p) @ gain.T)
    return jnp.where(cont, mean_s, mean_f), jnp.where(cont, cov_s, cov_f)


def _init_state(init_box, params, model: Model, dtype):
    mean, cov = model.init(jnp.asarray(init_box, dtype), params)
    return mean.astype(dtype), cov.astype(dtype)


def _boxes(mean, cov, tracking, model: Model):
    box, box_cov = jax.vmap(gaussian.observe, in_axes=(0, 0, None))(mean, cov, model.h)
    nan = jnp.asarray(jnp.nan, box.dtype)
    return (
        jnp.where(tracking[:, None], box, nan),
        jnp.where(tracking[:, None, None], box_cov, nan),
    )


def _measurements(boxes, det, dtype):
    """y_t = boxes[t, det_t] (zeros where det_t < 0, so nothing unused reaches arithmetic)."""
    t_len, m = boxes.shape[:2]
    if m == 0:
        return jnp.zeros((t_len, 4), dtype)
    y = boxes[jnp.arange(t_len), jnp.clip(det, 0, m - 1)].astype(dtype)
    return jnp.where((det >= 0)[:, None], y, 0.0)


# -- the full smoother -------------------------------------------------------------------------


def _full(bt: Backtrace, boxes, params, init_box, model: Model, scale):
    """``scale`` [R]: the regimes' m_r² (None: a track without regimes, all Q)."""
    dtype = jnp.result_type(params.dt)
    n = model.state_dim
    init_state = _init_state(init_box, params, model, dtype)
    y = _measurements(boxes, bt.det_index, dtype)
    q_scale = q_next = None
    if scale is not None and bt.regime is not None:
        q_scale = _noise_scale(bt.regime, scale)  # [T] into frame t
        q_next = jnp.concatenate([q_scale[1:], jnp.ones_like(q_scale[:1])])  # t → t+1

    def forward(carry, xs):
        *frame, qs = xs
        mean, cov = _kf_frame(*carry, *frame, init_state, params, model, qs)
        return (mean, cov), (mean, cov)

    carry0 = (jnp.zeros((n,), dtype), jnp.eye(n, dtype=dtype))
    _, (mean_f, cov_f) = jax.lax.scan(
        forward, carry0, (y, bt.det_index, bt.start, bt.tracking, q_scale)
    )

    # frame t+1 continues frame t's trajectory
    cont = jnp.concatenate([bt.tracking[1:] & ~bt.start[1:], jnp.zeros((1,), bool)])
    cont = cont & bt.tracking

    def backward(carry, xs):
        m_f, c_f, ct, qs = xs
        mean, cov = _rts_step(m_f, c_f, *carry, ct, params, model, qs)
        return (mean, cov), (mean, cov)

    _, (mean_s, cov_s) = jax.lax.scan(backward, carry0, (mean_f, cov_f, cont, q_next), reverse=True)
    return mean_f, cov_f, mean_s, cov_s


# -- fixed lag ---------------------------------------------------------------------------------


def _slot_states(track_arrays, boxes, params, init_box, model: Model, scale):
    """Every slot's filtered (μ, P) at every frame, [T, H, n] and [T, H, n, n].

    Recomputed from ``parent``/``det_index``: a survivor is its parent's state, predicted (in
    its own regime at this frame, Q times m_r² of ``scale``; all Q without regimes) and
    updated with its detection, or a birth / the init. This is the filter's own recursion.
    """
    parent, det_index, tracking, n_active, regime = track_arrays
    dtype = jnp.result_type(params.dt)
    num_h, n = parent.shape[1], model.state_dim
    init_state = _init_state(init_box, params, model, dtype)
    slots = jnp.arange(num_h)
    use_regimes = scale is not None and regime is not None

    def forward(carry, xs):
        par, det, na, bx, rg = xs
        alive = slots < na
        y = _measurements(jnp.broadcast_to(bx, (num_h, *bx.shape)), det, dtype)
        prev_mean, prev_cov = carry[0][jnp.maximum(par, 0)], carry[1][jnp.maximum(par, 0)]
        qs = _noise_scale(jnp.where(alive, rg, -1), scale) if use_regimes else None
        kf = functools.partial(_kf_frame, init_state=init_state, params=params, model=model)
        mean, cov = jax.vmap(kf)(prev_mean, prev_cov, y, det, par < 0, alive, noise_scale=qs)
        return (mean, cov), (mean, cov)

    carry0 = (
        jnp.zeros((num_h, n), dtype),
        jnp.broadcast_to(jnp.eye(n, dtype=dtype), (num_h, n, n)),
    )
    xs = (parent, det_index, n_active, boxes, regime if use_regimes else None)
    _, out = jax.lax.scan(forward, carry0, xs)
    return out


def _fixed_lag(track_arrays, boxes, params, init_box, model: Model, lag: int, scale):
    parent, det_index, tracking, _, regime = track_arrays
    use_regimes = scale is not None and regime is not None
    slot_mean, slot_cov = _slot_states(track_arrays, boxes, params, init_box, model, scale)
    t_len = parent.shape[0]
    dtype = slot_mean.dtype
    n = model.state_dim

    def window(t):
        s = jnp.minimum(t + lag, t_len - 1)

        def body(carry, j):
            cur, mean_n, cov_n, cont_n, scale_n, out = carry
            f = jnp.maximum(s - j, 0)
            active = s - j >= t
            cur, d, start, p = _trace_step(cur, parent[f], det_index[f], tracking[f])
            c = jnp.maximum(cur, 0)
            mean_f, cov_f = slot_mean[f, c], slot_cov[f, c]
            # the step back from f + 1 uses the regime of the traced slot at f + 1
            mean_s, cov_s = _rts_step(mean_f, cov_f, mean_n, cov_n, cont_n, params, model, scale_n)
            r = _slot_regime(cur, regime[f]) if use_regimes else jnp.int32(-1)
            new_out = (mean_s, cov_s, mean_f, cov_f, cur, d, start, tracking[f], r)
            out = jax.tree.map(lambda a, b: jnp.where(active, a, b), new_out, out)
            scale_f = _noise_scale(r, scale) if use_regimes else None
            # frame f continues frame f − 1 iff it is tracked and not a trajectory start
            carry = (p, mean_s, cov_s, (cur >= 0) & ~start, scale_f, out)
            return carry, None

        zeros, eye = jnp.zeros((n,), dtype), jnp.eye(n, dtype=dtype)
        out0 = (zeros, eye, zeros, eye, jnp.int32(-1), jnp.int32(-1), False, False, jnp.int32(-1))
        scale0 = jnp.ones((), scale.dtype) if use_regimes else None
        carry0 = (jnp.int32(-1), zeros, eye, False, scale0, out0)
        (*_, out), _ = jax.lax.scan(body, carry0, jnp.arange(lag + 1))
        return out

    return jax.vmap(window)(jnp.arange(t_len))


# -- public entry point ------------------------------------------------------------------------


@functools.partial(jax.jit, static_argnames=("model", "lag", "regimes"))
def _smooth_arrays(
    parent, det_index, tracking, n_active, regime, boxes, params, init_box, model, lag, regimes
):
    tracking = jnp.asarray(tracking, bool)
    dtype = jnp.result_type(params.dt)
    scale = None  # no regimes: Q itself, exactly as without them
    if regime is not None:
        regime = jnp.asarray(regime, jnp.int32)
        scale = jnp.asarray(regimes, dtype) ** 2  # m_r², as `filter._parents`
    if lag is None:
        bt = backtrace(parent, det_index, tracking, regime)
        mean_f, cov_f, mean_s, cov_s = _full(bt, boxes, params, init_box, model, scale)
        slot, det, start, reg_path = bt.slot, bt.det_index, bt.start, bt.regime
    else:
        arrays = (parent, det_index, tracking, n_active, regime)
        mean_s, cov_s, mean_f, cov_f, slot, det, start, tracking, reg_path = _fixed_lag(
            arrays, boxes, params, init_box, model, lag, scale
        )
        reg_path = None if regime is None else reg_path
    box, box_cov = _boxes(mean_s, cov_s, tracking, model)
    filtered_box, _ = _boxes(mean_f, cov_f, tracking, model)
    nan = jnp.asarray(jnp.nan, mean_s.dtype)
    return SmoothResult(
        box=box,
        cov=box_cov,
        mean=jnp.where(tracking[:, None], mean_s, nan),
        state_cov=jnp.where(tracking[:, None, None], cov_s, nan),
        filtered_box=filtered_box,
        det_index=det,
        slot=slot,
        start=start,
        tracking=tracking,
        regime=reg_path,
    )


def smooth(
    track: Track,
    dets: Detections,
    params: Params | None = None,
    *,
    lag: int | None = None,
    model=None,
    init_box=None,
    regimes=None,
    pad_frames: bool = False,
) -> SmoothResult:
    """Hindsight trajectory of a filtered sequence: backtrace + RTS smoother (jitted).

    Args:
        track: the `Track` of `mhekf_jax.track` on ``dets`` (needs ``parent``,
            ``det_index``, ``tracking``, ``n_active``).
        dets: the same `Detections`.
        params: the same `Params` (default `Params.default(dets.image_size)`).
        lag: None (default): the full smoother, every frame uses all T frames. An int L ≥ 0
            (static): fixed-lag, online with delay L, the output at frame t uses frames up to
            min(t + L, T − 1) only, the assignment included (see the module docstring).
        model: the filter's model (default constant velocity).
        init_box: the ``init_box`` the track was run with (needed to restart its trajectory).
        regimes: the motion regimes the track was run with (static; default
            `mhekf_jax.DEFAULT_REGIMES`, as `mhekf_jax.track`): the traced hypothesis is
            predicted with Q times m_r² of its regime at each frame (``Track.regime``). A
            track without ``regime`` (R = 1) is predicted with Q throughout.
        pad_frames: as for `mhekf_jax.track` (static; a call from the host): T runs as its
            `mhekf_jax.core.detections.frame_bucket`, the appended frames without a track,
            and the outputs are cut back to T. The same outputs, bit for bit: a frame
            without a track starts no trace and continues none, in the full smoother and
            in a fixed lag's windows alike; sequences of nearby lengths share one program.
            The detection axis runs at its bucket always, as in `mhekf_jax.track`.

    Returns:
        A `SmoothResult`.

    Raises:
        ValueError: a Track without the needed fields, a length mismatch, a negative lag,
            ``regimes`` that are not those of the track (their number), or a track that starts
            from an init box when ``init_box`` is not given.

    Example:
        >>> import mhekf_jax as mk
        >>> dets, gt = mk.synthetic.make_scenario("occlusion", seed=1, num_frames=30)
        >>> out = mk.track(dets, capacity=8)
        >>> res = smooth(out, dets)
        >>> bool(np.isfinite(np.asarray(res.box)[np.asarray(res.tracking)]).all())
        True
    """
    if not isinstance(dets, Detections):
        raise TypeError(f"dets must be a mhekf_jax.Detections, got {type(dets).__name__}")
    needed = ("parent", "det_index", "tracking", "n_active")
    missing = [f for f in needed if getattr(track, f, None) is None]
    if missing:
        raise ValueError(f"smooth needs the Track fields {missing} (run track without outputs=)")
    if np.shape(track.parent)[0] != dets.num_frames:
        raise ValueError(
            f"track has {np.shape(track.parent)[0]} frames, dets has {dets.num_frames}"
        )
    if lag is not None and (
        isinstance(lag, bool) or not isinstance(lag, int | np.integer) or lag < 0
    ):
        raise ValueError(f"lag must be None or a non-negative integer, got {lag!r}")
    regimes = resolve_regimes(regimes)
    regime = getattr(track, "regime", None)
    prob = getattr(track, "regime_prob", None)
    if regime is not None and prob is not None and np.shape(prob)[-1] != len(regimes):
        raise ValueError(
            f"the track has {np.shape(prob)[-1]} motion regimes, regimes= gives {len(regimes)}: "
            "pass the regimes the track was run with"
        )
    if params is None:
        params = Params.default(dets.image_size)
    model = get_model(model)
    dtype = jnp.result_type(params.dt)
    if init_box is None:
        _check_no_init(track)
        init_box = jnp.zeros(4, dtype)
    frames = dets.num_frames
    dets = dets.padded()  # M to its bucket: det_index names the same slots
    arrays = (track.parent, track.det_index, track.tracking, track.n_active, regime)
    if pad_frames and not memory.is_traced(arrays, dets.boxes, params, init_box):
        dets = dets.padded_frames()
        arrays = _padded_track(arrays, dets.num_frames)
    out = _smooth_arrays(
        *arrays,
        jnp.asarray(dets.boxes, dtype),
        params,
        jnp.asarray(init_box, dtype),
        model=model,
        # L >= T - 1 is the full smoother (docs/DESIGN.md), so with T = 0 every L is
        lag=None if lag is None or frames == 0 else int(lag),
        regimes=regimes,
    )
    return trim_frames(out, frames) if dets.num_frames > frames else out


def _padded_track(arrays, t: int):
    """``(parent, det_index, tracking, n_active, regime)`` of a `Track` with frames appended up
    to ``t`` that have no track: no parent, no detection, no active slot, no regime."""
    fills = (-1, -1, False, 0, -1)

    def pad(a, fill):
        if a is None:
            return None
        a = np.asarray(a)
        extra = np.full((t - a.shape[0], *a.shape[1:]), fill, a.dtype)
        return np.concatenate([a, extra])

    return tuple(pad(a, f) for a, f in zip(arrays, fills, strict=True))


def _check_no_init(track: Track):
    """A trajectory start without a detection is an init box: it must be given."""
    try:
        par = np.asarray(track.parent)
        det = np.asarray(track.det_index)
        tr = np.asarray(track.tracking)
    except jax.errors.TracerArrayConversionError:
        return
    if par.shape[0] and tr[0] and par[0, 0] == -1 and det[0, 0] == -1:
        raise ValueError("the track starts from an init box: pass the same init_box to smooth")
