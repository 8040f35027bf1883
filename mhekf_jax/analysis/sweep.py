"""Parameter sweeps: the filter and its metrics for many settings as one compiled computation.

`sweep` runs the MHEKF for every setting of a grid (the full product of field -> values, via
`mhekf_jax.grid_params`, or any batched `Params`) on one or several sequences and scores each
run with `mhekf_jax.eval.metrics.compute`, all inside one ``jax.jit`` of a doubly vmapped function
(settings x sequences). Only the metrics leave the device: the per-frame hypothesis arrays of
a setting are never kept (the metrics are computed inside the vmapped function, so XLA drops
every output of the scan but the MAP box and the tracking flag).

Memory is bounded by chunking the settings axis: chunks of ``chunk_size`` settings run one
after another through the same compiled executable (the last chunk is padded by repeating
its last setting, so it reuses the compilation). Several sequences are padded to a common T
(frames with no detection, excluded from the metrics) and M (padding slots, which SPEC §1
guarantees change nothing) and vmapped over as well; their metrics are averaged with equal
weight per sequence.

Scale-out: each chunk's settings axis is sharded over all devices (``jax.devices()``, or the
``devices=`` given) with a 1-D `jax.sharding.Mesh` and ``NamedSharding(mesh, P("settings"))``;
the sequences are replicated. The same call therefore uses every GPU or TPU core of a machine,
or of a multi-host cluster (the inputs are built with `jax.make_array_from_callback`, the
results gathered with ``process_allgather``). On CPU, ``XLA_FLAGS=
--xla_force_host_platform_device_count=4`` makes four devices to test it.

``mhekf_jax.sweep`` is the function `sweep`; `SweepResult` and the helpers live in this
module, ``mhekf_jax.analysis.sweep``.

Example:
    >>> import mhekf_jax as mk
    >>> from mhekf_jax.analysis.sweep import sweep
    >>> dets, gt = mk.synthetic.make_scenario("clutter", seed=0, num_frames=30)
    >>> res = sweep(dets, gt, {"meas_std_pos": [4.0, 8.0], "gate": [16.0, float("inf")]},
    ...             capacity=8, init_box=gt[0])
    >>> len(res), res.auc.shape
    (4, (4,))
    >>> sorted(res.best())
    ['auc', 'frames_lost', 'index', 'mean_iou', 'precision20', 'setting']
"""

from __future__ import annotations

import collections
import csv
import dataclasses
import functools
import io
import math
import time
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from mhekf_jax.core import memory
from mhekf_jax.core.detections import Detections, bucket_size, frame_bucket
from mhekf_jax.core.filter import DEFAULT_CONTEXT
from mhekf_jax.core.params import Params, grid_params, live_regimes, resolve_regimes
from mhekf_jax.core.toplevel import CPU_COMPILER_OPTIONS, program_store
from mhekf_jax.eval import metrics
from mhekf_jax.progress import Bar

__all__ = ["METRICS", "SweepCase", "SweepResult", "single_target", "sweep"]

METRICS = ("auc", "precision20", "mean_iou", "frames_lost")
"""The per-setting scores of a `SweepResult` (its fields of the same names)."""

EVIDENCE = "log_evidence"
"""The label-free score of a `SweepResult`: the mean over the counted frames (those with
ground truth) of `Track.frame_log_evidence` E_t, the evidence of every object (docs/DESIGN.md,
"The frame's evidence"); ``best("log_evidence")``."""


class SweepCase(NamedTuple):
    """One sequence of a sweep: its detections, ground truth [T, 4] and optional init box."""

    dets: Detections
    gt: np.ndarray
    init_box: Any = None


