"""The second stage (issue 23): low-score detections update what exists, start nothing.

`Params.low_score_threshold` below ``score_threshold`` makes detections scoring in between
usable for the target's hypotheses and the context objects that exist, never for a birth.
Held to `mhekf_jax.reference` in float64 (target and context objects, births and updates),
checked by hand on a sequence built for it, and off at its default (inf): bit for bit the
filter without it.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import IMAGE, random_dets

import mhekf_jax as mk
from mhekf_jax import reference
from mhekf_jax.core.detections import Detections

EXACT = ("tracking", "n_active", "det_index", "context_det", "context_age")
CLOSE = ("map_box", "weights", "log_evidence", "frame_log_evidence", "context_exist")


@pytest.mark.parametrize(
    ("seed", "context", "init"), [(0, 0, True), (1, 3, True), (2, 3, False), (3, 2, False)]
)
def test_second_stage_matches_reference(x64, seed, context, init):
    dets, gt = random_dets(70 + seed, num_frames=14, num_det=4)
    p = mk.Params.spec_default(IMAGE).replace(score_threshold=0.6, low_score_threshold=0.35)
    kw = dict(capacity=16, context=context, regimes=(1.0,), init_box=gt[0] if init else None)
    got, want = mk.track(dets, p, **kw), reference.track(dets, p, **kw)
    scores = np.asarray(dets.scores)[np.asarray(dets.valid)]
    assert ((scores >= 0.35) & (scores < 0.6)).any()  # the band is not empty
    for name in EXACT:
        if getattr(want, name) is not None:
            g, w = np.asarray(getattr(got, name)), getattr(want, name)
            np.testing.assert_array_equal(g, w, err_msg=name)
    for name in CLOSE:
        if getattr(want, name) is not None:
            g, w = np.asarray(getattr(got, name)), getattr(want, name)
            np.testing.assert_allclose(g, w, rtol=1e-8, atol=1e-8, equal_nan=True, err_msg=name)


def two_people(low=0.2):
    """A walker detected at 0.9 in frames 0–4, then only at ``low``; a second person who is
    only ever detected at ``low``."""
    frames = []
    for t in range(12):
        walker = [100.0 + 5 * t, 200.0, 40.0, 80.0]
        other = [450.0, 150.0, 40.0, 80.0]
        frames.append(([walker, other], [0.9 if t < 5 else low, low]))
    return Detections.from_frames(frames, image_size=IMAGE)


def test_a_low_score_detection_updates_the_target_and_starts_no_object():
    dets = two_people()
    p = mk.Params.default(IMAGE).replace(low_score_threshold=0.1)
    out = mk.track(dets, p, capacity=8, init_box=[100.0, 200.0, 40.0, 80.0], context=4)
    det = np.asarray(out.det_index)[:, 0]
    assert (det[5:] == 0).all()  # the walker's low-score detections keep updating it
    assert not (np.asarray(out.context_det) == 1).any()  # the other person never starts one
    off = mk.track(dets, mk.Params.default(IMAGE), capacity=8,
                   init_box=[100.0, 200.0, 40.0, 80.0], context=4)  # fmt: skip
    assert (np.asarray(off.det_index)[5:, 0] == -1).all()  # without the band: predict only


def test_the_objects_alone_start_only_from_high_scores():
    dets = two_people()
    objs = mk.track_objects(dets, mk.Params.default(IMAGE).replace(low_score_threshold=0.1),
                            objects=4)  # fmt: skip
    ids = np.asarray(objs.id)
    born_on = {int(i): int(np.argmax((ids == i).any(1))) for i in np.unique(ids[ids > 0])}
    assert born_on and all(t < 5 for t in born_on.values())  # all born while scores were high
    assert not (np.asarray(objs.det) == 1).any()  # the low-only person is never an object


def test_at_its_default_the_band_is_empty_and_nothing_changes():
    dets, gt = random_dets(90, num_frames=20, num_det=5)
    p = mk.Params.default(IMAGE)
    assert float(p.low_score_threshold) == float("inf")
    a = mk.track(dets, p, capacity=8, init_box=gt[0])
    b = mk.track(dets, p.replace(low_score_threshold=0.7), capacity=8, init_box=gt[0])
    for name in ("map_box", "det_index", "weights", "context_det"):  # 0.7 > τ = 0.3: off too
        np.testing.assert_array_equal(np.asarray(getattr(a, name)), np.asarray(getattr(b, name)))
