"""Models: the default is the SPEC's linear model; nonlinear and user models plug in."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from conftest import IMAGE, random_dets

import mhekf_jax as mk
from mhekf_jax.core import models


def test_constant_velocity_jacobians_are_spec_matrices():
    m = models.constant_velocity()
    mu = jnp.arange(8.0)
    f = jax.jacfwd(m.f)(mu, 2.0)
    want = np.block([[np.eye(4), 2 * np.eye(4)], [np.zeros((4, 4)), np.eye(4)]])
    np.testing.assert_allclose(np.asarray(f), want)
    np.testing.assert_allclose(np.asarray(jax.jacfwd(m.h)(mu)), np.eye(4, 8))


def test_constant_velocity_process_noise_is_white_noise_acceleration():
    p = mk.Params.spec_default().replace(dt=2.0, accel_std_pos=3.0, accel_std_size=1.0)
    q = np.asarray(models.constant_velocity().process_noise(jnp.zeros(8), p))
    np.testing.assert_allclose(q[0, 0], 9 * 16 / 4)
    np.testing.assert_allclose(q[0, 4], 9 * 8 / 2)
    np.testing.assert_allclose(q[4, 4], 9 * 4)
    np.testing.assert_allclose(q[2, 2], 16 / 4)
    assert q[0, 1] == 0 and q[0, 5] == 0


def test_custom_model_equal_to_constant_velocity_gives_same_track():
    dets, _ = random_dets(3, num_frames=15, num_det=4)
    user = models.custom(lambda mu, dt: mu.at[:4].add(dt * mu[4:]), lambda mu: mu[:4])
    a = mk.track(dets, capacity=8)
    b = mk.track(dets, capacity=8, model=user)
    np.testing.assert_allclose(
        np.asarray(a.map_box), np.asarray(b.map_box), rtol=1e-5, equal_nan=True
    )


def test_log_size_model_keeps_boxes_positive():
    dets, _ = random_dets(4, num_frames=40, num_det=4)
    out = mk.track(dets, capacity=8, model="log_size")
    tr = np.asarray(out.tracking)
    assert tr.any()
    assert (np.asarray(out.map_box)[tr, 2:] > 0).all()
    assert np.isfinite(np.asarray(out.map_cov)[tr]).all()


def test_log_size_measurement_is_nonlinear():
    m = models.log_size()
    a = jax.jacfwd(m.h)(jnp.array([0, 0, 0.0, 0, 0, 0, 0, 0]))
    b = jax.jacfwd(m.h)(jnp.array([0, 0, 1.0, 0, 0, 0, 0, 0]))
    assert not np.allclose(np.asarray(a), np.asarray(b))


def test_log_size_tracks_close_to_constant_velocity_on_clean_data():
    dets, gt = random_dets(5, num_frames=30, num_det=1, p_valid=1.0, image_size=IMAGE)
    a = mk.track(dets, capacity=4, init_box=gt[0])
    b = mk.track(dets, capacity=4, init_box=gt[0], model="log_size")
    err = np.abs(np.asarray(a.map_box) - np.asarray(b.map_box))[:, :2]
    assert np.median(err) < 5.0
