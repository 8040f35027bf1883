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
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from mhekf_jax.core.detections import Detections
from mhekf_jax.core.models import Model, constant_velocity, get_model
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


class _ConstantVelocity:
    """The SPEC §2 linear model written out in NumPy."""

    def __init__(self, p: dict[str, float]):
        dt = p["dt"]
        self.state_dim = 8
        I4, Z4 = np.eye(4), np.zeros((4, 4))
        self.F = np.block([[I4, dt * I4], [Z4, I4]])  # F = [[I₄, dt·I₄], [0, I₄]]
        self.H = np.hstack([I4, Z4])  # C = [I₄ 0]
        # Q_j = σ_a,j² [[dt⁴/4, dt³/2], [dt³/2, dt²]] on (position j, velocity j).
        var_a = np.array([p["accel_std_pos"]] * 2 + [p["accel_std_size"]] * 2) ** 2
        self.Q = np.block(
            [
                [np.diag(var_a * dt**4 / 4), np.diag(var_a * dt**3 / 2)],
                [np.diag(var_a * dt**3 / 2), np.diag(var_a * dt**2)],
            ]
        )
        var_r = np.array([p["meas_std_pos"]] * 2 + [p["meas_std_size"]] * 2) ** 2
        self.R = np.diag(var_r)
        # P0 = diag(σ_pos², σ_pos², σ_size², σ_size², σ_v² ×4)  (SPEC §3 "Birth")
        self.P0 = np.diag(np.concatenate([var_r, np.full(4, p["init_vel_std"] ** 2)]))

    def motion(self, mu):
        """(f(μ), F at μ)."""
        return self.F @ mu, self.F

    def process_noise(self, mu):
        return self.Q

    def measure(self, mu):
        """(h(μ), H at μ)."""
        return mu[:4].copy(), self.H

    def birth(self, y):
        """μ = (y, 0, 0, 0, 0), Σ = P0."""
        return np.concatenate([y, np.zeros(4)]), self.P0.copy()


class _JaxModel:
    """A general `Model` evaluated through JAX, results converted to float64 NumPy."""

    def __init__(self, model: Model, p: dict[str, float]):
        import jax
        import jax.numpy as jnp

        self._jax, self._jnp = jax, jnp
        self.model = model
        self.state_dim = int(model.state_dim)
        self.dt = p["dt"]
        self.params = Params(**{k: jnp.asarray(v) for k, v in p.items()})
        self.R = self._np(model.meas_noise(self.params))

    @staticmethod
    def _np(x):
        return np.asarray(x, dtype=np.float64)

    def motion(self, mu):
        """(f(μ), F = ∂f/∂μ at the prior mean μ)  (SPEC §7)."""
        m = self._jnp.asarray(mu)
        f = self._np(self.model.f(m, self.dt))
        F = self._np(self._jax.jacfwd(self.model.f)(m, self.dt))
        return f, F

    def process_noise(self, mu):
        """Q evaluated at the prior mean μ."""
        return self._np(self.model.process_noise(self._jnp.asarray(mu), self.params))

    def measure(self, mu):
        """(h(μ), H = ∂h/∂μ at μ)."""
        m = self._jnp.asarray(mu)
        return self._np(self.model.h(m)), self._np(self._jax.jacfwd(self.model.h)(m))

    def birth(self, y):
        mu, P0 = self.model.init(self._jnp.asarray(y), self.params)
        return self._np(mu), self._np(P0)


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


class _Used(NamedTuple):
    """A used detection of the frame (valid and score ≥ threshold)."""

    slot: int
    y: np.ndarray
    log_gamma: float
    log_1m_gamma: float
    e: np.ndarray | None = None  # unit embedding ê_i (None: no embeddings)


def _unit(x: np.ndarray) -> np.ndarray:
    """x / ‖x‖, or zeros when ‖x‖ = 0."""
    norm = float(np.sqrt(np.sum(x * x)))
    return x / norm if norm > 0 else np.zeros_like(x)


def _empty_slots(capacity: int, n: int, n_scan: int = 0, emb_dim: int = 0) -> _Slots:
    return _Slots(
        mean=np.zeros((capacity, n)),
        cov=np.tile(np.eye(n), (capacity, 1, 1)),
        log_weight=np.full(capacity, -np.inf),
        misses=np.zeros(capacity, dtype=np.int64),
        ancestors=np.full((capacity, n_scan), -1, dtype=np.int64),
        template=np.zeros((capacity, emb_dim)),
    )


def _logsumexp(c: Sequence[float]) -> float:
    c = np.asarray(c, dtype=np.float64)
    if c.size == 0:
        return -np.inf
    m = np.max(c)
    if m == -np.inf:
        return -np.inf
    return float(m + np.log(np.sum(np.exp(c - m))))


