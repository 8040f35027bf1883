"""Plain NumPy float64 reference of the MHEKF: the oracle the jitted filter is tested against.

Read this file side by side with ``SPEC.md``. It is written to be checked by eye against the
formulas, not to be fast: plain Python loops over hypotheses and detections, NumPy float64
throughout, and comments that cite the SPEC section each step implements.

Two layers, as in the package (STYLE.md "The shape of the house"):

- **One Gaussian** (`predict`, `innovate`, `update`): the Kalman maths of a single mean and
  covariance. It knows nothing of hypotheses, detections or padding.
- **Hypotheses** (`track` and its private helpers): branch, normalise, prune, birth, reset
  and the per-frame outputs of SPEC §3–§4, following the ordering conventions of SPEC §7.

The default constant-velocity model (``model=None`` or `constant_velocity()`) is written out
explicitly in NumPy (F, H, Q, R and P0 of SPEC §2). Any other `Model` is evaluated through
JAX (``jax.jacfwd`` for the Jacobians) and converted to float64 NumPy; such a model is only
float64-accurate when the caller has enabled ``jax_enable_x64`` (the library never switches
it on itself).

Conventions fixed by the project where SPEC.md is silent (all of them are implemented here):

- Slots are sorted by weight, best in slot 0; an empty slot has log-weight −∞, placeholder
  mean 0 and covariance I (never compared).
- Pruning is a stable sort of the children on −c̃ over the flat child order, a top-k with
  k = ⌊min(max(max_hypotheses, 1), capacity)⌋, then the threshold (best child always kept,
  −∞ never kept), then renormalisation.
- Birth children are indexed by detection slot, weighted by normalised γ_i, pruned like any
  frame; Z_t = 0 on birth frames, on the ``init_box`` frame and on frames with no track.
- The miss counter is 0 after an update, a birth or the init and parent's + 1 for a
  predict-only child; the ``max_misses`` reset empties all slots after the frame's outputs.
- N-scan pruning (``n_scan`` = N > 0, off by default; paper Fig. 4): each slot keeps the slot
  ids of its ancestors 1..N frames back (−1 before its trajectory began). After the
  normalisation of step 4, every child whose ancestor N frames back differs from that of the
  best child (the first of the largest c̃) gets c̃ = −∞; then step 5 as usual (the survivors
  are renormalised among themselves; Z_t is that of all children).
- Appearance (only when ``dets.embeddings`` is set): every embedding is L2-normalised, ê_i
  (zero stays zero). Each slot carries a template T_k (unit or zero): ê_i for a birth, zero for
  the ``init_box`` slot and empty slots. An updated child of parent k and detection i adds
  λ·(T_k · ê_i) to its log-weight (λ = ``appearance_weight``; a zero vector has cosine 0) and
  carries normalise((1 − ρ)·T_k + ρ·ê_i), ρ = ``template_rate``; predict-only children keep
  T_k.
- Relative noise (docs/DESIGN.md, "Noise that means the same at every size and frame rate"):
  per coordinate j = (cx, cy, w, h) the box size s_j = (w, h, w, h), floored at 1 px, and the
  variance σ_abs,j² + (ρ_j·s_j)²: R at the predicted box h(μ̄), Q at the prior mean's box,
  birth at the detection's box. With every ρ = 0 the matrices are exactly those of SPEC §2.
- Scale-free clutter (``clutter_rel``, defined by the `Params` docstring): the clutter density
  at detection i is κ_i = clutter_density + clutter_rel / (w_i · h_i)², w and h floored at
  1 px; with clutter_rel = 0 it is κ of SPEC §3.
- Context objects (``context`` = K > 0, off by default; docs/DESIGN.md, "Other instances:
  context objects"): K other instances of the query class, each one Gaussian with an
  existence probability r_j, compete with the target for the detections through loopy belief
  propagation over the object–measurement graph; the target's children updated with detection
  i get the message λ_i0 added, the context objects take a hard (argmax) update, a JIPDA
  existence update, deletion and birth. With embeddings each context object also carries a
  template T_j (ê_i at birth, normalise((1 − ρ)·T_j + ρ·ê_i) when it takes detection i, kept
  when it misses) and its association weight gains A_ji = appearance_weight · T_j · ê_i
  (issue 23). The functions ``_context_*``, ``_association_weights`` and
  ``_belief_propagation`` below cite that section's step numbers 1–8.
- Motion regimes (``regimes`` = (m_0, …, m_{R−1}), exactly one 1.0, the nominal r*; docs/
  DESIGN.md "Motion regimes, the frame's evidence, lost and found"): each slot carries a
  regime (empty slots, births and the ``init_box`` slot: r*). A frame with active slots
  branches H·R virtual parents v = k·R + r in that order (`_virtual_parents`): slot k
  predicted with Q scaled by m_r² (any model: m_r² · Q; context objects: nominal) and
  ℓ_v = ℓ_k + log T(r_k → r), log T(r → r) = −regime_switch·dt, log T(r → r′) =
  log p − log(R − 1), p = −expm1(−regime_switch·dt); R = 1: log T = 0. A virtual parent
  with ℓ_v = −∞ is left out (its children could never survive, and the flat order of the
  others is unchanged). Child j of v has flat index v·B + j, births follow; a child's parent
  output, misses, ancestors and template are slot k's, its regime r. ``regime_prob`` [R] is
  the sum of the surviving slots' weights per regime (slot order; 0 on frames with no
  track), None when R = 1.
- The frame's evidence ``frame_log_evidence`` E_t: with K > 0, Σ_i log((1 − γ_i) κ_i) plus the Bethe
  formula `_bethe_log_evidence` at the final messages (log z_j from a_j, b_j, also for the
  target in the "paper" mode; pairs without an edge contribute exactly 0 and are skipped);
  with K = 0, Σ_i log((1 − γ_i) κ_i) + Z_t (Z_t is 0 when the target had no active slot); 0 on the
  ``init_box`` frame. Sums over used detections only.
- Lost and found: after the outputs, the target's slots are emptied when the MAP slot has
  misses ≥ max_misses or misses · dt > max_coast (strictly; float64). ``lost`` is True on
  such a reset frame and on every following frame with no track, False on tracking frames
  without a reset and before the first track.
- Reported boxes: the w, h of ``map_box`` (the MAP box), ``mixture_box`` (the mixture of the
  unfloored boxes) and ``context_box`` are floored at MIN_SIZE = 1 px after they are
  computed; the covariances and the state use the unfloored boxes.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Mapping, Sequence
from typing import NamedTuple

import numpy as np

from mhekf_jax.core.detections import Detections
from mhekf_jax.core.filter import DEFAULT_CONTEXT, DEFAULT_REGIMES
from mhekf_jax.core.models import MIN_SIZE, Model, constant_velocity, get_model
from mhekf_jax.core.params import ASSOC_MODES, Params
from mhekf_jax.core.types import Track

__all__ = ["Innovation", "innovate", "predict", "track", "update"]

_GAMMA_EPS = 1e-6  # γ = clip(s, 1e-6, 1 - 1e-6)  (SPEC §3 step 3)


# =============================================================================================
# One Gaussian: predict, innovate, update (SPEC §3 steps 1–3)
# =============================================================================================


def _symmetrise(a: np.ndarray) -> np.ndarray:
    return (a + a.T) / 2


def predict(f_mean: np.ndarray, cov: np.ndarray, F: np.ndarray, Q: np.ndarray):
    """EKF predict of one Gaussian (SPEC §3 step 1, paper eq. 7).

    μ̄ = f(μ) (given as ``f_mean``), Σ̄ = F Σ Fᵀ + Q, symmetrised.

    Args:
        f_mean: f(μ), the motion function at the prior mean [n].
        cov: prior covariance Σ [n, n].
        F: Jacobian ∂f/∂μ at the prior mean [n, n].
        Q: process noise [n, n].

    Returns:
        (μ̄ [n], Σ̄ [n, n]).

    Example:
        >>> F = np.array([[1.0, 1.0], [0.0, 1.0]])
        >>> m, P = predict(F @ np.array([0.0, 2.0]), np.eye(2), F, np.zeros((2, 2)))
        >>> m.tolist(), P.tolist()
        ([2.0, 2.0], [[2.0, 1.0], [1.0, 1.0]])
    """
    return np.asarray(f_mean, dtype=np.float64), _symmetrise(F @ cov @ F.T + Q)


class Innovation(NamedTuple):
    """What one parent shares with all its updated children (SPEC §3 step 2).

    Attributes:
        y_hat: predicted measurement ŷ = h(μ̄) [m].
        S: innovation covariance H Σ̄ Hᵀ + R [m, m].
        K: Kalman gain Σ̄ Hᵀ S⁻¹ [n, m].
        cov: updated covariance, Joseph form (I − KH) Σ̄ (I − KH)ᵀ + K R Kᵀ, symmetrised.
        log_norm: −½ log det(2π S), the constant part of log N(ν; 0, S).
    """

    y_hat: np.ndarray
    S: np.ndarray
    K: np.ndarray
    cov: np.ndarray
    log_norm: float


def innovate(
    mean_bar: np.ndarray, cov_bar: np.ndarray, y_hat: np.ndarray, H: np.ndarray, R: np.ndarray
) -> Innovation:
    """Innovation, gain and updated covariance of one predicted Gaussian (SPEC §3 step 2).

    K and the updated covariance do not depend on the detection, so this runs once per parent.

    Args:
        mean_bar: predicted mean μ̄ [n] (unused by the linear algebra; kept for symmetry).
        cov_bar: predicted covariance Σ̄ [n, n].
        y_hat: h(μ̄) [m].
        H: Jacobian ∂h/∂μ at μ̄ [m, n].
        R: measurement noise [m, m].

    Returns:
        An `Innovation`.

    Example:
        >>> inn = innovate(np.zeros(1), np.eye(1), np.zeros(1), np.eye(1), np.eye(1))
        >>> inn.S.tolist(), inn.K.tolist(), inn.cov.tolist()
        ([[2.0]], [[0.5]], [[0.5]])
    """
    del mean_bar
    S = _symmetrise(H @ cov_bar @ H.T + R)
    # K = Σ̄ Hᵀ S⁻¹  <=>  Kᵀ = S⁻¹ H Σ̄ (S, Σ̄ symmetric): a solve, never an inverse.
    K = np.linalg.solve(S, H @ cov_bar).T
    I_KH = np.eye(cov_bar.shape[0]) - K @ H
    cov = _symmetrise(I_KH @ cov_bar @ I_KH.T + K @ R @ K.T)  # Joseph form
    sign, logdet = np.linalg.slogdet(2 * np.pi * S)
    if sign <= 0:
        raise np.linalg.LinAlgError("innovation covariance S is not positive definite")
    return Innovation(np.asarray(y_hat, dtype=np.float64), S, K, cov, -0.5 * logdet)


def update(mean_bar: np.ndarray, inn: Innovation, y: np.ndarray):
    """Kalman update of one predicted mean with one measurement (SPEC §3 step 3).

    ν = y − ŷ, μ = μ̄ + K ν, d² = νᵀ S⁻¹ ν, log N = −½ d² − ½ log det(2π S).
    The updated covariance is ``inn.cov`` (shared by all detections of the parent).

    Args:
        mean_bar: predicted mean μ̄ [n].
        inn: the parent's `Innovation`.
        y: measurement [m].

    Returns:
        (updated mean [n], d², log N).

    Example:
        >>> inn = innovate(np.zeros(1), np.eye(1), np.zeros(1), np.eye(1), np.eye(1))
        >>> m, d2, _ = update(np.zeros(1), inn, np.array([2.0]))
        >>> m.tolist(), d2
        ([1.0], 2.0)
    """
    nu = np.asarray(y, dtype=np.float64) - inn.y_hat
    d2 = float(nu @ np.linalg.solve(inn.S, nu))
    return mean_bar + inn.K @ nu, d2, -0.5 * d2 + inn.log_norm


# =============================================================================================
# Models as float64 NumPy (SPEC §2)
# =============================================================================================


# Fields added to `Params` after SPEC §5 (docs/DESIGN.md, issue 14), with the values used when
# a `Params` does not have them yet. The relative-noise fields default to 0 (SPEC §2 exactly);
# the context fields matter only with ``context`` > 0.
_EXTRA_DEFAULTS = {
    "meas_rel_pos": 0.0,  # ρ of the cx, cy measurement noise (fraction of w, h)
    "meas_rel_size": 0.0,  # ρ of the w, h measurement noise
    "accel_rel_pos": 0.0,  # ρ of the cx, cy acceleration noise
    "accel_rel_size": 0.0,  # ρ of the w, h acceleration noise
    "init_vel_rel": 0.0,  # ρ of the birth velocity std
    "clutter_rel": 0.0,  # scale-free clutter: κ_i = κ + clutter_rel / (w_i h_i)²
    "detect_prob": 0.9,  # P_D of a context object
    "context_survival": 0.95,  # P_S of a context object
    "context_birth": 0.5,  # existence r of a newborn context object
    "context_birth_threshold": 0.5,  # q_i a detection needs to start a context object
    "context_death": 0.05,  # a context object with r < this is deleted
    "regime_switch": 0.0,  # regime switching rate per time unit: p = 1 − exp(−rate·dt)
    "max_coast": math.inf,  # the target is lost after coasting longer than this (time units)
    "low_score_threshold": math.inf,  # second stage: [this, score_threshold) updates, never starts
    "context_patience": math.inf,  # τ: an object of age a waits g = 1 / (1 + a·dt/τ) longer
}


def _patience(age: int, p: dict[str, float]) -> float:
    """g = 1 / (1 + t/τ), t = a·dt the time the object has lived before this frame and τ =
    ``context_patience`` (DESIGN "Objects that wait"); 1 for a newborn or when τ = inf."""
    t = max(int(age), 0) * p["dt"]
    return 1.0 / (1.0 + t / p["context_patience"])


def _default_params(dets: Detections) -> Params:
    """``Params.default`` for these detections: their image size and, where `Params.default`
    takes one (DESIGN, issue 14: dt = 1/fps), their frame rate."""
    if "fps" in inspect.signature(Params.default).parameters:
        return Params.default(dets.image_size, fps=dets.fps)
    return Params.default(dets.image_size)


def _params_dict(params) -> dict[str, float]:
    """Every parameter as a float: the fields of a `Params` (or the items of a mapping), plus
    the defaults of `_EXTRA_DEFAULTS` for those it does not have (yet)."""
    if isinstance(params, Mapping):
        values = dict(params)
    else:
        values = {name: getattr(params, name) for name in params._fields}
    p = {name: float(v) for name, v in values.items()}
    for name, default in _EXTRA_DEFAULTS.items():
        p.setdefault(name, float(default))
    missing = set(Params._fields) - set(p)
    if missing:
        raise ValueError(f"missing Params field(s) {sorted(missing)}")
    return p


def _box_size(box: np.ndarray) -> np.ndarray:
    """s = (w, h, w, h) of a box (cx, cy, w, h), each floored at 1 px (DESIGN, issue 14)."""
    w, h = float(box[2]), float(box[3])
    return np.maximum(np.array([w, h, w, h]), 1.0)


class _ConstantVelocity:
    """The SPEC §2 linear model written out in NumPy, with the relative noise of DESIGN.md.

    Every variance is σ_abs,j² + (ρ_j·s_j)², computed exactly so (never through a square
    root), so with ρ = 0 it is σ_abs,j² bit for bit.
    """

    def __init__(self, p: dict[str, float]):
        dt = p["dt"]
        self.dt = dt
        self.state_dim = 8
        I4, Z4 = np.eye(4), np.zeros((4, 4))
        self.F = np.block([[I4, dt * I4], [Z4, I4]])  # F = [[I₄, dt·I₄], [0, I₄]]
        self.H = np.hstack([I4, Z4])  # C = [I₄ 0]
        # Absolute variances σ_abs,j² (SPEC §2) and relative factors ρ_j, j = cx, cy, w, h.
        self.var_accel = np.array([p["accel_std_pos"]] * 2 + [p["accel_std_size"]] * 2) ** 2
        self.rel_accel = np.array([p["accel_rel_pos"]] * 2 + [p["accel_rel_size"]] * 2)
        self.var_meas = np.array([p["meas_std_pos"]] * 2 + [p["meas_std_size"]] * 2) ** 2
        self.rel_meas = np.array([p["meas_rel_pos"]] * 2 + [p["meas_rel_size"]] * 2)
        self.var_vel = np.full(4, p["init_vel_std"] ** 2)
        self.rel_vel = np.full(4, p["init_vel_rel"])

    def motion(self, mu):
        """(f(μ), F at μ)."""
        return self.F @ mu, self.F

    def fixed_noise(self, mu):
        """None: the SPEC model's Q is all motion (`_JaxModel.fixed_noise`)."""
        return None

    def process_noise(self, mu):
        """Q_j = σ_a,j² [[dt⁴/4, dt³/2], [dt³/2, dt²]], σ_a,j² at the prior mean's box μ[:4]."""
        dt = self.dt
        var_a = self.var_accel + (self.rel_accel * _box_size(mu[:4])) ** 2
        return np.block(
            [
                [np.diag(var_a * dt**4 / 4), np.diag(var_a * dt**3 / 2)],
                [np.diag(var_a * dt**3 / 2), np.diag(var_a * dt**2)],
            ]
        )

    def meas_noise(self, box):
        """R = diag(σ_r,j²) with σ_r,j² = σ_abs,j² + (ρ_j·s_j)² at ``box`` (= h(μ̄))."""
        return np.diag(self.var_meas + (self.rel_meas * _box_size(box)) ** 2)

    def measure(self, mu):
        """(h(μ), H at μ)."""
        return mu[:4].copy(), self.H

    def birth(self, y):
        """μ = (y, 0, 0, 0, 0), Σ = P0 at the detection box y (SPEC §3 "Birth").

        P0 = diag(R's variances at y, σ_v² + (ρ_v·s_j)² for the four velocities).
        """
        s = _box_size(y)
        var_box = self.var_meas + (self.rel_meas * s) ** 2
        var_v = self.var_vel + (self.rel_vel * s) ** 2
        return np.concatenate([y, np.zeros(4)]), np.diag(np.concatenate([var_box, var_v]))


