"""Appearance (issue 6 part 4): colour-histogram embeddings, templates, the cosine term."""

from __future__ import annotations

import doctest

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import IMAGE, random_dets

import mhekf_jax as mk
from mhekf_jax import reference
from mhekf_jax.analysis import appearance
from mhekf_jax.core.detections import Detections
from mhekf_jax.core.filter import DEFAULT_CONTEXT
from mhekf_jax.core.models import constant_velocity
from mhekf_jax.io import load_detections, save_detections

FIELDS = ("map_box", "map_cov", "mixture_box", "mixture_cov", "weights", "log_evidence")


def with_random_embeddings(dets: Detections, seed: int, dim: int = 6) -> Detections:
    """Random non-negative embeddings: the target slot shares one direction, others vary."""
    rng = np.random.default_rng(seed)
    e = rng.uniform(0, 1, (dets.num_frames, dets.max_detections, dim))
    e[rng.uniform(size=e.shape[:2]) < 0.1] = 0.0  # some zero embeddings (cosine 0)
    return dets.with_embeddings(e)


# -- colour histograms ---------------------------------------------------------------------


def test_module_doctests():
    res = doctest.testmod(appearance, optionflags=doctest.ELLIPSIS)
    assert res.failed == 0 and res.attempted > 0


def test_color_histograms_shape_norm_padding_and_empty_crop():
    pytest.importorskip("cv2")
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 256, (48, 64, 3), dtype=np.uint8) for _ in range(3)]
    d = Detections.from_frames(
        [([[20, 20, 10, 12], [40, 30, 8, 8]], [0.9, 0.5]), ([[500, 500, 5, 5]], [0.8]), ([], [])],
        image_size=(64, 48),
    )
    for space in appearance.COLOR_SPACES:
        e = appearance.color_histograms(iter(frames), d, bins=4, space=space)
        assert e.shape == (3, 2, 64)
        np.testing.assert_allclose(np.linalg.norm(e[0], axis=-1), 1.0)
        assert (e[1] == 0).all()  # box outside the image, and a padding slot
        assert (e[2] == 0).all()
        assert (e >= 0).all()
    with pytest.raises(ValueError, match="frames"):
        appearance.color_histograms(frames[:2], d)
    with pytest.raises(ValueError, match="space"):
        appearance.color_histograms(frames, d, space="rgbx")
    d2 = appearance.attach_color_histograms(d, frames, bins=2)
    assert d2.embeddings.shape == (3, 2, 8) and d.embeddings is None


# -- Detections / io -------------------------------------------------------------------------


def test_embeddings_are_pytree_leaves_validated_and_sliced():
    dets, _ = random_dets(0, num_frames=5, num_det=3)
    assert len(jax.tree.leaves(dets)) == 3 and dets.embeddings is None
    e = np.ones((5, 3, 4))
    e[~dets.valid] = np.nan  # padding content is ignored and zeroed
    d = dets.with_embeddings(e)
    leaves = jax.tree.leaves(d)
    assert len(leaves) == 4 and leaves[3].shape == (5, 3, 4)
    assert np.isfinite(d.embeddings).all() and (d.embeddings[~dets.valid] == 0).all()
    back = jax.tree.map(lambda a: a, d)
    np.testing.assert_array_equal(back.embeddings, d.embeddings)
    assert d.slice_frames(1, 3).embeddings.shape == (2, 3, 4)
    bad = np.ones((5, 3, 4))
    t, i = np.argwhere(dets.valid)[0]
    bad[t, i, 2] = np.inf
    with pytest.raises(ValueError, match=f"frame {t}, detection {i}: field 'embeddings'"):
        dets.with_embeddings(bad)
    with pytest.raises(ValueError, match="shape"):
        dets.with_embeddings(np.ones((5, 2, 4)))
    d3 = Detections.from_arrays(
        dets.boxes, dets.scores, dets.valid, image_size=IMAGE, embeddings=np.ones((5, 3, 4))
    )
    assert d3.embeddings.shape == (5, 3, 4)


def test_npz_round_trip_with_and_without_embeddings(tmp_path):
    dets, _ = random_dets(1, num_frames=6, num_det=2)
    d = with_random_embeddings(dets, 1, dim=5)
    back = load_detections(save_detections(d, tmp_path / "e.npz"))
    np.testing.assert_array_equal(back.embeddings, d.embeddings)
    longer = load_detections(tmp_path / "e.npz", num_frames=8)
    assert longer.embeddings.shape == (8, 2, 5) and (longer.embeddings[6:] == 0).all()
    old = load_detections(save_detections(dets, tmp_path / "old.npz"))
    assert old.embeddings is None
    with np.load(tmp_path / "old.npz") as z:
        assert "embeddings" not in z.files


