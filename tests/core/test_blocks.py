"""`core.blocks` (the constant-velocity model's exact 2x2-block layout) equals the dense 8x8 maths.

F, Q, H, R are built here in NumPy float64 from SPEC §2; every block function is compared with
the dense computation after `blocks.to_dense`, jitted and not.
"""

from __future__ import annotations

import dataclasses
import math

import chex
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import assert_layouts_agree

import mhekf_jax
import mhekf_jax as mk
from mhekf_jax.core import blocks, models

DT = 0.7
ACC = np.array([3.0, 3.0, 1.5, 1.5])  # σ_a per coordinate (cx, cy, w, h)
MEAS = np.array([2.0, 2.0, 4.0, 4.0])  # σ_meas per coordinate


def _np_f(dt):
    return np.block([[np.eye(4), dt * np.eye(4)], [np.zeros((4, 4)), np.eye(4)]])


def _np_q(dt, sig):
    v = np.asarray(sig) ** 2
    return np.block(
        [
            [np.diag(v * dt**4 / 4), np.diag(v * dt**3 / 2)],
            [np.diag(v * dt**3 / 2), np.diag(v * dt**2)],
        ]
    )


H = np.eye(4, 8)
R = np.diag(MEAS**2)


def _np_dense(bl):
    """Independent rebuild of the 8x8 matrix from (a, b, c) per coordinate."""
    bl = np.asarray(bl)
    out = np.zeros(bl.shape[:-2] + (8, 8))
    for j in range(4):
        out[..., j, j] = bl[..., j, 0]
        out[..., j, j + 4] = out[..., j + 4, j] = bl[..., j, 1]
        out[..., j + 4, j + 4] = bl[..., j, 2]
    return out


def _random_blocks(rng, n):
    a = rng.uniform(5, 50, (n, 4))
    c = rng.uniform(1, 10, (n, 4))
    b = rng.uniform(-0.9, 0.9, (n, 4)) * np.sqrt(a * c)
    return np.stack([a, b, c], -1)


def _params():
    return mk.Params.spec_default((640, 480)).replace(
        dt=DT,
        accel_std_pos=ACC[0],
        accel_std_size=ACC[2],
        meas_std_pos=MEAS[0],
        meas_std_size=MEAS[2],
        init_vel_std=5.0,
    )


