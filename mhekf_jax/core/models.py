"""Motion and measurement models (SPEC §2).

A `Model` is static configuration: the filter takes the Jacobians of ``f`` and ``h`` with
`jax.jacfwd` at the prior / predicted mean, so any differentiable pair plugs in.

- ``f(mu, dt) -> mu'``: motion, state [n] -> state [n].
- ``h(mu) -> y``: measurement, state [n] -> box (cx, cy, w, h) [4]. The box a hypothesis
  reports is ``h(mu)``, its covariance ``H Σ Hᵀ``.
- ``process_noise(mu, params) -> Q`` [n, n] (at the prior mean) and
  ``meas_noise(box, params) -> R`` [4, 4] (at the predicted box h(μ̄), so noise can scale with
  the object: docs/DESIGN.md, "Noise that means the same at every size and frame rate").
- ``init(y, params) -> (mu, P0)``: the birth state of a detection box y (SPEC §3 "Birth").

`constant_velocity()` is the default (the SPEC's linear model, in the exact 2x2-block
layout); `log_size()` keeps log-width
and log-height in the state so boxes stay positive; `detector_bias()` adds a state per
coordinate for the detector's error that persists over frames (12 states, exact 3x3 blocks).
`custom(f, h)` wraps a user's pair of functions with the constant-velocity noise and birth of
an 8-dimensional state.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from mhekf_jax.core import bias_blocks, blocks, gaussian

LAYOUTS = ("dense", "blocks", "bias_blocks")


@dataclasses.dataclass(frozen=True)
class Model:
    """A motion/measurement model and the covariance layout the filter stores it in.

    Hashable, so it is static jit configuration: a new Model object means a new compilation.

    Attributes:
        name: short name used in reprs and files.
        f: motion function ``f(mu, dt)``.
        h: measurement function ``h(mu)`` returning a (cx, cy, w, h) box.
        process_noise: ``Q(mu, params)`` at the prior mean.
        meas_noise: ``R(box, params)`` at the predicted box ``h(μ̄)``.
        init: ``(mu, P0) = init(y, params)``.
        state_dim: n, the length of the state.
        layout: how each slot's covariance is stored (a static choice):

            - ``"dense"``: full [n, n] matrices; F and H are the Jacobians of f and h
              (`jax.jacfwd`), so any differentiable pair works (`mhekf_jax.core.gaussian`).
            - ``"blocks"``: the constant-velocity model's exact per-coordinate 2x2 blocks,
              [4, 3] per slot (`mhekf_jax.core.blocks`). Only valid with this module's
              constant-velocity f, h, Q, R and birth: a Model that names other functions with
              this layout is refused, so replacing ``f`` or ``h`` can never keep the old maths.
            - ``"bias_blocks"``: `detector_bias`'s exact per-coordinate 3x3 blocks, [4, 6] per
              slot (`mhekf_jax.core.bias_blocks`), under the same rule.
        fixed_noise: optional ``Q_0(mu, params)`` added to the process noise after the
            motion regime's multiplier scales ``process_noise`` (`detector_bias`: the
            detector's persistent error, which is not motion); None adds nothing.

    The methods below are the one interface `mhekf_jax.core.filter.step` uses; each takes
    all H slots at once (leading axis H).
    """

    name: str
    f: Callable
    h: Callable
    process_noise: Callable
    meas_noise: Callable
    init: Callable
    state_dim: int = 8
    layout: str = "dense"
    fixed_noise: Callable | None = None

    def __post_init__(self):
        if self.layout not in LAYOUTS:
            raise ValueError(f"layout must be one of {LAYOUTS}, got {self.layout!r}")
        mine = (self.f, self.h, self.process_noise, self.meas_noise, self.init)
        if self.layout == "blocks" and (
            mine not in _BLOCK_MODELS or self.state_dim != 8 or self.fixed_noise is not None
        ):
            raise ValueError(
                f"model {self.name!r}: layout='blocks' is exact only for the f, h, "
                "process_noise, meas_noise and init of this module's constant_velocity and "
                "log_size; a model with other functions needs layout='dense'"
            )
        fns = _BIAS_BY_F.get(self.f)
        if self.layout == "bias_blocks" and (
            fns is None
            or mine != tuple(fns[:5])
            or self.fixed_noise is not fns.fixed_noise
            or self.state_dim != 12
        ):
            raise ValueError(
                f"model {self.name!r}: layout='bias_blocks' is exact only for the functions "
                "of this module's detector_bias; a model with other functions needs "
                "layout='dense'"
            )

    @property
    def _log_blocks(self) -> bool:
        # the blocks layout of `log_size`: per-coordinate Jacobians (1, 1, w, h) of h
        return self.layout == "blocks" and self.h is _ls_h

    @property
    def separable(self) -> bool:
        """True for the ``"blocks"`` layout (the name earlier versions used)."""
        return self.layout == "blocks"

    @property
    def blockwise(self) -> bool:
        """True for a per-coordinate layout (``"blocks"`` or ``"bias_blocks"``), whose
        likelihood is elementwise in the slots and detections."""
        return self.layout in ("blocks", "bias_blocks")

    # -- the layout interface -------------------------------------------------------------

    def empty(self, capacity: int, dtype):
        """Placeholder mean [H, n] (zeros) and covariance (identity) of empty slots."""
        mean = jnp.zeros((capacity, self.state_dim), dtype)
        if self.layout == "blocks":
            return mean, blocks.empty(capacity, dtype)
        if self.layout == "bias_blocks":
            return mean, bias_blocks.empty(capacity, dtype)
        return mean, jnp.broadcast_to(
            jnp.eye(self.state_dim, dtype=dtype), (capacity, self.state_dim, self.state_dim)
        )

    def birth(self, y, params):
        """Birth state (μ, P0) of boxes y [..., 4] (SPEC §3 "Birth")."""
        if self._log_blocks:  # `_ls_init` in blocks: sizes and their variances in log units
            mean, cov = blocks.birth(y, *_ls_birth_var(y, params))
            return mean.at[..., 2:4].set(jnp.log(floor_size(y)[..., 2:4])), cov
        if self.layout == "blocks":
            return blocks.birth(y, meas_var(params, y), vel_var(params, y))
        if self.layout == "bias_blocks":
            white, bias = _BIAS_BY_F[self.f].split(params, y)
            return bias_blocks.birth(y, white, vel_var(params, y), bias)
        if y.ndim == 1:
            mu, p0 = self.init(y, params)
            return mu.astype(y.dtype), p0.astype(y.dtype)
        mu, p0 = jax.vmap(self.init, in_axes=(0, None))(y, params)
        return mu.astype(y.dtype), p0.astype(y.dtype)

    def predict(self, mean, cov, params, noise_scale=None):
        """Predict every slot (SPEC §3 step 1): μ̄ = f(μ), Σ̄ = F Σ Fᵀ + Q.

        ``noise_scale`` [H] (optional) multiplies each slot's Q: the variance multiplier
        m_r² of its motion regime (docs/DESIGN.md, "Motion regimes"); None is Q itself.
        """
        if self.layout == "bias_blocks":  # f, Q and the fixed Q of `detector_bias` in blocks
            fns = _BIAS_BY_F[self.f]
            box = mean[..., :4]
            var = accel_var(params, box)
            if noise_scale is not None:
                var = var * noise_scale[..., None]
            bias = fns.split(params, box)[1]
            return bias_blocks.predict(mean, cov, params.dt, var, bias, fns.phi(params.dt))
        if self.layout == "blocks":
            if self._log_blocks:  # `_ls_q` in blocks
                var = _ls_accel_var(mean, params)
            else:
                var = accel_var(params, mean[..., :4])
            if noise_scale is not None:
                var = var * noise_scale[..., None]
            return blocks.predict(mean, cov, params.dt, var)
        scale_axis = None if noise_scale is None else 0
        q = jax.vmap(self.noise, in_axes=(0, None, scale_axis))(mean, params, noise_scale)
        return jax.vmap(gaussian.predict, in_axes=(0, 0, None, 0, None))(
            mean, cov, self.f, q, params.dt
        )

    def noise(self, mu, params, noise_scale=None):
        """The dense Q of one prior mean μ [n]: ``process_noise`` times the regime's variance
        multiplier m_r² (None: unscaled), plus ``fixed_noise`` where the model has one (the
        dense layout's `predict` and the smoother, `mhekf_jax.analysis.smooth`)."""
        q = self.process_noise(mu, params)
        if noise_scale is not None:
            q = q * noise_scale
        if self.fixed_noise is not None:
            q = q + self.fixed_noise(mu, params)
        return q

    def innovate(self, mean_bar, cov_bar, params):
        """Innovate every slot once (SPEC §3 step 2): ŷ, S, K and the updated covariance.

        Returns a per-slot pytree (leading axis H) with a ``cov_post`` field:
        `mhekf_jax.core.gaussian.Innovation` or `mhekf_jax.core.blocks.Innovation`.
        """
        if self._log_blocks:  # R of `_cv_r` at h(μ̄), H = ∂h/∂μ = diag(1, 1, w, h) per block
            box = _ls_h(mean_bar)
            return blocks.innovate(mean_bar, cov_bar, meas_var(params, box), box, box_jac(box))
        if self.layout == "blocks":
            return blocks.innovate(mean_bar, cov_bar, meas_var(params, mean_bar[..., :4]))
        if self.layout == "bias_blocks":  # R of `detector_bias`: the white part
            white = _BIAS_BY_F[self.f].split(params, mean_bar[..., :4])[0]
            return bias_blocks.innovate(mean_bar, cov_bar, white)
        r = self.meas_noise_at(mean_bar, params).astype(cov_bar.dtype)
        return jax.vmap(gaussian.innovate, in_axes=(0, 0, None, 0))(mean_bar, cov_bar, self.h, r)

    def meas_noise_at(self, mean_bar, params):
        """R at the predicted box h(μ̄) of each slot: mean_bar [..., n] → [..., 4, 4]."""
        fn = lambda m: self.meas_noise(self.h(m), params)  # noqa: E731
        for _ in range(mean_bar.ndim - 1):
            fn = jax.vmap(fn)
        return fn(mean_bar)

    def log_likelihood(self, innov, y):
        """log N(y_i; ŷ_k, S_k) and d²_ki for every slot k and box y_i [M, 4] → [H, M] each."""
        if self.blockwise:
            return blocks.log_likelihood(innov, y)
        return jax.vmap(gaussian.log_likelihood, in_axes=(0, None))(innov, y)

    def update_mean(self, mean_bar, innov, y):
        """μ = μ̄ + K (y − ŷ) row by row: mean_bar [H, n], innov of the same H rows, y [H, 4].

        The updated covariance is ``innov.cov_post`` (it does not depend on y).
        """
        if self.layout == "blocks":
            return blocks.update_mean(mean_bar, innov, y)
        if self.layout == "bias_blocks":
            return bias_blocks.update_mean(mean_bar, innov, y)
        return jax.vmap(gaussian.update_mean)(mean_bar, innov, y)

    def observe(self, mean, cov):
        """Each slot's box h(μ) [H, 4] and its covariance H Σ Hᵀ [H, 4, 4]."""
        if self._log_blocks:
            box = _ls_h(mean)
            return box, blocks.observe(mean, cov, box_jac(box))[1]
        if self.layout == "blocks":
            return blocks.observe(mean, cov)
        if self.layout == "bias_blocks":
            return bias_blocks.observe(mean, cov)
        return jax.vmap(gaussian.observe, in_axes=(0, 0, None))(mean, cov, self.h)

    def to_dense(self, cov):
        """Full covariances [..., n, n] from this layout's storage."""
        if self.layout == "blocks":
            return blocks.to_dense(cov)
        if self.layout == "bias_blocks":
            return bias_blocks.to_dense(cov)
        return cov


def _cv_f(mu, dt):
    # F = [[I4, dt I4], [0, I4]]
    return jnp.concatenate([mu[:4] + dt * mu[4:], mu[4:]])


def _cv_h(mu):
    return mu[:4]


def white_noise_accel_q(dt, sigmas):
    """Discrete white-noise acceleration Q for an 8-state (4 positions, 4 velocities).

    Q_j = σ_j² [[dt⁴/4, dt³/2], [dt³/2, dt²]] on (position j, velocity j) (SPEC §2).
    """
    return white_noise_accel_q_var(dt, sigmas**2)


def white_noise_accel_q_var(dt, var):
    """`white_noise_accel_q` from the variances σ_j² [4]."""
    q_pp = jnp.diag(var * dt**4 / 4)
    q_pv = jnp.diag(var * dt**3 / 2)
    q_vv = jnp.diag(var * dt**2)
    return jnp.block([[q_pp, q_pv], [q_pv, q_vv]])


MIN_SIZE = 1.0  # px: box sizes are floored at this where noise scales with them (and for logs)


def floor_size(boxes):
    """Boxes [..., 4] (cx, cy, w, h) with w, h floored at `MIN_SIZE` (NaN stays NaN): what
    the filter reports keeps a positive size (docs/DESIGN.md, "Lost and found")."""
    return jnp.concatenate([boxes[..., :2], jnp.maximum(boxes[..., 2:4], MIN_SIZE)], -1)


def box_scale(box):
    """Per-coordinate size (w, h, w, h) of boxes [..., 4] (cx, cy, w, h), floored at 1 px.

    Horizontal quantities (cx, w) scale with the width, vertical ones (cy, h) with the height,
    as in ByteTrack's ``KalmanFilterXYWH`` (docs/DESIGN.md, "Noise that means the same ...").
    """
    wh = jnp.maximum(box[..., 2:4], MIN_SIZE)
    return jnp.concatenate([wh, wh], -1)


def _per_coord(pos, size):
    return jnp.stack([pos, pos, size, size])


def _abs_rel_var(abs_std, rel, box):
    # σ² = σ_abs² + (ρ·s)²: with ρ = 0 exactly σ_abs² (x + 0 is x in floating point)
    return abs_std**2 + (rel * box_scale(box)) ** 2


def accel_var(params, box):
    """σ_a,j² per coordinate [..., 4] for boxes [..., 4] (the prior mean's box)."""
    return _abs_rel_var(
        _per_coord(params.accel_std_pos, params.accel_std_size),
        _per_coord(params.accel_rel_pos, params.accel_rel_size),
        box,
    )


def meas_var(params, box):
    """σ_r,j² per coordinate [..., 4] at boxes [..., 4] (the predicted box)."""
    return _abs_rel_var(
        _per_coord(params.meas_std_pos, params.meas_std_size),
        _per_coord(params.meas_rel_pos, params.meas_rel_size),
        box,
    )


def vel_var(params, box):
    """Birth velocity variance per coordinate [..., 4] at detection boxes [..., 4]."""
    v = jnp.stack([params.init_vel_std] * 4)
    r = jnp.stack([params.init_vel_rel] * 4)
    return _abs_rel_var(v, r, box)


def _cv_q(mu, params):
    return white_noise_accel_q_var(params.dt, accel_var(params, mu[:4]))


def _cv_r(box, params):
    return jnp.diag(meas_var(params, box))


def _cv_init(y, params):
    mu = jnp.concatenate([y, jnp.zeros_like(y)])
    var = jnp.concatenate([meas_var(params, y), vel_var(params, y)])
    return mu.astype(y.dtype), jnp.diag(var).astype(y.dtype)


@functools.cache
def constant_velocity(separable: bool = True) -> Model:
    """The SPEC §2 model: state (cx, cy, w, h, v_cx, v_cy, v_w, v_h), h(μ) = μ[:4].

    ``separable=True`` (default) stores covariances in the exact per-coordinate 2x2 blocks
    (``layout="blocks"``, `mhekf_jax.core.blocks`); ``separable=False`` stores full 8x8
    matrices with Jacobians by `jax.jacfwd` (``layout="dense"``), with the same results.

    Example:
        >>> m = constant_velocity()
        >>> m.f(jnp.arange(8.0), 1.0).tolist()[:4]
        [4.0, 6.0, 8.0, 10.0]
    """
    name = "constant_velocity" if separable else "constant_velocity_general"
    return Model(name, _cv_f, _cv_h, _cv_q, _cv_r, _cv_init, 8, "blocks" if separable else "dense")


def linear_matrices(params, box=None) -> dict:
    """The constant-velocity model's F, Q, H, R and birth covariance P0 as arrays (SPEC §2).

    The same functions the filter uses (`white_noise_accel_q`, the model's R and birth), for
    code that runs the model outside JAX, such as the SORT baseline
    (`mhekf_jax.eval.baselines`). ``params`` must be unbatched; the arrays have its dtype.
    Noise that scales with the box (the ``*_rel`` fields) is evaluated at ``box`` (cx, cy,
    w, h); the default, None, is a box of 1 px (so only the absolute parts are meaningful).

    Example:
        >>> import mhekf_jax as mk
        >>> m = linear_matrices(mk.Params.default())
        >>> m["F"].shape, m["Q"].shape, m["H"].shape, m["R"].shape, m["P0"].shape
        ((8, 8), (8, 8), (4, 8), (4, 4), (8, 8))
    """
    dtype = jnp.result_type(params.dt)
    zero = jnp.zeros(8, dtype)
    at = zero.at[:4].set(jnp.zeros(4) if box is None else jnp.asarray(box, dtype))
    return {
        "F": jax.jacfwd(_cv_f)(zero, params.dt),
        "Q": _cv_q(at, params),
        "H": jax.jacfwd(_cv_h)(zero),
        "R": _cv_r(at[:4], params),
        "P0": _cv_init(at[:4], params)[1],
    }


def _ls_h(mu):
    """h(μ) of `log_size` for means [..., 8]: (cx, cy, exp(log w), exp(log h))."""
    return jnp.concatenate([mu[..., :2], jnp.exp(mu[..., 2:4])], -1)


def box_jac(box):
    """The diagonal of ∂h/∂μ of `log_size` per coordinate at the box h(μ) [..., 4]:
    (1, 1, w, h) (the derivative of exp(log w) is w)."""
    return jnp.concatenate([jnp.ones_like(box[..., :2]), box[..., 2:4]], -1)


def _ls_jac(box):
    """(1, 1, w, h) with w, h floored at `MIN_SIZE`: the factors that turn the size
    variances of `log_size`'s noise and birth from px² into log units."""
    return box_jac(floor_size(box))


def _ls_accel_var(mu, params):
    """σ_a² per coordinate [..., 4] of `log_size` at the prior means [..., 8]: those of the
    box h(μ), the sizes' divided by the current size² (log units)."""
    box = _ls_h(mu)
    return accel_var(params, box) / _ls_jac(box) ** 2


def _ls_birth_var(y, params):
    """(σ_meas², σ_v²) per coordinate [..., 4] of a `log_size` birth at boxes y [..., 4], the
    sizes' in log units."""
    jac2 = _ls_jac(y) ** 2
    return meas_var(params, y) / jac2, vel_var(params, y) / jac2


def _ls_q(mu, params):
    return white_noise_accel_q_var(params.dt, _ls_accel_var(mu, params))


def _ls_init(y, params):
    meas, vel = _ls_birth_var(y, params)
    mu = jnp.concatenate([y[:2], jnp.log(floor_size(y)[2:4]), jnp.zeros(4, y.dtype)])
    return mu.astype(y.dtype), jnp.diag(jnp.concatenate([meas, vel])).astype(y.dtype)


@functools.cache
def log_size(separable: bool = True) -> Model:
    """Nonlinear model: state (cx, cy, log w, log h, v_cx, v_cy, v_logw, v_logh).

    Motion is constant velocity in that state; the measurement
    h(μ) = (cx, cy, exp(log w), exp(log h)) is nonlinear, so boxes keep a positive size and
    the filter's H = ∂h/∂μ varies with the state. Size noise (px) is converted to log units
    by the current size (first order); R is that of `constant_velocity` at the predicted box.
    A box-relative noise is then the same in log units at every size, so a shrinking box
    does not make its own size ever more certain.

    ``separable=True`` (default) stores the exact per-coordinate 2x2 blocks, as
    `constant_velocity` does: F, Q and R are per coordinate and ∂h/∂μ = diag(1, 1, w, h) on
    the positions, so the blocks stay blocks (`mhekf_jax.core.blocks.innovate` with its
    Jacobian); ``separable=False`` stores full 8x8 matrices with Jacobians by `jax.jacfwd`,
    with the same results.

    Example:
        >>> m = log_size()
        >>> [round(v, 3) for v in m.h(jnp.array([1.0, 2.0, 0.0, 0.0, 0, 0, 0, 0])).tolist()]
        [1.0, 2.0, 1.0, 1.0]
    """
    name = "log_size" if separable else "log_size_general"
    return Model(name, _cv_f, _ls_h, _ls_q, _cv_r, _ls_init, 8, "blocks" if separable else "dense")


class _BiasFns(NamedTuple):
    """`detector_bias`'s functions for one (frac, time); their identity is what the
    ``"bias_blocks"`` layout checks, as `_BLOCK_MODELS` does for ``"blocks"``."""

    f: Callable
    h: Callable
    process_noise: Callable
    meas_noise: Callable
    init: Callable
    fixed_noise: Callable
    frac: float
    time: float

    def phi(self, dt):
        """φ = exp(−dt / τ): the persistent error's decay over one step."""
        return _bias_phi(dt, self.time)

    def split(self, params, box):
        """(white, persistent) measurement variances per coordinate [..., 4] at boxes
        [..., 4]: `meas_var` split by c into (1 − c)·σ² and c·σ²."""
        return _bias_split(params, box, self.frac)


def _bias_phi(dt, time):
    return jnp.exp(-dt / time)


def _bias_split(params, box, frac):
    var = meas_var(params, box)
    return (1 - frac) * var, frac * var


def _bias_f(mu, dt, time):  # (d, v, b) → (d + dt v − (1 − φ) b, v, φ b)
    p = _bias_phi(dt, time)
    d, v, b = mu[:4], mu[4:8], mu[8:12]
    return jnp.concatenate([d + dt * v - (1 - p) * b, v, p * b])


def _bias_q(mu, params):  # the motion: white-noise acceleration on (d, v)
    q8 = white_noise_accel_q_var(params.dt, accel_var(params, mu[:4]))
    return jnp.zeros((12, 12), q8.dtype).at[:8, :8].set(q8)


def _bias_q_fixed(mu, params, frac, time):  # σ_b²(1 − φ²) on b, and so on d = object + b
    p = _bias_phi(params.dt, time)
    one = jnp.diag(_bias_split(params, mu[:4], frac)[1] * (1 - p * p))
    zero = jnp.zeros_like(one)
    return jnp.block([[one, zero, one], [zero, zero, zero], [one, zero, one]])


def _bias_r(box, params, frac):
    return jnp.diag(_bias_split(params, box, frac)[0])


def _bias_init(y, params, frac):
    white, bias = _bias_split(params, y, frac)
    zero = jnp.zeros_like(y)
    var = jnp.concatenate([white, vel_var(params, y), bias])
    return jnp.concatenate([y, zero, zero]).astype(y.dtype), jnp.diag(var).astype(y.dtype)


@functools.cache
def _bias_fns(frac: float, time: float) -> _BiasFns:
    """The functions of one (frac, time): module-level ones with the pair bound by
    `functools.partial`, so a stored program can name them in every process
    (`mhekf_jax.io.programs.stable_spelling`); cached, so each pair has one set."""
    part = functools.partial
    fns = _BiasFns(
        part(_bias_f, time=time), _cv_h, _bias_q, part(_bias_r, frac=frac),
        part(_bias_init, frac=frac), part(_bias_q_fixed, frac=frac, time=time), frac, time,
    )  # fmt: skip
    _BIAS_BY_F[fns.f] = fns
    return fns


_BIAS_BY_F: dict = {}  # motion function -> the `_BiasFns` it belongs to


BIAS_FRAC = 0.5
"""`detector_bias`'s default c, the share of the measurement variance that persists: the
choice of leave-one-sequence-out over c 0.25 / 0.5 and τ 0.05 / 0.1 / 0.2 s in 21 of 22 folds
(`benchmarks/results/eval_detector_bias.md`)."""
BIAS_TIME = 0.1
"""`detector_bias`'s default τ (time units of ``dt``: seconds with `Params.default`), chosen
with `BIAS_FRAC`."""


@functools.cache
def detector_bias(
    separable: bool = True, frac: float = BIAS_FRAC, time: float = BIAS_TIME
) -> Model:
    """Constant velocity with a detector error that persists: state (d, v, b) per coordinate.

    A real detector's error is not white: its box for an object is off in the same
    direction for several frames (lag-1 correlation 0.35-0.75 of the box residuals on the
    shared MOT15 sequences, `benchmarks/results/eval_detector_bias.md`). Here each coordinate's
    measurement error is a persistent part b, an AR(1) process of stationary variance c·σ²
    and time constant τ = ``time``, plus a white part of variance (1 − c)·σ², σ² the
    measurement variance of `Params` (`meas_var`, so c → 0 is `constant_velocity`'s
    noise). d is the box the detector reports without its white noise, the object's box plus
    b, and it is what the filter reports:

        d' = d + dt·v − (1 − φ)·b,  v' = v,  b' = φ·b,  y = d + white,  φ = exp(−dt / τ);

    the object's acceleration noise drives (d, v) as in `constant_velocity`, the AR(1) step
    adds σ_b²(1 − φ²) to b and d, and motion regimes scale only the former
    (`Model.fixed_noise`). docs/DESIGN.md, "Detector errors that persist".

    ``frac`` (c, in (0, 1); c → 0 is `constant_velocity`) and ``time`` (τ > 0, time units
    of ``dt``) are static: each pair is its own compiled model. ``separable=True`` (default)
    stores the exact per-coordinate 3x3 blocks (`mhekf_jax.core.bias_blocks`);
    ``separable=False`` the full 12x12 matrices with Jacobians by `jax.jacfwd`, with the same
    results.

    Example:
        >>> m = detector_bias()
        >>> m.state_dim, m.layout
        (12, 'bias_blocks')
    """
    frac, time = float(frac), float(time)
    if not (0.0 < frac < 1.0):
        raise ValueError(
            f"detector_bias: frac must be in (0, 1), got {frac!r} (0 is model='cv': the "
            "persistent error's zero variance would leave the smoother a singular covariance)"
        )
    if not (time > 0 and math.isfinite(time)):
        raise ValueError(f"detector_bias: time must be positive and finite, got {time!r}")
    fns = _bias_fns(frac, time)
    name = f"detector_bias({frac:g}, {time:g})" + ("" if separable else "_general")
    return Model(
        name, fns.f, fns.h, fns.process_noise, fns.meas_noise, fns.init, 12,
        "bias_blocks" if separable else "dense", fns.fixed_noise,
    )  # fmt: skip


# the (f, h, process_noise, meas_noise, init) the blocks layout is exact for
_BLOCK_MODELS = ((_cv_f, _cv_h, _cv_q, _cv_r, _cv_init), (_cv_f, _ls_h, _ls_q, _cv_r, _ls_init))


def custom(
    f: Callable, h: Callable, name: str = "custom", process_noise=None, meas_noise=None, init=None
) -> Model:
    """A user model from a pair of JAX functions ``f(mu, dt)`` and ``h(mu)`` on an 8-state.

    Noise and birth default to the constant-velocity ones; Jacobians come from `jax.jacfwd`.
    Build it once and reuse it: a new Model object means a new compilation.

    Example:
        >>> m = custom(lambda mu, dt: mu.at[:4].add(dt * mu[4:]), lambda mu: mu[:4])
        >>> m.name
        'custom'
    """
    return Model(
        name,
        f,
        h,
        process_noise or _cv_q,
        meas_noise or _cv_r,
        init or _cv_init,
        8,
        "dense",
    )


MODELS = {
    "constant_velocity": constant_velocity,
    "cv": constant_velocity,
    "log_size": log_size,
    "detector_bias": detector_bias,
}


def get_model(model) -> Model:
    """A `Model` from None (constant velocity), a name, or a Model."""
    if model is None:
        return constant_velocity()
    if isinstance(model, Model):
        return model
    if isinstance(model, str) and model in MODELS:
        return MODELS[model]()
    raise ValueError(f"model must be a Model or one of {sorted(MODELS)}, got {model!r}")