def _used_detections(boxes, scores, valid, score_threshold: float, emb=None) -> list[_Used]:
    """Used detections of one frame, in slot order (SPEC §1; padding never looked at)."""
    used = []
    for i in range(len(scores)):
        if valid[i] and scores[i] >= score_threshold:
            gamma = float(np.clip(scores[i], _GAMMA_EPS, 1 - _GAMMA_EPS))
            used.append(
                _Used(
                    i,
                    np.asarray(boxes[i], np.float64),
                    float(np.log(gamma)),
                    float(np.log1p(-gamma)),
                    None if emb is None else _unit(np.asarray(emb[i], np.float64)),
                )
            )
    return used


def _branch(slots: _Slots, used: list[_Used], lin, p: dict[str, float], assoc: str):
    """Children of every active parent, flattened parent-major (SPEC §3 steps 1–3, §7).

    Returns the children (un-normalised log-weights) in flat order.
    """
    log_kappa = np.log(p["clutter_density"])
    children: list[_Child] = []
    for k in range(len(slots.log_weight)):  # parents in slot order, best first
        l_k = slots.log_weight[k]
        if l_k == -np.inf:
            continue  # empty parent: no children
        # Step 1: predict (F and Q at the prior mean μ_k, SPEC §7).
        f_mu, F = lin.motion(slots.mean[k])
        mean_bar, cov_bar = predict(f_mu, slots.cov[k], F, lin.process_noise(slots.mean[k]))
        # Step 2: innovate once per parent (H at the predicted mean).
        y_hat, H = lin.measure(mean_bar)
        inn = innovate(mean_bar, cov_bar, y_hat, H, lin.R)
        miss = int(slots.misses[k]) + 1  # a predict-only child's miss count
        # every child of parent k descends from k one frame back, then from k's ancestors
        anc = (k, *slots.ancestors[k][:-1].tolist()) if slots.ancestors.shape[1] else ()

        # Step 3: branch (the table of SPEC §3 step 3, in the order of SPEC §7).
        tmpl = slots.template[k] if slots.template.shape[1] else None
        for det in used:  # detection slots 0..M−1; unused/padding slots have no children
            mean_i, d2, log_n = update(mean_bar, inn, det.y)
            L = log_n - log_kappa  # L_ki = log N_ki − log κ
            tmpl_i = None
            if tmpl is not None:  # appearance: + λ·cos(T_k, ê_i); T ← normalise((1−ρ)T + ρê)
                L = L + p["appearance_weight"] * float(tmpl @ det.e)
                rho = p["template_rate"]
                tmpl_i = _unit((1 - rho) * tmpl + rho * det.e)
            if assoc == "pda":
                lw = l_k + det.log_gamma - det.log_1m_gamma + L
            else:  # "paper": the true child ...
                lw = l_k + det.log_gamma + L
            if d2 > p["gate"]:
                lw = -np.inf  # gating: an updated child with d² > gate gets −∞
            children.append(_Child(float(lw), mean_i, inn.cov, k, det.slot, 0, anc, tmpl_i))
            if assoc == "paper":  # ... then its false-positive sibling (predict-only)
                lw_fp = l_k + det.log_1m_gamma
                children.append(_Child(float(lw_fp), mean_bar, cov_bar, k, -1, miss, anc, tmpl))
        if assoc == "pda" or not used:
            # pda: always one predict-only child; paper: the "none" child, only when the
            # frame has no used detection.
            children.append(_Child(float(l_k), mean_bar, cov_bar, k, -1, miss, anc, tmpl))
    return children


def _birth(used: list[_Used], lin, n_scan: int = 0) -> list[_Child]:
    """Birth children, one per used detection (SPEC §3 "Birth", §7).

    Log-weights are already normalised: c̃_i = log γ_i − logsumexp(log γ_used).
    A birth has no ancestors (all −1).
    """
    log_z = _logsumexp([d.log_gamma for d in used])
    children = []
    for det in used:
        mean, cov = lin.birth(det.y)
        children.append(
            _Child(det.log_gamma - log_z, mean, cov, -1, det.slot, 0, (-1,) * n_scan, det.e)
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
):
    """Top-k, threshold, renormalise, store best first (SPEC §3 step 5, §7).

    Args:
        children: in flat order, with normalised log-weights c̃.

    Returns:
        (slots, parent [H], det_index [H]).
    """
    slots = _empty_slots(capacity, n, n_scan, emb_dim)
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
        parent[s] = ch.parent
        det_index[s] = ch.det_index
    return slots, parent, det_index


# =============================================================================================
# Outputs of one frame (SPEC §3 step 6, §4)
# =============================================================================================


def _no_track_outputs(capacity: int) -> dict:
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
    )