class _JaxModel:
    """A general `Model` evaluated through JAX, results converted to float64 NumPy."""

    def __init__(self, model: Model, p: dict[str, float]):
        import jax
        import jax.numpy as jnp

        self._jax, self._jnp = jax, jnp
        self.model = model
        self.state_dim = int(model.state_dim)
        self.dt = p["dt"]
        self.params = Params(**{k: jnp.asarray(p[k]) for k in Params._fields})
        # ``meas_noise(box, params)`` (DESIGN, issue 14: R at the predicted box). A model
        # whose ``meas_noise`` still takes ``params`` alone (models.py before issue 14) is
        # called that way: its R cannot depend on the box anyway.
        try:
            n_args = len(inspect.signature(model.meas_noise).parameters)
        except (TypeError, ValueError):
            n_args = 2
        self._meas_takes_box = n_args != 1
        # Each evaluation is one compiled call of the same functions (not one dispatch per
        # JAX operation and a fresh trace of each Jacobian on every call).
        jit, jacfwd, params = jax.jit, jax.jacfwd, self.params
        self._motion = jit(lambda m: (model.f(m, self.dt), jacfwd(model.f)(m, self.dt)))
        self._measure = jit(lambda m: (model.h(m), jacfwd(model.h)(m)))
        self._process_noise = jit(lambda m: model.process_noise(m, params))
        if self._meas_takes_box:
            self._meas_noise = jit(lambda box: model.meas_noise(box, params))
        else:
            self._meas_noise = jit(lambda box: model.meas_noise(params))
        self._init = jit(lambda y: model.init(y, params))
        fixed = model.fixed_noise
        self._fixed_noise = None if fixed is None else jit(lambda m: fixed(m, params))

    @staticmethod
    def _np(x):
        return np.asarray(x, dtype=np.float64)

    def motion(self, mu):
        """(f(μ), F = ∂f/∂μ at the prior mean μ)  (SPEC §7)."""
        f, F = self._motion(self._jnp.asarray(mu))
        return self._np(f), self._np(F)

    def process_noise(self, mu):
        """Q evaluated at the prior mean μ."""
        return self._np(self._process_noise(self._jnp.asarray(mu)))

    def fixed_noise(self, mu):
        """The model's `fixed_noise` at μ, which no regime scales (None where it has none)."""
        if self._fixed_noise is None:
            return None
        return self._np(self._fixed_noise(self._jnp.asarray(mu)))

    def meas_noise(self, box):
        """R evaluated at ``box`` = h(μ̄), the predicted box."""
        return self._np(self._meas_noise(self._jnp.asarray(box)))

    def measure(self, mu):
        """(h(μ), H = ∂h/∂μ at μ)."""
        y, H = self._measure(self._jnp.asarray(mu))
        return self._np(y), self._np(H)

    def birth(self, y):
        mu, P0 = self._init(self._jnp.asarray(y))
        return self._np(mu), self._np(P0)