# -- the filter ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "model, init", [(None, False), (None, True), (constant_velocity(separable=False), True)]
)
def test_zero_weight_is_the_filter_without_embeddings(model, init):
    # Every decision is the same; floats agree to float32 rounding (with embeddings the
    # computation has more operations, so XLA may fuse, and round, the others differently).
    dets, gt = random_dets(3, num_frames=15, num_det=5)
    d = with_random_embeddings(dets, 3)
    p = mk.Params.default(IMAGE).replace(max_misses=4.0)
    kw = dict(capacity=8, model=model, init_box=gt[0] if init else None)
    a, b = mk.track(dets, p, **kw), mk.track(d, p, **kw)
    for name in mk.Track._fields:
        x, y = np.asarray(getattr(a, name)), np.asarray(getattr(b, name))
        if np.issubdtype(x.dtype, np.floating):
            np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-5, equal_nan=True, err_msg=name)
        else:
            np.testing.assert_array_equal(x, y, err_msg=name)


def compare(dets, params, **kw):
    # the same filter on both sides: `track`'s default context objects unless told otherwise
    kw.setdefault("context", DEFAULT_CONTEXT)
    got = mk.track(dets, params, **kw)
    want = reference.track(dets, params, **kw)
    for name in ("tracking", "n_active", "parent", "det_index"):
        np.testing.assert_array_equal(np.asarray(getattr(got, name)), getattr(want, name))
    for name in FIELDS:
        np.testing.assert_allclose(
            np.asarray(getattr(got, name)),
            getattr(want, name),
            rtol=1e-8,
            atol=1e-8,
            equal_nan=True,
            err_msg=name,
        )
    return got, want


@pytest.mark.parametrize(
    "assoc, model, init",
    [
        ("pda", None, False),
        ("pda", None, True),
        ("paper", None, True),
        ("pda", constant_velocity(separable=False), True),
    ],
)
def test_appearance_matches_reference(x64, assoc, model, init):
    dets, gt = random_dets(11, num_frames=6 if model is not None else 14, num_det=5)
    d = with_random_embeddings(dets, 11)
    p = mk.Params.default(IMAGE).replace(
        appearance_weight=5.0,
        template_rate=0.3,
        prune_threshold=1e-5,
        max_misses=3.0,
        max_hypotheses=6.0,
    )
    got, _ = compare(d, p, capacity=8, assoc=assoc, model=model, init_box=gt[0] if init else None)
    plain = mk.track(
        dets, p, capacity=8, assoc=assoc, model=model, init_box=gt[0] if init else None
    )
    assert not np.allclose(np.asarray(got.weights), np.asarray(plain.weights))  # it matters


def test_appearance_matches_reference_n_scan_and_empty_frames(x64):
    dets, gt = random_dets(5, num_frames=15, num_det=3, pad=2, p_valid=0.5)
    d = with_random_embeddings(dets, 5, dim=3)
    p = mk.Params.default(IMAGE).replace(appearance_weight=-2.0, gate=30.0)
    compare(d, p, capacity=6, n_scan=2)
    compare(d, p, capacity=6, init_box=gt[0])


def test_appearance_picks_the_look_alike_with_the_right_colour(x64):
    # The target sits still; from frame 1 two detections flank it at equal distance, one
    # with the target's embedding, one with another: the weight decides the MAP. Without
    # context objects (context=0), so that the two are an exact tie without appearance
    # (a context object born on the lower slot's detection would break it).
    t_len = 6
    boxes = np.zeros((t_len, 2, 4))
    boxes[:, 0] = [100, 100, 20, 40]
    boxes[1:, 0] = [90, 100, 20, 40]
    boxes[1:, 1] = [110, 100, 20, 40]
    valid = np.ones((t_len, 2), bool)
    valid[0, 1] = False
    emb = np.zeros((t_len, 2, 2))
    emb[:, 0] = [0.0, 1.0]  # the target's colour ...
    emb[1:, 0] = [1.0, 0.0]  # ... moves to slot 1 (a different box) from frame 1
    emb[1:, 1] = [0.0, 1.0]
    emb[0, 0] = [0.0, 1.0]
    d = Detections.from_arrays(
        boxes, np.full((t_len, 2), 0.9), valid, image_size=IMAGE, embeddings=emb
    )
    p = mk.Params.default(IMAGE)
    off = mk.track(d, p, capacity=8, context=0)
    on = mk.track(d, p.replace(appearance_weight=10.0), capacity=8, context=0)
    assert int(np.asarray(off.det_index)[-1, 0]) == 0  # a tie: the lower slot wins
    assert int(np.asarray(on.det_index)[-1, 0]) == 1
    assert np.asarray(on.map_box)[-1, 0] > 100 > np.asarray(off.map_box)[-1, 0]
    compare(d, p.replace(appearance_weight=10.0), capacity=8, context=0)
    compare(d, p.replace(appearance_weight=10.0), capacity=8)


