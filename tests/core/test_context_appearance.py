"""Appearance in the context objects' association (issue 23 item 1; docs/DESIGN.md, "Other
instances", steps 3, 6 and 7).

The jitted filter is held to the NumPy reference (`mhekf_jax.reference`, plain loops) in
float64 with embeddings, with and without a target; the reference's template rule is checked
by hand; and two objects that meet and turn back keep their ids only with appearance.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

import mhekf_jax as mk
from mhekf_jax import reference
from mhekf_jax.core.params import Params

IMAGE = (640, 480)


def crossing_with_colours(seed: int, num_frames: int = 20, num_objects: int = 3, dim: int = 5):
    """Objects on straight lines that cross, each with its own noisy colour vector, plus a
    false positive with a random colour on some frames."""
    rng = np.random.default_rng(seed)
    start = rng.uniform([150, 150], [490, 330], (num_objects, 2))
    vel = rng.normal(0, 7, (num_objects, 2))
    colour = rng.random((num_objects, dim))
    frames, embs = [], []
    for t in range(num_frames):
        rows = []
        for k in range(num_objects):
            if rng.uniform() < 0.85:
                c = start[k] + vel[k] * t + rng.normal(0, 1.5, 2)
                e = colour[k] + rng.normal(0, 0.05, dim)
                rows.append(([*c, 40, 90], float(rng.uniform(0.6, 1.0)), e))
        if rng.uniform() < 0.3:
            c = rng.uniform([0, 0], IMAGE)
            rows.append(([*c, 40, 90], float(rng.uniform(0.5, 0.8)), rng.random(dim)))
        rows = [rows[i] for i in rng.permutation(len(rows))]
        frames.append(([r[0] for r in rows], [r[1] for r in rows]))
        embs.append([r[2] for r in rows] + [np.zeros(dim)] * (6 - len(rows)))
    dets = mk.Detections.from_frames(frames, image_size=IMAGE, max_detections=6)
    return dets.with_embeddings(np.array(embs))


def assert_context_equal(got, want):
    np.testing.assert_array_equal(np.asarray(got.context_det), want.context_det)
    np.testing.assert_array_equal(np.asarray(got.context_age), want.context_age)
    for name in ("context_box", "context_exist", "frame_log_evidence"):
        np.testing.assert_allclose(
            np.asarray(getattr(got, name)),
            getattr(want, name),
            rtol=1e-8,
            atol=1e-10,
            equal_nan=True,
            err_msg=name,
        )


@pytest.mark.parametrize(("seed", "dim"), [(0, 5), (1, 5), (0, 128)])
def test_objects_with_appearance_match_the_reference(x64, seed, dim):
    # dim 128: the filter hands the belief propagation its rows as two blocks
    # (`filter._SPLIT_ROWS_DIM`), which must give the same messages
    dets = crossing_with_colours(seed, dim=dim)
    p = Params.default(IMAGE, fps=10.0).replace(appearance_weight=3.0, template_rate=0.3)
    kw = dict(capacity=1, context=4, target=False)
    got = mk.track_objects(dets, p, objects=4)
    want = reference.track(dets, p, **kw)
    np.testing.assert_array_equal(np.asarray(got.det), want.context_det)
    np.testing.assert_allclose(np.asarray(got.box), want.context_box, rtol=1e-8, equal_nan=True)
    np.testing.assert_allclose(np.asarray(got.exist), want.context_exist, rtol=1e-8, atol=1e-12)
    # the appearance term is in the association: without it the reference decides otherwise
    plain = reference.track(dets, p.replace(appearance_weight=0.0), **kw)
    assert not np.allclose(plain.context_exist, want.context_exist)


def test_target_and_context_with_appearance_match_the_reference(x64):
    dets = crossing_with_colours(2, num_frames=16)
    box0 = np.asarray(dets.boxes[0, int(np.argmax(np.asarray(dets.valid[0])))])
    p = Params.default(IMAGE, fps=10.0).replace(appearance_weight=2.0)
    kw = dict(capacity=8, context=3, init_box=box0)
    got = mk.track(dets, p, **kw)
    want = reference.track(dets, p, **kw)
    assert_context_equal(got, want)
    np.testing.assert_allclose(np.asarray(got.map_box), want.map_box, rtol=1e-8, equal_nan=True)
    np.testing.assert_allclose(np.asarray(got.weights), want.weights, rtol=1e-8, atol=1e-10)


def test_zero_weight_is_the_appearance_free_filter(x64):
    dets = crossing_with_colours(3)
    p = Params.default(IMAGE, fps=10.0)
    plain = mk.track_objects(dets.with_embeddings(None), p, objects=4)
    zero = mk.track_objects(dets, p, objects=4)
    for name in ("det", "id", "confirmed", "detected"):  # every decision
        np.testing.assert_array_equal(
            np.asarray(getattr(zero, name)), np.asarray(getattr(plain, name)), err_msg=name
        )
    for name in ("box", "exist"):  # float64: to rounding (more operations, other fusions)
        np.testing.assert_allclose(
            np.asarray(getattr(zero, name)),
            np.asarray(getattr(plain, name)),
            rtol=1e-12,
            atol=1e-12,
            equal_nan=True,
            err_msg=name,
        )


def test_reference_template_rule_by_hand():
    # one object: born from colour a, updated with colour b at rate 0.5, then missed
    a, b = np.array([1.0, 0.0]), np.array([0.0, 2.0])
    box = [100.0, 100.0, 40.0, 80.0]
    frames = [([box], [0.9]), ([box], [0.9]), ([], []), ([box], [0.9])]
    dets = mk.Detections.from_frames(frames, image_size=IMAGE, max_detections=1)
    dets = dets.with_embeddings(np.array([[a], [b], [np.zeros(2)], [a]]))
    p = Params.default(IMAGE, fps=10.0).replace(appearance_weight=1.0, template_rate=0.5)
    seen = []
    orig = reference._context_update

    def spy(prev, objects, *args, **kw):
        seen.append([None if o is None else o.template for o in objects])
        return orig(prev, objects, *args, **kw)

    reference._context_update = spy
    try:
        reference.track(dets, p, capacity=1, context=1, target=False)
    finally:
        reference._context_update = orig
    # frame 1's prediction carries the birth template ê_a; frame 2's the update; the miss of
    # frame 2 keeps it for frame 3
    np.testing.assert_allclose(seen[1][0], a)
    np.testing.assert_allclose(seen[2][0], np.array([1.0, 1.0]) / np.sqrt(2))
    np.testing.assert_allclose(seen[3][0], seen[2][0])


def bounce(num_frames: int = 16, meet: int = 8):
    """Two people walk towards each other, meet at frame ``meet`` and turn back; colours
    (1, 0) and (0, 1); detection order alternates. A constant-velocity filter alone predicts
    them passing through each other."""
    frames, embs = [], []
    for t in range(num_frames):
        s = t if t <= meet else 2 * meet - t
        rows = [([120 + 15 * s, 240, 40, 90], 0.9, [1.0, 0.0])]
        rows.append(([360 - 15 * s, 240, 40, 90], 0.9, [0.0, 1.0]))
        if t % 2:
            rows = rows[::-1]
        frames.append(([r[0] for r in rows], [r[1] for r in rows]))
        embs.append([r[2] for r in rows])
    dets = mk.Detections.from_frames(frames, image_size=IMAGE, fps=10.0)
    return dets.with_embeddings(np.array(embs))


def final_id_on_the_left(objs) -> int:
    ids, box = np.asarray(objs.id[-1]), np.asarray(objs.box[-1])
    alive = ids > 0
    assert alive.sum() == 2
    return int(ids[alive][np.argmin(box[alive, 0])])


def test_two_people_who_meet_and_turn_back_keep_their_ids_with_appearance():
    dets = bounce()
    p = Params.default(IMAGE, fps=10.0)
    first = mk.track_objects(dets, p.replace(appearance_weight=20.0), objects=4)
    ids0, box0 = np.asarray(first.id[0]), np.asarray(first.box[0])
    left0 = int(ids0[ids0 > 0][np.argmin(box0[ids0 > 0, 0])])
    assert final_id_on_the_left(first) == left0  # the left colour keeps its id
    plain = mk.track_objects(dets, p, objects=4)
    assert final_id_on_the_left(plain) != left0  # without appearance it does not


def test_template_rate_gradient_is_finite_and_matches_finite_differences(x64):
    # padding slots have zero embeddings and empty objects zero templates: the template
    # update's normalisation must not send NaN back through its untaken branch
    import jax

    dets = crossing_with_colours(2, num_frames=12)
    box0 = np.asarray(dets.boxes[0, int(np.argmax(np.asarray(dets.valid[0])))])
    base = Params.default(IMAGE, fps=10.0).replace(appearance_weight=2.0)

    def evidence(rate):
        out = mk.track(dets, base.replace(template_rate=rate), capacity=8, context=3, init_box=box0)
        return jnp.sum(out.frame_log_evidence)

    rate = 0.3
    grad = float(jax.grad(evidence)(jnp.float64(rate)))
    h = 1e-5
    fd = (float(evidence(rate + h)) - float(evidence(rate - h))) / (2 * h)
    assert np.isfinite(grad)
    np.testing.assert_allclose(grad, fd, rtol=1e-4, atol=1e-6)