def _predict_innovate(lin, mean: np.ndarray, cov: np.ndarray, q_scale: float = 1.0):
    """Predict one Gaussian and innovate it once (SPEC §3 steps 1–2).

    F and Q at the prior mean (SPEC §7), H and R at the predicted mean / box. ``q_scale`` is
    m_r², the square of a motion regime's multiplier of the process-noise standard deviations
    (DESIGN, issue 22): Σ̄ = F Σ Fᵀ + m_r² Q (1.0 * Q is Q bit for bit), plus the model's
    fixed noise Q₀ where it has one (`mhekf_jax.core.models.detector_bias`: the detector's
    persistent error, which is not motion).

    Returns:
        (μ̄, Σ̄, `Innovation`).
    """
    f_mu, F = lin.motion(mean)
    q = q_scale * lin.process_noise(mean)
    fixed = lin.fixed_noise(mean)
    if fixed is not None:
        q = q + fixed
    mean_bar, cov_bar = predict(f_mu, cov, F, q)
    y_hat, H = lin.measure(mean_bar)
    return mean_bar, cov_bar, innovate(mean_bar, cov_bar, y_hat, H, lin.meas_noise(y_hat))


# =============================================================================================
# Hypotheses: slots, children, branch, prune, birth (SPEC §3 steps 3–5, §7)
# =============================================================================================


class _Slots(NamedTuple):
    """The `capacity` hypothesis slots; best first, empty slots have log_weight = −∞."""

    mean: np.ndarray  # [H, n]
    cov: np.ndarray  # [H, n, n]
    log_weight: np.ndarray  # [H]
    misses: np.ndarray  # [H] int64, consecutive predict-only frames
    ancestors: np.ndarray  # [H, N] int64, slot ids 1..N frames back (−1: none)
    template: np.ndarray  # [H, D] appearance templates (D = 0 without embeddings)
    regime: np.ndarray  # [H] int64 motion regime index (empty slots: the nominal one)


class _Child(NamedTuple):
    """One candidate hypothesis of a frame, before pruning."""

    log_weight: float
    mean: np.ndarray
    cov: np.ndarray
    parent: int  # slot of the previous frame; −1 for a birth
    det_index: int  # detection slot used to update it; −1 for predict-only
    misses: int
    ancestors: tuple = ()  # its slot ids 1..N frames back, newest first (−1: none)
    template: np.ndarray | None = None  # appearance template [D] (None: no embeddings)
    regime: int = 0  # motion regime: that of its virtual parent (births: the nominal one)


class _VirtualParent(NamedTuple):
    """Slot k predicted in motion regime r (DESIGN, issue 22): virtual parent v = k·R + r."""

    slot: int  # k
    regime: int  # r
    log_weight: float  # ℓ_v = ℓ_k + log T(r_k → r)
    mean_bar: np.ndarray  # μ̄_v = f(μ_k)
    cov_bar: np.ndarray  # Σ̄_v = F Σ_k Fᵀ + m_r² Q_k
    inn: Innovation  # innovated at μ̄_v


class _Used(NamedTuple):
    """A used detection of the frame (valid and score ≥ min(low_score_threshold,
    score_threshold)); ``starts``: score ≥ score_threshold, so it may also start an object."""

    slot: int
    y: np.ndarray
    log_gamma: float
    log_1m_gamma: float
    e: np.ndarray | None = None  # unit embedding ê_i (None: no embeddings)
    log_kappa: float = 0.0  # log κ_i, the clutter density at this detection
    starts: bool = True  # may start the target or a context object (not a low-score one)


def _unit(x: np.ndarray) -> np.ndarray:
    """x / ‖x‖, or zeros when ‖x‖ = 0."""
    norm = float(np.sqrt(np.sum(x * x)))
    return x / norm if norm > 0 else np.zeros_like(x)


def _empty_slots(
    capacity: int, n: int, n_scan: int = 0, emb_dim: int = 0, nominal: int = 0
) -> _Slots:
    return _Slots(
        mean=np.zeros((capacity, n)),
        cov=np.tile(np.eye(n), (capacity, 1, 1)),
        log_weight=np.full(capacity, -np.inf),
        misses=np.zeros(capacity, dtype=np.int64),
        ancestors=np.full((capacity, n_scan), -1, dtype=np.int64),
        template=np.zeros((capacity, emb_dim)),
        regime=np.full(capacity, nominal, dtype=np.int64),
    )


def _check_regimes(regimes) -> tuple[tuple[float, ...], int]:
    """(the multipliers m_r as floats, the nominal index r*); ValueError unless ``regimes``
    is a non-empty sequence of positive finite numbers with exactly one equal to 1.0."""
    if isinstance(regimes, str | bytes) or not isinstance(regimes, Sequence) or not regimes:
        raise ValueError(f"regimes must be a non-empty tuple of floats, got {regimes!r}")
    values = []
    for m in regimes:
        if isinstance(m, bool) or not isinstance(m, int | float | np.integer | np.floating):
            raise ValueError(f"regimes must be a tuple of floats, got {regimes!r}")
        m = float(m)
        if not (math.isfinite(m) and m > 0):
            raise ValueError(f"every regime multiplier must be positive and finite: {regimes!r}")
        values.append(m)
    nominal = [r for r, m in enumerate(values) if m == 1.0]
    if len(nominal) != 1:
        raise ValueError(f"exactly one regime multiplier must be 1.0, got {regimes!r}")
    return tuple(values), nominal[0]


