"""The constant-velocity model's exact covariance layout: four independent 2x2 blocks (also
exact for `mhekf_jax.core.models.log_size`, whose measurement Jacobian is per coordinate:
`innovate`'s ``jac``).

With F = [[I, dt I], [0, I]], H = [I 0], diagonal R and per-coordinate Q (SPEC §2), a covariance
that starts block-diagonal per coordinate j — the (position_j, velocity_j) pair — stays so
through predict and update. Each block is stored as three numbers (a, b, c) for
[[a, b], [b, c]], so predict, gain, Joseph update, Mahalanobis distance and log-determinant are
a few elementwise operations per coordinate instead of 8x8 matrix products. This is the same
filter, not an approximation: the tests compare it with the dense layout and the reference.

Layout: means [..., 8] as usual, covariances [..., 4, 3] holding (a, b, c) per coordinate
(`to_dense` rebuilds the 8x8 matrices). `mhekf_jax.core.models.Model` with
``layout="blocks"`` calls these functions; nothing else in the filter knows the layout.

Example:
    >>> import jax.numpy as jnp
    >>> to_dense(jnp.array([[1.0, 0.5, 2.0]] * 4)).shape
    (8, 8)
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax.numpy as jnp


class Innovation(NamedTuple):
    """Per-slot innovation of the block layout (leading axes [...], last axis the 4 coordinates).

    S_j, the gains (Kp_j, Kv_j) and the updated blocks do not depend on the measurement, so
    they are computed once per parent (SPEC §3 step 2).
    """

    y_pred: jnp.ndarray  # ŷ = μ̄[:4] [..., 4] (h(μ̄) with a Jacobian, see `innovate`)
    s: jnp.ndarray  # S_j = a_j + r_j [..., 4] (J_j² a_j + r_j)
    gain_pos: jnp.ndarray  # Kp_j = a_j / S_j [..., 4] (J_j a_j / S_j)
    gain_vel: jnp.ndarray  # Kv_j = b_j / S_j [..., 4] (J_j b_j / S_j)
    cov_post: jnp.ndarray  # Joseph-form updated blocks [..., 4, 3]


def predict(mean, blocks, dt, accel_var):
    """Predict every coordinate: p' = p + dt v, P' = F P Fᵀ + Q_j (elementwise over [..., 4]).

    ``accel_var`` [..., 4] is σ_a,j² per coordinate (`mhekf_jax.core.models.accel_var`).
    """
    p, v = mean[..., :4], mean[..., 4:]
    a, b, c = blocks[..., 0], blocks[..., 1], blocks[..., 2]
    var = accel_var
    a2 = a + dt * (2 * b + dt * c) + var * dt**4 / 4
    b2 = b + dt * c + var * dt**3 / 2
    c2 = c + var * dt**2
    return jnp.concatenate([p + dt * v, v], -1), jnp.stack([a2, b2, c2], -1)


def innovate(mean_bar, blocks_bar, meas_var, y_pred=None, jac=None) -> Innovation:
    """S_j = a_j + r_j, gains (Kp, Kv) and the Joseph-form updated blocks.

    With ``jac`` [..., 4], the derivative J_j of a measurement h that acts on each
    coordinate's position alone (H_j = [J_j, 0]; `mhekf_jax.core.models.log_size`: J =
    (1, 1, w, h)) and ``y_pred`` = h(μ̄): S_j = J_j² a_j + r_j, Kp_j = J_j a_j / S_j,
    Kv_j = J_j b_j / S_j and the Joseph form (I − K H) P (I − K H)ᵀ + K r Kᵀ of that H.
    """
    a, b, c = blocks_bar[..., 0], blocks_bar[..., 1], blocks_bar[..., 2]
    if jac is not None:
        s = jac * jac * a + meas_var
        kp, kv = jac * a / s, jac * b / s
        one_kp, kvj = 1 - kp * jac, kv * jac
        a_post = one_kp * one_kp * a + kp * kp * meas_var
        b_post = one_kp * (b - kvj * a) + kp * kv * meas_var
        c_post = kvj * kvj * a - 2 * kvj * b + c + kv * kv * meas_var
        return Innovation(y_pred, s, kp, kv, jnp.stack([a_post, b_post, c_post], -1))
    s = a + meas_var
    kp, kv = a / s, b / s
    one_kp = 1 - kp
    # (I − K H) P (I − K H)ᵀ + K r Kᵀ, written out for one 2x2 block
    a_post = one_kp * one_kp * a + kp * kp * meas_var
    b_post = one_kp * (b - kv * a) + kp * kv * meas_var
    c_post = kv * kv * a - 2 * kv * b + c + kv * kv * meas_var
    return Innovation(mean_bar[..., :4], s, kp, kv, jnp.stack([a_post, b_post, c_post], -1))


def log_likelihood(innov: Innovation, y):
    """log N(y_i; ŷ_k, diag S_k) and d² for all pairs: innov of H slots, y [M, 4] → [H, M]."""
    y_pred, s = innov.y_pred, innov.s
    # Written as four explicit terms: a reduction over a length-4 axis is slower on CPU
    # (it leaves the elementwise fusion) than the unrolled sum. 1 / S and log S are taken
    # once for the [H, 4] block, not per coordinate: XLA:CPU makes each per-slot column a
    # kernel of its own (eight per call), and 1 / S is what it divides by anyway.
    inv_s, log_s = 1.0 / s, jnp.log(s)
    d2 = sum((y[None, :, j] - y_pred[:, j, None]) ** 2 * inv_s[:, j, None] for j in range(4))
    log_det = sum(log_s[:, j] for j in range(4))
    log_norm = -0.5 * log_det - 2 * math.log(2 * math.pi)
    return log_norm[:, None] - 0.5 * d2, d2


def update_mean(mean_bar, innov: Innovation, y):
    """μ = μ̄ + K ν with ν = y − ŷ (ŷ = μ̄[:4] for the linear h): positions move by Kp ν,
    velocities by Kv ν."""
    nu = y - innov.y_pred
    return mean_bar + jnp.concatenate([innov.gain_pos * nu, innov.gain_vel * nu], -1)


def birth(y, meas_var, vel_var):
    """Birth state of boxes y [..., 4]: mean (y, 0), blocks (σ_meas², 0, σ_v²) per coordinate."""
    mean = jnp.concatenate([y, jnp.zeros_like(y)], -1)
    a = jnp.broadcast_to(meas_var, y.shape).astype(y.dtype)
    c = jnp.broadcast_to(vel_var, y.shape).astype(y.dtype)
    return mean, jnp.stack([a, jnp.zeros_like(a), c], -1)


def empty(capacity: int, dtype):
    """Placeholder blocks of empty slots (identity covariance) [H, 4, 3]."""
    one = jnp.ones((capacity, 4), dtype)
    return jnp.stack([one, jnp.zeros_like(one), one], -1)


def observe(mean, blocks, jac=None):
    """The box μ[:4] [..., 4] and its covariance diag(a_j) [..., 4, 4] (diag(J_j² a_j) with
    the measurement derivative ``jac`` of `innovate`, whose box the caller computes)."""
    boxes = mean[..., :4]
    var = blocks[..., 0] if jac is None else jac * jac * blocks[..., 0]
    return boxes, var[..., None] * jnp.eye(4, dtype=boxes.dtype)


def to_dense(blocks):
    """[..., 4, 3] blocks → [..., 8, 8] covariance matrices."""
    a, b, c = blocks[..., 0], blocks[..., 1], blocks[..., 2]
    eye = jnp.eye(4, dtype=blocks.dtype)
    da, db, dc = (x[..., :, None] * eye for x in (a, b, c))
    top = jnp.concatenate([da, db], -1)
    bottom = jnp.concatenate([db, dc], -1)
    return jnp.concatenate([top, bottom], -2)