def single_target(dets: Detections, gt, *, crop: bool = True) -> SweepCase:
    """The single-object protocol: init at the first ground-truth box, on the frames it spans.

    Args:
        dets: the sequence's detections (every detection of a frame is a measurement).
        gt: [T, 4] cxcywh ground truth of the target, NaN where absent.
        crop: keep only the frames from the first to the last ground-truth frame.

    Returns:
        A `SweepCase` whose ``init_box`` is the first ground-truth box.

    Example:
        >>> import mhekf_jax as mk
        >>> d, g = mk.synthetic.make_scenario("easy", seed=0, num_frames=10)
        >>> g[:3] = np.nan
        >>> case = single_target(d, g)
        >>> case.dets.num_frames, bool((case.init_box == g[3]).all())
        (7, True)
    """
    gt = np.asarray(gt, dtype=np.float64)
    if gt.shape != (dets.num_frames, 4):
        raise ValueError(f"gt must be [T, 4] = {[dets.num_frames, 4]}, got {list(gt.shape)}")
    present = np.flatnonzero(np.isfinite(gt).all(-1))
    if present.size == 0:
        raise ValueError("the ground truth has no frame with the target")
    a, b = (int(present[0]), int(present[-1]) + 1) if crop else (int(present[0]), len(gt))
    if not crop and a > 0:
        raise ValueError("without crop the target must be present in frame 0 (the init frame)")
    return SweepCase(dets.slice_frames(a, b), gt[a:b], gt[a].copy())


