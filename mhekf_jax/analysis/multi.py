"""Many queries over one video, tracked in one call by vmapping the filter over a query axis.

An open-vocabulary detector answers several text queries ("person", "black hat") on the same
frames; each query's `Detections` is one single-target tracking problem. `stack_detections`
pads them to a common T (empty frames appended) and M (padding slots, which change nothing,
SPEC §1) and stacks them on a leading query axis Q; `track_many` runs `mhekf_jax.track` on all
of them with one `jax.vmap` (one compilation, one dispatch); `unstack` splits the result back
into per-query tracks cropped to each query's own length.

Multi-query detections file: one ``.npz`` holding ``boxes`` [Q, T, M, 4], ``scores`` [Q, T, M],
``valid`` [Q, T, M], ``queries`` [Q] (str), ``num_frames`` [Q] (each query's T), the shared
``image_size``, ``fps``, ``detector``, ``kind = "multi_query"`` and ``format_version``
(`save_multi_detections`, `load_multi_detections`; writes are atomic). Every query is validated
on loading as a single `Detections` is (errors name the query, the frame and the field).
`load_multi_detections` also reads any single-query detections file as Q = 1.

Example:
    >>> import mhekf_jax as mk
    >>> a, gt = mk.synthetic.make_scenario("clutter", seed=0, num_frames=30)
    >>> b, _ = mk.synthetic.make_scenario("easy", seed=1, num_frames=25, max_detections=3)
    >>> stacked = stack_detections([a, b], queries=["person", "black hat"])
    >>> stacked.boxes.shape[:2], stacked.queries, stacked.num_frames
    ((2, 30), ('person', 'black hat'), (30, 25))
    >>> out = track_many(stacked, capacity=8)
    >>> out.map_box.shape
    (2, 30, 4)
    >>> [t.map_box.shape for t in unstack(out, stacked)]
    [(30, 4), (25, 4)]
"""

from __future__ import annotations

import dataclasses
import functools
import os
import zipfile
from collections.abc import Sequence
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from mhekf_jax.core.detections import Detections, bucket_size, frame_bucket, pad_slots, trim_frames
from mhekf_jax.core.params import Params
from mhekf_jax.core.toplevel import TopLevel
from mhekf_jax.core.types import Track

__all__ = [
    "MultiDetections",
    "is_multi_query_file",
    "load_multi_detections",
    "pad_arrays",
    "save_multi_detections",
    "stack_detections",
    "track_many",
    "unstack",
]

FORMAT_VERSION = 1
KIND = "multi_query"
_KEYS = (
    "boxes",
    "scores",
    "valid",
    "queries",
    "num_frames",
    "image_size",
    "fps",
    "detector",
    "kind",
    "format_version",
)


@jax.tree_util.register_pytree_node_class
@dataclasses.dataclass(frozen=True, eq=False)
class MultiDetections:
    """Detections of Q queries over one video, padded to common T and M (SPEC §1 per query).

    Attributes:
        boxes: [Q, T, M, 4] (cx, cy, w, h) pixels.
        scores: [Q, T, M].
        valid: [Q, T, M] bool; False for padding slots and appended frames.
        queries: the Q query texts.
        num_frames: each query's own number of frames (≤ T).
        image_size: (W, H) shared by all queries.
        fps: frames per second.
        detector: detector name.
    """

    boxes: np.ndarray
    scores: np.ndarray
    valid: np.ndarray
    queries: tuple[str, ...]
    num_frames: tuple[int, ...]
    image_size: tuple[int, int]
    fps: float = 30.0
    detector: str = ""

    def tree_flatten(self):
        """JAX pytree protocol: the arrays are leaves, the metadata is static."""
        return (self.boxes, self.scores, self.valid), (
            self.queries,
            self.num_frames,
            self.image_size,
            self.fps,
            self.detector,
        )

    @classmethod
    def tree_unflatten(cls, aux, leaves):
        """JAX pytree protocol: rebuild from `tree_flatten`'s parts."""
        return cls(*leaves, *aux)

    @property
    def num_queries(self) -> int:
        """Q, the number of queries."""
        return len(self.queries)

    def __len__(self) -> int:
        return self.num_queries

    def __repr__(self) -> str:
        q, t, m = np.shape(self.valid)
        return (
            f"MultiDetections(Q={q}, T={t}, M={m}, queries={list(self.queries)}, "
            f"image_size={self.image_size})"
        )

    def detections(self, q: int | str) -> Detections:
        """Query ``q`` (index or text) as a `Detections` cropped to its own frames."""
        i = self.queries.index(q) if isinstance(q, str) else int(q)
        t = self.num_frames[i]
        return Detections(
            np.asarray(self.boxes[i, :t]),
            np.asarray(self.scores[i, :t]),
            np.asarray(self.valid[i, :t]),
            self.image_size,
            self.fps,
            self.queries[i],
            self.detector,
        )


