"""Traced filter parameters (SPEC §5) as an array-only pytree, and the static configuration.

Every leaf of `Params` is a floating-point array, so `jax.vmap` can sweep any of them and
`jax.grad` can differentiate through all of them. Counts (`max_hypotheses`, `max_misses`)
are stored as floats too; ``inf`` means "no limit" (clipped to the capacity, or never reset).
A batched `Params` has a leading axis on every leaf.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np


class Params(NamedTuple):
    """The traced parameters of SPEC §5 (units: pixels and frames).

    Attributes:
        dt: time step between frames (frames).
        accel_std_pos: white-noise acceleration std of cx, cy (px / frame²).
        accel_std_size: white-noise acceleration std of w, h (px / frame²).
        meas_std_pos: measurement noise std of cx, cy (px).
        meas_std_size: measurement noise std of w, h (px).
        init_vel_std: prior std of the velocities at birth (px / frame).
        score_threshold: detections with score below this are unused.
        clutter_density: κ, density of false detections per px⁴ (default 1/(W·H)²).
        gate: Mahalanobis² gate of updated children (inf = no gating).
        max_hypotheses: top-k size after pruning, clipped to [1, capacity] (inf = capacity).
        prune_threshold: children of normalised weight below this are dropped (best is kept).
        max_misses: reset after this many consecutive predict-only frames of the MAP
            hypothesis (inf = never).
        appearance_weight: weight λ of the appearance term λ·cos(template_k, e_i) added to
            the log-weight of an updated child (0 = off, the default; only used when the
            detections carry embeddings, see `mhekf_jax.appearance`).
        template_rate: ρ of the template update normalise((1 − ρ)·template + ρ·ê_i).

    Example:
        >>> p = Params.default((640, 480)).replace(meas_std_pos=4.0)
        >>> float(p.meas_std_pos)
        4.0
    """

    dt: Any
    accel_std_pos: Any
    accel_std_size: Any
    meas_std_pos: Any
    meas_std_size: Any
    init_vel_std: Any
    score_threshold: Any
    clutter_density: Any
    gate: Any
    max_hypotheses: Any
    prune_threshold: Any
    max_misses: Any
    appearance_weight: Any
    template_rate: Any

    @classmethod
    def default(cls, image_size=(640, 480), dtype=None) -> Params:
        """Defaults scaled to the image diagonal D (D = 800 px for 640 x 480).

        accel_std_pos = D/400, accel_std_size = D/800, meas_std_pos = D/100,
        meas_std_size = D/50, init_vel_std = D/100, score_threshold = 0.3 (the paper's),
        clutter_density = 1/(W·H)², gate = inf, max_hypotheses = inf, prune_threshold = 1e-4,
        max_misses = inf, appearance_weight = 0 (off), template_rate = 0.1. dtype defaults to
        JAX's default float (float32 unless x64 is on).
        """
        w, h = (float(v) for v in image_size)
        if not (w > 0 and h > 0):
            raise ValueError(f"field 'image_size' must be positive, got {image_size!r}")
        d = math.hypot(w, h)
        values = dict(
            dt=1.0,
            accel_std_pos=d / 400,
            accel_std_size=d / 800,
            meas_std_pos=d / 100,
            meas_std_size=d / 50,
            init_vel_std=d / 100,
            score_threshold=0.3,
            clutter_density=1.0 / (w * h) ** 2,
            gate=math.inf,
            max_hypotheses=math.inf,
            prune_threshold=1e-4,
            max_misses=math.inf,
            appearance_weight=0.0,
            template_rate=0.1,
        )
        return cls.from_dict(values, dtype=dtype)

    @classmethod
    def from_dict(cls, values: Mapping[str, Any], dtype=None) -> Params:
        """Every field from ``values``; the appearance fields may be absent (older files)."""
        values = {**_OPTIONAL_DEFAULTS, **values}
        missing = set(cls._fields) - set(values)
        unknown = set(values) - set(cls._fields)
        if unknown:
            raise ValueError(f"unknown Params field(s) {sorted(unknown)}; known: {cls._fields}")
        if missing:
            raise ValueError(f"missing Params field(s) {sorted(missing)}")
        dtype = dtype or jnp.result_type(float)
        return cls(**{k: jnp.asarray(values[k], dtype=dtype) for k in cls._fields})

    def replace(self, **changes) -> Params:
        """A copy with some fields changed; values are cast to the dtype of the field."""
        unknown = set(changes) - set(self._fields)
        if unknown:
            raise ValueError(
                f"unknown Params field(s) {sorted(unknown)}; known: {list(self._fields)}"
            )
        cast = {}
        for k, v in changes.items():
            old = getattr(self, k)
            dt = getattr(old, "dtype", None)
            cast[k] = v if isinstance(v, jax.core.Tracer) else jnp.asarray(v, dtype=dt)
        return self._replace(**cast)

    def to_dict(self) -> dict[str, Any]:
        return {k: np.asarray(v).tolist() for k, v in self._asdict().items()}

    @property
    def batch_shape(self) -> tuple[int, ...]:
        return tuple(jnp.shape(self.dt))

    def stack(self, n: int) -> Params:
        """The same settings repeated n times along a new leading axis."""
        return jax.tree.map(lambda x: jnp.broadcast_to(x, (n, *jnp.shape(x))), self)


# Fields added after the first release: absent from older saved settings, filled in on load.
_OPTIONAL_DEFAULTS = {"appearance_weight": 0.0, "template_rate": 0.1}


def grid_params(base: Params, grid: Mapping[str, Sequence[float]]) -> tuple[Params, list[dict]]:
    """The full product of ``grid`` (field -> values) over ``base`` as a batched Params.

    Returns the batched Params (leading axis = number of settings) and the list of settings.

    Example:
        >>> p, s = grid_params(Params.default(), {"meas_std_pos": [2, 4], "gate": [9, 16]})
        >>> p.meas_std_pos.shape, s[1]
        ((4,), {'meas_std_pos': 2, 'gate': 16})
    """
    unknown = set(grid) - set(Params._fields)
    if unknown:
        raise ValueError(f"unknown Params field(s) in grid: {sorted(unknown)}")
    if any(jnp.ndim(v) != 0 for v in base):
        raise ValueError("grid_params needs an unbatched base Params")
    names = list(grid)
    settings = [
        dict(zip(names, combo, strict=True))
        for combo in itertools.product(*(list(grid[n]) for n in names))
    ]
    n = len(settings)
    leaves = {}
    for f in Params._fields:
        b = getattr(base, f)
        if f in grid:
            leaves[f] = jnp.asarray([s[f] for s in settings], dtype=b.dtype)
        else:
            leaves[f] = jnp.broadcast_to(b, (n,))
    return Params(**leaves), settings


ASSOC_MODES = ("pda", "paper")


TOPK_CHOICES = ("auto", "native", "xla")


@dataclasses.dataclass(frozen=True)
class FilterConfig:
    """Static configuration: changing any field recompiles (SPEC §5).

    Attributes:
        capacity: number of hypothesis slots H.
        assoc: "pda" (default) or "paper" branching (SPEC §3 step 3).
        model: a `mhekf_jax.core.models.Model` (None = constant velocity).
        n_scan: N-scan pruning depth N (0 = off, the default): after each frame only the
            hypotheses whose ancestor N frames back is the best hypothesis's survive
            (paper Fig. 4; see `mhekf_jax.core.hypotheses.n_scan_allowed`).
        topk: the top-k backend of the pruning (`mhekf_jax.core.topk`): ``"native"`` (the
            compiled CPU kernel, `mhekf_jax.native`), ``"xla"`` (``lax.top_k``) or ``"auto"``
            (default, from ``MHEKF_TOPK`` in `mhekf_jax.settings`), which becomes
            ``"native"`` where the kernel is installed and ``"xla"`` elsewhere. Both give the
            same result bit for bit.

    Example:
        >>> FilterConfig(16, topk="xla").topk
        'xla'
    """

    capacity: int = 64
    assoc: str = "pda"
    model: Any = None
    n_scan: int = 0
    topk: str = "auto"

    def __post_init__(self):
        if not isinstance(self.capacity, int | np.integer) or self.capacity < 1:
            raise ValueError(f"capacity must be a positive integer, got {self.capacity!r}")
        if self.assoc not in ASSOC_MODES:
            raise ValueError(f"assoc must be one of {ASSOC_MODES}, got {self.assoc!r}")
        if (
            isinstance(self.n_scan, bool)
            or not isinstance(self.n_scan, int | np.integer)
            or self.n_scan < 0
        ):
            raise ValueError(f"n_scan must be a non-negative integer, got {self.n_scan!r}")
        from mhekf_jax.core.models import get_model

        object.__setattr__(self, "model", get_model(self.model))
        object.__setattr__(self, "capacity", int(self.capacity))
        object.__setattr__(self, "n_scan", int(self.n_scan))
        object.__setattr__(self, "topk", resolve_topk(self.topk))


def resolve_topk(topk: str | None) -> str:
    """The concrete top-k backend (``"native"`` or ``"xla"``) for a requested one.

    ``"auto"`` (and None) take the default of `mhekf_jax.settings` (``MHEKF_TOPK``), then the
    native kernel where it is installed. ``"native"`` where it is not raises `ValueError`.
    """
    from mhekf_jax import native, settings

    source = "topk"
    if topk is None or topk == "auto":
        topk, source = settings.TOPK, "MHEKF_TOPK"
    if topk not in TOPK_CHOICES:
        raise ValueError(f"{source} must be one of {TOPK_CHOICES}, got {topk!r}")
    if topk == "auto":
        return "native" if native.available() else "xla"
    if topk == "native" and not native.available():
        raise ValueError(f"{source}='native' but {native.unavailable_reason()}")
    return topk