@dataclasses.dataclass(frozen=True)
class SweepResult:
    """Per-setting metrics of a sweep.

    Attributes:
        settings: one dict per setting: the swept field -> value.
        params: the batched `Params` [N] that was run.
        auc, precision20, mean_iou, frames_lost: [N] metrics, averaged over the sequences.
        per_sequence: metric name -> [N, S] array, one column per sequence (``METRICS`` and
            ``"log_evidence"``).
        timing: seconds and sizes: ``compile_s`` (0-ish when ``cached_executable``), ``run_s``,
            ``total_s`` (everything, input preparation included), ``num_settings``,
            ``num_sequences``, ``num_frames``, ``max_detections``, ``chunk_size``,
            ``num_chunks``, ``num_devices``, ``backend``.
    """

    settings: list[dict]
    params: Params
    auc: np.ndarray
    precision20: np.ndarray
    mean_iou: np.ndarray
    frames_lost: np.ndarray
    per_sequence: dict[str, np.ndarray]
    timing: dict[str, Any]
    log_evidence: np.ndarray | None = None  # [N] Σ_t E_t / T, averaged over the sequences

    def __len__(self) -> int:
        return len(self.settings)

    @property
    def fields(self) -> list[str]:
        """The swept field names, in grid order."""
        return list(self.settings[0]) if self.settings else []

    def metric(self, name: str) -> np.ndarray:
        """The per-setting values of one of `METRICS` or ``"log_evidence"`` (ValueError
        for another name)."""
        if name == EVIDENCE and self.log_evidence is not None:
            return self.log_evidence
        if name not in METRICS:
            raise ValueError(f"unknown metric {name!r}; metrics: {', '.join(METRICS)}")
        return getattr(self, name)

    def best(self, metric: str = "auc") -> dict[str, Any]:
        """The best setting by ``metric`` (lowest for ``frames_lost``, else highest).

        ``metric="log_evidence"`` ranks without labels, by the evidence of every object
        (`EVIDENCE`). Returns ``{"index", "setting", "auc", "precision20", "mean_iou",
        "frames_lost"}``; ties go to the first setting.
        """
        values = self.metric(metric)
        score = -values if metric == "frames_lost" else values
        i = int(np.nanargmax(score))
        return {
            "index": i,
            "setting": dict(self.settings[i]),
            **{m: float(self.metric(m)[i]) for m in METRICS},
        }

    def rows(self, sort_by: str | None = "auc", top: int | None = None) -> list[dict]:
        """Table rows (setting fields + metrics), best first by ``sort_by`` (None: grid order)."""
        order = np.arange(len(self))
        if sort_by is not None:
            v = self.metric(sort_by)
            key = v if sort_by == "frames_lost" else -v
            order = np.argsort(np.where(np.isnan(key), np.inf, key), kind="stable")
        if top is not None:
            order = order[:top]
        return [
            {**self.settings[i], **{m: float(self.metric(m)[i]) for m in METRICS}} for i in order
        ]

    def to_table(
        self, fmt: str = "markdown", sort_by: str | None = "auc", top: int | None = None
    ) -> str:
        """The results as a markdown (``fmt="markdown"``) or CSV (``fmt="csv"``) table.

        Example:
            >>> r = SweepResult([{"gate": 9.0}], None, *(np.array([v]) for v in (.5, .6, .4, 2)),
            ...                 {}, {})
            >>> print(r.to_table())
            | gate | auc | precision20 | mean_iou | frames_lost |
            |---|---|---|---|---|
            | 9 | 0.5000 | 0.6000 | 0.4000 | 2 |
        """
        rows = self.rows(sort_by, top)
        cols = [*self.fields, *METRICS]
        if fmt == "csv":
            buf = io.StringIO()
            w = csv.DictWriter(buf, fieldnames=cols, lineterminator="\n")
            w.writeheader()
            w.writerows(rows)
            return buf.getvalue()
        if fmt != "markdown":
            raise ValueError(f"fmt must be 'markdown' or 'csv', got {fmt!r}")

        def cell(k, v):
            if k in METRICS and k != "frames_lost":
                return f"{v:.4f}"
            return f"{v:g}" if isinstance(v, float) else str(v)

        lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
        lines += ["| " + " | ".join(cell(k, r[k]) for k in cols) + " |" for r in rows]
        return "\n".join(lines)

    def pivot(self, axis1: str, axis2: str, metric: str = "auc"):
        """The best ``metric`` over all other fields for each (axis1, axis2) pair.

        Returns ``(values1, values2, table [len(values1), len(values2)])``, NaN where a pair
        does not occur; "best" is max (min for ``frames_lost``).
        """
        for a in (axis1, axis2):
            if a not in self.fields:
                raise ValueError(f"axis {a!r} is not a swept field; fields: {self.fields}")
        if axis1 == axis2:
            raise ValueError("the two heatmap axes must differ")
        v1 = sorted({s[axis1] for s in self.settings})
        v2 = sorted({s[axis2] for s in self.settings})
        lower = metric == "frames_lost"
        table = np.full((len(v1), len(v2)), np.nan)
        values = self.metric(metric)
        for s, v in zip(self.settings, values, strict=True):
            i, j = v1.index(s[axis1]), v2.index(s[axis2])
            old = table[i, j]
            if np.isnan(old) or (v < old if lower else v > old):
                table[i, j] = v
        return v1, v2, table


# -- inputs ----------------------------------------------------------------------------------


def _cases(dets, gt, init_box) -> list[SweepCase]:
    if isinstance(dets, Detections):
        if gt is None:
            raise ValueError("gt is required with a single Detections")
        return [SweepCase(dets, gt, init_box)]
    if gt is not None or init_box is not None:
        raise ValueError(
            "with several sequences pass a list of (dets, gt, init_box) and gt=None, init_box=None"
        )
    cases = []
    for k, item in enumerate(dets):
        try:
            d, g, b = item
        except (TypeError, ValueError):
            raise ValueError(f"sequence {k}: expected a (dets, gt, init_box) triple") from None
        if not isinstance(d, Detections):
            raise TypeError(f"sequence {k}: dets must be a Detections, got {type(d).__name__}")
        cases.append(SweepCase(d, g, b))
    if not cases:
        raise ValueError("no sequences to sweep")
    return cases