def pad_arrays(
    dets: Sequence[Detections], num_frames: int | None = None, max_detections: int | None = None
):
    """Pad detections to a common (T, M) and stack: boxes [S, T, M, 4], scores, valid.

    Appended frames are empty and added slots are padding (``valid`` False, zeros), so a
    causal filter's first T_s outputs on sequence s are unchanged (SPEC §1).

    Returns:
        (boxes, scores, valid, lengths) as NumPy arrays and a tuple of each T_s.
    """
    dets = list(dets)
    t_len = max([d.num_frames for d in dets] + [num_frames or 0])
    m = max([d.max_detections for d in dets] + [max_detections or 0])
    s = len(dets)
    boxes = np.zeros((s, t_len, m, 4))
    scores = np.zeros((s, t_len, m))
    valid = np.zeros((s, t_len, m), bool)
    for i, d in enumerate(dets):
        t, k = d.num_frames, d.max_detections
        boxes[i, :t, :k] = d.boxes
        scores[i, :t, :k] = d.scores
        valid[i, :t, :k] = d.valid
    return boxes, scores, valid, tuple(d.num_frames for d in dets)


def stack_detections(
    dets: Sequence[Detections], queries: Sequence[str] | None = None
) -> MultiDetections:
    """Stack the `Detections` of several queries over one video.

    Args:
        dets: one `Detections` per query, all with the same image size.
        queries: the query texts (default each ``Detections.query``).

    Returns:
        A `MultiDetections` padded to the largest T and M.

    Raises:
        ValueError: no detections, different image sizes, or a wrong number of queries.

    Example:
        >>> d = Detections.from_frames([([[5, 5, 2, 2]], [0.9])], image_size=(20, 20),
        ...                            query="cat")
        >>> e = Detections.from_frames([([], []), ([], [])], image_size=(20, 20), query="dog")
        >>> s = stack_detections([d, e])
        >>> s.valid.shape, s.queries
        ((2, 2, 1), ('cat', 'dog'))
    """
    dets = list(dets)
    if not dets:
        raise ValueError("stack_detections needs at least one Detections")
    for i, d in enumerate(dets):
        if not isinstance(d, Detections):
            raise TypeError(f"query {i}: expected a Detections, got {type(d).__name__}")
    sizes = {tuple(d.image_size) for d in dets}
    if len(sizes) > 1:
        raise ValueError(f"all queries must share one video's image size, got {sorted(sizes)}")
    if queries is None:
        queries = [d.query for d in dets]
    queries = tuple(str(q) for q in queries)
    if len(queries) != len(dets):
        raise ValueError(f"{len(queries)} query names for {len(dets)} detections")
    boxes, scores, valid, lengths = pad_arrays(dets)
    return MultiDetections(
        boxes,
        scores,
        valid,
        queries,
        lengths,
        tuple(dets[0].image_size),
        float(dets[0].fps),
        str(dets[0].detector),
    )