def _frame_outputs(slots: _Slots, parent, det_index, log_evidence: float, lin) -> dict:
    """MAP and mixture box of the stored slots (SPEC §3 step 6, §4)."""
    capacity = len(slots.log_weight)
    live = [k for k in range(capacity) if slots.log_weight[k] > -np.inf]
    if not live:
        return _no_track_outputs(capacity)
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
    return dict(
        map_box=boxes[0],
        map_cov=covs[0],
        mixture_box=mix_box,
        mixture_cov=mix_cov,
        tracking=True,
        n_active=len(live),
        weights=weights,
        parent=parent,
        det_index=det_index,
        log_evidence=float(log_evidence),
    )


# =============================================================================================
# The driver
# =============================================================================================


def track(
    dets: Detections,
    params: Params | None = None,
    *,
    capacity: int = 64,
    assoc: str = "pda",
    init_box: Sequence[float] | None = None,
    model: Model | str | None = None,
    n_scan: int = 0,
) -> Track:
    """Run the MHEKF over a sequence in plain NumPy float64 (the oracle of SPEC.md).

    Per frame (SPEC §3): birth while no slot is active, otherwise predict → innovate →
    branch → normalise → prune; then the outputs of §4 and the ``max_misses`` reset (§7).

    Args:
        dets: the padded `Detections` of one sequence (SPEC §1).
        params: traced parameters (SPEC §5); None means ``Params.default(dets.image_size)``.
            Each leaf must be a scalar; it is converted with ``float``.
        capacity: number of hypothesis slots H.
        assoc: "pda" (default) or "paper" branching (SPEC §3 step 3).
        init_box: optional (cx, cy, w, h) target box given at frame 0 (SPEC §7).
        model: a `Model`, a model name, or None for the constant-velocity model of SPEC §2.
        n_scan: N-scan pruning depth N (0 = off); see the module docstring.

    Returns:
        A `Track` of NumPy arrays with leading axis T (float64, bool, int64).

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
    if params is None:
        params = Params.default(dets.image_size)
    p = {name: float(getattr(params, name)) for name in Params._fields}

    model = get_model(model)
    lin = _ConstantVelocity(p) if model is constant_velocity() else _JaxModel(model, p)
    n = lin.state_dim

    boxes = np.asarray(dets.boxes, dtype=np.float64)
    scores = np.asarray(dets.scores, dtype=np.float64)
    valid = np.asarray(dets.valid, dtype=bool)
    T = boxes.shape[0]
    emb = None if dets.embeddings is None else np.asarray(dets.embeddings, dtype=np.float64)
    d_emb = 0 if emb is None else emb.shape[-1]

    slots = _empty_slots(capacity, n, n_scan, d_emb)
    frames = []
    for t in range(T):
        if t == 0 and init_box is not None:
            # init_box: frame 0 is exactly the initial hypothesis; its detections are unused.
            mean, cov = lin.birth(np.asarray(init_box, dtype=np.float64).reshape(4))
            slots = _empty_slots(capacity, n, n_scan, d_emb)  # template 0: set by 1st update
            slots.mean[0], slots.cov[0], slots.log_weight[0] = mean, cov, 0.0
            no_parent = np.full(capacity, -1, dtype=np.int64)
            out = _frame_outputs(slots, no_parent, no_parent.copy(), 0.0, lin)
        else:
            used = _used_detections(
                boxes[t],
                scores[t],
                valid[t],
                p["score_threshold"],
                None if emb is None else emb[t],
            )
            if np.all(slots.log_weight == -np.inf):
                # Birth (SPEC §3 "Birth"): Z_t = 0; no used detection -> no track.
                children, log_z = _birth(used, lin, n_scan), 0.0
            else:
                children = _branch(slots, used, lin, p, assoc)
                # Step 4: normalise, Z_t = logsumexp(c), c̃ = c − Z_t.
                log_z = _logsumexp([ch.log_weight for ch in children])
                children = [ch._replace(log_weight=ch.log_weight - log_z) for ch in children]
            children = _n_scan(children, n_scan)
            slots, parent, det_index = _prune(children, p, capacity, n, n_scan, d_emb)
            out = _frame_outputs(slots, parent, det_index, log_z, lin)
        frames.append(out)
        # Reset (SPEC §7): after the outputs, if the MAP slot has missed max_misses frames.
        if out["tracking"] and slots.misses[0] >= p["max_misses"]:
            slots = _empty_slots(capacity, n, n_scan, d_emb)

    return _stack(frames, capacity)


def _stack(frames: list[dict], capacity: int) -> Track:
    """Stack per-frame outputs into a `Track` with leading axis T (T may be 0)."""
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
    )
    fields = {}
    for name, (shape, dtype) in shapes.items():
        if frames:
            fields[name] = np.stack([np.asarray(f[name], dtype=dtype) for f in frames])
        else:
            fields[name] = np.zeros((0, *shape), dtype=dtype)
    return Track(**fields)
