"""Sequence-level choice of the noise: a grid of scalings in one vmapped scan, the best kept.

One fixed noise cannot fit cars, animals and walkers at 7 to 30 fps, but the sequence's own
evidence knows what it needs (issue 22). `track_adaptive` runs the filter once per setting of
a small grid of scalings of the process noise (``accel``: every ``accel_*`` standard
deviation times a), of the size's process noise on top of it (``size``: ``accel_*_size``
times s as well) and of the measurement noise (``meas``: every ``meas_*`` one times m), all
settings in one `jax.vmap` of `mhekf_jax.track` (one compilation, one scan), and keeps the
track of the setting with the largest summed evidence. Three rules (`EVIDENCES`):

* ``evidence="target"``: Σ_t log Z_t, `Track.log_evidence`,
  the target's own normaliser: the setting that best predicts the detections the target's
  hypotheses take (with context objects, after their belief-propagation messages have
  discounted the detections the other objects explain).
* ``evidence="frame"``: Σ_t E_t, `Track.frame_log_evidence`, the evidence of the target, the
  context objects and clutter together (docs/DESIGN.md, "The frame's evidence"), so a setting
  agile enough to hop onto another person is charged for that person's worse fit; but the
  scaling applies to every object, so the crowd's fit, not the target's, dominates the sum.
* ``evidence="blend"`` (the default, `DEFAULT_EVIDENCE`): Σ_t log Z_t + `FRAME_WEIGHT` ·
  Σ_t E_t, the target's evidence with the frame's at half weight: the target's fit decides,
  and a setting that buys it by spoiling the other objects' fit (a hop onto a neighbour) pays
  part of the price.

`benchmarks/eval_robust.py` scores the three ("adapt target", "adapt frame", "adapt blend")
beside the fixed configurations under leave-one-sequence-out cross-validation, which chose the
default rule (`DEFAULT_EVIDENCE`) on the default grid (`ACCEL` x `MEAS` x `SIZE`, 3 x 2 x 3 =
18 settings) for every one of its 22 sequences (the results file gives each sequence's choice).
``mode="weighted"`` instead reports the evidence-weighted average of the settings' MAP boxes
(the posterior over settings under a uniform prior, which is usually all but one-hot:
evidences differ by tens of nats).

It needs no labels: it is a filter option, not a fit to ground truth. `mhekf track` makes
this call by default for one target (``--no-adapt`` runs the filter once);
`mhekf_jax.analysis.objects.track_objects_adaptive` makes the same choice for every instance
by the frame's evidence (``mhekf track --all``).

Example:
    >>> import mhekf_jax as mk
    >>> dets, gt = mk.synthetic.make_scenario("clutter", seed=0, num_frames=40)
    >>> res = track_adaptive(dets, capacity=8, init_box=gt[0], accel=(0.5, 2.0), meas=(1.0,),
    ...                      size=(1.0, 4.0))
    >>> len(res.settings), res.track.map_box.shape
    (4, (40, 4))
    >>> sorted(res.setting)
    ['accel', 'meas', 'size']
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mhekf_jax.core import memory
from mhekf_jax.core.detections import Detections, bucket_size, trim_frames
from mhekf_jax.core.filter import DEFAULT_CONTEXT, _check_init_box, _check_init_embedding, track
from mhekf_jax.core.params import Params, resolve_regimes
from mhekf_jax.core.toplevel import TopLevel
from mhekf_jax.core.types import Track

__all__ = [
    "ACCEL",
    "DEFAULT_EVIDENCE",
    "EVIDENCES",
    "FRAME_WEIGHT",
    "MEAS",
    "SIZE",
    "Adaptive",
    "choose_setting",
    "rule_score",
    "scale_noise",
    "settings_grid",
    "track_adaptive",
]

ACCEL_FIELDS = ("accel_std_pos", "accel_std_size", "accel_rel_pos", "accel_rel_size")
"""The `Params` fields the ``accel`` multiplier scales (the process-noise stds)."""
SIZE_FIELDS = ("accel_std_size", "accel_rel_size")
"""The `Params` fields the ``size`` multiplier scales as well (the size's process noise)."""
MEAS_FIELDS = ("meas_std_pos", "meas_std_size", "meas_rel_pos", "meas_rel_size")
"""The `Params` fields the ``meas`` multiplier scales (the measurement-noise stds)."""

ACCEL = (0.25, 1.0, 4.0)
"""Default multipliers of the process-noise standard deviations in `track_adaptive`."""
MEAS = (1.0, 2.0)
"""Default multipliers of the measurement-noise standard deviations in `track_adaptive`.

None below 1: a measurement noise sharper than the calibrated one is what lets the target's
evidence prefer a hop onto another person whose detections fit tighter (the target's
evidence then grows by hundreds of nats while its IoU falls to near 0), and leave-one-
sequence-out cross-validation chose this grid over (0.5, 1, 2) for 21 of its 22 sequences
(`benchmarks/results/eval_robust.md`, "adapt target m(1 2)": mean IoU on the five real
sequences 0.506 against 0.485, overall 0.722 against 0.719)."""

SIZE = (1.0, 4.0, 16.0)
"""Default multipliers of the size's process-noise stds in `track_adaptive`, on top of
``accel`` (issue 22).

The grid scaled the size's process noise only with the position's, and a box whose size
changes fast (a dancer, a zooming object) lagged its own detections: on DAVIS breakdance
the track's height stayed 150 px above a detected 280 px. Leave-one-sequence-out
cross-validation chose this axis over none, (1, 4) and (1, 8)
(`benchmarks/results/eval_robust.md`, "adapt target m(1 2) s(1 4 16)": mean IoU over the 22
sequences 0.744 against 0.722 without it; the nine real trajectories 0.841 against 0.818; the
five real MOT15 sequences 0.497 against 0.506, TUD-Campus 0.519 against 0.574)."""

MODES = ("best", "weighted")
"""The choices of ``track_adaptive(mode=...)``."""

FRAME_WEIGHT = 0.5
"""The weight of Σ_t E_t in ``evidence="blend"`` (issue 22): chosen in a scratch run of weights
0 to 1 on the per-case evidence of every sequence of `benchmarks/eval_robust.py` at
capacities 16 and 64 (0.3 to 1 gained on the real sequences; 0.5 also kept the simulated
TUD-Stadtmitte at its fixed-default score), then scored there under leave-one-sequence-out."""

EVIDENCES = {
    "target": {"log_evidence": 1.0},
    "frame": {"frame_log_evidence": 1.0},
    "blend": {"log_evidence": 1.0, "frame_log_evidence": FRAME_WEIGHT},
}
"""The choices of ``track_adaptive(evidence=...)``: the `Track` fields each one sums over
frames, with their weights."""

DEFAULT_EVIDENCE = "blend"
"""``track_adaptive``'s default rule: the one leave-one-sequence-out cross-validation chose
for every one of its 22 sequences (`benchmarks/results/eval_robust.md`, eighth round, "adapt
blend m(1 2) s(1 4 16)": mean IoU 0.746 over the 22 against 0.744 for "target" and 0.737 for
"frame"; the five real MOT15 sequences 0.506 against 0.497, TUD-Campus 0.563 against 0.519,
PETS09-S2L1 0.426 against 0.390, ADL-Rundle-6 0.426 against 0.441)."""


def rule_score(sums: dict, evidence: str):
    """A rule of `EVIDENCES` applied to per-setting sums: Σ_f w_f · sums[f] (``sums`` maps a
    `Track` field to its [S] sums over frames).

    Example:
        >>> rule_score({"log_evidence": np.array([1.0]), "frame_log_evidence": np.array([4.0])},
        ...            "blend").tolist()
        [3.0]
    """
    return sum(w * np.asarray(sums[f], np.float64) for f, w in EVIDENCES[evidence].items())


class Adaptive(NamedTuple):
    """What `track_adaptive` returns.

    Attributes:
        track: the `Track` of the chosen setting (``mode="weighted"``: its ``map_box`` is the
            evidence-weighted average of the settings' MAP boxes on frames where all track).
        setting: the chosen setting, ``{"accel": a, "meas": m, "size": s}``.
        index: its index in ``settings``.
        settings: every setting of the grid, in order.
        log_evidence: [S] each setting's score under the rule (`rule_score`: Σ_t log Z_t,
            Σ_t E_t, or their blend).
        weights: [S] softmax of ``log_evidence``: the posterior over settings under a uniform
            prior for "target" and "frame"; for "blend", the same softmax of its score, a
            ranking rather than a posterior.
        params: the chosen `Params`.
        evidence: the rule that chose, a key of `EVIDENCES`.
    """

    track: Track
    setting: dict
    index: int
    settings: list[dict]
    log_evidence: np.ndarray
    weights: np.ndarray
    params: Params
    evidence: str = DEFAULT_EVIDENCE


def scale_noise(params: Params, accel, meas, size=1.0) -> Params:
    """``params`` with every process-noise std times ``accel``, the size's process-noise stds
    times ``size`` as well, and every measurement-noise std times ``meas`` (absolute and
    box-relative parts alike; scalars or arrays that broadcast).

    Example:
        >>> p = scale_noise(Params.default(), 2.0, 0.5, size=3.0)
        >>> float(p.accel_rel_pos / Params.default().accel_rel_pos)
        2.0
        >>> float(p.accel_rel_size / Params.default().accel_rel_size)
        6.0
    """
    accel, meas, size = jnp.asarray(accel), jnp.asarray(meas), jnp.asarray(size)

    def times(f, x):
        v = getattr(params, f)
        return v * x.astype(v.dtype)

    out = {f: times(f, accel) for f in ACCEL_FIELDS}
    out.update({f: out[f] * size.astype(out[f].dtype) for f in SIZE_FIELDS})
    out.update({f: times(f, meas) for f in MEAS_FIELDS})
    return params._replace(**out)


def choose_setting(log_evidence, settings: Sequence[dict]) -> tuple[int, np.ndarray]:
    """The rule of `track_adaptive`: the index of the setting with the largest summed
    evidence, and the posterior over settings (softmax of the evidence, uniform prior).

    Ties (a sequence without detections gives every setting the same evidence) go to the
    setting nearest the base noise (smallest |log a| + |log m| + |log s|, then the first); a
    non-finite evidence counts as −∞, and if no setting has a finite one the nearest to the
    base is kept with a uniform posterior. `benchmarks/robust.py` applies the same rule.

    Example:
        >>> grid = [{"accel": a, "meas": 1.0} for a in (0.25, 1.0, 4.0)]
        >>> choose_setting(np.array([-5.0, -5.0, -5.0]), grid)[0]  # a tie: the base noise
        1
        >>> choose_setting(np.array([-5.0, -9.0, -2.0]), grid)[0]
        2
    """
    ev = np.asarray(log_evidence, np.float64)
    ev = np.where(np.isfinite(ev), ev, -np.inf)
    dist = np.array(
        [sum(abs(math.log(s.get(k, 1.0))) for k in ("accel", "meas", "size")) for s in settings]
    )
    top = np.max(ev)
    tied = ev == top if np.isfinite(top) else np.ones(ev.shape, bool)
    i = int(np.flatnonzero(tied)[np.argmin(dist[tied])])
    if not np.isfinite(top):
        return i, np.full(ev.shape, 1.0 / ev.size)
    w = np.exp(ev - top)
    return i, w / w.sum()


def settings_grid(
    accel: Sequence[float] = ACCEL, meas: Sequence[float] = MEAS, size: Sequence[float] = SIZE
) -> list[dict]:
    """The settings of `track_adaptive`, ``{"accel": a, "meas": m, "size": s}`` for every
    a, m, s (a slowest, s fastest), checked positive and finite."""
    for name, values in (("accel", accel), ("meas", meas), ("size", size)):
        vals = [float(v) for v in values]
        if not vals or not all(np.isfinite(v) and v > 0 for v in vals):
            raise ValueError(
                f"{name} must be a non-empty list of positive multipliers, got {values!r}"
            )
    return [
        {"accel": float(a), "meas": float(m), "size": float(s)}
        for a, m, s in itertools.product(accel, meas, size)
    ]


def _vmapped_track(dets, batch, init_box, init_embedding, *, static):
    """`mhekf_jax.track` of ``dets`` under every setting of the batched ``batch``."""
    kw = dict(static)

    def one(p):
        return track(dets, p, init_box=init_box, init_embedding=init_embedding, **kw)

    return jax.vmap(one)(batch)


# top level, so that a call from the host compiles with the CPU options of the library's
# other top-level calls (`mhekf_jax.core.toplevel`)
_track_settings = TopLevel(
    _vmapped_track,
    light=lambda kw: dict(kw["static"]).get("context", DEFAULT_CONTEXT) > 0,
    static_argnames=("static",),
)


@jax.jit
def _pick(tree, i):
    """Setting i of every array of ``tree``: one program, not one per field."""
    return jax.tree.map(lambda x: x[i], tree)


def track_adaptive(
    dets: Detections,
    params: Params | None = None,
    *,
    accel: Sequence[float] = ACCEL,
    meas: Sequence[float] = MEAS,
    size: Sequence[float] = SIZE,
    mode: str = "best",
    evidence: str = DEFAULT_EVIDENCE,
    **track_kwargs,
) -> Adaptive:
    """Track with the noise scaling the sequence's own evidence prefers (see the module).

    Args:
        dets: the sequence's `Detections`.
        params: the base `Params` (default ``Params.default(dets.image_size, fps=dets.fps)``);
            unbatched.
        accel: multipliers of the process-noise stds (``accel_std_*``, ``accel_rel_*``).
        meas: multipliers of the measurement-noise stds (``meas_std_*``, ``meas_rel_*``).
        size: multipliers of the size's process-noise stds (``accel_std_size``,
            ``accel_rel_size``), on top of ``accel``; the grid is the full product,
            ``len(accel) * len(meas) * len(size)`` settings in one vmap.
        mode: "best" (the track of the setting with the largest evidence) or "weighted".
        evidence: what is summed over frames to compare settings, a key of `EVIDENCES`:
            "target" (log Z_t, the target alone), "frame" (E_t, every object) or "blend"
            (log Z_t + `FRAME_WEIGHT` · E_t; `DEFAULT_EVIDENCE`).
        **track_kwargs: passed to `mhekf_jax.track` (``capacity``, ``init_box``,
            ``context``, ``regimes``, ``outputs``, ...); ``pad_frames`` (as for `track`) pads
            the S settings' one run, and the evidences sum the T real frames (in float64 on
            the host, to float rounding the sums without padding: a near-tie may choose
            another setting).

    Returns:
        An `Adaptive`: the track, the chosen setting and every setting's evidence.

    Raises:
        mhekf_jax.core.memory.InsufficientMemoryError: the S settings together would not fit.
    """
    if not isinstance(dets, Detections):
        raise TypeError(f"dets must be a mhekf_jax.Detections, got {type(dets).__name__}")
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    if evidence not in EVIDENCES:
        raise ValueError(f"evidence must be one of {tuple(EVIDENCES)}, got {evidence!r}")
    fields = tuple(EVIDENCES[evidence])
    if params is None:
        params = Params.default(dets.image_size, fps=dets.fps)
    if params.batch_shape != ():
        raise ValueError("track_adaptive needs an unbatched Params")
    settings = settings_grid(accel, meas, size)
    n = len(settings)
    outputs = track_kwargs.pop("outputs", None)
    if outputs is not None:
        outputs = tuple([outputs] if isinstance(outputs, str) else outputs)
        outputs = tuple(dict.fromkeys((*outputs, *fields, "map_box", "tracking")))
    a = np.array([s["accel"] for s in settings])
    m = np.array([s["meas"] for s in settings])
    z = np.array([s["size"] for s in settings])
    batch = scale_noise(params.stack(n), a, m, z)
    regimes = resolve_regimes(track_kwargs.pop("regimes", None))
    frames, host = dets.num_frames, not memory.is_traced(dets.boxes, params)
    pad_frames = track_kwargs.pop("pad_frames", False)
    padded = host and pad_frames  # a caller's trace runs its own T
    if padded:
        dets = dets.padded_frames()  # T to its bucket (`frame_bucket`); cut back below
    if host:
        need = memory.track_memory(
            dets.num_frames, bucket_size(dets.max_detections),
            capacity=track_kwargs.get("capacity", 64),
            context=track_kwargs.get("context", DEFAULT_CONTEXT), outputs=outputs,
            model=track_kwargs.get("model"), n_scan=track_kwargs.get("n_scan", 0),
            emb_dim=None if dets.embeddings is None else dets.embeddings.shape[-1],
            has_init=track_kwargs.get("init_box") is not None, regimes=len(regimes),
            dtype=jnp.result_type(params.dt),
        )  # fmt: skip
        need = memory.scaled(need, n, "track_adaptive", f"{n} noise settings", shared_inputs=True)
        memory.check_memory(need)

    # checked here, with the plain call's errors: inside the jit below they are traced
    init_box = _check_init_box(track_kwargs.pop("init_box", None))
    init_embedding = _check_init_embedding(track_kwargs.pop("init_embedding", None), dets, init_box)
    static = tuple(sorted({**track_kwargs, "outputs": outputs, "regimes": regimes}.items()))
    outs = _track_settings(dets, batch, init_box, init_embedding, static=static)
    if padded:  # the T real frames, summed on the host: no program for each T
        sums = {f: np.asarray(getattr(outs, f))[:, :frames].sum(1, np.float64) for f in fields}
    else:
        sums = {f: np.asarray(jnp.sum(getattr(outs, f), axis=1), np.float64) for f in fields}
    ev = rule_score(sums, evidence)
    i, w = choose_setting(ev, settings)
    best, chosen = _pick((outs, batch), i)
    if padded:
        best = trim_frames(best, frames)
    if mode == "weighted":
        boxes = np.asarray(outs.map_box, np.float64)[:, :frames]  # [S, T, 4]
        all_track = np.asarray(outs.tracking)[:, :frames].all(0)
        avg = np.einsum("s,std->td", w, np.where(np.isfinite(boxes), boxes, 0.0))
        mixed = np.where(all_track[:, None], avg, np.asarray(best.map_box, np.float64))
        best = best._replace(map_box=jnp.asarray(mixed, best.map_box.dtype))
    return Adaptive(best, dict(settings[i]), i, settings, ev, w, chosen, evidence)