def _log_transitions(num_regimes: int, p: dict[str, float]) -> np.ndarray:
    """log T [R, R], T[r, r′] = T(r → r′) (DESIGN, issue 22).

    p = 1 − exp(−regime_switch · dt) (computed as −expm1(−regime_switch · dt));
    log T(r → r) = −regime_switch · dt (= log(1 − p), exactly), log T(r → r′) = log p −
    log(R − 1) for r′ ≠ r (−∞ when p = 0). R = 1: log T = 0 (no regimes, bit for bit).
    """
    log_t = np.zeros((num_regimes, num_regimes))
    if num_regimes == 1:
        return log_t
    rate_dt = p["regime_switch"] * p["dt"]
    switch = -math.expm1(-rate_dt)  # p
    log_move = math.log(switch) - math.log(num_regimes - 1) if switch > 0 else -np.inf
    for r in range(num_regimes):
        for r2 in range(num_regimes):
            log_t[r, r2] = -rate_dt if r2 == r else log_move
    return log_t


def _virtual_parents(
    slots: _Slots, lin, regimes: tuple[float, ...], log_trans: np.ndarray
) -> list[_VirtualParent]:
    """The H·R virtual parents of a frame in flat order v = k·R + r (DESIGN, issue 22).

    Slot k predicted in regime r: Σ̄_v = F Σ_k Fᵀ + m_r² Q_k (F, Q at the prior mean of slot
    k, SPEC §7; H, R at μ̄_v), ℓ_v = ℓ_k + log T(r_k → r). Empty slots give none. A virtual
    parent with ℓ_v = −∞ (p = 0, or p = 1 for r = r_k) is left out: all its children would
    have c = −∞, which adds nothing to any logsumexp, is never the best child and is never
    kept, and leaving it out keeps the flat order of the others. With R = 1 these are exactly
    the active slots, predicted as without regimes.
    """
    parents = []
    for k in range(len(slots.log_weight)):  # slots in order, best first
        l_k = slots.log_weight[k]
        if l_k == -np.inf:
            continue  # empty slot: no virtual parent
        for r, m in enumerate(regimes):  # then regime
            l_v = l_k + log_trans[slots.regime[k], r]
            if l_v == -np.inf:
                continue
            mean_bar, cov_bar, inn = _predict_innovate(lin, slots.mean[k], slots.cov[k], m * m)
            parents.append(_VirtualParent(k, r, float(l_v), mean_bar, cov_bar, inn))
    return parents


def _logsumexp(c: Sequence[float]) -> float:
    c = np.asarray(c, dtype=np.float64)
    if c.size == 0:
        return -np.inf
    m = np.max(c)
    if m == -np.inf:
        return -np.inf
    return float(m + np.log(np.sum(np.exp(c - m))))


def _clutter_density(box: np.ndarray, p: dict[str, float]) -> float:
    """κ_i = clutter_density + clutter_rel / (w_i · h_i)², w and h floored at 1 px.

    ``clutter_rel`` is the "scale-free clutter" of `Params` (its docstring is the definition;
    docs/DESIGN.md does not describe it yet). With clutter_rel = 0, κ_i = κ of SPEC §3.
    """
    w, h = max(float(box[2]), 1.0), max(float(box[3]), 1.0)
    return p["clutter_density"] + p["clutter_rel"] / (w * h) ** 2


def _used_detections(boxes, scores, valid, p: dict[str, float], emb=None) -> list[_Used]:
    """Used detections of one frame, in slot order (SPEC §1; padding never looked at).

    Second stage (issue 23): a detection scoring in [low_score_threshold, score_threshold)
    is used too (it may update an object that exists) but does not start one (``starts``).
    """
    used = []
    low = min(p["low_score_threshold"], p["score_threshold"])
    for i in range(len(scores)):
        if valid[i] and scores[i] >= low:
            gamma = float(np.clip(scores[i], _GAMMA_EPS, 1 - _GAMMA_EPS))
            y = np.asarray(boxes[i], np.float64)
            used.append(
                _Used(
                    i,
                    y,
                    float(np.log(gamma)),
                    float(np.log1p(-gamma)),
                    None if emb is None else _unit(np.asarray(emb[i], np.float64)),
                    float(np.log(_clutter_density(y, p))),
                    bool(scores[i] >= p["score_threshold"]),
                )
            )
    return used


def _branch(
    slots: _Slots,
    parents: list[_VirtualParent],
    used: list[_Used],
    p: dict[str, float],
    assoc: str,
    lam: dict[int, float] | None = None,
):
    """Children of every virtual parent, flattened parent-major (SPEC §3 steps 1–3, §7).

    ``parents``: `_virtual_parents` (steps 1–2: slot k predicted in regime r, innovated once),
    in flat order v = k·R + r; child j of virtual parent v has flat index v·B + j. A child's
    ``parent`` is slot k, its regime r, its miss count slot k's + 1 (or 0), its ancestors and
    template those of slot k.

    ``lam`` (context objects only): detection slot -> λ_i0, the belief-propagation message
    added to the log-weight of every child updated with detection i (DESIGN "Other
    instances", step 5); None (K = 0) adds nothing.

    Returns the children (un-normalised log-weights) in flat order.
    """
    children: list[_Child] = []
    for vp in parents:  # virtual parents in flat order
        k, r, l_k = vp.slot, vp.regime, vp.log_weight  # l_k is ℓ_v here
        mean_bar, cov_bar, inn = vp.mean_bar, vp.cov_bar, vp.inn
        miss = int(slots.misses[k]) + 1  # a predict-only child's miss count
        # every child of parent k descends from k one frame back, then from k's ancestors
        anc = (k, *slots.ancestors[k][:-1].tolist()) if slots.ancestors.shape[1] else ()

        # Step 3: branch (the table of SPEC §3 step 3, in the order of SPEC §7).
        tmpl = slots.template[k] if slots.template.shape[1] else None
        for det in used:  # detection slots 0..M−1; unused/padding slots have no children
            mean_i, d2, log_n = update(mean_bar, inn, det.y)
            L = log_n - det.log_kappa  # L_ki = log N_ki − log κ
            tmpl_i = None
            if tmpl is not None:  # appearance: + λ·cos(T_k, ê_i); T ← normalise((1−ρ)T + ρê)
                L = L + p["appearance_weight"] * float(tmpl @ det.e)
                rho = p["template_rate"]
                tmpl_i = _unit((1 - rho) * tmpl + rho * det.e)
            if assoc == "pda":
                lw = l_k + det.log_gamma - det.log_1m_gamma + L
            else:  # "paper": the true child ...
                lw = l_k + det.log_gamma + L
            if lam is not None:  # context objects: + λ_i0 (DESIGN "Other instances", step 5)
                lw = lw + lam[det.slot]
            if d2 > p["gate"]:
                lw = -np.inf  # gating: an updated child with d² > gate gets −∞
            children.append(_Child(float(lw), mean_i, inn.cov, k, det.slot, 0, anc, tmpl_i, r))
            if assoc == "paper":  # ... then its false-positive sibling (predict-only)
                lw_fp = l_k + det.log_1m_gamma
                children.append(_Child(float(lw_fp), mean_bar, cov_bar, k, -1, miss, anc, tmpl, r))
        if assoc == "pda" or not used:
            # pda: always one predict-only child; paper: the "none" child, only when the
            # frame has no used detection.
            children.append(_Child(float(l_k), mean_bar, cov_bar, k, -1, miss, anc, tmpl, r))
    return children


def _birth(
    used: list[_Used],
    lin,
    n_scan: int = 0,
    lam: dict[int, float] | None = None,
    nominal: int = 0,
) -> list[_Child]:
    """Birth children, one per used detection that may start an object (SPEC §3 "Birth",
    §7; a low-score detection of the second stage starts none).

    Log-weights are already normalised: c̃_i = log γ_i − logsumexp(log γ_used). With context
    objects (``lam``: detection slot -> λ_i0, DESIGN "Other instances", step 5) the birth
    child of detection i gets + λ_i0 before that normalisation:
    c̃_i = log γ_i + λ_i0 − logsumexp_i′(log γ_i′ + λ_i′0).
    A birth has no ancestors (all −1) and is in the nominal regime ``nominal``.
    """
    used = [d for d in used if d.starts]
    if lam is None:
        log_w = [d.log_gamma for d in used]
    else:
        log_w = [d.log_gamma + lam[d.slot] for d in used]
    log_z = _logsumexp(log_w)
    children = []
    for det, lw in zip(used, log_w, strict=True):
        mean, cov = lin.birth(det.y)
        children.append(
            _Child(lw - log_z, mean, cov, -1, det.slot, 0, (-1,) * n_scan, det.e, nominal)
        )
    return children


