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
new id. An object is *confirmed* on a frame when its existence is at least ``confirm``;
`mhekf_jax.io.save_mot` writes the confirmed rows in MOTChallenge format.

Example:
    >>> import mhekf_jax as mk
    >>> dets, gt = mk.synthetic.make_scenario("distractors", seed=0, num_frames=30)
    >>> objs = mk.track_objects(dets, objects=8)
    >>> objs.box.shape, objs.id.shape
    ((30, 8, 4), (30, 8))
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from mhekf_jax.core.detections import Detections
from mhekf_jax.core.filter import (
    _NO_BOX,
    _check_init_box,
    _check_init_embedding,
    _check_params,
    _track_arrays,
    make_config,
)
from mhekf_jax.core.params import Params

__all__ = ["DEFAULT_CONFIRM", "DEFAULT_OBJECTS", "Objects", "track_objects"]

DEFAULT_OBJECTS = 32  # object columns K of `track_objects`
DEFAULT_CONFIRM = 0.5  # existence at which an object is confirmed (reported)

_OUTPUTS = ("map_box", "tracking", "parent", "context_box", "context_exist", "context_age")


class Objects(NamedTuple):
    """Per-frame multi-object output of `track_objects` (leading axis T; Q first for many
    queries).

    Attributes:
        box: [T, K, 4] (cx, cy, w, h) of every object (NaN where a column holds none).
        id: [T, K] stable ids ≥ 1, never reused within the sequence (−1: no object).
        exist: [T, K] existence probability (the target's is 1 while tracked; 0: none).
        confirmed: [T, K] existence ≥ ``confirm`` (what `mhekf_jax.io.save_mot` writes).
    """

    box: Float[Array, "T K 4"]
    id: Int[Array, "T K"]
    exist: Float[Array, "T K"]
    confirmed: Bool[Array, "T K"]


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


def _assemble(out, confirm, has_target: bool) -> Objects:
    box, exist, age = out.context_box, out.context_exist, out.context_age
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
    ids = assign_ids(born, alive)
    return Objects(box=box, id=ids, exist=exist, confirmed=alive & (exist >= confirm))


@functools.partial(jax.jit, static_argnames=("config", "has_init"))
def _objects_arrays(
    boxes, scores, valid, params, init_box, confirm, embeddings, init_template, config, has_init
):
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
    return _assemble(out, confirm, has_init)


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
) -> Objects:
    """Track every instance of the query: boxes, stable ids, existence, confirmation.

    Args:
        dets: `Detections` of one sequence, or a `mhekf_jax.multi.MultiDetections` of Q
            queries (then every output has a leading axis Q: one vmapped call).
        params: traced `Params` (default ``Params.default(image_size, fps=dets.fps)``, the
            same defaults as `mhekf_jax.track`); may be batched under the caller's
            ``jax.vmap``.
        objects: K, the object columns (static). Without ``init_box`` all K are context
            objects; with it, column 0 is the target and K − 1 are context objects.
        capacity: the target's hypothesis slots H (static; used only with ``init_box``).
        init_box: optional (cx, cy, w, h) of the queried target at frame 0 ([Q, 4] for Q
            queries): it is column 0 with id 1.
        confirm: existence at or above which an object is confirmed (traced).
        assoc, model, topk, init_embedding: as for `mhekf_jax.track` (the target's).

    Returns:
        `Objects` with leading axis T (Q, T for many queries).

    Example:
        >>> import mhekf_jax as mk
        >>> dets, gt = mk.synthetic.make_scenario("distractors", seed=0, num_frames=30)
        >>> objs = mk.track_objects(dets, objects=8, init_box=gt[0])
        >>> int(objs.id[0, 0]), int(objs.id[-1, 0])  # the target keeps id 1
        (1, 1)
    """
    from mhekf_jax.analysis.multi import MultiDetections

    if isinstance(objects, bool) or not isinstance(objects, int | np.integer) or objects < 1:
        raise ValueError(f"objects must be a positive integer, got {objects!r}")
    objects = int(objects)
    if isinstance(dets, MultiDetections):
        return _track_objects_many(
            dets, params, objects, capacity, init_box, confirm, assoc, model, topk
        )
    if not isinstance(dets, Detections):
        raise TypeError(
            f"dets must be a mhekf_jax.Detections or MultiDetections, got {type(dets).__name__}"
        )
    params = _check_params(params, dets)
    init_box = _check_init_box(init_box)
    has_init = init_box is not None and dets.num_frames > 0
    if init_box is not None and objects < 2:
        raise ValueError("with init_box, objects must be >= 2 (the target and a context object)")
    config = _objects_config(objects, capacity, has_init, assoc, model, topk)
    return _objects_arrays(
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
    )


def _objects_config(objects, capacity, has_init, assoc, model, topk):
    if has_init:
        return make_config(capacity, assoc, model, 0, topk, context=objects - 1)
    # no target: the hypotheses are never used, one slot keeps them small
    return make_config(1, assoc, model, 0, topk, context=objects, target=False)


def _track_objects_many(
    stacked, params, objects, capacity, init_boxes, confirm, assoc, model, topk
):
    if params is None:
        params = Params.default(stacked.image_size, fps=stacked.fps)
    if not isinstance(params, Params):
        raise TypeError(f"params must be a mhekf_jax.Params, got {type(params).__name__}")
    q = stacked.num_queries
    has_init = init_boxes is not None
    if has_init:
        init_boxes = np.asarray(init_boxes, np.float64)
        if init_boxes.shape != (q, 4) or not np.isfinite(init_boxes).all():
            raise ValueError(f"init_box must be finite [Q, 4] = [{q}, 4] for {q} queries")
        if objects < 2:
            raise ValueError("with init_box, objects must be >= 2")
    boxes0 = init_boxes if has_init else np.zeros((q, 4))
    config = _objects_config(objects, capacity, has_init, assoc, model, topk)
    dtype = jnp.result_type(params.dt)

    def one(b, s, v, box0):
        return _objects_arrays(
            b, s, v, params, box0, jnp.asarray(confirm, dtype), None, None,
            config=config, has_init=has_init,
        )  # fmt: skip

    return jax.vmap(one)(
        jnp.asarray(stacked.boxes), jnp.asarray(stacked.scores), jnp.asarray(stacked.valid),
        jnp.asarray(boxes0, dtype),
    )  # fmt: skip