@functools.partial(
    TopLevel,
    light=lambda kw: kw["context"] > 0,  # with context objects: `LIGHT_COMPILER_OPTIONS`
    static_argnames=(
        "image_size",
        "capacity",
        "assoc",
        "model",
        "outputs",
        "n_scan",
        "params_axis",
        "has_init",
        "context",
        "regimes",
        "report_regimes",
    ),
)
def _track_many(
    boxes,
    scores,
    valid,
    params,
    init_boxes,
    *,
    image_size,
    capacity,
    assoc,
    model,
    outputs,
    n_scan,
    params_axis,
    has_init,
    context,
    regimes=None,
    report_regimes=None,
):
    """The vmapped `track` of `track_many`. ``report_regimes``: as for
    `mhekf_jax.core.filter._track_arrays` (``regimes`` is then the nominal one alone)."""
    from mhekf_jax.core.filter import _outputs_for_regimes, _reported, track

    run_outputs = _outputs_for_regimes(outputs, report_regimes)

    def one(b, s, v, p, box):
        d = Detections(b, s, v, image_size)
        return track(
            d,
            p,
            capacity=capacity,
            assoc=assoc,
            model=model,
            outputs=run_outputs,
            n_scan=n_scan,
            init_box=box if has_init else None,
            context=context,
            regimes=regimes,
        )

    out = jax.vmap(one, in_axes=(0, 0, 0, params_axis, 0))(boxes, scores, valid, params, init_boxes)
    return _reported(out, outputs, report_regimes)


def query_inputs(stacked: MultiDetections, params, init_boxes):
    """The checked per-query inputs of a vmapped call over ``stacked``'s Q queries.

    Returns ``(params, params_axis, has_init, boxes0)``: ``params`` (default
    ``Params.default(image_size, fps=)``) unbatched (axis None) or batched over the queries
    (axis 0), and the [Q, 4] init boxes in the params' dtype (zeros when there are none).
    """
    q = stacked.num_queries
    if params is None:
        params = Params.default(stacked.image_size, fps=stacked.fps)
    if not isinstance(params, Params):
        raise TypeError(f"params must be a mhekf_jax.Params, got {type(params).__name__}")
    batch = params.batch_shape
    if batch not in ((), (q,)):
        raise ValueError(
            f"params must be unbatched or batched over the {q} queries, got batch shape {batch}"
        )
    has_init = init_boxes is not None
    if has_init:
        init_boxes = np.asarray(init_boxes, np.float64)
        if init_boxes.shape != (q, 4) or not np.isfinite(init_boxes).all():
            raise ValueError(
                f"init_boxes must be finite [Q, 4] = [{q}, 4], got {list(init_boxes.shape)}"
            )
        if (init_boxes[:, 2:] < 0).any():
            raise ValueError("init_boxes must have w, h >= 0")
    boxes0 = jnp.asarray(init_boxes if has_init else np.zeros((q, 4)), jnp.result_type(params.dt))
    return params, None if batch == () else 0, has_init, boxes0