def _n_scan(children: list[_Child], n_scan: int) -> list[_Child]:
    """N-scan pruning: c̃ = −∞ for children whose ancestor N frames back is not the best's.

    The best child is the first one of the largest c̃ (the tie rule of SPEC §7).
    """
    if n_scan == 0 or not children:
        return children
    c = [ch.log_weight for ch in children]
    best = children[int(np.argmax(c))]  # np.argmax: the first of the maxima
    return [
        ch if ch.ancestors[-1] == best.ancestors[-1] else ch._replace(log_weight=-np.inf)
        for ch in children
    ]


def _prune(
    children: list[_Child],
    p: dict[str, float],
    capacity: int,
    n: int,
    n_scan: int = 0,
    emb_dim: int = 0,
    nominal: int = 0,
):
    """Top-k, threshold, renormalise, store best first (SPEC §3 step 5, §7).

    Args:
        children: in flat order, with normalised log-weights c̃.

    Returns:
        (slots, parent [H], det_index [H]).
    """
    slots = _empty_slots(capacity, n, n_scan, emb_dim, nominal)
    parent = np.full(capacity, -1, dtype=np.int64)
    det_index = np.full(capacity, -1, dtype=np.int64)
    if not children:
        return slots, parent, det_index

    c = np.array([ch.log_weight for ch in children], dtype=np.float64)
    # Largest c̃ first; ties: lower flat index first (stable sort on −c̃).
    order = np.argsort(-c, kind="stable")
    k = int(math.floor(min(max(p["max_hypotheses"], 1.0), capacity)))  # clip to [1, capacity]
    pt = p["prune_threshold"]
    log_pt = np.log(pt) if pt > 0 else -np.inf
    kept = []
    for rank, j in enumerate(order[:k]):
        if c[j] == -np.inf:
            continue  # a −∞ child is never kept
        if rank > 0 and c[j] < log_pt:
            continue  # below threshold (the best one is always kept)
        kept.append(j)

    log_z = _logsumexp(c[kept])  # renormalise the survivors
    for s, j in enumerate(kept):
        ch = children[j]
        slots.mean[s] = ch.mean
        slots.cov[s] = ch.cov
        slots.log_weight[s] = c[j] - log_z
        slots.misses[s] = ch.misses
        slots.ancestors[s] = ch.ancestors
        if emb_dim:
            slots.template[s] = ch.template
        slots.regime[s] = ch.regime
        parent[s] = ch.parent
        det_index[s] = ch.det_index
    return slots, parent, det_index


# =============================================================================================
# Context objects: the other instances of the query class (DESIGN.md "Other instances: context
# objects (issue 14)", steps 1–8)
# =============================================================================================


class _Context(NamedTuple):
    """The K context-object slots; slots never move, so a slot index is a stable identity.

    An empty slot has existence r = 0 (log r = −∞), placeholder mean 0 and covariance I.
    """

    mean: np.ndarray  # [K, n]
    cov: np.ndarray  # [K, n, n]
    exist: np.ndarray  # [K] existence probability r_j (0: empty slot)
    age: np.ndarray  # [K] frames since the slot's object was born (0: born now; -1: empty)
    det: np.ndarray  # [K] detection slot taken this frame (update or birth; -1: missed/empty)
    template: np.ndarray  # [K, D] appearance templates, unit or 0 (D = 0 without embeddings)


def _empty_context(num: int, n: int, emb_dim: int = 0) -> _Context:
    return _Context(
        np.zeros((num, n)),
        np.tile(np.eye(n), (num, 1, 1)),
        np.zeros(num),
        np.full(num, -1, dtype=np.int64),
        np.full(num, -1, dtype=np.int64),
        np.zeros((num, emb_dim)),
    )


class _PredictedObject(NamedTuple):
    """One non-empty context object after steps 1–2 of a frame."""

    mean_bar: np.ndarray  # μ̄_j
    cov_bar: np.ndarray  # Σ̄_j
    inn: Innovation  # ŷ_j, S_j, K_j and the Joseph-form updated covariance
    r_bar: float  # r̄_j = P_S · r_j
    updated: dict  # detection slot -> (updated mean μ̄_j + K_j ν, d²_ji, log N_ji)
    template: np.ndarray | None = None  # T_j [D] (None without embeddings)


def _context_predict(ctx: _Context, used: list[_Used], lin, p: dict[str, float]) -> list:
    """Steps 1–2: predict every context object with the model, r̄_j = P_S · r_j; innovate it
    and evaluate it at every used detection. Empty slots give None."""
    objects = []
    for j in range(len(ctx.exist)):
        if ctx.exist[j] == 0.0:
            objects.append(None)  # empty slot
            continue
        mean_bar, cov_bar, inn = _predict_innovate(lin, ctx.mean[j], ctx.cov[j])
        updated = {det.slot: update(mean_bar, inn, det.y) for det in used}
        # r̄_j = P_S(a) · r_j: the hazard 1 − P_S shrinks by g with the object's age
        survival = 1.0 - (1.0 - p["context_survival"]) * _patience(ctx.age[j], p)
        r_bar = survival * float(ctx.exist[j])
        tmpl = ctx.template[j].copy() if ctx.template.shape[1] else None
        objects.append(_PredictedObject(mean_bar, cov_bar, inn, r_bar, updated, tmpl))
    return objects


def _target_association(
    slots: _Slots, parents: list[_VirtualParent], used: list[_Used], p: dict[str, float]
) -> dict:
    """Step 3, the target's row: a_0i = logsumexp_v (ℓ_v + o_i + log N_vi − log κ + A_ki)
    over the virtual parents v = k·R + r (`_virtual_parents`; with R = 1 the active slots)
    whose child is not gated out (d²_vi ≤ gate), i.e. the logsumexp of the ``"pda"`` updated
    children of detection i (−∞ with no active slot). A_ki uses slot k's template.

    Returns detection slot -> a_0i.
    """
    terms: dict[int, list[float]] = {det.slot: [] for det in used}
    for vp in parents:
        k, l_k, mean_bar, inn = vp.slot, vp.log_weight, vp.mean_bar, vp.inn  # l_k is ℓ_v
        tmpl = slots.template[k] if slots.template.shape[1] else None
        for det in used:
            _, d2, log_n = update(mean_bar, inn, det.y)
            if d2 > p["gate"]:
                continue  # a gated-out child is not in the sum
            L = log_n - det.log_kappa
            if tmpl is not None:  # A_ki, the appearance term
                L = L + p["appearance_weight"] * float(tmpl @ det.e)
            terms[det.slot].append(l_k + det.log_gamma - det.log_1m_gamma + L)
    return {i: _logsumexp(v) for i, v in terms.items()}


def _association_weights(
    slots: _Slots,
    parents: list[_VirtualParent],
    objects: list,
    used: list[_Used],
    p: dict[str, float],
) -> tuple[np.ndarray, np.ndarray]:
    """Step 3: the association weights a [J, U] and missed weights b [J], in log space.

    Rows j = 0 (the target) and 1..K (the context objects, slot j − 1); columns the used
    detections in slot order (an unused or padding detection would have a_ji = −∞ for every
    j, so it is left out: it adds exp(−∞) = 0 to every sum of step 4).

    - target: a_0i from `_target_association`, b_0 = 0;
    - context object j: a_ji = log r̄_j + log P_D + o_i + log N_ji − log κ + A_ji where
      d²_ji ≤ gate, else −∞; b_j = log(1 − r̄_j · P_D); an empty slot has a_ji = −∞, b_j = 0.
      A_ji = appearance_weight · T_j · ê_i with embeddings (issue 23), else 0.

    κ is the detection's κ_i (`_clutter_density`), as in the target's L_ki.
    """
    num_objects = 1 + len(objects)
    a = np.full((num_objects, len(used)), -np.inf)
    b = np.zeros(num_objects)
    a0 = _target_association(slots, parents, used, p)
    for u, det in enumerate(used):
        a[0, u] = a0[det.slot]
    b[0] = 0.0  # the target's predict-only children, whose weights sum to 1
    for j, obj in enumerate(objects, start=1):
        if obj is None:
            continue  # empty slot: a_ji = −∞, b_j = 0
        log_r_pd = np.log(obj.r_bar) + np.log(p["detect_prob"])  # log r̄_j + log P_D
        for u, det in enumerate(used):
            _, d2, log_n = obj.updated[det.slot]
            if d2 <= p["gate"]:
                o_i = det.log_gamma - det.log_1m_gamma
                a[j, u] = log_r_pd + o_i + log_n - det.log_kappa
                if obj.template is not None:  # A_ji, the object's appearance term
                    a[j, u] += p["appearance_weight"] * float(obj.template @ det.e)
        b[j] = np.log1p(-obj.r_bar * p["detect_prob"])  # log(1 − r̄_j P_D)
    return a, b


