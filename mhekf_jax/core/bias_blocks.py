"""The detector-bias model's exact covariance layout: four independent 3x3 blocks.

`mhekf_jax.core.models.detector_bias` adds to each box coordinate j a third state, the
detector's error b_j, which persists over a few frames (an AR(1) process of time constant τ)
beside the white part of the measurement noise (docs/DESIGN.md, "Detector errors that
persist"). Its state per coordinate is (d_j, v_j, b_j): d the box the detector would report
without its white noise (object plus persistent error), v the object's velocity, b the
persistent error. With φ = exp(−dt / τ):

    d' = d + dt·v − (1 − φ)·b,   v' = v,   b' = φ·b,   y = d + white noise,

so H = [1 0 0] per coordinate, as in `mhekf_jax.core.blocks`, and a covariance that starts
block-diagonal per coordinate stays so. Each 3x3 block is stored as six numbers
(dd, dv, vv, db, vb, bb). This is the same filter as the dense 12x12 matrices of
``detector_bias(separable=False)``, not an approximation: the tests compare the two.

Layout: means [..., 12] (d[4], v[4], b[4]); covariances [..., 4, 6] (`to_dense` rebuilds the
12x12 matrices).

Example:
    >>> import jax.numpy as jnp
    >>> to_dense(empty(1, jnp.float32)).shape
    (1, 12, 12)
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from mhekf_jax.core.blocks import log_likelihood  # noqa: F401  (the same for this layout)

DD, DV, VV, DB, VB, BB = range(6)


class Innovation(NamedTuple):
    """Per-slot innovation of the 3x3 layout (last axis the 4 coordinates); the fields
    `mhekf_jax.core.blocks.log_likelihood` reads (``y_pred``, ``s``) are the same."""

    y_pred: jnp.ndarray  # ŷ = μ̄[:4] [..., 4]
    s: jnp.ndarray  # S_j = dd_j + r_j [..., 4]
    gain_d: jnp.ndarray  # K_j = (dd, dv, db)_j / S_j, each [..., 4]
    gain_v: jnp.ndarray
    gain_b: jnp.ndarray
    cov_post: jnp.ndarray  # Joseph-form updated blocks [..., 4, 6]


def predict(mean, blocks, dt, accel_var, bias_var, phi):
    """P' = F P Fᵀ + Q per coordinate, F = [[1, dt, −k], [0, 1, 0], [0, 0, φ]], k = 1 − φ.

    ``accel_var`` [..., 4]: σ_a,j² (white-noise acceleration of the object); ``bias_var``
    [..., 4]: the stationary variance σ_b,j² of the persistent error, whose AR(1) step adds
    σ_b²(1 − φ²) to b and so to d; ``phi``: exp(−dt / τ).
    """
    d, v, b = mean[..., :4], mean[..., 4:8], mean[..., 8:12]
    dd, dv, vv = blocks[..., DD], blocks[..., DV], blocks[..., VV]
    db, vb, bb = blocks[..., DB], blocks[..., VB], blocks[..., BB]
    k = 1.0 - phi
    qb = bias_var * (1.0 - phi * phi)
    # the row F_d P: (dd + dt dv − k db, dv + dt vv − k vb, db + dt vb − k bb)
    r_dd = dd + dt * dv - k * db
    r_dv = dv + dt * vv - k * vb
    r_db = db + dt * vb - k * bb
    dd2 = r_dd + dt * r_dv - k * r_db + accel_var * dt**4 / 4 + qb
    dv2 = r_dv + accel_var * dt**3 / 2
    db2 = phi * r_db + qb
    vv2 = vv + accel_var * dt**2
    vb2 = phi * vb
    bb2 = phi * phi * bb + qb
    new_mean = jnp.concatenate([d + dt * v - k * b, v, phi * b], -1)
    return new_mean, jnp.stack([dd2, dv2, vv2, db2, vb2, bb2], -1)


def innovate(mean_bar, blocks_bar, meas_var) -> Innovation:
    """S_j = dd_j + r_j (r the white part of the measurement noise), the gains and the
    Joseph-form updated blocks (I − K H) P (I − K H)ᵀ + K r Kᵀ, written out per entry."""
    dd, dv, vv = blocks_bar[..., DD], blocks_bar[..., DV], blocks_bar[..., VV]
    db, vb, bb = blocks_bar[..., DB], blocks_bar[..., VB], blocks_bar[..., BB]
    r = meas_var
    s = dd + r
    kd, kv, kb = dd / s, dv / s, db / s
    one_kd = 1 - kd
    dd_p = one_kd * one_kd * dd + kd * kd * r
    dv_p = one_kd * (dv - kv * dd) + kd * kv * r
    db_p = one_kd * (db - kb * dd) + kd * kb * r
    vv_p = kv * kv * dd - 2 * kv * dv + vv + kv * kv * r
    vb_p = kv * kb * dd - kv * db - kb * dv + vb + kv * kb * r
    bb_p = kb * kb * dd - 2 * kb * db + bb + kb * kb * r
    post = jnp.stack([dd_p, dv_p, vv_p, db_p, vb_p, bb_p], -1)
    return Innovation(mean_bar[..., :4], s, kd, kv, kb, post)


def update_mean(mean_bar, innov: Innovation, y):
    """μ = μ̄ + K ν, ν = y − ŷ: each of d, v and b moves by its gain times ν."""
    nu = y - innov.y_pred
    return mean_bar + jnp.concatenate([innov.gain_d * nu, innov.gain_v * nu, innov.gain_b * nu], -1)


def birth(y, meas_var, vel_var, bias_var):
    """Birth state of boxes y [..., 4]: mean (y, 0, 0); blocks diag(r, σ_v², σ_b²) per
    coordinate, r the white part of the measurement noise (d = y up to it; the persistent
    error is at its stationary prior, independent of d)."""
    zeros = jnp.zeros_like(y)
    mean = jnp.concatenate([y, zeros, zeros], -1)
    a = jnp.broadcast_to(meas_var, y.shape).astype(y.dtype)
    c = jnp.broadcast_to(vel_var, y.shape).astype(y.dtype)
    f = jnp.broadcast_to(bias_var, y.shape).astype(y.dtype)
    return mean, jnp.stack([a, zeros, c, zeros, zeros, f], -1)


def empty(capacity: int, dtype):
    """Placeholder blocks of empty slots (identity covariance) [H, 4, 6]."""
    one = jnp.ones((capacity, 4), dtype)
    zero = jnp.zeros_like(one)
    return jnp.stack([one, zero, one, zero, zero, one], -1)


def observe(mean, blocks):
    """The box d = μ[:4] [..., 4] and its covariance diag(dd_j) [..., 4, 4]."""
    boxes = mean[..., :4]
    return boxes, blocks[..., DD][..., None] * jnp.eye(4, dtype=boxes.dtype)


def to_dense(blocks):
    """[..., 4, 6] blocks → [..., 12, 12] covariance matrices (order d[4], v[4], b[4])."""
    eye = jnp.eye(4, dtype=blocks.dtype)
    e = [blocks[..., i][..., :, None] * eye for i in range(6)]
    dd, dv, vv, db, vb, bb = e
    rows = [
        jnp.concatenate([dd, dv, db], -1),
        jnp.concatenate([dv, vv, vb], -1),
        jnp.concatenate([db, vb, bb], -1),
    ]
    return jnp.concatenate(rows, -2)