def _check_case(k: int, case: SweepCase):
    if case.dets.num_frames == 0:
        raise ValueError(f"sequence {k} has no frames: nothing to sweep")
    gt = np.asarray(case.gt, dtype=np.float64)
    if gt.shape != (case.dets.num_frames, 4):
        raise ValueError(
            f"sequence {k}: gt must be [T, 4] = {[case.dets.num_frames, 4]}, got {list(gt.shape)}"
        )
    if not np.isfinite(gt).all(-1).any():
        raise ValueError(f"sequence {k}: the ground truth has no frame with the target")
    box = None
    if case.init_box is not None:
        box = np.asarray(case.init_box, dtype=np.float64)
        if box.shape != (4,) or not np.isfinite(box).all() or (box[2:] < 0).any():
            raise ValueError(f"sequence {k}: init_box must be a finite (cx, cy, w, h) box")
    return gt, box


def _padded(cases: list[SweepCase], pad_frames: bool = False):
    """Stack sequences padded to common T and M: boxes, scores, valid, gt, counted, init,
    and the embeddings [S, T, M, D] when the sequences carry them (all or none must). T is
    the longest sequence's, or its `frame_bucket` with ``pad_frames``."""
    checked = [_check_case(k, c) for k, c in enumerate(cases)]
    has_init = {b is not None for _, b in checked}
    if len(has_init) > 1:
        raise ValueError("either every sequence has an init_box or none has")
    t_max = max(c.dets.num_frames for c in cases)
    if pad_frames:
        t_max = frame_bucket(t_max)
    m_max = bucket_size(max(max(c.dets.max_detections for c in cases), 1))
    s = len(cases)
    boxes = np.zeros((s, t_max, m_max, 4))
    scores = np.zeros((s, t_max, m_max))
    valid = np.zeros((s, t_max, m_max), bool)
    gt = np.full((s, t_max, 4), np.nan)
    counted = np.zeros((s, t_max), bool)
    init = np.zeros((s, 4))
    with_emb = {c.dets.embeddings is not None for c in cases}
    if len(with_emb) > 1:
        raise ValueError("either every sequence has embeddings or none has")
    emb = None
    if with_emb.pop():
        dims = {c.dets.embeddings.shape[-1] for c in cases}
        if len(dims) > 1:
            raise ValueError(f"the sequences' embeddings differ in length: {sorted(dims)}")
        emb = np.zeros((s, t_max, m_max, dims.pop()))
    for k, (c, (g, b)) in enumerate(zip(cases, checked, strict=True)):
        t, m = c.dets.num_frames, c.dets.max_detections
        if emb is not None:
            emb[k, :t, :m] = c.dets.embeddings
        boxes[k, :t, :m] = c.dets.boxes
        scores[k, :t, :m] = c.dets.scores
        valid[k, :t, :m] = c.dets.valid
        gt[k, :t] = g
        counted[k, :t] = True
        if b is not None:
            init[k] = b
    arrays = (boxes, scores, valid, gt, counted, init) + (() if emb is None else (emb,))
    return arrays, has_init.pop()


def _batched_params(grid, base: Params | None, image_size, fps=None) -> tuple[Params, list[dict]]:
    if isinstance(grid, Params):
        shapes = {jnp.shape(v) for v in grid}
        if len(shapes) != 1 or len(next(iter(shapes))) != 1:
            raise ValueError("a Params grid must be batched: every field of shape [N]")
        n = next(iter(shapes))[0]
        host = {k: np.asarray(v) for k, v in grid._asdict().items()}
        varying = [k for k, v in host.items() if n and not np.all(v == v[0])] or ["dt"]
        settings = [{k: float(host[k][i]) for k in varying} for i in range(n)]
        return grid, settings
    if not isinstance(grid, Mapping):
        raise TypeError("grid must map Params field names to value lists, or be a batched Params")
    for k, v in grid.items():
        if isinstance(v, str) or not isinstance(v, Sequence | np.ndarray) or len(v) == 0:
            raise ValueError(f"grid field {k!r} must be a non-empty list of values")
    base = Params.default(image_size, fps=fps) if base is None else base
    batched, settings = grid_params(base, grid)
    settings = [{k: float(v) for k, v in s.items()} for s in settings]
    return batched, settings