def _belief_propagation(a: np.ndarray, b: np.ndarray, iters: int):
    """Step 4: loopy belief propagation on the object–measurement graph, in log space.

    λ⁽⁰⁾_ij = 0; for n = 1..N:
      ν⁽ⁿ⁾_ji = a_ji − logaddexp(b_j, LSE_{i′≠i}(a_ji′ + λ⁽ⁿ⁻¹⁾_i′j))   (object → measurement)
      λ⁽ⁿ⁾_ij = −logaddexp(0, LSE_{j′≠j} ν⁽ⁿ⁾_j′i)                    (measurement → object)
    LSE of an empty set is −∞. A missing edge (a_ji = −∞) sends ν_ji = −∞ (it would be
    −∞ − (−∞) when b_j = −∞ as well).

    Args:
        a: [J, U] association weights; b: [J] missed weights; iters: N ≥ 1.

    Returns:
        (λ⁽ᴺ⁾ [U, J], ν⁽ᴺ⁾ [J, U]).
    """
    num_objects, num_dets = a.shape
    lam = np.zeros((num_dets, num_objects))  # λ⁽⁰⁾ = 0
    nu = np.full((num_objects, num_dets), -np.inf)
    for _ in range(iters):
        nu = np.full((num_objects, num_dets), -np.inf)
        for j in range(num_objects):  # object → measurement
            for i in range(num_dets):
                if a[j, i] == -np.inf:
                    continue
                rest = _logsumexp([a[j, i2] + lam[i2, j] for i2 in range(num_dets) if i2 != i])
                nu[j, i] = a[j, i] - np.logaddexp(b[j], rest)
        lam = np.zeros((num_dets, num_objects))
        for i in range(num_dets):  # measurement → object
            for j in range(num_objects):
                rest = _logsumexp([nu[j2, i] for j2 in range(num_objects) if j2 != j])
                lam[i, j] = -np.logaddexp(0.0, rest)
    return lam, nu


def _association_marginals(a: np.ndarray, b: np.ndarray, lam: np.ndarray, nu: np.ndarray):
    """Step 4, results: the marginals of every object and the "no object" probability.

    log p_ji = a_ji + λ_ij − logaddexp(b_j, LSE_i′(a_ji′ + λ_i′j)),
    log p_j∅ = b_j − logaddexp(b_j, LSE_i′(a_ji′ + λ_i′j)),
    log q_i = −logaddexp(0, LSE_{j≥0} ν_ji).

    Returns:
        (log p [J, U], log p∅ [J], log q [U]).
    """
    num_objects, num_dets = a.shape
    log_p = np.full((num_objects, num_dets), -np.inf)
    log_p_miss = np.zeros(num_objects)
    for j in range(num_objects):
        norm = np.logaddexp(b[j], _logsumexp([a[j, i] + lam[i, j] for i in range(num_dets)]))
        for i in range(num_dets):
            if a[j, i] > -np.inf:
                log_p[j, i] = a[j, i] + lam[i, j] - norm
        log_p_miss[j] = b[j] - norm
    log_q = np.array(
        [-np.logaddexp(0.0, _logsumexp(nu[:, i])) for i in range(num_dets)], dtype=np.float64
    )
    return log_p, log_p_miss, log_q


def _bethe_log_evidence(a: np.ndarray, b: np.ndarray, lam: np.ndarray, nu: np.ndarray) -> float:
    """The Bethe log partition function of the association (DESIGN, issue 22, "The frame's
    evidence"): E_t without its clutter term Σ_i log κ_i.

    log z_j = logaddexp(b_j, LSE_i(a_ji + λ_ij)), log z_i = logaddexp(0, LSE_j ν_ji) (= −log q_i),
    D_ji = logaddexp(b_j, LSE_{i′≠i}(a_ji′ + λ_i′j)), and the result
    Σ_j log z_j + Σ_i log z_i + Σ_j Σ_i (D_ji − log z_j), at the final messages λ = λ⁽ᴺ⁾,
    ν = ν⁽ᴺ⁾ of `_belief_propagation`. A pair with no edge (a_ji = −∞) has D_ji = log z_j
    (its term of LSE_i is exp(−∞) = 0): its term is exactly 0 and is skipped. Exact on trees.

    Args:
        a: [J, U] association weights; b: [J] missed weights; lam: [U, J]; nu: [J, U].
    """
    num_objects, num_dets = a.shape
    total = 0.0
    for j in range(num_objects):
        log_zj = np.logaddexp(b[j], _logsumexp([a[j, i] + lam[i, j] for i in range(num_dets)]))
        total += log_zj
        for i in range(num_dets):
            if a[j, i] == -np.inf:
                continue  # no edge: D_ji − log z_j = 0
            rest = _logsumexp([a[j, i2] + lam[i2, j] for i2 in range(num_dets) if i2 != i])
            total += np.logaddexp(b[j], rest) - log_zj  # D_ji − log z_j = log(1 − p_ji)
    for i in range(num_dets):
        total += np.logaddexp(0.0, _logsumexp(nu[:, i]))  # log z_i = −log q_i
    return float(total)


def _context_update(
    prev: _Context,
    objects: list,
    used: list[_Used],
    log_p: np.ndarray,
    log_p_miss: np.ndarray,
    num_slots: int,
    p: dict[str, float],
    n: int,
) -> _Context:
    """Step 6: hard update of every context object with its most probable association.

    The choice is the argmax of (log p_j0, …, log p_j,M−1, log p_j∅) over the M detection
    slots (−∞ for unused and padding ones) and the missed state last, first index among ties.
    Detection i: μ̄ + K(y_i − ŷ) and the Joseph-form covariance; missed: μ̄, Σ̄. Existence
    (JIPDA): r_j = (1 − p_j∅) + p_j∅ · r̄_j (1 − P_D,a) / (1 − r̄_j P_D,a), P_D,a = 1 − (1 − P_D)^g
    (g of `_patience`; P_D itself when context_patience is inf); r_j < context_death
    deletes the object (empty slot). A surviving object is one frame older. With embeddings its
    template T_j becomes normalise((1 − ρ)·T_j + ρ·ê_c) when it takes detection c (ρ =
    ``template_rate``) and stays T_j when it misses; a deleted slot's template is 0.

    Args:
        prev: the context objects before the frame (their ages).
        objects: `_context_predict`'s list (None for empty slots); row j + 1 of log_p.
        num_slots: M, detection slots per frame.
    """
    ctx = _empty_context(len(objects), n, prev.template.shape[1])
    P_D = p["detect_prob"]
    for j, obj in enumerate(objects):
        if obj is None:
            continue  # empty stays empty
        row = j + 1  # row 0 is the target
        choices = np.full(num_slots + 1, -np.inf)
        for u, det in enumerate(used):
            choices[det.slot] = log_p[row, u]
        choices[num_slots] = log_p_miss[row]  # the missed state, last
        c = int(np.argmax(choices))  # np.argmax: the first of the maxima
        if c < num_slots:
            mean, cov = obj.updated[c][0], obj.inn.cov  # Kalman update with y_c
        else:
            mean, cov = obj.mean_bar, obj.cov_bar  # missed: predict only
        p_miss = float(np.exp(log_p_miss[row]))
        # a miss reads as the likelihood ratio (1 − P_D)^g: the JIPDA rule with the effective
        # P_D,a = 1 − (1 − P_D)^g of an object that has lived g's time (g = 1: P_D itself)
        p_d = 1.0 - (1.0 - P_D) ** _patience(prev.age[j], p)
        r = (1.0 - p_miss) + p_miss * obj.r_bar * (1.0 - p_d) / (1.0 - obj.r_bar * p_d)
        if r < p["context_death"]:
            continue  # deleted: the slot is empty
        ctx.mean[j], ctx.cov[j], ctx.exist[j] = mean, cov, r
        ctx.age[j] = prev.age[j] + 1
        ctx.det[j] = c if c < num_slots else -1
        if obj.template is not None:
            if c < num_slots:
                e = next(det.e for det in used if det.slot == c)
                rho = p["template_rate"]
                ctx.template[j] = _unit((1.0 - rho) * obj.template + rho * e)
            else:
                ctx.template[j] = obj.template
    return ctx


