"""Single-Gaussian extended Kalman maths (SPEC §2, §3 steps 1–3).

Nothing here knows about hypotheses, weights or padding: each function takes one mean and
covariance and is vmapped by the hypothesis layer. Solves use Cholesky factors, never `inv`.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.scipy.linalg import cho_solve, solve_triangular


def symmetrize(a):
    return 0.5 * (a + jnp.swapaxes(a, -1, -2))


def predict(mean, cov, f, q, dt):
    """EKF predict (paper eq. 7): μ̄ = f(μ), Σ̄ = F Σ Fᵀ + Q with F = ∂f/∂μ at μ."""
    mean_bar = f(mean, dt)
    jac = jax.jacfwd(f)(mean, dt)
    cov_bar = symmetrize(jac @ cov @ jac.T + q)
    return mean_bar, cov_bar


class Innovation(NamedTuple):
    """What one predicted Gaussian needs to score and absorb any measurement.

    K and the updated covariance do not depend on the measurement (SPEC §3 step 2), so they
    are computed once per parent.
    """

    y_pred: jnp.ndarray  # ŷ = h(μ̄) [m]
    chol: jnp.ndarray  # lower Cholesky factor of S = H Σ̄ Hᵀ + R [m, m]
    gain: jnp.ndarray  # K = Σ̄ Hᵀ S⁻¹ [n, m]
    cov_post: jnp.ndarray  # Joseph-form (I − K H) Σ̄ (I − K H)ᵀ + K R Kᵀ [n, n]
    log_norm: jnp.ndarray  # −½ log det(2π S)


def innovate(mean_bar, cov_bar, h, r) -> Innovation:
    """Innovation covariance, gain and updated covariance at the predicted mean."""
    y_pred = h(mean_bar)
    jac = jax.jacfwd(h)(mean_bar)
    s = symmetrize(jac @ cov_bar @ jac.T + r)
    chol = jnp.linalg.cholesky(s)
    # K = Σ̄ Hᵀ S⁻¹  ⇔  S Kᵀ = H Σ̄
    gain = cho_solve((chol, True), jac @ cov_bar).T
    i_kh = jnp.eye(mean_bar.shape[0], dtype=cov_bar.dtype) - gain @ jac
    cov_post = symmetrize(i_kh @ cov_bar @ i_kh.T + gain @ r @ gain.T)
    m = y_pred.shape[0]
    log_norm = -jnp.sum(jnp.log(jnp.diagonal(chol))) - 0.5 * m * math.log(2 * math.pi)
    return Innovation(y_pred, chol, gain, cov_post, log_norm)


def mahalanobis_sq(chol, resid):
    """d² = νᵀ S⁻¹ ν from the Cholesky factor of S; ``resid`` is [..., m]."""
    z = solve_triangular(chol, resid.T, lower=True)
    return jnp.sum(z * z, axis=0)


def log_likelihood(innov: Innovation, y):
    """log N(y; ŷ, S) for measurements y [M, m]; also returns d² [M]."""
    d2 = mahalanobis_sq(innov.chol, y - innov.y_pred)
    return innov.log_norm - 0.5 * d2, d2


def update_mean(mean_bar, innov: Innovation, y):
    """μ = μ̄ + K (y − ŷ)."""
    return mean_bar + innov.gain @ (y - innov.y_pred)


def observe(mean, cov, h):
    """The measurement-space (box) mean h(μ) and covariance H Σ Hᵀ of one Gaussian."""
    jac = jax.jacfwd(h)(mean)
    return h(mean), symmetrize(jac @ cov @ jac.T)