# -- the compiled computation ----------------------------------------------------------------


def _chunk_metrics(
    params,
    boxes,
    scores,
    valid,
    gt,
    counted,
    init,
    emb=None,
    *,
    capacity,
    assoc,
    model,
    has_init,
    context,
    regimes=None,
):
    """Metrics [C, S] of C settings on S padded sequences (one device's share of a chunk),
    and the evidence Σ_t E_t / T [C, S]."""
    from mhekf_jax.core.filter import track

    image_size = (1, 1)  # unused: params are always given

    def one(p, b, s, v, g, c, ib, e=None):
        d = Detections(b, s, v, image_size, embeddings=e)
        out = track(
            d,
            p,
            capacity=capacity,
            assoc=assoc,
            model=model,
            init_box=ib if has_init else None,
            context=context,
            regimes=regimes,
            outputs=("map_box", "tracking", "frame_log_evidence"),
        )
        # over the counted frames only (padding frames would add the context objects' misses)
        ev = jnp.sum(jnp.where(c, out.frame_log_evidence, 0.0)) / jnp.maximum(jnp.sum(c), 1)
        return metrics.compute(out.map_box, g, valid=c, tracking=out.tracking), ev

    args = (boxes, scores, valid, gt, counted, init) + (() if emb is None else (emb,))
    over_seqs = jax.vmap(one, in_axes=(None,) + (0,) * len(args))
    return jax.vmap(over_seqs, in_axes=(0,) + (None,) * len(args))(params, *args)


def _shard_map(fun, mesh, in_specs, out_specs):
    """``jax.shard_map`` (``jax.experimental.shard_map`` before JAX 0.7), unchecked."""
    if hasattr(jax, "shard_map"):
        return jax.shard_map(
            fun, mesh=mesh, in_specs=in_specs, out_specs=out_specs, check_vma=False
        )
    from jax.experimental.shard_map import shard_map  # pragma: no cover - older JAX

    return shard_map(
        fun, mesh=mesh, in_specs=in_specs, out_specs=out_specs, check_rep=False
    )  # pragma: no cover


def _chunk_function(static, devices, num_data: int = 6):
    """One jitted computation: each device runs `_chunk_metrics` on its share of settings.

    ``shard_map`` rather than a sharded ``jit``: the settings are independent, so every device
    simply runs the whole filter on its own settings. Left to XLA's SPMD partitioner, the
    native top-k (a custom call it cannot split) would be fed all devices' rows, gathered,
    and run in full on every device.
    """
    mesh = Mesh(np.array(devices), ("settings",))
    body = functools.partial(_chunk_metrics, **static)
    specs = (P("settings"),) + (P(),) * num_data
    return jax.jit(_shard_map(body, mesh, specs, P("settings")))


_EXECUTABLES: collections.OrderedDict = collections.OrderedDict()
_MAX_EXECUTABLES = 8

# XLA:CPU's older elemental code generator (`mhekf_jax.core.toplevel.CPU_COMPILER_OPTIONS`):
# on the filter's many small fusions, vmapped over settings, it runs faster and compiles
# faster than the default MLIR emitters (benchmarks/results/bench_sweep.md, "compiler
# option"). Given to the sweep's own ahead-of-time compile only, so nothing else in the
# process changes. A jaxlib without the option compiles with defaults. Not the light options
# of `mhekf_jax.core.toplevel` (level 1): on a 256-setting sweep at K = 16 they compiled in
# 0.71x the time but ran 1.25x as long per setting-frame (two runs each, by hand, 2026-12-22).