def test_weight_is_traced_vmapped_and_differentiable():
    dets, gt = random_dets(2, num_frames=6, num_det=3)
    d = with_random_embeddings(dets, 2)
    base = mk.Params.default(IMAGE)
    grid, settings = mk.grid_params(base, {"appearance_weight": [0.0, 3.0]})
    many = jax.vmap(lambda q: mk.track(d, q, capacity=8).log_evidence)(grid)
    assert settings[1] == {"appearance_weight": 3.0}
    assert not np.allclose(np.asarray(many[0]), np.asarray(many[1]))  # the weight is live

    def total(w):
        return jnp.sum(mk.track(d, base.replace(appearance_weight=w), capacity=8).log_evidence)

    g = jax.grad(total)(jnp.asarray(1.0))
    assert np.isfinite(float(g))


def test_params_from_dict_fills_appearance_fields():
    values = mk.Params.default().to_dict()
    for k in ("appearance_weight", "template_rate"):
        values.pop(k)
    p = mk.Params.from_dict(values)
    assert float(p.appearance_weight) == 0.0 and float(p.template_rate) == pytest.approx(0.1)


# -- the init box's own embedding (issue 14 part 4) ------------------------------------------

RED, BLUE, GREY = (0, 0, 255), (255, 0, 0), (128, 128, 128)  # BGR


def paint(image: np.ndarray, box, colour) -> None:
    cx, cy, w, h = box
    image[int(cy - h / 2) : int(cy + h / 2), int(cx - w / 2) : int(cx + w / 2)] = colour


def test_init_embedding_is_the_detection_histogram_of_the_same_box(tmp_path):
    cv2 = pytest.importorskip("cv2")
    rng = np.random.default_rng(4)
    frame = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
    boxes = [[20.3, 20.7, 10.5, 12.0], [60, 40, 16, 20], [32, 24, 64, 48]]  # last: whole image
    d = Detections.from_frames([(boxes, [0.9, 0.5, 0.4])], image_size=(64, 48))
    for space in appearance.COLOR_SPACES:
        for bins in (2, 8):
            e = appearance.color_histograms([frame], d, bins=bins, space=space)
            for i, box in enumerate(boxes):
                got = appearance.init_embedding(frame, box, bins=bins, space=space)
                assert got.shape == (bins**3,) and got.dtype == np.float64
                np.testing.assert_array_equal(got, e[0, i])
                assert np.linalg.norm(got) == pytest.approx(1.0, abs=1e-12)
    path = tmp_path / "f.png"  # an image path works as for color_histograms
    cv2.imwrite(str(path), frame)
    np.testing.assert_array_equal(
        appearance.init_embedding(path, boxes[0]), appearance.init_embedding(frame, boxes[0])
    )


def test_init_embedding_outside_the_image_is_zero_and_bad_input_raises():
    pytest.importorskip("cv2")
    frame = np.full((48, 64, 3), 200, np.uint8)
    for box in ([500, 500, 10, 10], [-20, 10, 10, 10], [10, 10, 0, 0]):
        e = appearance.init_embedding(frame, box, bins=4)
        assert e.shape == (64,) and (e == 0).all()
    for box in ([1, 2, 3], [np.nan, 1, 2, 3], [10, 10, -1, 4]):
        with pytest.raises(ValueError, match="box"):
            appearance.init_embedding(frame, box)
    with pytest.raises(ValueError, match="space"):
        appearance.init_embedding(frame, [10, 10, 5, 5], space="rgb")
    with pytest.raises(ValueError, match="bins"):
        appearance.init_embedding(frame, [10, 10, 5, 5], bins=0)
    with pytest.raises(ValueError, match="image"):
        appearance.init_embedding(np.zeros((4, 4, 2), np.uint8), [1, 1, 2, 2])