def track_many(
    stacked: MultiDetections,
    params: Params | None = None,
    *,
    capacity: int = 64,
    assoc: str = "pda",
    init_boxes=None,
    model=None,
    outputs=None,
    n_scan: int = 0,
    context: int | None = None,
    regimes=None,
    pad_frames: bool = False,
) -> Track:
    """Track every query of a `MultiDetections` in one vmapped, jitted call.

    Args:
        stacked: from `stack_detections` or `load_multi_detections`.
        params: one `Params` for all queries, or a batched one with leading axis Q
            (default `Params.default(image_size)`).
        capacity: as for `mhekf_jax.track` (static).
        assoc: as for `mhekf_jax.track` (static).
        model: as for `mhekf_jax.track` (static).
        outputs: as for `mhekf_jax.track` (static).
        n_scan: as for `mhekf_jax.track` (static).
        context: as for `mhekf_jax.track` (static; None = `mhekf_jax.track`'s default).
        regimes: as for `mhekf_jax.track` (static; None = `mhekf_jax.DEFAULT_REGIMES`).
        init_boxes: None, or [Q, 4] (cx, cy, w, h) boxes, one per query, at frame 0.
        pad_frames: as for `mhekf_jax.track` (static): the stacked T runs as its
            `mhekf_jax.core.detections.frame_bucket`, the outputs cut back to it.

    Returns:
        A `Track` whose fields have a leading query axis: ``map_box`` [Q, T, 4], ...
        (padded T; `unstack` crops each query to its own frames).

    Example:
        >>> import mhekf_jax as mk
        >>> d, gt = mk.synthetic.make_scenario("easy", seed=0, num_frames=20)
        >>> s = stack_detections([d, d], queries=["a", "b"])
        >>> out = track_many(s, capacity=4, init_boxes=np.stack([gt[0], gt[0]]))
        >>> bool(np.allclose(out.map_box[0], out.map_box[1]))
        True
    """
    if not isinstance(stacked, MultiDetections):
        raise TypeError(f"stacked must be a MultiDetections, got {type(stacked).__name__}")
    params, params_axis, has_init, boxes0 = query_inputs(stacked, params, init_boxes)
    from mhekf_jax.core import memory
    from mhekf_jax.core.filter import DEFAULT_CONTEXT, _check_outputs, _outputs_for_regimes
    from mhekf_jax.core.models import get_model
    from mhekf_jax.core.params import live_regimes, resolve_regimes

    context = DEFAULT_CONTEXT if context is None else int(context)
    regimes = resolve_regimes(regimes)
    run_regimes = live_regimes(regimes, params)  # the nominal one alone if nothing switches
    report = None if run_regimes == regimes else regimes
    outputs = _check_outputs(outputs)
    boxes, scores, valid = stacked.boxes, stacked.scores, stacked.valid
    frames = boxes.shape[1]
    host = not memory.is_traced(boxes, scores, params, boxes0)
    if host and pad_frames:  # T to its bucket (`frame_bucket`); cut back to T below
        extra = frame_bucket(frames) - frames
        boxes, scores, valid = (
            pad_slots(np.asarray(a), extra, axis=1) for a in (boxes, scores, valid)
        )
    if host:
        q, t, m = boxes.shape[:3]
        one = memory.track_memory(
            t, bucket_size(m), capacity=int(capacity), context=context,
            outputs=_outputs_for_regimes(outputs, report), has_init=has_init,
            model=get_model(model), n_scan=int(n_scan), dtype=jnp.result_type(params.dt),
            regimes=len(regimes), computed_regimes=len(run_regimes),
        )  # fmt: skip
        memory.check_memory(memory.scaled(one, q, "track_many", f"{q} queries"))
    out = _track_many(
        jnp.asarray(boxes),
        jnp.asarray(scores),
        jnp.asarray(valid),
        params,
        boxes0,
        image_size=tuple(stacked.image_size),
        capacity=int(capacity),
        assoc=assoc,
        model=get_model(model),
        outputs=outputs,
        n_scan=int(n_scan),
        params_axis=params_axis,
        has_init=has_init,
        context=context,
        regimes=run_regimes,
        report_regimes=report,
    )
    return trim_frames(out, frames, axis=1) if boxes.shape[1] > frames else out


def unstack(track: Track, stacked: MultiDetections) -> list[Track]:
    """Per-query tracks of `track_many`, each cropped to its query's own frames.

    Example:
        >>> import mhekf_jax as mk
        >>> d, gt = mk.synthetic.make_scenario("easy", seed=0, num_frames=20)
        >>> s = stack_detections([d, d.slice_frames(0, 5)])
        >>> out = track_many(s, capacity=4, init_boxes=np.stack([gt[0], gt[0]]))
        >>> [t.tracking.shape for t in unstack(out, s)]
        [(20,), (5,)]
    """
    return [
        jax.tree.map(lambda a, i=i, t=t: a[i, :t], track) for i, t in enumerate(stacked.num_frames)
    ]


# -- files --------------------------------------------------------------------------------------


def save_multi_detections(stacked: MultiDetections, path: str | os.PathLike) -> Path:
    """Write a multi-query detections ``.npz`` atomically and return its path.

    Example:
        >>> import tempfile
        >>> d = Detections.from_frames([([[5, 5, 2, 2]], [0.9])], image_size=(20, 20))
        >>> s = stack_detections([d, d], queries=["cat", "dog"])
        >>> p = save_multi_detections(s, Path(tempfile.mkdtemp()) / "q.npz")
        >>> load_multi_detections(p).queries
        ('cat', 'dog')
    """
    from mhekf_jax.io import atomic_open

    path = Path(path)
    with atomic_open(path, "wb") as f:
        np.savez_compressed(
            f,
            boxes=np.asarray(stacked.boxes, np.float64),
            scores=np.asarray(stacked.scores, np.float64),
            valid=np.asarray(stacked.valid, bool),
            queries=np.asarray(stacked.queries, dtype=np.str_).reshape(-1),
            num_frames=np.asarray(stacked.num_frames, np.int64).reshape(-1),
            image_size=np.asarray(stacked.image_size, np.int64),
            fps=np.float64(stacked.fps),
            detector=np.str_(stacked.detector),
            kind=np.str_(KIND),
            format_version=np.int64(FORMAT_VERSION),
        )
    return path


