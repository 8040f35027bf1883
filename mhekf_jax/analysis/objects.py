"""Every instance of the query: multi-object tracks from the filter's context objects.

`track_objects` runs the same jitted `lax.scan` as `mhekf_jax.track` and returns, per frame,
every object's box, id, existence and whether it is confirmed, in fixed arrays [T, K, ...]
(docs/DESIGN.md, "Every instance"):

- Without ``init_box`` there is no target (``FilterConfig.target`` False): the K columns are
  the K context objects, which share every frame's detections by belief propagation, are
  born from detections no object explains and are deleted when their existence falls below
  ``context_death``.
- With ``init_box`` column 0 is the queried target (the MHEKF's best hypothesis, existence 1
  while it is tracked) and columns 1..K−1 are K − 1 context objects; the target keeps id 1
  for as long as it is tracked.

Ids are numbered 1, 2, … in order of birth (frame, then column) and never reused within a
sequence: a column is one object from its birth (``Track.context_age`` 0, or the target's
(re)birth) to its deletion, and a column reused after a deletion holds a new object with a
new id. An object is *confirmed* when its existence reaches ``confirm`` on some frame of its life
(then for its whole life: offline, like the rest of the sequence-at-once API); the MOT file
(`mhekf_jax.io.save_objects`) reports a confirmed object on the frames where it took a
detection, the MOTChallenge convention of SORT and ByteTrack (no boxes while it coasts).

`refine` is an optional offline step on that table (host NumPy, after the scan): it links
tracklets that one object left and re-entered within ``max_gap`` seconds (`link_ids`) and
fills the gaps by linear interpolation (`interpolate`); ``mhekf track --all`` applies it
unless ``--online`` is given.

Example:
    >>> import mhekf_jax as mk
    >>> dets, gt = mk.synthetic.make_scenario("distractors", seed=0, num_frames=30)
    >>> objs = mk.track_objects(dets, objects=8)
    >>> objs.box.shape, objs.id.shape
    ((30, 8, 4), (30, 8))
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from mhekf_jax.analysis.adapt import (
    ACCEL,
    EVIDENCES,
    MEAS,
    SIZE,
    _pick,
    choose_setting,
    rule_score,
    scale_noise,
    settings_grid,
)
from mhekf_jax.core import memory
from mhekf_jax.core.detections import Detections, bucket_size, pad_slots, trim_frames
from mhekf_jax.core.filter import (
    _NO_BOX,
    _check_init_box,
    _check_init_embedding,
    _check_params,
    _has_context,
    _track_arrays,
    make_config,
)
from mhekf_jax.core.params import Params
from mhekf_jax.core.toplevel import TopLevel
from mhekf_jax.core.types import OBJECT_FIELDS

__all__ = [
    "APPEARANCE",
    "DEFAULT_CONFIRM",
    "DEFAULT_MAX_DIST",
    "DEFAULT_MAX_GAP",
    "DEFAULT_MIN_COS",
    "DEFAULT_APPEARANCE_MAX_DIST",
    "DEFAULT_OBJECTS",
    "Objects",
    "assign_ids",
    "confirmed_lives",
    "interpolate",
    "link_ids",
    "link_online",
    "refine",
    "relabel",
    "AdaptiveObjects",
    "track_objects",
    "track_objects_adaptive",
    "tracklet_appearance",
]

DEFAULT_OBJECTS = 32  # object columns K of `track_objects`
"""The object columns K of `track_objects`."""
DEFAULT_CONFIRM = 0.5  # existence at which an object is confirmed (reported)
"""The existence at which an object is confirmed (and then reported)."""
APPEARANCE = {"appearance_weight": 40.0, "template_rate": 0.05}
"""The appearance settings `track_objects` uses when ``params`` is None and the detections
carry embeddings (``mhekf track --all --video``): chosen on TUD-Campus and TUD-Stadtmitte with
their videos' colour histograms by the rule of `benchmarks/eval_identity.py`
(`benchmarks/results/eval_identity.md`, where the leave-one-sequence-out numbers are)."""

_OUTPUTS = OBJECT_FIELDS  # what the scan keeps (core/types.py)


class Objects(NamedTuple):
    """Per-frame multi-object output of `track_objects` (leading axis T; Q first for many
    queries).

    Attributes:
        box: [T, K, 4] (cx, cy, w, h) of every object (NaN where a column holds none).
        id: [T, K] stable ids ≥ 1, never reused within the sequence (−1: no object).
        exist: [T, K] existence probability (the target's is 1 while tracked; 0: none).
        confirmed: [T, K] the object's existence reaches ``confirm`` in its life.
        detected: [T, K] the object took a detection this frame (its update, or its birth;
            the target: its best hypothesis was updated).
        det: [T, K] that detection's slot (−1: none).
    """

    box: Float[Array, "T K 4"]
    id: Int[Array, "T K"]
    exist: Float[Array, "T K"]
    confirmed: Bool[Array, "T K"]
    detected: Bool[Array, "T K"]
    det: Int[Array, "T K"]


def assign_ids(born, alive):
    """Stable ids from birth flags: ``born``, ``alive`` [T, K] bool → ids [T, K] (−1: none).

    The n-th birth in (frame, column) order gets id n (from 1); a column keeps the id of its
    latest birth while it is alive.

    Example:
        >>> born = jnp.array([[1, 0], [0, 1], [1, 0]], bool)
        >>> alive = jnp.array([[1, 0], [1, 1], [1, 1]], bool)
        >>> assign_ids(born, alive).tolist()
        [[1, -1], [1, 2], [3, 2]]
    """
    flat = born.reshape(-1).astype(jnp.int32)
    number = jnp.cumsum(flat).reshape(born.shape)
    latest = jax.lax.cummax(jnp.where(born, number, 0), axis=0)
    return jnp.where(alive & (latest > 0), latest, -1).astype(jnp.int32)


def _assemble(out, confirm, has_target: bool, frames=None) -> Objects:
    """The `Objects` of a run's outputs; with ``frames`` (traced), only the first ``frames``
    frames count for confirmation (the others are `Detections.padded_frames`' empty ones)."""
    box, exist, age, det = out.context_box, out.context_exist, out.context_age, out.context_det
    born = age == 0
    alive = exist > 0
    if has_target:
        tracking = out.tracking
        # the target is (re)born where no live hypothesis has a parent (init or birth frame)
        t_born = tracking & ~jnp.any(out.parent >= 0, axis=1)
        box = jnp.concatenate([out.map_box[:, None], box], 1)
        exist = jnp.concatenate([tracking.astype(exist.dtype)[:, None], exist], 1)
        born = jnp.concatenate([t_born[:, None], born], 1)
        alive = jnp.concatenate([tracking[:, None], alive], 1)
        det = jnp.concatenate([out.det_index[:, :1], det], 1)  # −1 where not tracking
    ids = assign_ids(born, alive)
    reached = exist >= confirm
    if frames is not None:
        reached = reached & (jnp.arange(exist.shape[0]) < frames)[:, None]
    return Objects(
        box=box,
        id=ids,
        exist=exist,
        confirmed=confirmed_lives(ids, reached),
        detected=det >= 0,
        det=det,
    )


def confirmed_lives(ids, reached):
    """[T, K] bool: the object (id ≥ 1) reaches ``reached`` on some frame of its life.

    An object is confirmed for its whole life, its first frames included, once its existence
    reaches the threshold (an offline rule: the frames before that are known only later).

    Example:
        >>> ids = jnp.array([[1, -1], [1, 2], [3, 2]])
        >>> reached = jnp.array([[0, 0], [1, 0], [0, 0]], bool)
        >>> confirmed_lives(ids, reached).tolist()
        [[True, False], [True, False], [False, False]]
    """
    n = ids.size + 1  # ids are at most T * K
    flat = jnp.clip(ids.reshape(-1), 0, n - 1)
    hit = jnp.zeros((n,), bool).at[flat].max(reached.reshape(-1) & (ids.reshape(-1) > 0))
    return (ids > 0) & hit[jnp.clip(ids, 0, n - 1)]


@functools.partial(TopLevel, light=_has_context, static_argnames=("config", "has_init"))
def _objects_arrays(
    boxes, scores, valid, params, init_box, confirm, embeddings, init_template, config, has_init,
    frames=None,
):  # fmt: skip
    """The `Objects` of one query; ``frames`` (traced, default all): the real frames."""
    out = _track_arrays(
        boxes,
        scores,
        valid,
        params,
        init_box,
        config=config,
        has_init=has_init,
        outputs=_OUTPUTS,
        embeddings=embeddings,
        init_template=init_template,
    )
    return _assemble(out, confirm, has_init, frames)


def track_objects(
    dets,
    params: Params | None = None,
    *,
    objects: int = DEFAULT_OBJECTS,
    capacity: int = 16,
    init_box=None,
    confirm: float = DEFAULT_CONFIRM,
    assoc: str = "pda",
    model=None,
    topk: str = "auto",
    init_embedding=None,
    pad_frames: bool = False,
) -> Objects:
    """Track every instance of the query: boxes, stable ids, existence, confirmation.

    Args:
        dets: `Detections` of one sequence, or a `mhekf_jax.multi.MultiDetections` of Q
            queries (then every output has a leading axis Q: one vmapped call).
        params: traced `Params` (default ``Params.default(image_size, fps=dets.fps)``, the
            same defaults as `mhekf_jax.track`, and with embeddings the settings of
            `APPEARANCE`); may be batched under the caller's ``jax.vmap``.
        objects: K, the object columns (static). Without ``init_box`` all K are context
            objects; with it, column 0 is the target and K − 1 are context objects.
        capacity: the target's hypothesis slots H (static; used only with ``init_box``).
        init_box: optional (cx, cy, w, h) of the queried target at frame 0 ([Q, 4] for Q
            queries): it is column 0 with id 1.
        confirm: existence at or above which an object is confirmed (traced).
        assoc: as for `mhekf_jax.track` (the target's).
        model: as for `mhekf_jax.track` (the target's).
        topk: as for `mhekf_jax.track` (the target's).
        init_embedding: as for `mhekf_jax.track` (the target's).
        pad_frames: as for `mhekf_jax.track` (one query's `Detections` only): T runs as its
            `mhekf_jax.core.detections.frame_bucket`, and an object's confirmation counts
            the T real frames only.

    Returns:
        `Objects` with leading axis T (Q, T for many queries).

    Raises:
        mhekf_jax.core.memory.InsufficientMemoryError: (a `MemoryError`) more memory than the
            device has free would be needed (`mhekf_jax.core.memory.objects_memory`); raised
            before anything is allocated.

    Example:
        >>> import mhekf_jax as mk
        >>> dets, gt = mk.synthetic.make_scenario("distractors", seed=0, num_frames=30)
        >>> objs = mk.track_objects(dets, objects=8, init_box=gt[0])
        >>> int(objs.id[0, 0]), int(objs.id[-1, 0])  # the target keeps id 1
        (1, 1)
    """
    from mhekf_jax.analysis.multi import MultiDetections

    objects = _check_objects(objects)
    if isinstance(dets, MultiDetections):
        if pad_frames:
            raise ValueError("pad_frames takes one query's Detections, not a MultiDetections")
        return _track_objects_many(
            dets, params, objects, capacity, init_box, confirm, assoc, model, topk
        )
    if not isinstance(dets, Detections):
        raise TypeError(
            f"dets must be a mhekf_jax.Detections or MultiDetections, got {type(dets).__name__}"
        )
    dets, params, init_box, has_init, config = _one_query(
        dets, params, objects, capacity, init_box, assoc, model, topk
    )
    frames = dets.num_frames
    host = not memory.is_traced(
        dets.boxes, dets.scores, dets.valid, dets.embeddings, params, init_box
    )
    padded = host and pad_frames
    if padded:
        dets = dets.padded_frames()  # T to its bucket (`frame_bucket`); cut back to T below
    if host:  # before anything is allocated or compiled
        memory.check_memory(_memory_of(dets, params, objects, capacity, has_init, config))
    objs = _objects_arrays(
        dets.boxes,
        dets.scores,
        dets.valid,
        params,
        _NO_BOX if init_box is None else init_box,
        jnp.asarray(confirm, jnp.result_type(params.dt)),
        dets.embeddings,
        _check_init_embedding(init_embedding, dets, init_box),
        config=config,
        has_init=has_init,
        frames=_real_frames(frames) if padded else None,  # a T at its bucket too: one program
    )
    return trim_frames(objs, frames) if padded else objs


_EVIDENCE = "frame"  # the rule of `track_objects_adaptive`, a key of `adapt.EVIDENCES`


class AdaptiveObjects(NamedTuple):
    """What `track_objects_adaptive` returns.

    Attributes:
        objects: the `Objects` of the chosen setting.
        setting: the chosen setting, ``{"accel": a, "meas": m, "size": s}``.
        index: its index in ``settings``.
        settings: every setting of the grid, in order (`mhekf_jax.analysis.adapt.settings_grid`).
        log_evidence: [S] each setting's Σ_t E_t, the frame's evidence summed over frames.
        weights: [S] the posterior over settings, softmax of ``log_evidence``.
        params: the chosen `Params`.
        evidence: the rule that chose, a key of `mhekf_jax.analysis.adapt.EVIDENCES`
            (always "frame").
    """

    objects: Objects
    setting: dict
    index: int
    settings: list[dict]
    log_evidence: np.ndarray
    weights: np.ndarray
    params: Params
    evidence: str = _EVIDENCE


def _objects_settings_fn(
    boxes, scores, valid, batch, init_box, confirm, embeddings, init_template, frames=None, *,
    config, has_init,
):  # fmt: skip
    """The `Objects` and the summed frame evidence [S] of every setting of ``batch`` (each
    setting's tables assembled inside the vmap, so its raw scan outputs are never kept);
    ``frames`` (traced, default all): the real frames, the only ones summed."""

    def one(p):
        out = _track_arrays(
            boxes, scores, valid, p, init_box, config=config, has_init=has_init,
            outputs=_OUTPUTS + tuple(EVIDENCES[_EVIDENCE]), embeddings=embeddings,
            init_template=init_template,
        )  # fmt: skip
        if frames is None:
            sums = {f: jnp.sum(getattr(out, f)) for f in EVIDENCES[_EVIDENCE]}
        else:
            real = jnp.arange(boxes.shape[0]) < frames
            sums = {f: jnp.sum(jnp.where(real, getattr(out, f), 0)) for f in EVIDENCES[_EVIDENCE]}
        return _assemble(out, confirm, has_init, frames), sums

    return jax.vmap(one)(batch)


_objects_settings = TopLevel(
    _objects_settings_fn,
    light=lambda kw: True,  # always context objects
    static_argnames=("config", "has_init"),
)


def track_objects_adaptive(
    dets,
    params: Params | None = None,
    *,
    accel=ACCEL,
    meas=MEAS,
    size=SIZE,
    objects: int = DEFAULT_OBJECTS,
    capacity: int = 16,
    init_box=None,
    confirm: float = DEFAULT_CONFIRM,
    assoc: str = "pda",
    model=None,
    topk: str = "auto",
    init_embedding=None,
    pad_frames: bool = False,
) -> AdaptiveObjects:
    """`track_objects` with the noise scaling the sequence's frame evidence prefers.

    The sequence-level choice of `mhekf_jax.track_adaptive` (issue 22) for every instance:
    the filter runs under every setting of the grid ``accel`` x ``meas`` x ``size`` (the
    same default grid, `mhekf_jax.analysis.adapt.settings_grid`; the scaling of
    `mhekf_jax.analysis.adapt.scale_noise` applies to every object), all settings in one
    `jax.vmap` (one compilation, one scan), and keeps the objects of the setting with the
    largest Σ_t E_t, `Track.frame_log_evidence`: the evidence of every object, the target
    (with ``init_box``), the context objects and clutter together (docs/DESIGN.md, "The
    frame's evidence"). Ties and non-finite evidences follow
    `mhekf_jax.analysis.adapt.choose_setting`. It needs no labels; the grid and the rule
    were checked by leave-one-sequence-out cross-validation in
    `benchmarks/eval_mot_loso.py` (`benchmarks/results/eval_mot_loso.md`). The choice is made
    on the host (the evidences are read back), so this call is not traceable: under a
    caller's ``jax.jit`` or ``jax.vmap``, use `track_objects` with the settings wanted.

    Args:
        dets: the sequence's `Detections` (one query).
        params: the base `Params` (default as for `track_objects`); unbatched.
        accel: multipliers of the process-noise stds, as for `mhekf_jax.track_adaptive`.
        meas: multipliers of the measurement-noise stds, likewise.
        size: multipliers of the size's process-noise stds on top of ``accel``, likewise.
        objects: K, the object columns (static), as for `track_objects`.
        capacity: as for `track_objects` (used only with ``init_box``).
        init_box: as for `track_objects`: column 0 is then the target.
        confirm: as for `track_objects`, applied to the chosen setting's objects.
        assoc: as for `track_objects`.
        model: as for `track_objects`.
        topk: as for `track_objects`.
        init_embedding: as for `track_objects`.
        pad_frames: as for `track_objects`; the evidences sum the T real frames (to float
            rounding the sums without padding, so a near-tie may choose another setting).

    Returns:
        An `AdaptiveObjects`: the objects, the chosen setting and every setting's evidence.

    Raises:
        mhekf_jax.core.memory.InsufficientMemoryError: the S settings together would not fit.

    Example:
        >>> import mhekf_jax as mk
        >>> dets, gt = mk.synthetic.make_scenario("distractors", seed=0, num_frames=30)
        >>> res = track_objects_adaptive(dets, objects=8, accel=(0.5, 2.0), meas=(1.0,),
        ...                              size=(1.0,))
        >>> len(res.settings), res.objects.box.shape
        (2, (30, 8, 4))
    """
    from mhekf_jax.analysis.multi import MultiDetections

    objects = _check_objects(objects)
    if isinstance(dets, MultiDetections):
        raise TypeError("track_objects_adaptive takes one query's Detections")
    if not isinstance(dets, Detections):
        raise TypeError(f"dets must be a mhekf_jax.Detections, got {type(dets).__name__}")
    dets, params, init_box, has_init, config = _one_query(
        dets, params, objects, capacity, init_box, assoc, model, topk
    )
    if params.batch_shape != ():
        raise ValueError("track_objects_adaptive needs an unbatched Params")
    settings = settings_grid(accel, meas, size)
    n = len(settings)
    frames = dets.num_frames
    if pad_frames:
        dets = dets.padded_frames()  # T to its bucket (`frame_bucket`); cut back to T below
    need = _memory_of(dets, params, objects, capacity, has_init, config)
    label = f"{n} noise settings"
    memory.check_memory(memory.scaled(need, n, "track_objects_adaptive", label, shared_inputs=True))
    a, m, z = (np.array([s[k] for s in settings]) for k in ("accel", "meas", "size"))
    batch = scale_noise(params.stack(n), a, m, z)
    confirm = jnp.asarray(confirm, jnp.result_type(params.dt))
    every, sums = _objects_settings(
        dets.boxes, dets.scores, dets.valid, batch,
        _NO_BOX if init_box is None else init_box, confirm, dets.embeddings,
        _check_init_embedding(init_embedding, dets, init_box),
        _real_frames(frames) if pad_frames else None,
        config=config, has_init=has_init,
    )  # fmt: skip
    ev = rule_score(sums, _EVIDENCE)
    i, w = choose_setting(ev, settings)
    objs, chosen = _pick((every, batch), i)
    if pad_frames:
        objs = trim_frames(objs, frames)
    return AdaptiveObjects(objs, dict(settings[i]), i, settings, ev, w, chosen, _EVIDENCE)


def _real_frames(t: int) -> np.ndarray:
    """The real frame count of a padded run: a 0-d int32 array (traced, so every T of a bucket
    runs one program, and an array leaf, so the ``mhekf`` command's program store keeps it)."""
    return np.asarray(t, np.int32)


def _check_objects(objects) -> int:
    if isinstance(objects, bool) or not isinstance(objects, int | np.integer) or objects < 1:
        raise ValueError(f"objects must be a positive integer, got {objects!r}")
    return int(objects)


def _one_query(dets, params, objects, capacity, init_box, assoc, model, topk):
    """The checked inputs of one query's `track_objects` (and `track_objects_adaptive`):
    ``(dets padded to its bucket, params, init_box, has_init, config)``."""
    params = _with_appearance(_check_params(params, dets), params is None, dets)
    dets = dets.padded()  # M to its bucket (`mhekf_jax.core.detections.bucket_size`)
    init_box = _check_init_box(init_box)
    has_init = init_box is not None and dets.num_frames > 0
    if init_box is not None and objects < 2:
        raise ValueError("with init_box, objects must be >= 2 (the target and a context object)")
    return (
        dets,
        params,
        init_box,
        has_init,
        _objects_config(objects, capacity, has_init, assoc, model, topk),
    )


def _memory_of(dets, params, objects, capacity, has_init, config):
    """`mhekf_jax.core.memory.objects_memory` of one query's run."""
    emb_dim = None if dets.embeddings is None else dets.embeddings.shape[-1]
    return memory.objects_memory(
        dets.num_frames, dets.max_detections, objects=objects, capacity=capacity,
        has_init=has_init, model=config.model, emb_dim=emb_dim, dtype=jnp.result_type(params.dt),
    )  # fmt: skip


def _with_appearance(params, default: bool, dets):
    """The defaults get `APPEARANCE` when the detections carry embeddings."""
    if default and dets.embeddings is not None:
        return params.replace(**APPEARANCE)
    return params


def _objects_config(objects, capacity, has_init, assoc, model, topk):
    if has_init:
        return make_config(capacity, assoc, model, 0, topk, context=objects - 1)
    # no target: the hypotheses are never used, one slot keeps them small
    return make_config(1, assoc, model, 0, topk, context=objects, target=False)


def _track_objects_many(
    stacked, params, objects, capacity, init_boxes, confirm, assoc, model, topk
):
    from mhekf_jax.analysis.multi import query_inputs

    params, params_axis, has_init, boxes0 = query_inputs(stacked, params, init_boxes)
    if has_init and objects < 2:
        raise ValueError("with init_box, objects must be >= 2")
    config = _objects_config(objects, capacity, has_init, assoc, model, topk)
    extra = bucket_size(stacked.boxes.shape[2]) - stacked.boxes.shape[2]  # M to its bucket
    boxes, scores, valid = (
        pad_slots(a, extra, axis=2) for a in (stacked.boxes, stacked.scores, stacked.valid)
    )
    if not memory.is_traced(boxes, scores, params, boxes0):
        q, t, m = boxes.shape[:3]
        one_query = memory.objects_memory(
            t, m, objects=objects, capacity=capacity, has_init=has_init, model=config.model,
            dtype=boxes0.dtype,
        )  # fmt: skip
        memory.check_memory(memory.scaled(one_query, q, "track_objects", f"{q} queries"))
    confirm = jnp.asarray(confirm, boxes0.dtype)

    def one(b, s, v, p, box0):
        return _objects_arrays(
            b, s, v, p, box0, confirm, None, None, config=config, has_init=has_init
        )

    return jax.vmap(one, in_axes=(0, 0, 0, params_axis, 0))(
        jnp.asarray(boxes), jnp.asarray(scores), jnp.asarray(valid), params, boxes0
    )


# ---------------------------------------------------------------------------------------------
# offline refinement of the MOT table: link tracklets across gaps, fill the gaps


DEFAULT_MAX_GAP = 2.0  # seconds a linked gap may last (benchmarks/eval_mot.py, train only)
"""Seconds a gap between two linked tracklets may last (chosen on training sequences only)."""
DEFAULT_MAX_DIST = 0.5  # link cost bound, in box heights
"""Two tracklets are joined only when their link cost, in box heights, is below this."""
VELOCITY_FRAMES = 5  # reported frames at each tracklet end that estimate its velocity
DEFAULT_MIN_COS = 0.7  # with appearance: the least cosine of two tracklets that may link
"""`link_ids`'s colour rule: the least cosine of two tracklets' appearance that may link;
chosen with `APPEARANCE` by the rule of `benchmarks/eval_identity.py` on both TUD sequences."""
DEFAULT_APPEARANCE_MAX_DIST = 1.0  # with appearance: link cost bound, in box heights
"""`link_ids`'s colour rule: the bound on a look-alike pair's motion cost (box heights)."""
LINK_ORDERS = ("recent", "cost")
"""`link_online`'s orders of the candidate pairs: the most recently lost object first (then
the cheapest), or the cheapest first."""


def link_ids(
    rows,
    fps: float,
    *,
    max_gap: float = DEFAULT_MAX_GAP,
    max_dist: float = DEFAULT_MAX_DIST,
    velocity_frames: int = VELOCITY_FRAMES,
    appearance: Mapping[int, np.ndarray] | None = None,
    min_cos: float = DEFAULT_MIN_COS,
    appearance_max_dist: float = DEFAULT_APPEARANCE_MAX_DIST,
) -> dict[int, int]:
    """Link tracklets that one object left and re-entered: old id -> new id (offline).

    A tracklet is one id's rows of a MOT table (`mhekf_jax.io.mot_rows`). Tracklet B may
    continue tracklet A when B starts 1 to ``max_gap`` · fps frames after A ends and their
    heights differ by less than a factor 1/0.7. The cost is the mean of two centre distances
    in units of their mean height: A's last centre moved on by A's end velocity to B's start,
    against B's first centre, and B's first centre moved back by B's start velocity to A's
    end, against A's last centre (velocities: least squares over ``velocity_frames`` rows at
    each end, per second). Pairs with cost < ``max_dist`` are taken greedily, cheapest first
    (then lower ids), each tracklet continuing at most one and continued by at most one;
    every chain takes the id of its first tracklet.

    ``appearance`` (id -> unit vector, `tracklet_appearance`; docs/DESIGN.md "Every
    instance", offline refinement): a pair whose tracklets both have a nonzero vector is
    judged by colour as well as motion: it may link when the cosine of their vectors is at
    least ``min_cos`` and its cost is below ``appearance_max_dist`` (instead of
    ``max_dist``), so a walker who reappears further from the extrapolation than motion alone
    allows is linked when they look the same, and two who look different are not linked
    however well their motion fits. A pair with a tracklet without a vector keeps the rule
    above; None (the default) is the rule above for every pair.

    Example:
        >>> rows = np.array([[1, 1, 0, 0, 10, 20, 1], [2, 1, 2, 0, 10, 20, 1],
        ...                  [6, 7, 10, 0, 10, 20, 1], [7, 7, 12, 0, 10, 20, 1]], float)
        >>> link_ids(rows, fps=1.0, max_gap=5.0)
        {1: 1, 7: 1}
        >>> red, blue = np.array([1.0, 0.0]), np.array([0.0, 1.0])
        >>> link_ids(rows, fps=1.0, max_gap=5.0, appearance={1: red, 7: blue})
        {1: 1, 7: 7}
    """
    rows = np.asarray(rows, np.float64)
    if rows.size == 0:
        return {}
    groups = list(_tracklets(rows))
    ids = np.array([i for i, _ in groups])
    n = len(ids)
    start, end = np.zeros(n), np.zeros(n)
    c0, c1, v0, v1 = (np.zeros((n, 2)) for _ in range(4))
    h0, h1 = np.zeros(n), np.zeros(n)
    for j, (_, r) in enumerate(groups):
        t = r[:, 0] / fps
        c = r[:, 2:4] + r[:, 4:6] / 2
        start[j], end[j] = r[0, 0], r[-1, 0]
        c0[j], c1[j], h0[j], h1[j] = c[0], c[-1], r[0, 5], r[-1, 5]
        v0[j] = _velocity(t[:velocity_frames], c[:velocity_frames])
        v1[j] = _velocity(t[-velocity_frames:], c[-velocity_frames:])
    gap = start[None, :] - end[:, None]  # [A, B] frames from A's end to B's start
    dt = gap / fps
    h = np.maximum(0.5 * (h1[:, None] + h0[None, :]), 1e-9)
    ratio = h0[None, :] / np.maximum(h1[:, None], 1e-9)
    fwd = np.linalg.norm(c1[:, None] + v1[:, None] * dt[..., None] - c0[None, :], axis=-1)
    bwd = np.linalg.norm(c0[None, :] - v0[None, :] * dt[..., None] - c1[:, None], axis=-1)
    cost = 0.5 * (fwd + bwd) / h
    ok = (gap >= 1) & (gap <= max_gap * fps) & (ratio > 0.7) & (ratio < 1 / 0.7)
    close = cost < max_dist
    if appearance is not None:  # pairs that both have a vector: the colour rule instead
        seen, cos = _appearance_cosines(ids, appearance)
        judged = seen[:, None] & seen[None, :]
        close = np.where(judged, (cos >= min_cos) & (cost < appearance_max_dist), close)
    ok &= close
    a_idx, b_idx = np.nonzero(ok)
    order = np.lexsort((ids[b_idx], ids[a_idx], cost[a_idx, b_idx]))
    succ: dict[int, int] = {}
    pred: dict[int, int] = {}
    for k in order:
        a, b = int(ids[a_idx[k]]), int(ids[b_idx[k]])
        if a not in succ and b not in pred:
            succ[a], pred[b] = b, a
    out = {}
    for i in ids.tolist():
        head = i
        while head in pred:
            head = pred[head]
        out[i] = head
    return out


def link_online(
    objs: Objects,
    fps: float,
    *,
    max_gap: float = DEFAULT_MAX_GAP,
    max_dist: float = DEFAULT_MAX_DIST,
    velocity_frames: int = VELOCITY_FRAMES,
    dets: Detections | None = None,
    min_cos: float = DEFAULT_MIN_COS,
    appearance_max_dist: float = DEFAULT_APPEARANCE_MAX_DIST,
    order: str = "cost",
) -> dict[int, int]:
    """Re-identify lost objects causally: old id -> new id, each decided on a birth's frame.

    The online counterpart of `link_ids` (docs/DESIGN.md, "Every instance"), for tables that
    must stay online (``mhekf track --all --online``). An object is *reported* where
    `mhekf_jax.io.mot_rows` reports it (confirmed, on the frames it took a detection). When
    an object B is first reported on frame s, it may continue an object A that is dead by
    then (no column holds A on B's first live frame) and whose last report is 1 to
    ``max_gap`` · fps frames before s, with heights within a factor 1/0.7. The cost is one
    distance, known on frame s: A's last centre moved on by A's end velocity (least squares
    over its last ``velocity_frames`` reports) to frame s, against B's first centre, in units
    of their mean height. Among the births first reported on one frame, pairs with cost <
    ``max_dist`` are taken greedily, each A continued at most once; B then takes A's id (the
    id of A's chain). ``order`` says which pair goes first: "cost" (the default), the
    cheapest, whatever its gap (then lower ids); "recent", the A last reported most recently,
    then the cheapest: the matching cascade of DeepSORT (Wojke et al. 2017), as an object lost
    for longer is the less likely one to be back and its extrapolation the less sure. Neither
    order wins under leave-one-sequence-out on the five MOT15 sequences
    (`benchmarks/results/eval_mot_loso.md`, fourth round: "recent" gains on both TUD
    sequences and loses on ADL-Rundle-6), so the default stays the one chosen there first.
    Nothing after frame s enters the decision, unlike `link_ids`, which also extrapolates B
    backwards from its first frames.

    ``dets`` (the detections ``objs`` were tracked on, with embeddings: colour histograms of
    the video, a ReID model's vectors) adds `link_ids`'s colour rule, causally: A's vector is
    the unit mean of the embeddings of the detections A took (all before s, as A is dead), B's
    that of the one detection B was born on (frame s). A pair where both are nonzero may link
    when their cosine is at least ``min_cos`` and its cost is below ``appearance_max_dist``
    (instead of ``max_dist``): a walker who reappears further from the extrapolation than
    motion allows is found when they look the same, and one who looks different is not taken
    however well the motion fits. Without ``dets``, or with detections without embeddings,
    the rule is motion only.

    Apply it with `relabel`; ``objs`` [T, K] unbatched, as `track_objects` returns them.

    Example:
        >>> box = np.full((6, 1, 4), np.nan)
        >>> box[:2, 0] = [[5, 10, 10, 20], [7, 10, 10, 20]]  # moving right 2 px a frame
        >>> box[4:, 0] = [[13, 10, 10, 20], [15, 10, 10, 20]]  # where it would be
        >>> ids = np.array([[1], [1], [-1], [-1], [2], [2]])
        >>> on = ids > 0
        >>> o = Objects(box, ids, on * 1.0, on, on, np.where(on, 0, -1))
        >>> link_online(o, fps=1.0, max_gap=5.0)
        {1: 1, 2: 1}
    """
    ids = np.asarray(objs.id)
    if ids.ndim != 2:
        raise ValueError(f"link_online takes Objects of shape [T, K], got {ids.shape}")
    if order not in LINK_ORDERS:
        raise ValueError(f"order must be one of {LINK_ORDERS}, got {order!r}")
    box = np.asarray(objs.box, np.float64)
    shown = (ids > 0) & np.isfinite(box).all(-1)
    shown &= np.asarray(objs.confirmed, bool) & np.asarray(objs.detected, bool)
    t_live, k_live = np.nonzero(ids > 0)
    live = ids[t_live, k_live]
    idents = np.unique(ids[shown])
    if idents.size == 0:
        return {}
    first_live = {int(i): int(t_live[live == i].min()) for i in idents}
    last_live = {int(i): int(t_live[live == i].max()) for i in idents}
    t, k = np.nonzero(shown)
    who = ids[t, k]
    ends, starts = {}, {}
    for i in idents.tolist():
        tt = t[who == i]  # sorted: np.nonzero is in frame order
        c = box[tt, k[who == i], :2]
        h = box[tt, k[who == i], 3]
        tail = slice(-velocity_frames, None)
        ends[i] = (tt[-1], c[-1], h[-1], _velocity(tt[tail] / fps, c[tail]))
        starts[i] = (tt[0], c[0], h[0])
    looks = _online_looks(objs, dets, shown) if dets is not None else {}
    mapping = {i: i for i in idents.tolist()}
    continued: set[int] = set()
    born_on: dict[int, list[int]] = {}  # first report's frame -> the ids born there, sorted
    for i in sorted(idents.tolist()):
        born_on.setdefault(int(starts[i][0]), []).append(i)
    for s in sorted(born_on):
        pairs = []
        for b in born_on[s]:
            _, cb, hb = starts[b]
            for a, (e, ca, ha, va) in ends.items():
                gap = s - e
                if a in continued or last_live[a] >= first_live[b] or not 1 <= gap <= max_gap * fps:
                    continue
                if not 0.7 < hb / max(ha, 1e-9) < 1 / 0.7:
                    continue
                cost = np.linalg.norm(ca + va * gap / fps - cb) / max(0.5 * (ha + hb), 1e-9)
                if a in looks and b in looks:  # the colour rule (the first look of B)
                    close = looks[a][0] @ looks[b][1] >= min_cos and cost < appearance_max_dist
                else:
                    close = cost < max_dist
                if close:
                    pairs.append((gap if order == "recent" else 0, cost, a, b))
        taken: set[int] = set()
        for *_, a, b in sorted(pairs):
            if a not in continued and b not in taken:
                continued.add(a)
                taken.add(b)
                mapping[b] = mapping[a]
    return mapping


def _online_looks(objs: Objects, dets: Detections, shown) -> dict[int, tuple]:
    """`link_online`'s vectors: id -> (unit mean of the embeddings of every detection it took
    where reported, unit embedding of its first reported detection); ids without a nonzero
    one are left out, and so is every id when ``dets`` has no embeddings."""
    if dets.embeddings is None:
        return {}
    who, e = _taken_embeddings(objs, dets, shown & (np.asarray(objs.det) >= 0))
    out = {}
    for i in np.unique(who).tolist():
        mine = e[who == i]
        (mean, first), ok = _unit_rows(np.stack([mine.sum(0), mine[0]]))
        if ok.all():
            out[i] = (mean, first)
    return out


def _taken_embeddings(objs: Objects, dets: Detections, took) -> tuple[np.ndarray, np.ndarray]:
    """(ids [n], unit embeddings [n, D]) of the detections the objects took where ``took``
    [T, K], in frame order (`tracklet_appearance`, `link_online`); raises when ``objs`` do
    not come from ``dets``."""
    ids, det = np.asarray(objs.id), np.asarray(objs.det)
    emb = np.asarray(dets.embeddings, np.float64)
    if emb.shape[0] != ids.shape[0] or (took & (det >= emb.shape[1])).any():
        raise ValueError(
            f"objs ({ids.shape[0]} frames) do not come from these detections "
            f"(embeddings {emb.shape[0]} frames x {emb.shape[1]} slots)"
        )
    t, k = np.nonzero(took)
    e, _ = _unit_rows(emb[t, det[t, k]])
    return ids[t, k], e


def _unit_rows(mat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(each row of ``mat`` [n, D] divided by its length, exactly 0 where that is 0; [n]
    whether it is nonzero)."""
    norm = np.linalg.norm(mat, axis=1)
    nonzero = norm > 0
    return mat / np.where(nonzero, norm, 1.0)[:, None], nonzero


def _appearance_cosines(ids: np.ndarray, appearance: Mapping[int, np.ndarray]):
    """([n] whether each tracklet has a nonzero vector, [n, n] cosines of their vectors)."""
    vecs = [appearance.get(int(i)) for i in ids]
    dim = next((np.size(v) for v in vecs if v is not None), 0)
    mat = np.zeros((len(ids), dim))
    for j, v in enumerate(vecs):
        if v is not None:
            v = np.asarray(v, np.float64).reshape(-1)
            if v.shape != (dim,) or not np.isfinite(v).all():
                raise ValueError(
                    f"appearance[{int(ids[j])}] must be {dim} finite numbers, got shape {v.shape}"
                )
            mat[j] = v
    unit, seen = _unit_rows(mat)
    return seen, unit @ unit.T


def tracklet_appearance(objs: Objects, dets: Detections) -> dict[int, np.ndarray]:
    """id -> the unit mean of the embeddings of the detections the object took (offline).

    For `link_ids`/`refine` (``appearance=``): ``objs`` from `track_objects` on ``dets``,
    which carry embeddings (`Detections.with_embeddings`, e.g. the colour histograms of
    `mhekf_jax.analysis.appearance`). Every frame where an object took a detection
    (``objs.detected``, ``objs.det``) adds that detection's embedding, each scaled to unit
    length; an id whose sum is zero is left out (`link_ids` then judges it by motion only).
    Unbatched `Objects` [T, K] only.

    Example:
        >>> o = Objects(np.zeros((2, 1, 4)), np.array([[4], [4]]), np.ones((2, 1)),
        ...             np.ones((2, 1), bool), np.ones((2, 1), bool), np.array([[0], [1]]))
        >>> d = Detections(np.ones((2, 2, 4)), np.ones((2, 2)), np.ones((2, 2), bool),
        ...                (10, 10)).with_embeddings(np.array([[[3., 0], [0, 1]]] * 2))
        >>> tracklet_appearance(o, d)[4].round(4).tolist()  # (1, 0) + (0, 1), unit length
        [0.7071, 0.7071]
    """
    if dets.embeddings is None:
        raise ValueError("tracklet_appearance needs detections with embeddings")
    ids, det = np.asarray(objs.id), np.asarray(objs.det)
    if ids.ndim != 2:
        raise ValueError(f"tracklet_appearance takes Objects of shape [T, K], got {ids.shape}")
    took = np.asarray(objs.detected, bool) & (det >= 0) & (ids > 0)
    who, e = _taken_embeddings(objs, dets, took)
    idents = np.unique(who)
    sums = np.array([e[who == i].sum(0) for i in idents]).reshape(len(idents), e.shape[1])
    means, nonzero = _unit_rows(sums)
    return {int(i): m for i, m, ok in zip(idents, means, nonzero, strict=True) if ok}


def _tracklets(rows: np.ndarray):
    """(id, its rows sorted by frame) for every id of a MOT table, in id order."""
    rows = rows[np.lexsort((rows[:, 0], rows[:, 1]))]
    cuts = np.flatnonzero(np.diff(rows[:, 1])) + 1
    for r in np.split(rows, cuts):
        yield int(r[0, 1]), r


def _mapped(ids: np.ndarray, mapping: dict[int, int]) -> np.ndarray:
    """``ids`` with each key of ``mapping`` replaced by its value (others unchanged)."""
    ids = np.asarray(ids)
    out = ids.copy()
    if mapping:
        old = np.fromiter(mapping.keys(), int)
        new = np.fromiter(mapping.values(), int)
        order = np.argsort(old)
        pos = np.clip(np.searchsorted(old[order], ids), 0, len(old) - 1)
        hit = old[order][pos] == ids
        out[hit] = new[order][pos][hit]
    return out


def _velocity(t: np.ndarray, c: np.ndarray) -> np.ndarray:
    if len(t) < 2 or np.ptp(t) == 0:
        return np.zeros(2)
    a = np.stack([t - t.mean(), np.ones_like(t)], 1)
    return np.linalg.lstsq(a, c, rcond=None)[0][0]


def interpolate(rows, max_frames: int, coasting=None) -> np.ndarray:
    """Fill each id's gaps of 2 to ``max_frames`` frames, sorted by frame then id (offline).

    Without ``coasting`` every gap frame gets the box interpolated linearly between the gap's
    two ends (score: the mean of theirs). ``coasting``: MOT rows of the same ids on frames
    where the filter kept the object alive without a detection (`mhekf_jax.io.mot_rows` with
    ``coasting=True``; rows on other frames are ignored): a gap frame with such a row gets the
    filter's own box (and its existence as the score), and only the frames without one are
    interpolated, linearly between the nearest filled or reported frames on either side.
    Coasting rows outside the gaps (before an id's first row, after its last, or in a gap
    longer than ``max_frames``) are not used.

    Example:
        >>> rows = np.array([[1, 1, 0, 0, 10, 20, 1, -1, -1, -1],
        ...                  [4, 1, 3, 0, 10, 20, 0.5, -1, -1, -1]])
        >>> interpolate(rows, 5)[:, :3].tolist()
        [[1.0, 1.0, 0.0], [2.0, 1.0, 1.0], [3.0, 1.0, 2.0], [4.0, 1.0, 3.0]]
        >>> coast = np.array([[2, 1, 5, 0, 10, 20, 0.9, -1, -1, -1]])
        >>> interpolate(rows, 5, coasting=coast)[:, :3].tolist()
        [[1.0, 1.0, 0.0], [2.0, 1.0, 5.0], [3.0, 1.0, 4.0], [4.0, 1.0, 3.0]]
    """
    rows = np.asarray(rows, np.float64)
    if rows.size == 0:
        return rows.reshape(0, 10)
    coast = _by_id_and_frame(coasting)
    out = [rows]
    for ident, r in _tracklets(rows):
        for a, b in zip(r[:-1], r[1:], strict=True):
            g = int(b[0] - a[0])
            if not 1 < g <= max_frames:
                continue
            inside = [
                coast[ident, f] for f in range(int(a[0]) + 1, int(b[0])) if (ident, f) in coast
            ]
            out.extend(inside)
            anchors = [a, *inside, b]  # reported or coasting, in frame order
            for p, q in zip(anchors[:-1], anchors[1:], strict=True):
                n = int(q[0] - p[0])
                if n > 1:
                    w = (np.arange(1, n) / n)[:, None]
                    fill = np.repeat(a[None], n - 1, axis=0)
                    fill[:, 0] = p[0] + np.arange(1, n)
                    fill[:, 2:6] = (1 - w) * p[2:6] + w * q[2:6]
                    fill[:, 6] = 0.5 * (p[6] + q[6])
                    out.append(fill)
    table = np.vstack(out)
    return table[np.lexsort((table[:, 1], table[:, 0]))]


def _by_id_and_frame(rows) -> dict:
    """{(id, frame): row} of MOT rows (None: empty)."""
    if rows is None:
        return {}
    rows = np.asarray(rows, np.float64).reshape(-1, 10)
    return {(int(r[1]), int(r[0])): r for r in rows}


def refine(
    rows,
    fps: float,
    *,
    max_gap: float = DEFAULT_MAX_GAP,
    max_dist: float = DEFAULT_MAX_DIST,
    fill: bool = True,
    coasting=None,
    appearance: Mapping[int, np.ndarray] | None = None,
    min_cos: float = DEFAULT_MIN_COS,
    appearance_max_dist: float = DEFAULT_APPEARANCE_MAX_DIST,
) -> tuple[np.ndarray, dict[int, int]]:
    """Offline refinement of a MOT table: `link_ids`, then (``fill``) `interpolate` gaps of
    up to ``max_gap`` seconds. Returns ``(rows, old id -> new id)``; apply the map to other
    outputs of the same run with `relabel`.

    ``appearance``, ``min_cos``, ``appearance_max_dist``: `link_ids`'s colour rule (id ->
    vector, `tracklet_appearance` of the same run; None: motion only, as before).

    ``coasting``: the same run's rows on the frames its objects coasted (`mhekf_jax.io.mot_rows`
    with ``coasting=True``, which also holds the reported rows; only gap frames are used),
    relabelled by the same links: inside a gap the filter's own coasting boxes are used, and
    only the frames without one are interpolated (`interpolate`). None: interpolation only.

    Example (in a run, ``rows = mot_rows(objs)`` and ``coasting=mot_rows(objs, coasting=True)``):
        >>> rows = np.array([[1, 1, 0, 0, 10, 20, 1, -1, -1, -1],
        ...                  [4, 1, 3, 0, 10, 20, 1, -1, -1, -1]])
        >>> coast = np.array([[3, 1, 1, 0, 10, 20, 0.7, -1, -1, -1]])
        >>> out, mapping = refine(rows, 1.0, max_gap=5.0, coasting=coast)
        >>> out[:, 2].tolist()
        [0.0, 0.5, 1.0, 3.0]
    """
    rows = np.asarray(rows, np.float64)
    mapping = link_ids(
        rows, fps, max_gap=max_gap, max_dist=max_dist, appearance=appearance,
        min_cos=min_cos, appearance_max_dist=appearance_max_dist,
    )  # fmt: skip
    out = rows.copy()
    if len(out):
        out[:, 1] = _mapped(out[:, 1].astype(int), mapping)
        if fill:
            coast = None
            if coasting is not None:
                coast = np.asarray(coasting, np.float64).reshape(-1, 10).copy()
                coast[:, 1] = _mapped(coast[:, 1].astype(int), mapping)
            out = interpolate(out, int(math.floor(max_gap * fps)), coasting=coast)
    return out, mapping


def relabel(objs: Objects, mapping: dict[int, int]) -> Objects:
    """`Objects` with every id replaced by ``mapping[id]`` (ids not in it unchanged)."""
    return objs._replace(id=_mapped(objs.id, mapping))