def _compiled(params, data, static, devices):
    """The compiled chunk function for these shapes, devices and statics (LRU-cached).

    Compiling ahead of time gives the compile time apart from the run time; the cache makes
    a repeated sweep of the same shapes (another grid of the same size) compile nothing.
    """
    leaves = jax.tree.leaves((params, data))
    key = (
        tuple((x.shape, str(x.dtype)) for x in leaves),
        tuple(sorted(static.items(), key=lambda kv: kv[0])),
        tuple(d.id for d in devices),
        jax.config.jax_enable_x64,
    )
    hit = _EXECUTABLES.get(key)
    if hit is not None:
        _EXECUTABLES.move_to_end(key)
        return hit, True
    jitted = _chunk_function(static, devices, len(data))
    exe = _from_store(jitted, params, data, static, devices)
    if exe is None:
        exe = _compile(jitted.lower(params, *data), devices)
    _EXECUTABLES[key] = exe
    while len(_EXECUTABLES) > _MAX_EXECUTABLES:
        _EXECUTABLES.popitem(last=False)
    return exe, False


def _compile(lowered, devices):
    """``lowered`` compiled with `CPU_COMPILER_OPTIONS` on CPU devices (defaults elsewhere, or
    where the XLA no longer knows the option)."""
    if all(d.platform == "cpu" for d in devices):
        try:
            return lowered.compile(compiler_options=CPU_COMPILER_OPTIONS)
        except jax.errors.JaxRuntimeError as e:  # an XLA that no longer knows the option
            if "compile option" not in str(e):
                raise
    return lowered.compile()


class _Stored(NamedTuple):
    """A stored chunk program compiled for these shapes, called as the chunk function's own
    compiled one is (``exe(params, *data)``): the leaves in, the output's structure out."""

    exe: Any
    out_tree: Any

    def __call__(self, *args):
        return jax.tree.unflatten(self.out_tree, self.exe(*jax.tree.leaves(args)))

    def as_text(self):
        return self.exe.as_text()


def _from_store(jitted, params, data, static, devices):
    """The chunk program ``jitted`` (`_chunk_function`'s) through the installed program store
    (`mhekf_jax.core.toplevel.use_program_store`; the ``mhekf`` command installs one, issue 24
    item 3), compiled: a process that finds it neither traces nor lowers the filter, and its
    compile is then in the persistent compilation cache. The store keys it on the shapes, the
    statics, the number of devices and how the arrays are split over them. None without a
    store, with several processes or off the CPU, or when the store cannot keep it: the
    caller then lowers the chunk function itself, as it does when the stored program
    cannot be lowered or compiled here. The same program either way (the store exports the
    same jitted function on the same inputs)."""
    store = program_store()
    cpu = jax.default_backend() == "cpu" and all(d.platform == "cpu" for d in devices)
    if store is None or jax.process_count() > 1 or not cpu:  # (an export is for the default)
        return None
    args = (params, *data)
    got = store.exported(_chunk_metrics, jitted, args, static, CPU_COMPILER_OPTIONS)
    if got is None:
        return None
    exported, out_tree = got
    leaves = jax.tree.leaves(args)
    by_setting = NamedSharding(Mesh(np.array(devices), ("settings",)), P("settings"))
    call = jax.jit(
        exported.call,
        in_shardings=tuple(x.sharding for x in leaves),
        out_shardings=by_setting,  # every output is split as the settings are
    )
    try:
        return _Stored(_compile(call.lower(*leaves), devices), out_tree)
    except Exception:  # noqa: BLE001 - a program the store cannot run: the usual way
        return None


def _global_array(host: np.ndarray, sharding) -> jax.Array:
    """A global array from a host array every process holds (works multi-host)."""
    return jax.make_array_from_callback(host.shape, sharding, lambda idx: host[idx])


def _to_host(x: jax.Array) -> np.ndarray:
    if x.is_fully_addressable:
        return np.asarray(x)
    from jax.experimental import multihost_utils

    return np.asarray(multihost_utils.process_allgather(x, tiled=True))


