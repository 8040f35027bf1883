"""Fixed-shape NamedTuples the filter passes around: hypotheses, one frame of input, outputs."""

from __future__ import annotations

from typing import Any, NamedTuple

from jaxtyping import Array, Bool, Float, Int


class FilterState(NamedTuple):
    """Hypothesis slots (SPEC §3). Empty slots have log_weight = -inf, mean 0, cov I.

    Slots are sorted by weight, best (MAP) in slot 0.

    ``cov`` is stored in the model's layout (`mhekf_jax.core.models.Model.layout`): full
    matrices [H, n, n] (``"dense"``), or the constant-velocity model's per-coordinate 2x2
    blocks [H, 4, 3], (a, b, c) of [[a, b], [b, c]] (``"blocks"``), or `detector_bias`'s 3x3
    blocks [H, 4, 6] (``"bias_blocks"``); ``model.to_dense`` (or
    `mhekf_jax.core.filter.state_covariances`) gives full matrices for any.

    ``ancestors[k, j]`` is the slot, j + 1 frames back, that slot k descends from (-1 before
    the slot's trajectory began, and for empty slots); its width is the static N-scan depth
    N of the `FilterConfig` (0 when N-scan pruning is off). ``None`` is read as width 0.

    ``template`` [H, D] is each slot's unit appearance template (zeros when unset: empty slots,
    and the ``init_box`` slot until its first update). It is present only when the detections
    carry embeddings (``None`` otherwise, so appearance-free runs are unchanged).
    """

    mean: Float[Array, "H n"]
    cov: Float[Array, "H n n"] | Float[Array, "H 4 3"]
    log_weight: Float[Array, " H"]
    misses: Int[Array, " H"]  # consecutive predict-only frames (SPEC §7)
    ancestors: Int[Array, "H N"] | None = None  # N-scan history, newest first
    template: Float[Array, "H D"] | None = None  # appearance templates (unit norm or zero)
    context: Any = None  # `mhekf_jax.core.context.ContextState` of K > 0 context objects
    regime: Int[Array, " H"] | None = None  # each slot's motion regime (None: R = 1)
    lost: Bool[Array, ""] | None = None  # the target was lost and is not yet born again


class Frame(NamedTuple):
    """The detections of one frame (a row of `Detections`)."""

    boxes: Float[Array, "M 4"]
    scores: Float[Array, " M"]
    valid: Bool[Array, " M"]
    embeddings: Float[Array, "M D"] | None = None  # appearance embeddings, if any


class Track(NamedTuple):
    """Per-frame outputs of SPEC §4; inside the scan the leading T axis is absent.

    Boxes are (cx, cy, w, h) pixels. On frames with no track, boxes and covariances are NaN,
    ``tracking`` is False, weights are 0 and ``parent``/``det_index`` are -1.

    Attributes:
        map_box: [T, 4] box of the best hypothesis (slot 0): the primary track.
        map_cov: [T, 4, 4] its covariance.
        mixture_box: [T, 4] weight-averaged box of all hypotheses.
        mixture_cov: [T, 4, 4] moment-matched covariance of the mixture.
        tracking: [T] whether any hypothesis is alive after the frame.
        n_active: [T] number of live hypotheses.
        weights: [T, H] hypothesis weights (sum to 1 on tracking frames), best first.
        parent: [T, H] slot of the previous frame each survivor came from (-1: born or init).
        det_index: [T, H] detection slot the survivor was updated with (-1: predict-only).
        log_evidence: [T] Z_t, log normaliser of the frame's children (0 on birth/init frames
            and frames with no track); its sum is the sequence's log evidence.
        context_box: [T, K, 4] boxes of the K context objects (the other instances; NaN for
            empty slots), None without context objects (docs/DESIGN.md, "Other instances").
        context_exist: [T, K] their existence probabilities (0 for empty slots), or None.
        context_age: [T, K] frames since the object in slot j was born (0 on its birth frame,
            −1 for empty slots), or None: a slot reused after a deletion restarts at 0, so
            ``age == 0`` marks every new object (`mhekf_jax.track_objects` numbers them).
        context_det: [T, K] the detection slot each context object took that frame (its
            update, or the detection it was born from; −1: missed or empty), or None.
        regime_prob: [T, R] posterior probability of each motion regime (the summed weights
            of the slots in it; 0 on frames with no track), None with one regime
            (docs/DESIGN.md, "Motion regimes").
        frame_log_evidence: [T] E_t, the log-likelihood of the frame's used detections under
            the target, the context objects and clutter (the Bethe approximation at the
            belief-propagation messages; docs/DESIGN.md, "The frame's evidence"); its sum is
            what `fit`'s unlabelled objective and `sweep`'s ``log_evidence`` ranking compare
            (`track_adaptive` compares Σ log Z_t + 0.5 Σ E_t by default, Σ log Z_t or Σ E_t
            with ``evidence="target"`` or ``"frame"``; `track_objects_adaptive` Σ E_t).
        lost: [T] the target is lost: the frame of a ``max_coast`` or ``max_misses`` reset and
            the frames without track after it, until the target is born again.
        regime: [T, H] each surviving slot's motion regime (an index into the filter's
            regimes; −1 for empty slots), None with one regime (docs/DESIGN.md, "Motion
            regimes"). `mhekf_jax.analysis.smooth` predicts the traced hypothesis with it.
    """

    map_box: Float[Array, "T 4"]
    map_cov: Float[Array, "T 4 4"]
    mixture_box: Float[Array, "T 4"]
    mixture_cov: Float[Array, "T 4 4"]
    tracking: Bool[Array, " T"]
    n_active: Int[Array, " T"]
    weights: Float[Array, "T H"]
    parent: Int[Array, "T H"]
    det_index: Int[Array, "T H"]
    log_evidence: Float[Array, " T"]
    context_box: Float[Array, "T K 4"] | None = None
    context_exist: Float[Array, "T K"] | None = None
    context_age: Int[Array, "T K"] | None = None
    context_det: Int[Array, "T K"] | None = None
    regime_prob: Float[Array, "T R"] | None = None
    frame_log_evidence: Float[Array, " T"] | None = None
    lost: Bool[Array, " T"] | None = None
    regime: Int[Array, "T H"] | None = None


OBJECT_FIELDS = (
    "map_box",
    "tracking",
    "parent",
    "det_index",
    "context_box",
    "context_exist",
    "context_age",
    "context_det",
)
"""The `Track` fields `mhekf_jax.track_objects` keeps of the filter's scan (its ``outputs=``);
`mhekf_jax.core.memory.objects_memory` sizes the same fields."""
