"""100,000 frames in float32: the filter's numbers stay valid on every frame of a long run.

A long synthetic world (a target and a look-alike moving smoothly, clutter, misses, short
occlusions) is filtered in float32 with the default `Params` (context objects on) and a small
capacity. The frames run through the library's own `init` and `step` in one `lax.scan`
(exactly what `track` runs), whose body also checks the state each frame produced: every live
hypothesis's and context object's covariance symmetric and positive definite (the default
model stores them as exact 2x2 blocks per coordinate, checked in closed form), the reported
mixture covariance too, every output finite, the live log-weights normalised. Only those
checks (a few numbers per frame) leave the scan.

The run covers both regimes of a long video: the filter follows the target for tens of
thousands of frames (one update per frame: the covariances at their steady state), and once
it has lost the target the MAP hypothesis only predicts, for the rest of the run (with the
default ``max_misses`` = inf nothing resets it), its covariance growing by orders of
magnitude. Both stay valid in float32.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mhekf_jax as mk
from mhekf_jax.core.filter import DEFAULT_CONTEXT, make_config, state_covariances
from mhekf_jax.core.types import Frame

T = 100_000
IMAGE = (640, 480)
CAPACITY = 8
M = 6  # detection slots: the target, the look-alike, 4 clutter

pytestmark = pytest.mark.slow


def _smooth(rng, num, dims, rate):
    """[num, dims] values in [-1, 1]: sin of a phase driven by an AR(1) angular velocity (std
    ``rate`` rad / frame, time constant 60 frames), so they change smoothly, turning gently
    at the ends of their range."""
    from scipy.signal import lfilter  # here: collection, in every worker, skips scipy.signal

    a = np.exp(-1.0 / 60)
    noise = rng.standard_normal((num, dims))
    omega = lfilter([np.sqrt(1 - a * a) * rate], [1.0, -a], noise, axis=0)
    return np.sin(rng.uniform(0, 2 * np.pi, dims) + np.cumsum(omega, axis=0))


def long_world(num_frames: int, seed: int = 0):
    """float32 detections (boxes [T, M, 4], scores, valid) and the target's boxes [T, 4].

    The target moves in the left half of the image, a look-alike (the same detector model,
    so a context object) in the right half; their boxes are 60 x 90 px times up to e^±0.35.
    A detection has centre noise 5 % of the box size and log-size noise 0.08, is missed 5 %
    of the time, and the target also during occlusions of 5-20 frames (one per ~1,500
    frames). Four clutter slots, each filled half of the time, lower scores on average.
    The slots of every frame are shuffled.
    """
    rng = np.random.default_rng(seed)
    w, h = IMAGE
    regions = [((60.0, 80.0), (w / 2 - 40, h - 80.0)), ((w / 2 + 40, 80.0), (w - 60.0, h - 80.0))]
    centres = [
        np.asarray(lo) + np.subtract(hi, lo) * (1 + _smooth(rng, num_frames, 2, 0.03)) / 2
        for lo, hi in regions
    ]
    width = 60.0 * np.exp(0.35 * _smooth(rng, num_frames, 2, 0.01))  # [T, 2 objects]
    objects = np.concatenate([np.stack(centres, 1), np.stack([width, 1.5 * width], -1)], -1)

    noise = rng.standard_normal(objects.shape)
    detected = objects.copy()
    detected[..., :2] += 0.05 * objects[..., 2:] * noise[..., :2]
    detected[..., 2:] *= np.exp(0.08 * noise[..., 2:])
    seen = rng.random((num_frames, 2)) >= 0.05
    for start in rng.integers(10, num_frames, size=num_frames // 1500):
        seen[start : start + rng.integers(5, 21), 0] = False  # an occlusion of the target

    c = M - 2
    c_xy = rng.uniform(0, 1, (num_frames, c, 2)) * IMAGE
    c_w = rng.uniform(20, 150, (num_frames, c, 1))
    clutter = np.concatenate([c_xy, c_w, c_w * rng.uniform(0.8, 2.0, (num_frames, c, 1))], -1)
    boxes = np.concatenate([detected, clutter], 1)
    scores = np.concatenate(
        [rng.uniform(0.45, 0.95, (num_frames, 2)), rng.uniform(0.05, 0.75, (num_frames, c))], 1
    )
    valid = np.concatenate([seen, rng.random((num_frames, c)) < 0.5], 1)
    order = np.argsort(rng.random((num_frames, M)), axis=1)
    take = np.take_along_axis
    return (
        take(boxes, order[..., None], 1).astype(np.float32),
        take(scores, order, 1).astype(np.float32),
        take(valid, order, 1),
        objects[:, 0].astype(np.float32),
    )


def _asymmetry(cov, live):
    """max |P_ij - P_ji| / sqrt(P_ii P_jj) over the live slots [S] of covariances [S, n, n]
    (relative to the entries' own scale, so the units of the coordinates do not matter)."""
    diag = jnp.abs(jnp.diagonal(cov, axis1=-2, axis2=-1))
    scale = jnp.sqrt(diag[..., :, None] * diag[..., None, :])
    rel = jnp.abs(cov - jnp.swapaxes(cov, -1, -2)) / jnp.where(scale > 0, scale, 1.0)
    return jnp.max(jnp.where(live[:, None, None], rel, 0.0))


def _block_checks(blocks, live):
    """Positive definiteness of covariances in the constant-velocity layout [S, 4, 3].

    Each (position_j, velocity_j) block is [[a, b], [b, c]] (symmetric by construction); it is
    positive definite exactly when a > 0, c > 0 and 1 - b² / (a c) > 0, the squared second
    pivot of the Cholesky factor of its correlation matrix. Returns (every live block
    positive definite, the smallest such pivot² over the live slots: how far from singular).
    """
    a, b, c = blocks[..., 0], blocks[..., 1], blocks[..., 2]
    pos = (a > 0) & (c > 0)
    pivot2 = 1 - b * b / jnp.where(pos, a * c, 1.0)
    pd = jnp.all(pos & (pivot2 > 0), axis=-1)
    margin = jnp.where(live, jnp.min(jnp.where(pos, pivot2, -1.0), axis=-1), 1.0)
    return jnp.all(pd | ~live), jnp.min(margin)


def _finite_where(x, mask):
    """Whether every entry of x is finite where ``mask`` (leading axes of x) holds."""
    m = mask.reshape(mask.shape + (1,) * (x.ndim - mask.ndim))
    return jnp.all(jnp.isfinite(x) | ~m)


# Compiled with XLA:CPU's optimisation on (a per-computation option, over the suite's LLVM
# -O0 of tests/conftest.py): 100,000 frames are the one test whose run costs more than its
# compile (about 16 s -> 6 s on 2 cores). The computation, and so every check, is the same.
@functools.partial(jax.jit, compiler_options={"xla_backend_optimization_level": 2})
def _checked_run(boxes, scores, valid, params, init_box):
    """`track`'s scan (init at ``init_box``, then `step` on frames 1..T-1), checking each
    frame's state and outputs; returns (final state, per-frame checks)."""
    config = make_config(CAPACITY, context=DEFAULT_CONTEXT)
    assert config.model.layout == "blocks"  # the default model (see `_block_checks`)
    state0 = mk.init(params, config, init_box)

    def body(s, frame):
        s, info = mk.step(s, frame, params, config)
        live = jnp.isfinite(s.log_weight)
        h_asym = _asymmetry(state_covariances(s, config), live)
        h_pd, h_margin = _block_checks(s.cov, live)
        ctx = s.context
        c_live = jnp.isfinite(ctx.log_exist)
        c_asym = _asymmetry(config.model.to_dense(ctx.cov), c_live)
        c_pd, c_margin = _block_checks(ctx.cov, c_live)
        tr = info.tracking
        mix = jnp.where(tr, info.mixture_cov, jnp.eye(4, dtype=info.mixture_cov.dtype))
        m_asym = _asymmetry(mix[None], tr[None])
        m_chol = jnp.linalg.cholesky(mix)  # the reported mixture: a full 4 x 4 matrix
        m_pd = jnp.all(jnp.isfinite(m_chol)) & jnp.all(jnp.diagonal(m_chol) > 0)
        finite = [
            _finite_where(s.mean, live),
            _finite_where(s.cov, live),
            _finite_where(info.map_box, tr),
            _finite_where(info.map_cov, tr),
            _finite_where(info.mixture_box, tr),
            _finite_where(info.mixture_cov, tr),
            jnp.all(jnp.isfinite(info.weights)),
            jnp.isfinite(info.log_evidence),
            _finite_where(ctx.mean, c_live),
            _finite_where(ctx.cov, c_live),
            _finite_where(info.context_box, c_live),
            jnp.all(jnp.isfinite(info.context_exist)),
            jnp.all(ctx.log_exist <= 0),
        ]
        lse = jax.scipy.special.logsumexp(jnp.where(live, s.log_weight, -jnp.inf))
        checks = dict(
            finite=jnp.all(jnp.stack(finite)),
            n_live=jnp.sum(live),
            lse=jnp.where(jnp.any(live), lse, 0.0),
            hyp_asym=h_asym,
            hyp_pd=h_pd,
            hyp_margin=h_margin,
            ctx_live=jnp.sum(c_live),
            ctx_asym=c_asym,
            ctx_pd=c_pd,
            ctx_margin=c_margin,
            mix_asym=m_asym,
            mix_pd=m_pd,
            map_box=info.map_box,
        )
        return s, checks

    return jax.lax.scan(body, state0, Frame(boxes[1:], scores[1:], valid[1:]))


def test_100k_frames_in_float32_keep_every_covariance_valid_and_the_weights_normalised():
    boxes, scores, valid, gt = long_world(T)
    with jax.enable_x64(False):  # float32 whatever the session's default
        params = mk.Params.default(IMAGE, dtype=jnp.float32, fps=30.0)
        assert {jnp.asarray(v).dtype for v in params} == {jnp.dtype(jnp.float32)}
        final, c = _checked_run(boxes, scores, valid, params, gt[0])
        c = jax.tree.map(np.asarray, c)
    assert final.mean.dtype == final.cov.dtype == final.context.cov.dtype == np.float32
    assert c["map_box"].dtype == np.float32 and c["lse"].dtype == np.float32

    frame = 1 + np.arange(T - 1)  # the checks of scan step k are those of frame k + 1
    assert c["finite"].all(), f"a non-finite output in frame {frame[~c['finite']][0]}"
    # the run used the whole capacity, and the context objects tracked other things
    assert c["n_live"].max() == CAPACITY and c["ctx_live"].max() >= 2
    # the filter followed the target for a long stretch (the steady-state regime)
    near = np.linalg.norm(c["map_box"][:, :2] - gt[1:, :2], axis=1) < 0.5 * gt[1:, 2]
    assert near[:5000].mean() > 0.95, near[:5000].mean()
    # hypotheses, context objects, the reported mixture: symmetric and positive definite
    for name in ("hyp", "ctx", "mix"):
        assert c[f"{name}_asym"].max() <= 1e-6, (name, c[f"{name}_asym"].max())
        bad = frame[~c[f"{name}_pd"]]
        assert bad.size == 0, f"{name}: a covariance not positive definite in frame {bad[0]}"
    # ... and not merely by rounding: 1 - (correlation of a block)² stays well above
    # float32's resolution (eps = 1.2e-7)
    assert c["hyp_margin"].min() > 1e-6 and c["ctx_margin"].min() > 1e-6
    # the live log-weights are normalised on every frame
    assert np.abs(c["lse"]).max() < 1e-5