def look_alike_sequence():
    """A red target at x = 100 in frame 0; from frame 1 a blue look-alike at x = 90 (closer)
    and the red target at x = 112. Returns (detections with colour histograms, frames,
    init box)."""
    size, t_len, init_box = (200, 120), 6, [100.0, 60.0, 20.0, 40.0]
    frames, per_frame = [], []
    for t in range(t_len):
        img = np.full((size[1], size[0], 3), GREY, np.uint8)
        if t == 0:
            boxes, colours = [init_box], [RED]
        else:
            boxes, colours = [[90.0, 60.0, 20.0, 40.0], [112.0, 60.0, 20.0, 40.0]], [BLUE, RED]
        for b, c in zip(boxes, colours, strict=True):
            paint(img, b, c)
        frames.append(img)
        per_frame.append((boxes, [0.9] * len(boxes)))
    d = Detections.from_frames(per_frame, image_size=size, fps=25.0)
    return appearance.attach_color_histograms(d, frames, bins=4), frames, init_box


def test_init_embedding_keeps_the_target_where_a_zero_template_follows_the_look_alike():
    pytest.importorskip("cv2")
    d, frames, box = look_alike_sequence()
    e0 = appearance.init_embedding(frames[0], box, bins=4)
    np.testing.assert_allclose(d.embeddings[1] @ e0, [0.0, 1.0], atol=1e-12)  # blue, red
    # fixed values (SPEC §5), so the premise (the nearer look-alike wins without appearance)
    # does not move with the calibration
    p = mk.Params.spec_default(d.image_size).replace(appearance_weight=8.0)
    kw = dict(capacity=8, init_box=box)
    zero = mk.track(d, p, **kw)  # frame 1 gets no appearance term: the nearer blue one wins
    assert (np.asarray(zero.det_index)[1:, 0] == 0).all()
    assert (np.asarray(zero.map_box)[1:, 0] < 100).all()
    none = mk.track(d, p, **kw, init_embedding=None)
    for a, b in zip(zero, none, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    own = mk.track(d, p, **kw, init_embedding=e0)  # the target's own colour from frame 1 on
    assert (np.asarray(own.det_index)[1:, 0] == 1).all()
    assert (np.asarray(own.map_box)[1:, 0] > 100).all()
    # a zero init embedding (box off the image) is the same as none
    off = mk.track(d, p, **kw, init_embedding=np.zeros_like(e0))
    for a, b in zip(zero, off, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # without the appearance term the init embedding changes nothing
    p0 = p.replace(appearance_weight=0.0)
    for a, b in zip(mk.track(d, p0, **kw), mk.track(d, p0, **kw, init_embedding=e0), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_init_embedding_only_sets_slot_0s_initial_template():
    # track(init_embedding=e) is the scan from the zero-template initial state with slot 0's
    # template replaced by ê, and nothing else changed.
    dets, gt = random_dets(7, num_frames=12, num_det=4)
    d = with_random_embeddings(dets, 7, dim=5)
    e = np.random.default_rng(7).uniform(0, 1, 5)
    p = mk.Params.spec_default(IMAGE).replace(
        appearance_weight=3.0, template_rate=0.3, prune_threshold=1e-5
    )
    config = mk.make_config(8, "pda", None, 0, "auto", 16)
    got = mk.track(d, p, capacity=8, init_box=gt[0], init_embedding=e)
    s0 = mk.init(p, config, jnp.asarray(gt[0], jnp.float32), 5)
    assert (np.asarray(s0.template) == 0).all()
    s0 = s0._replace(template=s0.template.at[0].set(jnp.asarray(e / np.linalg.norm(e))))
    f32 = [jnp.asarray(a[1:], jnp.float32) for a in (d.boxes, d.scores, d.embeddings)]
    frames = mk.Frame(f32[0], f32[1], jnp.asarray(d.valid[1:]), f32[2])
    _, want = mk.run(s0, frames, p, config)
    for name in ("map_box", "weights", "det_index", "parent", "log_evidence"):
        np.testing.assert_allclose(
            np.asarray(getattr(got, name))[1:],
            np.asarray(getattr(want, name)),
            rtol=1e-5,
            atol=1e-6,
            equal_nan=True,
            err_msg=name,
        )
    plain = mk.track(d, p, capacity=8, init_box=gt[0])
    assert not np.allclose(np.asarray(plain.log_evidence), np.asarray(got.log_evidence))
