"""`core.gaussian` against the textbook EKF formulas, computed independently in NumPy float64.

The references use explicit inverses and hand-written Jacobians (SPEC §2, §3 steps 1–3); the
library uses `jax.jacfwd` and Cholesky solves. Each function is checked jitted and not.
"""

from __future__ import annotations

import math

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mhekf_jax as mk
from mhekf_jax.core import gaussian, models

DT = 1.5


def _np_cv_f(mu, dt):
    f = np.block([[np.eye(4), dt * np.eye(4)], [np.zeros((4, 4)), np.eye(4)]])
    return f @ mu, f


def _np_log_size_h(mu):
    """h(μ) = (cx, cy, exp(lw), exp(lh)) and its Jacobian, written out by hand."""
    y = np.array([mu[0], mu[1], math.exp(mu[2]), math.exp(mu[3])])
    jac = np.zeros((4, 8))
    jac[0, 0] = jac[1, 1] = 1.0
    jac[2, 2], jac[3, 3] = math.exp(mu[2]), math.exp(mu[3])
    return y, jac


def _np_q(dt, sig):
    q = np.zeros((8, 8))
    for j, s in enumerate(sig):
        v = s * s
        q[j, j] = v * dt**4 / 4
        q[j, j + 4] = q[j + 4, j] = v * dt**3 / 2
        q[j + 4, j + 4] = v * dt**2
    return q


def _random_spd(rng, n, scale=1.0):
    a = rng.normal(size=(n, n))
    return scale * (a @ a.T + n * np.eye(n))


def _np_innovate(mean_bar, cov_bar, jac, y_pred, r):
    s = jac @ cov_bar @ jac.T + r
    s_inv = np.linalg.inv(s)
    k = cov_bar @ jac.T @ s_inv
    i_kh = np.eye(len(mean_bar)) - k @ jac
    joseph = i_kh @ cov_bar @ i_kh.T + k @ r @ k.T
    log_norm = -0.5 * math.log(np.linalg.det(2 * math.pi * s))
    return s, s_inv, k, joseph, log_norm