def _context_births(ctx: _Context, used: list[_Used], log_q: np.ndarray, lin, p) -> _Context:
    """Step 7 (after the deletions of step 6): newborn context objects.

    Candidates: used detections with q_i ≥ context_birth_threshold, ranked by q_i descending,
    lower detection slot first among ties. Free slots in increasing slot order; the n-th
    candidate fills the n-th free slot while both exist. A newborn has the model's birth state
    of y_i and r = context_birth, and with embeddings the template ê_i.

    Both the threshold and the ranking compare log q_i, never exp(log q_i): a detection that
    no object claims has q_i = 1 − ε with ε far below float64's resolution at 1 (often
    1e−20 … 1e−300), so in linear space they would all be 1.0 and tie, although their q_i
    (and log q_i) differ. Only exactly equal log q_i (for example −0, no edge at all) are ties.
    """
    thr = p["context_birth_threshold"]
    log_thr = np.log(thr) if thr > 0 else -np.inf
    candidates = [
        (float(log_q[u]), det)
        for u, det in enumerate(used)
        if log_q[u] >= log_thr and det.starts  # a low-score detection starts no object
    ]
    candidates.sort(key=lambda c: (-c[0], c[1].slot))  # q descending, then lower slot
    free = [j for j in range(len(ctx.exist)) if ctx.exist[j] == 0.0]
    for j, (_, det) in zip(free, candidates, strict=False):
        ctx.mean[j], ctx.cov[j] = lin.birth(det.y)
        ctx.exist[j] = p["context_birth"]
        ctx.age[j] = 0  # a new object, even in a slot emptied this frame
        ctx.det[j] = det.slot
        if ctx.template.shape[1]:
            ctx.template[j] = det.e
    return ctx


def _context_outputs(ctx: _Context, lin) -> dict:
    """Step 8: context_box [K, 4] (h(μ_j), NaN for empty slots), context_exist [K],
    context_age [K] (-1 for empty slots)."""
    num = len(ctx.exist)
    boxes = np.full((num, 4), np.nan)
    for j in range(num):
        if ctx.exist[j] > 0.0:
            boxes[j] = _floor_box(lin.measure(ctx.mean[j])[0])  # w, h ≥ 1 px (issue 22)
    return dict(
        context_box=boxes,
        context_exist=ctx.exist.copy(),
        context_age=ctx.age.copy(),
        context_det=ctx.det.copy(),
    )


# =============================================================================================
# Outputs of one frame (SPEC §3 step 6, §4)
# =============================================================================================


def _floor_box(box: np.ndarray) -> np.ndarray:
    """A reported box (cx, cy, w, h) with w, h floored at MIN_SIZE = 1 px (DESIGN, issue 22;
    NaN stays NaN). The state is not changed."""
    out = np.array(box, dtype=np.float64)
    out[2:4] = np.maximum(out[2:4], MIN_SIZE)
    return out


def _no_track_outputs(capacity: int, num_regimes: int = 1) -> dict:
    nan4 = np.full(4, np.nan)
    nan44 = np.full((4, 4), np.nan)
    return dict(
        map_box=nan4,
        map_cov=nan44,
        mixture_box=nan4.copy(),
        mixture_cov=nan44.copy(),
        tracking=False,
        n_active=0,
        weights=np.zeros(capacity),
        parent=np.full(capacity, -1, dtype=np.int64),
        det_index=np.full(capacity, -1, dtype=np.int64),
        log_evidence=0.0,
        regime_prob=np.zeros(num_regimes),
        regime=np.full(capacity, -1, dtype=np.int64),
    )


def _frame_outputs(
    slots: _Slots, parent, det_index, log_evidence: float, lin, num_regimes: int = 1
) -> dict:
    """MAP and mixture box of the stored slots (SPEC §3 step 6, §4).

    Reported boxes have w, h floored at 1 px (`_floor_box`): map_box is the floored MAP box,
    mixture_box the floored Σ α_k b_k of the unfloored boxes; the covariances use the
    unfloored boxes. regime_prob [R]: the sum of the slots' weights per regime; regime [H]:
    each live slot's regime (−1 for empty slots).
    """
    capacity = len(slots.log_weight)
    live = [k for k in range(capacity) if slots.log_weight[k] > -np.inf]
    if not live:
        return _no_track_outputs(capacity, num_regimes)
    weights = np.zeros(capacity)
    boxes, covs = [], []
    for k in live:
        weights[k] = np.exp(slots.log_weight[k])  # α_k = exp(ℓ_k)
        b, Hb = lin.measure(slots.mean[k])  # box h(μ), covariance Hb Σ Hbᵀ
        boxes.append(b)
        covs.append(Hb @ slots.cov[k] @ Hb.T)
    alpha = weights[live]
    mix_box = sum(a * b for a, b in zip(alpha, boxes, strict=True))  # Σ α_k b_k
    mix_cov = sum(
        a * (C + np.outer(b - mix_box, b - mix_box))
        for a, b, C in zip(alpha, boxes, covs, strict=True)
    )
    regime_prob = np.zeros(num_regimes)
    regime = np.full(capacity, -1, dtype=np.int64)
    for k in live:
        regime_prob[slots.regime[k]] += weights[k]
        regime[k] = slots.regime[k]
    return dict(
        map_box=_floor_box(boxes[0]),
        map_cov=covs[0],
        mixture_box=_floor_box(mix_box),
        mixture_cov=mix_cov,
        tracking=True,
        n_active=len(live),
        weights=weights,
        parent=parent,
        det_index=det_index,
        log_evidence=float(log_evidence),
        regime_prob=regime_prob,
        regime=regime,
    )


# =============================================================================================
# The driver
# =============================================================================================