def _check_memory(need, devices) -> None:
    """`memory.check_memory` of one chunk per device, the same decision on every process.

    Each process asks one of its own devices (another process's device cannot be asked); with
    several processes the smallest free memory of all is used, gathered with
    ``process_allgather``, so that no process raises while the others go on into the
    collectives of the sweep and wait for it.
    """
    if not memory.worth_checking(need):  # the same on every process: no collective needed
        return
    mine = [d for d in devices if d.process_index == jax.process_index()]
    free = memory.available_memory(mine[0] if mine else None)
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        every = np.asarray(
            multihost_utils.process_allgather(np.int64(-1 if free is None else free))
        )
        known = every[every >= 0]
        free = int(known.min()) if known.size else None
    if free is not None:
        memory.check_memory(need, available=free)


def sweep(
    dets,
    gt=None,
    grid=None,
    *,
    capacity: int = 16,
    assoc: str = "pda",
    init_box=None,
    chunk_size: int = 2048,
    model=None,
    base: Params | None = None,
    devices: Sequence | None = None,
    context: int = DEFAULT_CONTEXT,
    progress: bool | None = None,
    regimes=None,
    pad_frames: bool = False,
) -> SweepResult:
    """Filter + metrics for every setting of ``grid`` as one compiled, vmapped computation.

    Args:
        dets: a `Detections`, or a list of ``(dets, gt, init_box)`` for several sequences
            (then ``gt`` and ``init_box`` stay None); every sequence has an init box or none.
        gt: [T, 4] cxcywh ground truth of a single ``dets`` (NaN where absent).
        grid: field name -> list of values (their full product over ``base``), or a batched
            `Params` [N].
        capacity: hypothesis slots (static).
        assoc: "pda" or "paper" (static).
        init_box: (cx, cy, w, h) at frame 0 for a single ``dets``.
        chunk_size: settings per compiled call (bounds memory); rounded up to a multiple of
            the number of devices.
        model: as for `mhekf_jax.track`.
        base: the Params the grid's fields replace (default
            ``Params.default(first sequence's image_size, fps=its fps)``).
        devices: devices to shard the settings over (default ``jax.devices()``).
        context: context objects K, as for `mhekf_jax.track` (static).
        regimes: the motion regimes, as for `mhekf_jax.track` (static; None: its default).
        progress: progress on stderr, counted in settings as each chunk's metrics reach the
            host, "compiling" shown first (`mhekf_jax.progress.Bar`): None, a bar only on a
            terminal; True, also a summary line elsewhere; False, nothing.
        pad_frames: run the frame axis at `mhekf_jax.core.detections.frame_bucket` of the
            longest sequence (at most 12.5 % more frames, 8 lengths in every doubling), so
            that sweeps of sequences of nearby lengths share one compiled program (this
            process's cache, and the persistent compilation cache where one is on). The
            frames added are empty and, like the frames that pad a shorter sequence to the
            longest, count in no metric; the metrics are the unpadded sweep's to float
            rounding (their sums run over a longer axis). Costs the added frames' run time,
            so off by default.

    Returns:
        A `SweepResult`; its metrics are averaged over the sequences. ``timing["num_frames"]``
        is the frames run (the longest sequence's, or its bucket).

    Raises:
        ValueError: bad grid, ground truth, init box or chunk size.
        mhekf_jax.core.memory.InsufficientMemoryError: (a `MemoryError`) one chunk would need
            more memory than a device has free (`mhekf_jax.core.memory.sweep_memory`): lower
            ``chunk_size``; raised before anything is allocated.
    """
    cases = _cases(dets, gt, init_box)
    if grid is None:
        raise ValueError("grid is required")
    t0 = time.perf_counter()
    params, settings = _batched_params(grid, base, cases[0].dets.image_size, cases[0].dets.fps)
    arrays, has_init = _padded(cases, bool(pad_frames))
    n = len(settings)
    if not isinstance(chunk_size, int | np.integer) or chunk_size < 1:
        raise ValueError(f"chunk_size must be a positive integer, got {chunk_size!r}")
    devices = list(jax.devices() if devices is None else devices)
    nd = len(devices)
    chunk = min(int(chunk_size), n)
    chunk = nd * math.ceil(chunk / nd)
    n_chunks = math.ceil(n / chunk)
    dtype = jnp.result_type(params.dt)
    # the nominal regime alone when no setting switches (SPEC mode): the same metrics
    regimes = live_regimes(resolve_regimes(regimes), params)
    need = memory.sweep_memory(
        arrays[0].shape[1], arrays[0].shape[2], settings=chunk // nd, sequences=len(cases),
        capacity=capacity, context=context, has_init=has_init, model=model,
        emb_dim=arrays[6].shape[-1] if len(arrays) > 6 else None,
        dtype=dtype, regimes=len(regimes),
    )  # fmt: skip
    _check_memory(need, devices)  # per device, before anything is allocated

    mesh = Mesh(np.array(devices), ("settings",))
    by_setting = NamedSharding(mesh, P("settings"))
    replicated = NamedSharding(mesh, P())
    host_params = {k: np.asarray(v) for k, v in params._asdict().items()}
    pad = n_chunks * chunk - n  # repeat the last setting: same shapes, same executable
    host_params = {k: np.concatenate([v, np.repeat(v[-1:], pad)]) for k, v in host_params.items()}
    fdt = np.dtype(dtype)
    boxes, scores, valid, gt_arr, counted, init = arrays[:6]
    data = [
        _global_array(boxes.astype(fdt), replicated),
        _global_array(scores.astype(fdt), replicated),
        _global_array(valid, replicated),
        _global_array(gt_arr.astype(fdt), replicated),
        _global_array(counted, replicated),
        _global_array(init.astype(fdt), replicated),
    ]
    if len(arrays) > 6:  # appearance embeddings
        data.append(_global_array(arrays[6].astype(fdt), replicated))
    static = dict(
        capacity=int(capacity), assoc=assoc, model=model, has_init=has_init,
        context=int(context), regimes=regimes,
    )  # fmt: skip

    def chunk_params(i):
        sl = slice(i * chunk, (i + 1) * chunk)
        return Params(**{k: _global_array(v[sl], by_setting) for k, v in host_params.items()})

    with Bar(n, "sweep (compiling)", unit="settings", progress=progress) as bar:
        t_compile = time.perf_counter()
        first = chunk_params(0)
        compiled, cached = _compiled(first, data, static, devices)
        compile_s = time.perf_counter() - t_compile
        bar.set_description("sweep")
        bar.restart_clock()
        t_run = time.perf_counter()
        outs = [compiled(chunk_params(i), *data) for i in range(n_chunks)]  # dispatched async
        host = []
        for i, o in enumerate(outs):
            host.append(jax.tree.map(_to_host, o))
            bar.update(min(chunk, n - i * chunk))
        run_s = time.perf_counter() - t_run
    per_seq = {
        m: np.concatenate([getattr(h[0], m) for h in host])[:n].astype(np.float64) for m in METRICS
    }
    per_seq[EVIDENCE] = np.concatenate([h[1] for h in host])[:n].astype(np.float64)
    means = {m: per_seq[m].mean(axis=1) for m in (*METRICS, EVIDENCE)}
    timing = dict(
        compile_s=compile_s,
        run_s=run_s,
        total_s=time.perf_counter() - t0,
        num_settings=n,
        num_sequences=len(cases),
        num_frames=int(boxes.shape[1]),
        max_detections=int(boxes.shape[2]),
        capacity=int(capacity),
        assoc=assoc,
        chunk_size=chunk,
        num_chunks=n_chunks,
        num_devices=nd,
        backend=devices[0].platform,
        cached_executable=cached,
    )
    return SweepResult(
        settings,
        params,
        means["auc"],
        means["precision20"],
        means["mean_iou"],
        means["frames_lost"],
        per_seq,
        timing,
        means[EVIDENCE],
    )
