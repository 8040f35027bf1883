"""`mhekf_jax.analysis.adapt`'s grid: the noise scalings by hand, the grid's order and checks,
and the tie rule (issue 22; the track of the choice is held to plain calls in
tests/core/test_regimes.py and tests/cli/test_track_regimes.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

import mhekf_jax as mk
from mhekf_jax.analysis.adapt import choose_setting, scale_noise, settings_grid

SIZE_FIELDS = {"accel_std_size", "accel_rel_size"}
POS_FIELDS = {"accel_std_pos", "accel_rel_pos"}
MEAS_FIELDS = {"meas_std_pos", "meas_std_size", "meas_rel_pos", "meas_rel_size"}


def test_scale_noise_multiplies_each_field_by_hand():
    base = mk.Params.default((640, 480), fps=10.0).replace(accel_std_pos=2.0, accel_std_size=3.0)
    got = scale_noise(base, 2.0, 0.5, 3.0)
    for f in mk.Params._fields:
        want = float(getattr(base, f))
        if f in POS_FIELDS:
            want *= 2.0
        elif f in SIZE_FIELDS:
            want *= 2.0 * 3.0  # the process noise's a, then the size's own s
        elif f in MEAS_FIELDS:
            want *= 0.5
        assert float(getattr(got, f)) == pytest.approx(want, rel=1e-6) or (
            math.isinf(want) and math.isinf(float(getattr(got, f)))
        ), f


def test_scale_noise_default_size_is_the_two_axis_scaling():
    base = mk.Params.default((640, 480))
    a, b = scale_noise(base, 4.0, 2.0), scale_noise(base, 4.0, 2.0, 1.0)
    for f in mk.Params._fields:
        assert np.array_equal(np.asarray(getattr(a, f)), np.asarray(getattr(b, f))), f


def test_settings_grid_is_the_product_with_size_fastest():
    grid = settings_grid((0.5, 2.0), (1.0,), (1.0, 8.0))
    assert grid == [
        {"accel": 0.5, "meas": 1.0, "size": 1.0},
        {"accel": 0.5, "meas": 1.0, "size": 8.0},
        {"accel": 2.0, "meas": 1.0, "size": 1.0},
        {"accel": 2.0, "meas": 1.0, "size": 8.0},
    ]
    for bad in ((), (0.0,), (-1.0,), (math.inf,), (math.nan,)):
        with pytest.raises(ValueError, match="size must be a non-empty list of positive"):
            settings_grid(size=bad)


def test_a_tie_goes_to_the_setting_nearest_the_base_noise_size_included():
    grid = settings_grid((1.0,), (1.0,), (0.25, 1.0, 16.0))
    assert choose_setting(np.zeros(3), grid)[0] == 1
    # the distance to the base counts the size: (0.5, 1, 1) is log 2 from it, (1, 1, 4) log 4
    grid = [{"accel": 1.0, "meas": 1.0, "size": 4.0}, {"accel": 0.5, "meas": 1.0, "size": 1.0}]
    assert choose_setting(np.array([-3.0, -3.0]), grid)[0] == 1
    assert choose_setting(np.array([-2.0, -3.0]), grid)[0] == 0


def test_the_rules_sum_their_fields_with_their_weights():
    from mhekf_jax.analysis.adapt import EVIDENCES, FRAME_WEIGHT, rule_score

    sums = {"log_evidence": np.array([-10.0, -4.0]), "frame_log_evidence": np.array([-2.0, -20.0])}
    np.testing.assert_allclose(rule_score(sums, "target"), [-10.0, -4.0])
    np.testing.assert_allclose(rule_score(sums, "frame"), [-2.0, -20.0])
    np.testing.assert_allclose(rule_score(sums, "blend"), [-11.0, -14.0])  # FRAME_WEIGHT 0.5
    assert FRAME_WEIGHT == 0.5 and set(EVIDENCES) == {"target", "frame", "blend"}
    # the blend can disagree with the target alone: here the target's best spoils the frame
    assert (
        choose_setting(rule_score(sums, "target"), settings_grid((1.0, 2.0), (1.0,), (1.0,)))[0]
        == 1
    )
    assert (
        choose_setting(rule_score(sums, "blend"), settings_grid((1.0, 2.0), (1.0,), (1.0,)))[0] == 0
    )