@pytest.mark.usefixtures("x64")
class BlocksTest(chex.TestCase):
    def setUp(self):
        super().setUp()
        self.rng = np.random.default_rng(42)
        self.mean = np.concatenate(
            [self.rng.uniform(20, 400, (3, 4)), self.rng.normal(0, 3, (3, 4))], -1
        )
        self.bl = _random_blocks(self.rng, 3)
        self.y = self.mean[0, :4] + self.rng.normal(0, 5, (2, 4))

    def test_to_dense(self):
        dense = blocks.to_dense(jnp.asarray(self.bl))
        chex.assert_shape(dense, (3, 8, 8))
        chex.assert_type(dense, jnp.float64)
        chex.assert_trees_all_close(dense, _np_dense(self.bl))

    @chex.variants(with_jit=True, without_jit=True)
    def test_predict(self):
        mean2, bl2 = self.variant(blocks.predict)(
            jnp.asarray(self.mean), jnp.asarray(self.bl), DT, jnp.asarray(ACC**2)
        )
        f, q = _np_f(DT), _np_q(DT, ACC)
        chex.assert_shape([mean2, bl2], [(3, 8), (3, 4, 3)])
        chex.assert_trees_all_close(mean2, self.mean @ f.T, rtol=1e-12)
        want = np.stack([f @ p @ f.T + q for p in _np_dense(self.bl)])
        chex.assert_trees_all_close(blocks.to_dense(bl2), want, rtol=1e-12, atol=1e-12)

    @chex.variants(with_jit=True, without_jit=True)
    def test_innovate(self):
        innov = self.variant(blocks.innovate)(
            jnp.asarray(self.mean), jnp.asarray(self.bl), jnp.asarray(MEAS**2)
        )
        chex.assert_shape(
            [innov.y_pred, innov.s, innov.gain_pos, innov.gain_vel, innov.cov_post],
            [(3, 4), (3, 4), (3, 4), (3, 4), (3, 4, 3)],
        )
        for k, p in enumerate(_np_dense(self.bl)):
            s = H @ p @ H.T + R
            gain = p @ H.T @ np.linalg.inv(s)
            i_kh = np.eye(8) - gain @ H
            joseph = i_kh @ p @ i_kh.T + gain @ R @ gain.T
            chex.assert_trees_all_close(innov.y_pred[k], self.mean[k, :4])
            # S is diagonal for this model: its diagonal is the block S_j
            np.testing.assert_allclose(s, np.diag(np.diag(s)), atol=1e-12)
            chex.assert_trees_all_close(innov.s[k], np.diag(s), rtol=1e-12)
            chex.assert_trees_all_close(innov.gain_pos[k], np.diag(gain[:4]), rtol=1e-12)
            chex.assert_trees_all_close(innov.gain_vel[k], np.diag(gain[4:]), rtol=1e-12)
            # the dense gain has no other entries
            np.testing.assert_allclose(gain[:4], np.diag(np.diag(gain[:4])), atol=1e-12)
            np.testing.assert_allclose(gain[4:], np.diag(np.diag(gain[4:])), atol=1e-12)
            post = np.asarray(blocks.to_dense(innov.cov_post[k]))
            chex.assert_trees_all_close(post, joseph, rtol=1e-10, atol=1e-10)
            assert np.linalg.eigvalsh(post).min() > 0

    @chex.variants(with_jit=True, without_jit=True)
    def test_innovate_with_a_jacobian(self):
        # H = [diag(J), 0] (log_size's ∂h/∂μ, J = (1, 1, w, h)): the dense EKF in NumPy
        jac = np.array([[1.0, 1.0, 40.0, 90.0], [1.0, 1.0, 7.0, 3.0], [1.0, 1.0, 0.5, 200.0]])
        y_pred = self.mean[:, :4] + 1.0
        innov = self.variant(blocks.innovate)(
            jnp.asarray(self.mean), jnp.asarray(self.bl), jnp.asarray(MEAS**2),
            jnp.asarray(y_pred), jnp.asarray(jac),
        )  # fmt: skip
        for k, p in enumerate(_np_dense(self.bl)):
            hk = np.hstack([np.diag(jac[k]), np.zeros((4, 4))])
            s = hk @ p @ hk.T + R
            gain = p @ hk.T @ np.linalg.inv(s)
            i_kh = np.eye(8) - gain @ hk
            joseph = i_kh @ p @ i_kh.T + gain @ R @ gain.T
            chex.assert_trees_all_close(innov.y_pred[k], y_pred[k])
            chex.assert_trees_all_close(innov.s[k], np.diag(s), rtol=1e-12)
            chex.assert_trees_all_close(innov.gain_pos[k], np.diag(gain[:4]), rtol=1e-12)
            chex.assert_trees_all_close(innov.gain_vel[k], np.diag(gain[4:]), rtol=1e-12)
            post = np.asarray(blocks.to_dense(innov.cov_post[k]))
            chex.assert_trees_all_close(post, joseph, rtol=1e-10, atol=1e-10)
        # the update moves by K (y − ŷ), ŷ the given h(μ̄), not μ̄[:4]
        ys = y_pred + 2.0
        want = self.mean + np.concatenate([innov.gain_pos, innov.gain_vel], -1) * 2.0
        got = blocks.update_mean(jnp.asarray(self.mean), innov, jnp.asarray(ys))
        chex.assert_trees_all_close(got, want, rtol=1e-12)
        box, box_cov = blocks.observe(
            jnp.asarray(self.mean), jnp.asarray(self.bl), jnp.asarray(jac)
        )
        for k, p in enumerate(_np_dense(self.bl)):
            hk = np.hstack([np.diag(jac[k]), np.zeros((4, 4))])
            chex.assert_trees_all_close(box_cov[k], hk @ p @ hk.T, rtol=1e-12)

    @chex.variants(with_jit=True, without_jit=True)
    def test_log_likelihood_and_d2(self):
        def fn(m, bl, r, y):
            return blocks.log_likelihood(blocks.innovate(m, bl, r), y)

        ll, d2 = self.variant(fn)(
            jnp.asarray(self.mean), jnp.asarray(self.bl), jnp.asarray(MEAS**2), jnp.asarray(self.y)
        )
        chex.assert_shape([ll, d2], [(3, 2), (3, 2)])
        for k, p in enumerate(_np_dense(self.bl)):
            s = H @ p @ H.T + R
            s_inv = np.linalg.inv(s)
            for i, y in enumerate(self.y):
                nu = y - self.mean[k, :4]
                want_d2 = nu @ s_inv @ nu
                want_ll = -0.5 * want_d2 - 0.5 * math.log(np.linalg.det(2 * math.pi * s))
                np.testing.assert_allclose(float(d2[k, i]), want_d2, rtol=1e-11)
                np.testing.assert_allclose(float(ll[k, i]), want_ll, rtol=1e-11)

    @chex.variants(with_jit=True, without_jit=True)
    def test_update_mean(self):
        def fn(m, bl, r, y):
            return blocks.update_mean(m, blocks.innovate(m, bl, r), y)

        ys = np.stack([self.y[0], self.y[1], self.y[0]])
        got = self.variant(fn)(
            jnp.asarray(self.mean), jnp.asarray(self.bl), jnp.asarray(MEAS**2), jnp.asarray(ys)
        )
        chex.assert_shape(got, (3, 8))
        for k, p in enumerate(_np_dense(self.bl)):
            gain = p @ H.T @ np.linalg.inv(H @ p @ H.T + R)
            want = self.mean[k] + gain @ (ys[k] - H @ self.mean[k])
            chex.assert_trees_all_close(got[k], want, rtol=1e-11)

    @chex.variants(with_jit=True, without_jit=True)
    def test_birth(self):
        p = _params()
        y = jnp.asarray(self.y)
        mean, bl = self.variant(blocks.birth)(y, models.meas_var(p, y), models.vel_var(p, y))
        chex.assert_shape([mean, bl], [(2, 8), (2, 4, 3)])
        chex.assert_type([mean, bl], jnp.float64)
        p0 = np.diag(np.concatenate([MEAS**2, [25.0] * 4]))
        for i, y in enumerate(self.y):
            chex.assert_trees_all_close(mean[i], np.concatenate([y, np.zeros(4)]))
            chex.assert_trees_all_close(blocks.to_dense(bl[i]), p0, rtol=1e-12)
        # the dense model's init gives the same state
        dense = models.constant_velocity(separable=False)
        mu_d, p_d = dense.init(jnp.asarray(self.y[0]), p)
        chex.assert_trees_all_close(mu_d, mean[0])
        chex.assert_trees_all_close(p_d, blocks.to_dense(bl[0]), rtol=1e-12)

    def test_variances_absolute(self):
        box = jnp.asarray(self.y)
        chex.assert_trees_all_close(models.accel_var(_params(), box), np.tile(ACC**2, (2, 1)))
        chex.assert_trees_all_close(models.meas_var(_params(), box), np.tile(MEAS**2, (2, 1)))
        chex.assert_trees_all_close(models.vel_var(_params(), box), np.full((2, 4), 25.0))

    def test_variances_relative_by_hand(self):
        # σ² = σ_abs² + (ρ s)², s = (w, h, w, h) floored at 1 px
        p = _params().replace(
            meas_rel_pos=0.1,
            meas_rel_size=0.2,
            accel_rel_pos=0.5,
            accel_rel_size=0.25,
            init_vel_rel=2.0,
        )
        box = jnp.array([[10.0, 20.0, 30.0, 60.0], [0.0, 0.0, 0.5, -3.0]])
        meas = np.array(
            [[4 + 9, 4 + 36, 16 + 36, 16 + 144], [4 + 0.01, 4 + 0.01, 16 + 0.04, 16 + 0.04]]
        )
        acc = np.array([[9 + 225, 9 + 900, 2.25 + 56.25, 2.25 + 225], [9.25, 9.25, 2.3125, 2.3125]])
        vel = np.array([[25 + 3600, 25 + 14400, 25 + 3600, 25 + 14400], [29.0] * 4])
        chex.assert_trees_all_close(models.meas_var(p, box), meas, rtol=1e-12)
        chex.assert_trees_all_close(models.accel_var(p, box), acc, rtol=1e-12)
        chex.assert_trees_all_close(models.vel_var(p, box), vel, rtol=1e-12)

    def test_relative_zero_is_bitwise_absolute(self):
        p = _params()
        box = jnp.asarray(self.y)
        assert np.array_equal(models.meas_var(p, box)[0], jnp.asarray(MEAS) ** 2)
        assert np.array_equal(models.accel_var(p, box)[0], jnp.asarray(ACC) ** 2)

    def test_empty(self):
        e = blocks.empty(5, jnp.float64)
        chex.assert_shape(e, (5, 4, 3))
        chex.assert_type(e, jnp.float64)
        chex.assert_trees_all_close(blocks.to_dense(e), np.broadcast_to(np.eye(8), (5, 8, 8)))
        mean, cov = models.constant_velocity().empty(5, jnp.float64)
        dmean, dcov = models.constant_velocity(separable=False).empty(5, jnp.float64)
        chex.assert_trees_all_close(mean, dmean)
        chex.assert_trees_all_close(blocks.to_dense(cov), dcov)

    @chex.variants(with_jit=True, without_jit=True)
    def test_observe(self):
        box, box_cov = self.variant(blocks.observe)(jnp.asarray(self.mean), jnp.asarray(self.bl))
        chex.assert_shape([box, box_cov], [(3, 4), (3, 4, 4)])
        for k, p in enumerate(_np_dense(self.bl)):
            chex.assert_trees_all_close(box[k], H @ self.mean[k])
            chex.assert_trees_all_close(box_cov[k], H @ p @ H.T, rtol=1e-12)

    def test_model_interface_blocks_equals_dense(self):
        """The two layouts of `constant_velocity` through the Model interface."""
        p = _params()
        mb, md = models.constant_velocity(), models.constant_velocity(separable=False)
        assert mb.layout == "blocks" and md.layout == "dense"
        mean, bl = jnp.asarray(self.mean), jnp.asarray(self.bl)
        assert_layouts_agree(mb, md, mean, bl, p, self.y, rtol=1e-12, atol=1e-12)

    def test_model_interface_log_size_blocks_equals_dense(self):
        """The two layouts of `log_size` through the Model interface (birth included)."""
        p = mk.Params.default((640, 480), jnp.float64, fps=10.0)
        mb, md = models.log_size(), models.log_size(separable=False)
        assert mb.layout == "blocks" and md.layout == "dense"
        y = jnp.asarray(np.abs(self.y) + np.array([0, 0, 5.0, 9.0]))
        bm, bc = mb.birth(y, p)
        dm, dc = md.birth(y, p)
        chex.assert_trees_all_close(bm, dm, rtol=1e-12)
        chex.assert_trees_all_close(mb.to_dense(bc), dc, rtol=1e-12, atol=1e-14)
        mean = self.mean.copy()
        mean[:, 2:4] = np.log(np.abs(mean[:, 2:4]) / 4)  # log sizes, a log-size velocity
        mean[:, 6:8] = 0.3
        mean, bl = jnp.asarray(mean), jnp.asarray(self.bl) / np.array([1, 1, 400, 400])[:, None]
        assert_layouts_agree(mb, md, mean, bl, p, y, rtol=1e-10, atol=1e-12)


