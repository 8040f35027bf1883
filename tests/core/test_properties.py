"""Property-based tests (hypothesis) on random detections: SPEC §6.1 invariants hold always."""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

import mhekf_jax as mk

T = 6
IMAGE = (320, 240)


@st.composite
def scenarios(draw):
    m = draw(st.sampled_from([0, 3, 6]))
    coords = st.floats(-50, 400, allow_nan=False, width=32)
    boxes = draw(arrays(np.float64, (T, m, 4), elements=coords))
    boxes[..., 2:] = np.abs(boxes[..., 2:])
    scores = draw(arrays(np.float64, (T, m), elements=st.floats(0, 1, width=32)))
    valid = draw(arrays(np.bool_, (T, m)))
    dets = mk.Detections.from_arrays(boxes, scores, valid, image_size=IMAGE)
    changes = dict(
        max_hypotheses=draw(st.sampled_from([1.0, 2.0, 5.0, np.inf])),
        prune_threshold=draw(st.sampled_from([0.0, 1e-4, 0.05, 0.5])),
        gate=draw(st.sampled_from([4.0, 25.0, np.inf])),
        max_misses=draw(st.sampled_from([1.0, 3.0, np.inf])),
        meas_std_pos=draw(st.floats(0.5, 50)),
        accel_std_pos=draw(st.floats(0.01, 20)),
    )
    capacity = draw(st.sampled_from([1, 4]))
    assoc = draw(st.sampled_from(["pda", "paper"]))
    init = draw(st.booleans())
    return dets, changes, capacity, assoc, init


COMMON = settings(
    max_examples=15,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)


def run(case):
    dets, changes, capacity, assoc, init = case
    p = mk.Params.default(IMAGE).replace(**changes)
    out = mk.track(
        dets,
        p,
        capacity=capacity,
        assoc=assoc,
        init_box=[100.0, 100.0, 20.0, 20.0] if init else None,
    )
    return out, changes, capacity


# One test, three invariants: every example compiles a filter for its shapes, so checking
# the three on the same runs costs a third of three separate tests.
@COMMON
@given(scenarios())
def test_no_nan_weights_normalised_and_active_count_bounded_property(case):
    out, changes, capacity = run(case)
    tr = np.asarray(out.tracking)
    # no NaN on tracking frames
    for name in ("map_box", "map_cov", "mixture_box", "mixture_cov", "weights", "log_evidence"):
        assert np.isfinite(np.asarray(getattr(out, name))[tr]).all(), name
    # weights sum to one while tracking, zero otherwise
    s = np.asarray(out.weights).sum(1)
    np.testing.assert_allclose(s[tr], 1.0, atol=1e-5)
    np.testing.assert_array_equal(s[~tr], 0.0)
    # the number of live hypotheses is within its bounds
    n = np.asarray(out.n_active)
    assert (n <= min(changes["max_hypotheses"], capacity)).all()
    assert (n[tr] >= 1).all() and (n[~tr] == 0).all()