def is_multi_query_file(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a multi-query ``.npz`` (as `save_multi_detections` writes)."""
    path = Path(path)
    if path.suffix.lower() != ".npz" or not path.is_file():
        return False
    try:
        with np.load(path, allow_pickle=False) as z:
            return "kind" in z.files and str(z["kind"]) == KIND
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, AttributeError):
        return False


def load_multi_detections(path: str | os.PathLike, **single_kwargs) -> MultiDetections:
    """Read a multi-query ``.npz``; any other detections file is read as one query (Q = 1).

    Args:
        path: the file.
        **single_kwargs: passed to `mhekf_jax.io.load_detections` for a single-query file
            (``image_size``, ``fps``, ``query``, ...).

    Raises:
        FileNotFoundError: no such file.
        ValueError: bad content, naming the file, the query, the frame and the field.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(2, "detections file not found", str(path))
    if not is_multi_query_file(path):
        from mhekf_jax.io import load_detections

        d = load_detections(path, **single_kwargs)
        return stack_detections([d])
    with np.load(path, allow_pickle=False) as z:
        missing = [k for k in _KEYS if k not in z.files]
        if missing:
            raise ValueError(f"{path}: missing array(s) {missing}; not a multi-query file")
        data = {k: z[k] for k in _KEYS}
    if int(data["format_version"]) > FORMAT_VERSION:
        raise ValueError(
            f"{path}: format_version {int(data['format_version'])} is newer than "
            f"this reader ({FORMAT_VERSION})"
        )
    boxes, scores, valid = data["boxes"], data["scores"], data["valid"].astype(bool)
    queries = tuple(str(q) for q in data["queries"].reshape(-1))
    lengths = tuple(int(t) for t in data["num_frames"].reshape(-1))
    q = len(queries)
    if not (
        boxes.ndim == 4
        and boxes.shape[-1] == 4
        and boxes.shape[0] == q
        and scores.shape == valid.shape == boxes.shape[:3]
        and len(lengths) == q
    ):
        raise ValueError(
            f"{path}: arrays 'boxes' {list(boxes.shape)}, 'scores' {list(scores.shape)}, "
            f"'valid' {list(valid.shape)}, {q} queries, {len(lengths)} lengths: expected "
            f"[Q, T, M, 4], [Q, T, M], [Q, T, M], Q, Q"
        )
    image_size = tuple(int(v) for v in data["image_size"].tolist())
    fps, detector = float(data["fps"]), str(data["detector"])
    t_len = boxes.shape[1]
    per = []
    for i, name in enumerate(queries):
        if not 0 <= lengths[i] <= t_len:
            raise ValueError(f"{path}: query {name!r}: num_frames {lengths[i]} not in [0, {t_len}]")
        if valid[i, lengths[i] :].any():
            raise ValueError(
                f"{path}: query {name!r}: valid detections after its num_frames = {lengths[i]}"
            )
        try:
            per.append(
                Detections.from_arrays(
                    boxes[i, : lengths[i]],
                    scores[i, : lengths[i]],
                    valid[i, : lengths[i]],
                    image_size=image_size,
                    fps=fps,
                    query=name,
                    detector=detector,
                )
            )
        except ValueError as e:
            raise ValueError(f"{path}: query {name!r}: {e}") from None
    out = stack_detections(per, queries)
    if out.boxes.shape[1:3] != boxes.shape[1:3]:  # keep the file's padding (shapes, caches)
        b, s, v, _ = pad_arrays(per, t_len, boxes.shape[2])
        out = dataclasses.replace(out, boxes=b, scores=s, valid=v)
    return out