def test_log_size_layouts_track_alike(x64):
    # a whole run with context objects and regimes: the blocks layout is the dense filter
    dets, gt = mk.synthetic.make_scenario("zoom", seed=3, num_frames=60)
    p = mk.Params.default((640, 480), jnp.float64, fps=30.0)
    kw = dict(init_box=gt[0], capacity=8, context=4, regimes=(0.5, 1.0, 2.0))
    a = mk.track(dets, p, model=models.log_size(), **kw)
    b = mk.track(dets, p, model=models.log_size(separable=False), **kw)
    np.testing.assert_array_equal(a.tracking, b.tracking)
    np.testing.assert_allclose(a.map_box, b.map_box, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(a.context_box, b.context_box, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(a.log_evidence, b.log_evidence, rtol=1e-9, atol=1e-9)


def _other_f(mu, dt):
    return jnp.concatenate([mu[:4] + 2 * dt * mu[4:], mu[4:]])


def test_blocks_layout_refuses_non_cv_functions():
    cv = mhekf_jax.core.models.constant_velocity()
    assert cv.layout == "blocks"
    with pytest.raises(ValueError, match="blocks"):
        dataclasses.replace(cv, f=_other_f)
    with pytest.raises(ValueError, match="blocks"):
        dataclasses.replace(cv, h=lambda mu: mu[:4])
    with pytest.raises(ValueError, match="blocks"):  # log_size's h with cv's noise and birth
        dataclasses.replace(cv, h=models.log_size().h)
    with pytest.raises(ValueError, match="blocks"):
        dataclasses.replace(models.log_size(), process_noise=cv.process_noise)
    with pytest.raises(ValueError):
        dataclasses.replace(cv, layout="sparse")
    # the same replacement with the dense layout is accepted
    assert dataclasses.replace(cv, f=_other_f, layout="dense").layout == "dense"


def test_custom_models_use_the_dense_layout():
    m = models.custom(_other_f, lambda mu: mu[:4])
    assert m.layout == "dense" and not m.separable
    mean, cov = m.empty(3, jnp.float32)
    chex.assert_shape(cov, (3, 8, 8))
    assert models.log_size(separable=False).layout == "dense"
    assert models.log_size().layout == "blocks"
    assert models.constant_velocity().separable
