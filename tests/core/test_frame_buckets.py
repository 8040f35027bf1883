"""The frame axis padded to its bucket (`mhekf_jax.core.detections.frame_bucket`).

With ``pad_frames=True`` a call from the host runs T frames as `frame_bucket(T)`: empty frames
are appended and the outputs cut back to T. The filter is causal, so every output of the T
real frames is the one of the unpadded run, bit for bit; what counts the whole sequence
(confirmation, the evidence that chooses a setting) counts the real frames only; and nearby T
share one program. Compared against the jitted cores called on the unpadded arrays.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mhekf_jax as mk
from mhekf_jax.analysis import adapt, multi
from mhekf_jax.analysis import objects as objects_module
from mhekf_jax.analysis import smooth as smooth_module
from mhekf_jax.core import filter as filter_module
from mhekf_jax.core.detections import frame_bucket, trim_frames
from mhekf_jax.core.types import Track

pytestmark = pytest.mark.usefixtures("fresh_caches")  # it counts compiled programs

T = 37  # runs as 40: three empty frames
NEARBY = 40  # the bucket itself: runs as it is, in the same program


def equal(got, ref):
    """Every field of two output tuples equal, bit for bit (None where one is None)."""
    for name, a, b in zip(got._fields, got, ref, strict=True):
        if a is None or b is None:
            assert a is None and b is None, name
            continue
        a, b = np.asarray(a), np.asarray(b)
        assert a.shape == b.shape and a.dtype == b.dtype, (name, a.shape, b.shape)
        np.testing.assert_array_equal(a, b, err_msg=name)


@pytest.fixture(scope="module")
def world():
    d, gt = mk.synthetic.make_scenario("distractors", seed=5, num_frames=NEARBY, max_detections=6)
    return d, np.asarray(gt[0], np.float32), mk.Params.default(d.image_size)


def test_buckets_grow_with_t_and_add_at_most_an_eighth():
    ts = np.arange(0, 3000)
    b = np.array([frame_bucket(t) for t in ts])
    assert (b >= ts).all() and (np.diff(b) >= 0).all()
    assert (b[:17] == ts[:17]).all() and (b[17:] <= ts[17:] * 1.125).all()
    for k in range(4, 11):  # 8 lengths in every doubling (2^k, 2^(k+1)]
        assert len(set(b[2**k + 1 : 2 ** (k + 1) + 1])) == 8


def test_padded_frames_are_empty_and_trim_cuts_them_back():
    d, _ = mk.synthetic.make_scenario("clutter", seed=0, num_frames=T, max_detections=4)
    d = d.with_embeddings(np.where(d.valid[..., None], 1.0, 0.0) * np.ones((1, 1, 3)))
    p = d.padded_frames()
    assert p.num_frames == 40 and p.embeddings.shape == (40, 4, 3)
    assert not p.valid[T:].any() and not p.boxes[T:].any() and not p.embeddings[T:].any()
    np.testing.assert_array_equal(p.boxes[:T], d.boxes)
    assert d.padded_frames(T) is d
    with pytest.raises(ValueError, match=f"cannot pad {T} frames"):
        d.padded_frames(T - 1)
    cut = trim_frames((jnp.arange(80).reshape(40, 2), None), T)
    assert cut[1] is None and cut[0].shape == (T, 2) and isinstance(cut[0], jax.Array)
    traced = jax.jit(lambda x: trim_frames(x, 3, axis=1))(jnp.ones((2, 5)))
    assert traced.shape == (2, 3)


def test_track_is_the_unpadded_filter_and_nearby_lengths_share_its_program(world):
    d, box, p = world
    short = d.slice_frames(0, T)
    got = mk.track(short, p, capacity=8, init_box=box, context=4, pad_frames=True)
    before = filter_module._track_arrays._cache_size()
    nearby = mk.track(d, p, capacity=8, init_box=box, context=4, pad_frames=True)
    assert filter_module._track_arrays._cache_size() == before  # 40 frames: the same program
    assert got.map_box.shape == (T, 4) and nearby.map_box.shape == (NEARBY, 4)
    config = filter_module.make_config(8, "pda", None, 0, "auto", 4, regimes=mk.DEFAULT_REGIMES)
    ref = filter_module._track_arrays(
        short.boxes, short.scores, short.valid, p, box, config=config, has_init=True
    )
    assert int(np.max(got.det_index)) >= 0  # detections were used
    equal(got, ref)
    equal(trim_frames(nearby, T), got)  # causal: the longer run's first frames are the same


def test_track_objects_is_the_unpadded_filter_and_nearby_lengths_share_its_program(world):
    d, box, p = world
    short = d.slice_frames(0, T)
    got = mk.track_objects(short, p, objects=6, init_box=box, pad_frames=True)
    before = objects_module._objects_arrays._cache_size()
    nearby = mk.track_objects(d, p, objects=6, init_box=box, pad_frames=True)
    assert objects_module._objects_arrays._cache_size() == before
    ref = mk.track_objects(short, p, objects=6, init_box=box)
    assert bool(np.asarray(got.confirmed).any()) and got.box.shape == (T, 6, 4)
    equal(got, ref)
    equal(trim_frames(nearby, T)._replace(confirmed=got.confirmed), got)  # confirmed: offline
    with pytest.raises(ValueError, match="one query"):
        mk.track_objects(mk.stack_detections([short, short]), p, objects=6, pad_frames=True)


def test_a_callers_trace_runs_its_own_length(world):
    d, box, p = world
    short = d.slice_frames(0, T)
    kw = dict(capacity=4, init_box=box, context=0, outputs=("map_box",), pad_frames=True)
    traced = jax.jit(lambda q: mk.track(short, q, **kw).map_box)(p)
    assert traced.shape == (T, 4)
    np.testing.assert_allclose(traced, mk.track(short, p, **kw).map_box, rtol=1e-5, atol=1e-4)


def test_confirmation_counts_the_real_frames_only():
    # an object whose existence reaches the threshold only after the real frames
    out = Track(*([None] * len(Track._fields)))._replace(
        context_box=jnp.zeros((4, 1, 4)),
        context_exist=jnp.array([[0.2], [0.3], [0.4], [0.9]]),
        context_age=jnp.array([[0], [1], [2], [3]]),
        context_det=jnp.array([[0], [0], [0], [-1]]),
    )
    every = objects_module._assemble(out, 0.8, False)
    real = objects_module._assemble(out, 0.8, False, frames=3)
    assert np.asarray(every.confirmed).all() and not np.asarray(real.confirmed).any()


def test_the_adaptive_choices_sum_the_real_frames_only(world, x64):
    d, box, _ = world
    p, box = mk.Params.default(d.image_size), box.astype(np.float64)  # float64 throughout
    short = d.slice_frames(0, T)
    grid = dict(accel=(0.5, 2.0), meas=(1.0,), size=(1.0,), pad_frames=True)
    res = mk.track_adaptive(short, p, capacity=8, init_box=box, context=4, **grid)
    before = adapt._track_settings._cache_size()
    mk.track_adaptive(d, p, capacity=8, init_box=box, context=4, **grid)
    assert adapt._track_settings._cache_size() == before  # 40 frames: the same program
    assert res.track.map_box.shape == (T, 4)
    for i, s in enumerate(res.settings):  # each setting's track, by itself, unpadded
        scaled = adapt.scale_noise(p, s["accel"], s["meas"], s["size"])
        one = mk.track(short, scaled, capacity=8, init_box=box, context=4)
        sums = {f: np.sum(np.asarray(getattr(one, f), np.float64)) for f in ("log_evidence",
                "frame_log_evidence")}  # fmt: skip
        want = adapt.rule_score({k: np.array([v]) for k, v in sums.items()},
                                            res.evidence)  # fmt: skip
        np.testing.assert_allclose(res.log_evidence[i], want[0], rtol=1e-9)
        if i == res.index:  # the vmapped run of the setting, and the setting by itself
            np.testing.assert_allclose(res.track.map_box, one.map_box, rtol=1e-9, atol=1e-9)
    objs = objects_module.track_objects_adaptive(short, p, objects=6, init_box=box, **grid)
    before = objects_module._objects_settings._cache_size()
    objects_module.track_objects_adaptive(d, p, objects=6, init_box=box, **grid)
    assert objects_module._objects_settings._cache_size() == before
    config = objects_module._objects_config(6, 16, True, "pda", None, "auto")
    _, sums = objects_module._objects_settings(
        short.boxes, short.scores, short.valid,
        adapt.scale_noise(p.stack(2), np.array([0.5, 2.0]), np.ones(2), np.ones(2)),
        box, np.float64(objects_module.DEFAULT_CONFIRM), None, None, config=config,
        has_init=True,
    )  # fmt: skip
    want = adapt.rule_score({k: np.asarray(v, np.float64) for k, v in sums.items()}, objs.evidence)
    np.testing.assert_allclose(objs.log_evidence, want, rtol=1e-9)
    assert objs.objects.box.shape == (T, 6, 4)


def test_track_many_is_the_unpadded_filter_and_nearby_lengths_share_its_program(world):
    d, box, p = world
    short = d.slice_frames(0, T)
    stacked = mk.stack_detections([short, short.slice_frames(0, 30)])
    kw = dict(capacity=4, context=2, init_boxes=np.stack([box, box]))
    got = mk.track_many(stacked, p, pad_frames=True, **kw)
    before = multi._track_many._cache_size()
    mk.track_many(mk.stack_detections([d, d]), p, pad_frames=True, **kw)  # 40 frames
    assert multi._track_many._cache_size() == before
    assert got.map_box.shape == (2, T, 4)
    equal(got, mk.track_many(stacked, p, **kw))


@pytest.mark.parametrize("lag", [None, 3, 60])
def test_smooth_is_the_unpadded_smoother_and_nearby_lengths_share_its_program(world, lag):
    d, box, p = world
    short = d.slice_frames(0, T)
    kw = dict(capacity=8, init_box=box, context=4)
    out = mk.track(short, p, pad_frames=True, **kw)
    assert out.regime is not None  # the default regimes: their noise enters the smoother
    got = mk.smooth(out, short, p, init_box=box, lag=lag, pad_frames=True)
    before = smooth_module._smooth_arrays._cache_size()
    mk.smooth(mk.track(d, p, pad_frames=True, **kw), d, p, init_box=box, lag=lag, pad_frames=True)
    assert smooth_module._smooth_arrays._cache_size() == before  # 40 frames: the same program
    ref = mk.smooth(out, short, p, init_box=box, lag=lag)  # 37 frames, run as they are
    assert got.box.shape == (T, 4) and bool(got.tracking[-1]) and int(got.det_index[-1]) >= 0
    equal(got, ref)


def test_smooth_runs_m_at_its_bucket_with_the_outputs_of_the_unpadded_detections():
    d, gt = mk.synthetic.make_scenario("clutter", seed=3, num_frames=T, max_detections=13)
    assert d.max_detections == 13  # runs as 16
    p = mk.Params.default(d.image_size)
    box = np.asarray(gt[0], np.float32)
    out = mk.track(d, p, capacity=8, init_box=box, context=4)
    assert int(np.max(out.det_index)) >= 0
    for lag in (None, 4):
        got = mk.smooth(out, d, p, init_box=box, lag=lag)
        ref = smooth_module._smooth_arrays(
            out.parent, out.det_index, out.tracking, out.n_active, out.regime,
            jnp.asarray(d.boxes, jnp.float32), p, jnp.asarray(box),
            model=mk.core.models.get_model(None), lag=lag, regimes=mk.DEFAULT_REGIMES,
        )  # fmt: skip
        equal(got, ref)