@pytest.mark.usefixtures("x64")
class GaussianTest(chex.TestCase):
    def setUp(self):
        super().setUp()
        rng = np.random.default_rng(0)
        self.rng = rng
        self.mean = np.array([100.0, 50.0, 30.0, 40.0, 2.0, -1.0, 0.5, 0.2])
        self.cov = _random_spd(rng, 8)
        self.q = _np_q(DT, [2.0, 2.0, 1.0, 1.0])
        self.r = np.diag([4.0, 4.0, 9.0, 9.0])
        self.ys = self.mean[:4] + rng.normal(0, 3, (3, 4))

    @chex.variants(with_jit=True, without_jit=True)
    def test_predict_linear(self):
        cv = models.constant_velocity(separable=False)
        fn = self.variant(lambda m, c, q, dt: gaussian.predict(m, c, cv.f, q, dt))
        mean_bar, cov_bar = fn(
            jnp.asarray(self.mean), jnp.asarray(self.cov), jnp.asarray(self.q), DT
        )
        want_mean, f = _np_cv_f(self.mean, DT)
        want_cov = f @ self.cov @ f.T + self.q
        chex.assert_shape([mean_bar, cov_bar], [(8,), (8, 8)])
        chex.assert_type([mean_bar, cov_bar], jnp.float64)
        chex.assert_trees_all_close(mean_bar, want_mean, rtol=1e-12, atol=1e-12)
        chex.assert_trees_all_close(cov_bar, want_cov, rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(np.asarray(cov_bar), np.asarray(cov_bar).T)

    @chex.variants(with_jit=True, without_jit=True)
    def test_predict_nonlinear_f_uses_its_jacobian(self):
        # f(μ) = μ + dt·(v, 0) with a quadratic drag on v: F = ∂f/∂μ at the prior mean.
        def f(mu, dt):
            v = mu[4:] - 0.01 * dt * mu[4:] ** 2
            return jnp.concatenate([mu[:4] + dt * mu[4:], v])

        fn = self.variant(lambda m, c, q, dt: gaussian.predict(m, c, f, q, dt))
        mean_bar, cov_bar = fn(
            jnp.asarray(self.mean), jnp.asarray(self.cov), jnp.asarray(self.q), DT
        )
        v = self.mean[4:]
        want_mean = np.concatenate([self.mean[:4] + DT * v, v - 0.01 * DT * v**2])
        jac = np.block(
            [[np.eye(4), DT * np.eye(4)], [np.zeros((4, 4)), np.diag(1 - 0.02 * DT * v)]]
        )
        chex.assert_trees_all_close(mean_bar, want_mean, rtol=1e-12)
        chex.assert_trees_all_close(
            cov_bar, jac @ self.cov @ jac.T + self.q, rtol=1e-12, atol=1e-12
        )

    def _check_innovation(self, innov, mean_bar, cov_bar, jac, y_pred, r):
        s, _, k, joseph, log_norm = _np_innovate(mean_bar, cov_bar, jac, y_pred, r)
        chex.assert_shape(
            [innov.y_pred, innov.chol, innov.gain, innov.cov_post, innov.log_norm],
            [(4,), (4, 4), (8, 4), (8, 8), ()],
        )
        chex.assert_type([innov.y_pred, innov.chol, innov.gain, innov.cov_post], jnp.float64)
        chex.assert_trees_all_close(innov.y_pred, y_pred, rtol=1e-12)
        chol = np.asarray(innov.chol)
        np.testing.assert_allclose(chol, np.tril(chol))
        chex.assert_trees_all_close(chol @ chol.T, s, rtol=1e-11, atol=1e-10)
        chex.assert_trees_all_close(innov.gain, k, rtol=1e-10, atol=1e-12)
        chex.assert_trees_all_close(innov.cov_post, joseph, rtol=1e-10, atol=1e-10)
        # Joseph form equals the short form (I − K H) Σ̄ for the optimal gain ...
        short = (np.eye(8) - k @ jac) @ cov_bar
        chex.assert_trees_all_close(innov.cov_post, 0.5 * (short + short.T), rtol=1e-8, atol=1e-8)
        # ... and is exactly symmetric and positive definite.
        post = np.asarray(innov.cov_post)
        np.testing.assert_array_equal(post, post.T)
        assert np.linalg.eigvalsh(post).min() > 0
        chex.assert_trees_all_close(innov.log_norm, log_norm, rtol=1e-12)

    @chex.variants(with_jit=True, without_jit=True)
    def test_innovate_linear(self):
        cv = models.constant_velocity(separable=False)
        fn = self.variant(lambda m, c, r: gaussian.innovate(m, c, cv.h, r))
        innov = fn(jnp.asarray(self.mean), jnp.asarray(self.cov), jnp.asarray(self.r))
        self._check_innovation(innov, self.mean, self.cov, np.eye(4, 8), self.mean[:4], self.r)

    @chex.variants(with_jit=True, without_jit=True)
    def test_innovate_nonlinear_log_size_h(self):
        h = models.log_size().h
        mean = np.array([100.0, 50.0, math.log(30.0), math.log(40.0), 2.0, -1.0, 0.01, 0.02])
        cov = _random_spd(self.rng, 8, 0.01)
        fn = self.variant(lambda m, c, r: gaussian.innovate(m, c, h, r))
        innov = fn(jnp.asarray(mean), jnp.asarray(cov), jnp.asarray(self.r))
        y_pred, jac = _np_log_size_h(mean)
        self._check_innovation(innov, mean, cov, jac, y_pred, self.r)

    @chex.variants(with_jit=True, without_jit=True)
    def test_log_likelihood_and_update_mean_nonlinear(self):
        h = models.log_size().h
        mean = np.array([100.0, 50.0, math.log(30.0), math.log(40.0), 2.0, -1.0, 0.01, 0.02])
        cov = _random_spd(self.rng, 8, 0.01)
        y_pred, jac = _np_log_size_h(mean)
        ys = y_pred + self.rng.normal(0, 3, (3, 4))

        def fn(m, c, r, y):
            innov = gaussian.innovate(m, c, h, r)
            ll, d2 = gaussian.log_likelihood(innov, y)
            upd = jax.vmap(gaussian.update_mean, in_axes=(None, None, 0))(m, innov, y)
            return ll, d2, upd

        ll, d2, upd = self.variant(fn)(
            jnp.asarray(mean), jnp.asarray(cov), jnp.asarray(self.r), jnp.asarray(ys)
        )
        s, s_inv, k, _, _ = _np_innovate(mean, cov, jac, y_pred, self.r)
        nu = ys - y_pred
        want_d2 = np.einsum("mi,ij,mj->m", nu, s_inv, nu)
        want_ll = -0.5 * want_d2 - 0.5 * math.log(np.linalg.det(2 * math.pi * s))
        chex.assert_shape([ll, d2, upd], [(3,), (3,), (3, 8)])
        chex.assert_trees_all_close(d2, want_d2, rtol=1e-10)
        chex.assert_trees_all_close(ll, want_ll, rtol=1e-10)
        chex.assert_trees_all_close(upd, mean + nu @ k.T, rtol=1e-10, atol=1e-10)

    @chex.variants(with_jit=True, without_jit=True)
    def test_log_likelihood_linear_is_gaussian_log_density(self):
        cv = models.constant_velocity(separable=False)

        def fn(m, c, r, y):
            return gaussian.log_likelihood(gaussian.innovate(m, c, cv.h, r), y)

        ll, d2 = self.variant(fn)(
            jnp.asarray(self.mean), jnp.asarray(self.cov), jnp.asarray(self.r), jnp.asarray(self.ys)
        )
        s = self.cov[:4, :4] + self.r
        nu = self.ys - self.mean[:4]
        want_d2 = np.array([v @ np.linalg.inv(s) @ v for v in nu])
        want_ll = -0.5 * want_d2 - 2 * math.log(2 * math.pi) - 0.5 * math.log(np.linalg.det(s))
        chex.assert_trees_all_close(d2, want_d2, rtol=1e-10)
        chex.assert_trees_all_close(ll, want_ll, rtol=1e-10)

    @chex.variants(with_jit=True, without_jit=True)
    def test_update_mean_linear(self):
        cv = models.constant_velocity(separable=False)

        def fn(m, c, r, y):
            return gaussian.update_mean(m, gaussian.innovate(m, c, cv.h, r), y)

        y = self.ys[0]
        got = self.variant(fn)(
            jnp.asarray(self.mean), jnp.asarray(self.cov), jnp.asarray(self.r), jnp.asarray(y)
        )
        _, _, k, _, _ = _np_innovate(self.mean, self.cov, np.eye(4, 8), self.mean[:4], self.r)
        chex.assert_shape(got, (8,))
        chex.assert_trees_all_close(got, self.mean + k @ (y - self.mean[:4]), rtol=1e-10)

    @chex.variants(with_jit=True, without_jit=True)
    def test_observe(self):
        h = models.log_size().h
        mean = np.array([100.0, 50.0, math.log(30.0), math.log(40.0), 0, 0, 0, 0])
        box, box_cov = self.variant(lambda m, c: gaussian.observe(m, c, h))(
            jnp.asarray(mean), jnp.asarray(self.cov)
        )
        y, jac = _np_log_size_h(mean)
        chex.assert_shape([box, box_cov], [(4,), (4, 4)])
        chex.assert_trees_all_close(box, y, rtol=1e-12)
        chex.assert_trees_all_close(box_cov, jac @ self.cov @ jac.T, rtol=1e-12)
        np.testing.assert_array_equal(np.asarray(box_cov), np.asarray(box_cov).T)
        # linear h: the box block of Σ
        cv = models.constant_velocity(separable=False)
        box, box_cov = self.variant(lambda m, c: gaussian.observe(m, c, cv.h))(
            jnp.asarray(self.mean), jnp.asarray(self.cov)
        )
        chex.assert_trees_all_close(box, self.mean[:4])
        chex.assert_trees_all_close(box_cov, self.cov[:4, :4], rtol=1e-12)

    def test_model_noise_matrices_match_spec(self):
        p = mk.Params.spec_default((640, 480)).replace(
            dt=DT, accel_std_pos=2.0, accel_std_size=1.0, meas_std_pos=2.0, meas_std_size=3.0
        )
        cv = models.constant_velocity(separable=False)
        chex.assert_trees_all_close(cv.process_noise(jnp.zeros(8), p), self.q, rtol=1e-12)
        chex.assert_trees_all_close(cv.meas_noise(jnp.zeros(4), p), self.r, rtol=1e-12)
        # R is evaluated at the predicted box; with every relative field 0 it is constant
        box = jnp.array([10.0, 20.0, 30.0, 60.0])
        chex.assert_trees_all_close(cv.meas_noise(box, p), self.r, rtol=0)


def test_symmetrize_is_exact():
    a = jnp.asarray(np.random.default_rng(1).normal(size=(3, 5, 5)))
    s = np.asarray(gaussian.symmetrize(a))
    np.testing.assert_array_equal(s, np.swapaxes(s, -1, -2))
    np.testing.assert_allclose(s, 0.5 * (np.asarray(a) + np.swapaxes(np.asarray(a), -1, -2)))