def track(
    dets: Detections,
    params: Params | Mapping[str, float] | None = None,
    *,
    capacity: int = 64,
    assoc: str = "pda",
    init_box: Sequence[float] | None = None,
    model: Model | str | None = None,
    n_scan: int = 0,
    context: int = DEFAULT_CONTEXT,
    context_iters: int = 3,
    target: bool = True,
    regimes: Sequence[float] = DEFAULT_REGIMES,
) -> Track:
    """Run the MHEKF over a sequence in plain NumPy float64 (the oracle of SPEC.md).

    Per frame (SPEC §3): birth while no slot is active, otherwise predict → innovate →
    branch → normalise → prune; then the outputs of §4 and the ``max_misses`` reset (§7).
    With ``context`` = K > 0 the frame is that of docs/DESIGN.md "Other instances: context
    objects" steps 1–8 (belief propagation between the target and K context objects first).
    With R = len(``regimes``) > 1 the target's H slots branch as H·R virtual parents (docs/
    DESIGN.md "Motion regimes, the frame's evidence, lost and found"); the ``max_coast`` and
    ``max_misses`` resets follow the outputs.

    Args:
        dets: the padded `Detections` of one sequence (SPEC §1).
        params: traced parameters (SPEC §5); None means ``Params.default(dets.image_size)``
            (with ``fps=dets.fps`` where `Params.default` takes it). A mapping of field ->
            value is accepted too; it may carry fields `Params` does not have yet (those it
            lacks take the values of ``_EXTRA_DEFAULTS``). Each leaf must be a scalar; it is
            converted with ``float``.
        capacity: number of hypothesis slots H.
        assoc: "pda" (default) or "paper" branching (SPEC §3 step 3).
        init_box: optional (cx, cy, w, h) target box given at frame 0 (SPEC §7).
        model: a `Model`, a model name, or None for the constant-velocity model of SPEC §2.
        n_scan: N-scan pruning depth N (0 = off); see the module docstring.
        context: K, the number of context-object slots (default that of `mhekf_jax.track`;
            0 = off: SPEC §3 exactly).
        context_iters: N ≥ 1, the belief-propagation iterations per frame (used when K > 0).
        target: False for multi-object tracking without a target (docs/DESIGN.md "Every
            instance"; needs K ≥ 1 and no ``init_box``): no target is ever born, its slots
            stay empty (its row of the association graph has no edge), and context objects
            may be born on every frame.
        regimes: the motion regimes' multipliers m_r of the process-noise standard
            deviations, a non-empty tuple of positive finite floats with exactly one 1.0
            (the nominal regime); (1.0,) is the filter without regimes.

    Returns:
        A `Track` of NumPy arrays with leading axis T (float64, bool, int64). With K > 0 it
        also has ``context_box`` [T, K, 4] and ``context_exist`` [T, K] (fields of `Track`
        when `Track` has them, else attributes of a `Track` subclass); with K = 0 they are
        None (or absent). Always ``frame_log_evidence`` [T] and ``lost`` [T], and
        ``regime_prob`` [T, R] and ``regime`` [T, H] (each live slot's regime, −1 for empty
        slots; both None when R = 1), fields or attributes likewise.

    Example:
        >>> d = Detections.from_frames(
        ...     [([[100, 100, 20, 40]], [0.9]), ([[102, 101, 20, 40]], [0.8]), ([], [])],
        ...     image_size=(640, 480))
        >>> out = track(d, capacity=4)
        >>> out.tracking.tolist(), out.map_box[0].tolist()
        ([True, True, True], [100.0, 100.0, 20.0, 40.0])
        >>> [round(float(w.sum()), 6) for w in out.weights]
        [1.0, 1.0, 1.0]
    """
    if not isinstance(capacity, int | np.integer) or capacity < 1:
        raise ValueError(f"capacity must be a positive integer, got {capacity!r}")
    if assoc not in ASSOC_MODES:
        raise ValueError(f"assoc must be one of {ASSOC_MODES}, got {assoc!r}")
    capacity = int(capacity)
    if isinstance(n_scan, bool) or not isinstance(n_scan, int | np.integer) or n_scan < 0:
        raise ValueError(f"n_scan must be a non-negative integer, got {n_scan!r}")
    n_scan = int(n_scan)
    if isinstance(context, bool) or not isinstance(context, int | np.integer) or context < 0:
        raise ValueError(f"context must be a non-negative integer, got {context!r}")
    context = int(context)
    if not target and (context < 1 or init_box is not None):
        raise ValueError("target=False needs context >= 1 and no init_box")
    if (
        isinstance(context_iters, bool)
        or not isinstance(context_iters, int | np.integer)
        or context_iters < 1
    ):
        raise ValueError(f"context_iters must be a positive integer, got {context_iters!r}")
    context_iters = int(context_iters)
    regimes, nominal = _check_regimes(regimes)
    num_regimes = len(regimes)
    if params is None:
        params = _default_params(dets)
    p = _params_dict(params)
    if not p["regime_switch"] >= 0:
        raise ValueError(f"regime_switch must be >= 0, got {p['regime_switch']!r}")
    log_trans = _log_transitions(num_regimes, p)  # log T(r → r′), the same every frame

    model = get_model(model)
    lin = _ConstantVelocity(p) if model is constant_velocity() else _JaxModel(model, p)
    n = lin.state_dim

    boxes = np.asarray(dets.boxes, dtype=np.float64)
    scores = np.asarray(dets.scores, dtype=np.float64)
    valid = np.asarray(dets.valid, dtype=bool)
    T, M = boxes.shape[0], boxes.shape[1]
    emb = None if dets.embeddings is None else np.asarray(dets.embeddings, dtype=np.float64)
    d_emb = 0 if emb is None else emb.shape[-1]

    slots = _empty_slots(capacity, n, n_scan, d_emb, nominal)
    ctx = _empty_context(context, n, d_emb)
    lost = False  # reset and not born again since (False before the first track)
    frames = []
    for t in range(T):
        if t == 0 and init_box is not None:
            # init_box: frame 0 is exactly the initial hypothesis (nominal regime); its
            # detections are unused, and there are no context objects yet (they are born from
            # frame 1 on). E_t = 0.
            mean, cov = lin.birth(np.asarray(init_box, dtype=np.float64).reshape(4))
            slots = _empty_slots(capacity, n, n_scan, d_emb, nominal)  # template 0 until
            slots.mean[0], slots.cov[0], slots.log_weight[0] = mean, cov, 0.0  # 1st update
            no_parent = np.full(capacity, -1, dtype=np.int64)
            out = _frame_outputs(slots, no_parent, no_parent.copy(), 0.0, lin, num_regimes)
            out["frame_log_evidence"] = 0.0
        else:
            used = _used_detections(
                boxes[t],
                scores[t],
                valid[t],
                p,
                None if emb is None else emb[t],
            )
            # Σ_i log((1 − γ_i) κ_i) over the used detections: every one false and clutter
            sum_log_kappa = sum(det.log_kappa + det.log_1m_gamma for det in used)
            active = bool(np.any(slots.log_weight > -np.inf))  # at the start of the frame
            target_born = not active and target
            # Steps 1–2 of the target: its H·R virtual parents (none without an active slot).
            parents = _virtual_parents(slots, lin, regimes, log_trans) if active else []
            lam0 = None  # K = 0: no messages, SPEC §3 exactly
            if context:
                # Context steps 1–2: predict and innovate the context objects (nominal regime).
                objects = _context_predict(ctx, used, lin, p)
                # Step 3: association weights a [1 + K, U], b [1 + K].
                a, b = _association_weights(slots, parents, objects, used, p)
                # Step 4: belief propagation, then the marginals.
                lam, nu = _belief_propagation(a, b, context_iters)
                log_p, log_p_miss, log_q = _association_marginals(a, b, lam, nu)
                lam0 = {det.slot: float(lam[u, 0]) for u, det in enumerate(used)}
            # The target (context step 5: λ_i0 added to the children updated with detection
            # i and to the birth child of detection i).
            if not target:
                children, log_z = [], 0.0  # no target: the slots stay empty
            elif target_born:
                # Birth (SPEC §3 "Birth"): Z_t = 0; no used detection -> no track.
                children, log_z = _birth(used, lin, n_scan, lam0, nominal), 0.0
            else:
                children = _branch(slots, parents, used, p, assoc, lam0)
                # Step 4: normalise, Z_t = logsumexp(c), c̃ = c − Z_t.
                log_z = _logsumexp([ch.log_weight for ch in children])
                children = [ch._replace(log_weight=ch.log_weight - log_z) for ch in children]
            children = _n_scan(children, n_scan)
            slots, parent, det_index = _prune(children, p, capacity, n, n_scan, d_emb, nominal)
            out = _frame_outputs(slots, parent, det_index, log_z, lin, num_regimes)
            # The frame's evidence E_t (DESIGN, issue 22): the Bethe formula with context
            # objects; with K = 0, Σ log κ_i + Z_t if the target had an active slot, else
            # Σ log κ_i (Z_t is 0 then anyway).
            if context:
                out["frame_log_evidence"] = sum_log_kappa + _bethe_log_evidence(a, b, lam, nu)
            elif active:
                out["frame_log_evidence"] = sum_log_kappa + log_z
            else:
                out["frame_log_evidence"] = sum_log_kappa
            if context:
                # Context step 6: hard update, existence, deletion; step 7: births.
                ctx = _context_update(ctx, objects, used, log_p, log_p_miss, M, p, n)
                if not target_born:  # no context births while the target itself is born
                    ctx = _context_births(ctx, used, log_q, lin, p)
        if context:
            out.update(_context_outputs(ctx, lin))  # context step 8, after the births
        # Reset (SPEC §7; DESIGN, issue 22 "Lost and found"): after the outputs, if the MAP
        # slot has missed max_misses frames or coasted longer than max_coast (misses·dt >
        # max_coast). It empties the target's slots only; the context objects carry on.
        # lost: True on the reset frame and on the following no-track frames until a birth.
        if out["tracking"] and (
            slots.misses[0] >= p["max_misses"] or float(slots.misses[0]) * p["dt"] > p["max_coast"]
        ):
            slots = _empty_slots(capacity, n, n_scan, d_emb, nominal)
            lost = True
        elif out["tracking"]:
            lost = False
        out["lost"] = lost
        frames.append(out)

    return _stack(frames, capacity, context, num_regimes)


class _ContextTrack(Track):
    """A `Track` with the outputs `Track` does not have as fields yet as attributes (the
    context fields of issue 14, ``regime_prob``, ``regime``, ``frame_log_evidence``, ``lost``
    of issue 22).

    Used only while `mhekf_jax.core.types.Track` does not have those fields yet.
    """

    context_box: np.ndarray
    context_exist: np.ndarray


def _stack(frames: list[dict], capacity: int, context: int = 0, num_regimes: int = 1) -> Track:
    """Stack per-frame outputs into a `Track` with leading axis T (T may be 0).

    With K = ``context`` > 0 also context_box [T, K, 4] and context_exist [T, K]: `Track`
    fields when `Track` has them, else attributes of a `_ContextTrack`. With K = 0 they are
    None (Track's defaults) or absent. Always frame_log_evidence [T] and lost [T], and
    regime_prob [T, R] and regime [T, H] when R = ``num_regimes`` > 1, else None; fields or
    attributes alike.
    """
    shapes = dict(
        map_box=((4,), np.float64),
        map_cov=((4, 4), np.float64),
        mixture_box=((4,), np.float64),
        mixture_cov=((4, 4), np.float64),
        tracking=((), bool),
        n_active=((), np.int64),
        weights=((capacity,), np.float64),
        parent=((capacity,), np.int64),
        det_index=((capacity,), np.int64),
        log_evidence=((), np.float64),
        frame_log_evidence=((), np.float64),
        lost=((), bool),
    )
    if num_regimes > 1:
        shapes.update(regime_prob=((num_regimes,), np.float64), regime=((capacity,), np.int64))
    if context:
        shapes.update(
            context_box=((context, 4), np.float64),
            context_exist=((context,), np.float64),
            context_age=((context,), np.int64),
            context_det=((context,), np.int64),
        )
    fields = {}
    for name, (shape, dtype) in shapes.items():
        if frames:
            fields[name] = np.stack([np.asarray(f[name], dtype=dtype) for f in frames])
        else:
            fields[name] = np.zeros((0, *shape), dtype=dtype)
    if num_regimes == 1:
        fields["regime_prob"] = fields["regime"] = None  # R = 1: no regimes
    extra = {k: v for k, v in fields.items() if k not in Track._fields}
    out = Track(**{k: v for k, v in fields.items() if k in Track._fields})
    if extra:  # Track does not have these fields yet: attach them
        out = _ContextTrack(*out)
        for k, v in extra.items():
            setattr(out, k, v)
    return out
