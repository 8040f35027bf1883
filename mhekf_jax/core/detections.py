"""The padded detection container of SPEC §1, validated on the host before it meets jit.

A `Detections` holds one sequence of T frames with up to M candidate boxes each:
``boxes`` [T, M, 4] as (cx, cy, w, h) pixels, ``scores`` [T, M] in [0, 1] and ``valid`` [T, M]
(False marks padding). Padding slots are zeroed on construction, so their content can never
reach the filter. Validation looks at valid slots only and names the frame and field of the
first problem it finds.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Sequence

import jax
import numpy as np

BOX_FORMATS = ("cxcywh", "xyxy", "xywh")

DETECTION_BUCKET = 8
"""The filter's detection axis is padded to a multiple of this many slots (`bucket_size`)."""


def bucket_size(m: int) -> int:
    """The detection slots the filter runs with for M slots: M itself up to `DETECTION_BUCKET`,
    else the next multiple of it.

    XLA:CPU's code for some sizes is much slower than for the next multiple of 8 (M = 13 cost
    twice M = 16, ``benchmarks/results/bench_buckets.md``), so `mhekf_jax.track`,
    `mhekf_jax.track_objects`, `mhekf_jax.sweep`, `mhekf_jax.track_many` and `mhekf_jax.fit`
    pad M to this (`Detections.padded`): sequences of nearby M share one compiled program, and
    the outputs are the same (padding slots are invalid, so they never branch; integers
    exactly, floats to the rounding of sums over more zeros).

    >>> [bucket_size(m) for m in (1, 8, 9, 13, 16, 17)]
    [1, 8, 16, 16, 16, 24]
    """
    m = int(m)
    if m <= DETECTION_BUCKET:
        return m
    return -(-m // DETECTION_BUCKET) * DETECTION_BUCKET


def frame_bucket(t: int) -> int:
    """The frames a call from the host runs for a sequence of T frames: T itself up to 16,
    else T rounded up to a multiple of 2^(⌈log2 T⌉ − 4): 8 lengths in every doubling, so at
    most 12.5 % more frames.

    The scan over frames is compiled for its length, so every new T is a new program. With
    ``pad_frames=True`` (what the ``mhekf`` command passes), `mhekf_jax.track`,
    `mhekf_jax.track_adaptive`, `mhekf_jax.track_objects`,
    `mhekf_jax.analysis.objects.track_objects_adaptive` and `mhekf_jax.track_many` (the
    stacked T) append empty frames up to this length
    (`Detections.padded_frames`) and cut the outputs back to T (`trim_frames`): the filter is
    causal, so frame t's outputs do not depend on the frames after it and are the same, bit
    for bit; what the whole sequence decides (an object's confirmation, the evidence that
    chooses a setting, whose sums agree to float rounding) counts the T real frames only.
    Sequences of nearby lengths then share one compiled program, in a process and in the
    command's compilation cache; each call pays for the extra frames and a host copy of its
    outputs (``benchmarks/results/bench_frame_buckets.md``). `mhekf_jax.sweep` and
    `mhekf_jax.fit` take ``pad_frames=True`` too: they already pad several sequences to the
    longest, with the added frames in no metric or loss, and then run that length's bucket
    (``benchmarks/results/bench_sweep_frames.md``); `mhekf_jax.smooth` takes it for the track
    of a padded `mhekf_jax.track` call, with frames without a track appended
    (``benchmarks/results/bench_smooth_frames.md``).

    >>> [frame_bucket(t) for t in (0, 1, 16, 17, 71, 129, 179, 1000)]
    [0, 1, 16, 18, 72, 144, 192, 1024]
    """
    t = int(t)
    step = 1 << max(0, (t - 1).bit_length() - 4)
    return -(-t // step) * step


def trim_frames(tree, t: int, axis: int = 0):
    """``tree`` with the frame axis ``axis`` of every array cut back to its first ``t``
    frames: the outputs of a run on `Detections.padded_frames`. A host array is cut through
    NumPy and put back on the default device with ``jax.device_put`` (a copy, through the host
    on an accelerator; no program is compiled for the cut), a traced one with ``jax.lax``;
    None stays None, and an array of ``t`` frames is returned as it is.

    >>> trim_frames({"a": jax.numpy.arange(6).reshape(3, 2)}, 2)["a"].tolist()
    [[0, 1], [2, 3]]
    """

    def cut(a):
        if a.shape[axis] == t:
            return a
        if isinstance(a, jax.core.Tracer):
            return jax.lax.slice_in_dim(a, 0, t, axis=axis)
        index = (slice(None),) * axis + (slice(0, t),)
        return jax.device_put(np.asarray(a)[index])

    return jax.tree.map(cut, tree)


def pad_slots(a, extra: int, axis: int = 1):
    """``a`` with ``extra`` zero (False) slots appended on ``axis``: NumPy for a host array (no
    device work), ``jax.numpy`` for one a transformation traces; None stays None.

    >>> pad_slots(np.ones((1, 2)), 1).tolist()
    [[1.0, 1.0, 0.0]]
    """
    if a is None or extra == 0:
        return a
    width = [(0, 0)] * np.ndim(a)
    width[axis] = (0, extra)
    return np.pad(a, width) if isinstance(a, np.ndarray) else jax.numpy.pad(a, width)


def convert_boxes(boxes, src: str, dst: str) -> np.ndarray:
    """Convert boxes [..., 4] between "cxcywh", "xyxy" and "xywh" (float64 NumPy).

    >>> convert_boxes([[0.0, 0.0, 10.0, 20.0]], "xywh", "cxcywh").tolist()
    [[5.0, 10.0, 10.0, 20.0]]
    """
    for name in (src, dst):
        if name not in BOX_FORMATS:
            raise ValueError(f"box_format must be one of {BOX_FORMATS}, got {name!r}")
    b = np.asarray(boxes, dtype=np.float64)
    if src == "xyxy":
        b = np.stack(
            [
                (b[..., 0] + b[..., 2]) / 2,
                (b[..., 1] + b[..., 3]) / 2,
                b[..., 2] - b[..., 0],
                b[..., 3] - b[..., 1],
            ],
            axis=-1,
        )
    elif src == "xywh":
        b = np.stack(
            [b[..., 0] + b[..., 2] / 2, b[..., 1] + b[..., 3] / 2, b[..., 2], b[..., 3]],
            axis=-1,
        )
    # b is now cxcywh
    if dst == "xyxy":
        return np.stack(
            [
                b[..., 0] - b[..., 2] / 2,
                b[..., 1] - b[..., 3] / 2,
                b[..., 0] + b[..., 2] / 2,
                b[..., 1] + b[..., 3] / 2,
            ],
            axis=-1,
        )
    if dst == "xywh":
        return np.stack(
            [b[..., 0] - b[..., 2] / 2, b[..., 1] - b[..., 3] / 2, b[..., 2], b[..., 3]],
            axis=-1,
        )
    return np.array(b, copy=True)


def _check_image_size(image_size) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in image_size)
    except (TypeError, ValueError, OverflowError):  # OverflowError: int(inf)
        raise ValueError(f"field 'image_size' must be a pair (W, H), got {image_size!r}") from None
    if w <= 0 or h <= 0:
        raise ValueError(f"field 'image_size' must be positive, got {(w, h)}")
    return w, h


def validate_arrays(boxes: np.ndarray, scores: np.ndarray, valid: np.ndarray) -> None:
    """Raise ValueError naming frame, slot and field for the first bad valid detection.

    Checks SPEC §1: shapes [T, M, 4] / [T, M] / [T, M], finite coordinates, non-negative width
    and height, scores finite and in [0, 1]. Padding (valid == False) is not looked at.
    """
    if boxes.ndim != 3 or boxes.shape[-1] != 4:
        raise ValueError(f"field 'boxes' must have shape [T, M, 4], got {list(boxes.shape)}")
    t_len, m = boxes.shape[:2]
    if scores.shape != (t_len, m):
        raise ValueError(
            f"field 'scores' must have shape [T, M] = {[t_len, m]} to match 'boxes', "
            f"got {list(scores.shape)}"
        )
    if valid.shape != (t_len, m):
        raise ValueError(
            f"field 'valid' must have shape [T, M] = {[t_len, m]} to match 'boxes', "
            f"got {list(valid.shape)}"
        )

    def first(bad: np.ndarray, what: str, field: str) -> None:
        bad = bad & valid
        if bad.any():
            t, i = np.argwhere(bad)[0]
            raise ValueError(f"frame {t}, detection {i}: field '{field}' {what}")

    with np.errstate(invalid="ignore"):
        first(~np.isfinite(boxes).all(-1), "has a NaN or infinite coordinate", "boxes")
        first(boxes[..., 2] < 0, "has a negative width", "boxes")
        first(boxes[..., 3] < 0, "has a negative height", "boxes")
        first(~np.isfinite(scores), "is not finite", "scores")
        first((scores < 0) | (scores > 1), "is outside [0, 1]", "scores")


def validate_embeddings(embeddings, valid: np.ndarray) -> np.ndarray:
    """[T, M, D] float64 embeddings, finite on valid slots, zeroed on padding.

    Raises ValueError naming the frame and slot of the first non-finite valid embedding.
    """
    try:
        e = np.asarray(embeddings, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"field 'embeddings' must be a numeric array: {err}") from None
    t_len, m = valid.shape
    if e.ndim != 3 or e.shape[:2] != (t_len, m):
        raise ValueError(
            f"field 'embeddings' must have shape [T, M, D] with [T, M] = {[t_len, m]}, "
            f"got {list(e.shape)}"
        )
    with np.errstate(invalid="ignore"):
        bad = ~np.isfinite(e).all(-1) & valid
    if bad.any():
        t, i = np.argwhere(bad)[0]
        raise ValueError(f"frame {t}, detection {i}: field 'embeddings' is not finite")
    return np.where(valid[..., None], e, 0.0)


MAX_FILE_FRAMES = 10**7
"""The largest frame number a file may name (about 93 h at 30 fps): a larger one is a typo, and
the readers refuse it instead of allocating that many frames (io, data.groundtruth)."""


@jax.tree_util.register_pytree_node_class
@dataclasses.dataclass(frozen=True, eq=False)
class Detections:
    """Padded detections of one sequence (SPEC §1).

    Build with `Detections.from_arrays` or `Detections.from_frames`, which validate and pad;
    the plain constructor trusts its inputs (it is what pytree unflattening uses).

    Attributes:
        boxes: [T, M, 4] (cx, cy, w, h) pixels.
        scores: [T, M] detector confidences in [0, 1].
        valid: [T, M] bool, False for padding slots.
        image_size: (W, H) pixels.
        fps: frames per second of the source video.
        query: the text query the detector answered.
        detector: name of the detector.
        embeddings: optional [T, M, D] appearance embeddings of the boxes (e.g.
            `mhekf_jax.appearance.color_histograms`), zero on padding; None (the default)
            means no appearance term in the filter.

    Example:
        >>> d = Detections.from_frames([([[10, 10, 4, 4]], [0.9]), ([], [])], image_size=(64, 48))
        >>> d.boxes.shape, d.valid.tolist()
        ((2, 1, 4), [[True], [False]])
    """

    boxes: np.ndarray
    scores: np.ndarray
    valid: np.ndarray
    image_size: tuple[int, int]
    fps: float = 30.0
    query: str = ""
    detector: str = ""
    embeddings: np.ndarray | None = None

    # -- pytree (arrays are leaves, metadata is static) --------------------------------
    def tree_flatten(self):
        """JAX pytree protocol: the arrays are leaves, the metadata is static."""
        leaves = (self.boxes, self.scores, self.valid)
        if self.embeddings is not None:
            leaves = (*leaves, self.embeddings)
        return leaves, (self.image_size, self.fps, self.query, self.detector)

    @classmethod
    def tree_unflatten(cls, aux, leaves):
        """JAX pytree protocol: rebuild from `tree_flatten`'s parts, without validation."""
        emb = leaves[3] if len(leaves) > 3 else None
        return cls(*leaves[:3], *aux, embeddings=emb)

    # -- shape -------------------------------------------------------------------------
    @property
    def num_frames(self) -> int:
        """T, the number of frames."""
        return int(np.shape(self.boxes)[0])

    @property
    def max_detections(self) -> int:
        """M, the detection slots per frame (padding included)."""
        return int(np.shape(self.boxes)[1])

    def __len__(self) -> int:
        return self.num_frames

    def __repr__(self) -> str:
        return (
            f"Detections(T={self.num_frames}, M={self.max_detections}, "
            f"image_size={self.image_size}, fps={self.fps}, query={self.query!r}, "
            f"detector={self.detector!r}, used_slots={int(np.sum(self.valid))})"
        )

    # -- constructors --------------------------------------------------------------------
    @classmethod
    def from_arrays(
        cls,
        boxes,
        scores,
        valid=None,
        *,
        image_size,
        box_format: str = "cxcywh",
        fps: float = 30.0,
        query: str = "",
        detector: str = "",
        embeddings=None,
    ) -> Detections:
        """Validate padded arrays and build a `Detections`.

        Args:
            boxes: [T, M, 4] boxes in ``box_format``.
            scores: [T, M] confidences in [0, 1].
            valid: [T, M] bool; default all True.
            image_size: (W, H) in pixels.
            box_format: "cxcywh" (default), "xyxy" or "xywh".
            embeddings: optional [T, M, D] appearance embeddings (finite on valid slots).

        Raises:
            ValueError: naming the frame, detection slot and field of the first bad input.

        Example:
            >>> d = Detections.from_arrays([[[0, 0, 10, 10]]], [[0.5]], image_size=(64, 64),
            ...                            box_format="xyxy")
            >>> d.boxes[0, 0].tolist()
            [5.0, 5.0, 10.0, 10.0]
        """
        if box_format not in BOX_FORMATS:
            raise ValueError(f"box_format must be one of {BOX_FORMATS}, got {box_format!r}")
        image_size = _check_image_size(image_size)
        try:
            boxes = np.asarray(boxes, dtype=np.float64)
            scores = np.asarray(scores, dtype=np.float64)
        except (TypeError, ValueError) as e:
            raise ValueError(f"fields 'boxes'/'scores' must be numeric arrays: {e}") from None
        if boxes.ndim == 3 and boxes.shape[1] == 0 and boxes.shape[-1] != 4:
            boxes = boxes.reshape(boxes.shape[0], 0, 4)
        if valid is None:
            valid = np.ones(scores.shape, dtype=bool)
        valid = np.asarray(valid, dtype=bool)
        if boxes.ndim != 3 or boxes.shape[-1] != 4:
            raise ValueError(f"field 'boxes' must have shape [T, M, 4], got {list(boxes.shape)}")
        with np.errstate(invalid="ignore", over="ignore"):
            boxes = convert_boxes(boxes, box_format, "cxcywh")
        validate_arrays(boxes, scores, valid)
        boxes = np.where(valid[..., None], boxes, 0.0)
        scores = np.where(valid, scores, 0.0)
        if embeddings is not None:
            embeddings = validate_embeddings(embeddings, valid)
        return cls(
            boxes, scores, valid, image_size, float(fps), str(query), str(detector), embeddings
        )

    @classmethod
    def from_frames(
        cls,
        frames: Iterable[tuple[Sequence, Sequence]],
        *,
        image_size,
        box_format: str = "cxcywh",
        max_detections: int | None = None,
        fps: float = 30.0,
        query: str = "",
        detector: str = "",
    ) -> Detections:
        """Pad a ragged list of per-frame ``(boxes_t [n_t, 4], scores_t [n_t])`` pairs.

        M is the largest n_t (or ``max_detections``, which must not be smaller).

        Example:
            >>> d = Detections.from_frames([([[5, 5, 2, 2], [9, 9, 2, 2]], [0.9, 0.4])],
            ...                            image_size=(20, 20))
            >>> d.boxes.shape
            (1, 2, 4)
        """
        frames = list(frames)
        per_boxes, per_scores = [], []
        for t, item in enumerate(frames):
            try:
                b_t, s_t = item
            except (TypeError, ValueError):
                raise ValueError(
                    f"frame {t}: expected a pair (boxes, scores), got {type(item).__name__}"
                ) from None
            try:
                b_t = np.asarray(b_t, dtype=np.float64)
                s_t = np.asarray(s_t, dtype=np.float64).reshape(-1)
            except (TypeError, ValueError) as e:
                raise ValueError(
                    f"frame {t}: fields 'boxes'/'scores' must be numeric arrays: {e}"
                ) from None
            if b_t.size == 0:
                b_t = b_t.reshape(0, 4)
            if b_t.ndim != 2 or b_t.shape[1] != 4:
                raise ValueError(
                    f"frame {t}: field 'boxes' must have shape [n, 4], got {list(b_t.shape)}"
                )
            if s_t.shape[0] != b_t.shape[0]:
                raise ValueError(
                    f"frame {t}: field 'scores' has {s_t.shape[0]} entries for {b_t.shape[0]} boxes"
                )
            per_boxes.append(b_t)
            per_scores.append(s_t)
        m = max((b.shape[0] for b in per_boxes), default=0)
        if max_detections is not None:
            if max_detections < m:
                raise ValueError(
                    f"field 'max_detections' = {max_detections} is smaller than the largest "
                    f"frame ({m} detections)"
                )
            m = int(max_detections)
        t_len = len(per_boxes)
        boxes = np.zeros((t_len, m, 4))
        scores = np.zeros((t_len, m))
        valid = np.zeros((t_len, m), dtype=bool)
        for t, (b_t, s_t) in enumerate(zip(per_boxes, per_scores, strict=True)):
            n = b_t.shape[0]
            boxes[t, :n] = b_t
            scores[t, :n] = s_t
            valid[t, :n] = True
        return cls.from_arrays(
            boxes,
            scores,
            valid,
            image_size=image_size,
            box_format=box_format,
            fps=fps,
            query=query,
            detector=detector,
        )

    # -- views ---------------------------------------------------------------------------
    def frame(self, t: int) -> tuple[np.ndarray, np.ndarray]:
        """The valid (boxes [n, 4] cxcywh, scores [n]) of frame t."""
        v = np.asarray(self.valid[t])
        return np.asarray(self.boxes[t])[v], np.asarray(self.scores[t])[v]

    def to_frames(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """`frame` of every frame: the input of `Detections.from_frames`."""
        return [self.frame(t) for t in range(self.num_frames)]

    def replace(self, **changes) -> Detections:
        """A copy with some fields changed (`dataclasses.replace`)."""
        return dataclasses.replace(self, **changes)

    def with_embeddings(self, embeddings) -> Detections:
        """A copy carrying validated ``embeddings`` [T, M, D] (None removes them)."""
        if embeddings is not None:
            embeddings = validate_embeddings(embeddings, np.asarray(self.valid))
        return self.replace(embeddings=embeddings)

    def padded(self, m: int | None = None) -> Detections:
        """A copy with M padded to ``m`` slots (default `bucket_size` of M): the new slots are
        invalid, with zero boxes, scores and embeddings. Host arrays stay NumPy (no device
        work); arrays a transformation traces are padded with ``jax.numpy``.

        >>> d = Detections.from_frames([([[10, 10, 4, 4]], [0.9])], image_size=(64, 48))
        >>> d.padded(3).valid.tolist()
        [[True, False, False]]
        """
        m = bucket_size(self.max_detections) if m is None else int(m)
        extra = m - self.max_detections
        if extra < 0:
            raise ValueError(f"cannot pad {self.max_detections} detection slots to {m}")
        return self._appended(extra, axis=1)

    def padded_frames(self, t: int | None = None) -> Detections:
        """A copy with ``t`` frames (default `frame_bucket` of T): the new frames come last and
        are empty (every slot invalid). Host arrays stay NumPy; traced ones are padded with
        ``jax.numpy``.

        >>> d = Detections.from_frames([([[10, 10, 4, 4]], [0.9])] * 17, image_size=(64, 48))
        >>> e = d.padded_frames()
        >>> e.num_frames, bool(e.valid[16:].any()), bool(e.valid[17:].any())
        (18, True, False)
        """
        t = frame_bucket(self.num_frames) if t is None else int(t)
        extra = t - self.num_frames
        if extra < 0:
            raise ValueError(f"cannot pad {self.num_frames} frames to {t}")
        return self._appended(extra, axis=0)

    def _appended(self, extra: int, axis: int) -> Detections:
        """A copy with ``extra`` invalid, zero entries appended on ``axis`` (0: frames, 1:
        slots) of every array; itself when ``extra`` is 0."""
        if extra == 0:
            return self
        return self.replace(
            boxes=pad_slots(self.boxes, extra, axis),
            scores=pad_slots(self.scores, extra, axis),
            valid=pad_slots(self.valid, extra, axis),
            embeddings=pad_slots(self.embeddings, extra, axis),
        )

    def slice_frames(self, start: int, stop: int) -> Detections:
        """Frames [start, stop) as a new `Detections` (same M)."""
        emb = None if self.embeddings is None else self.embeddings[start:stop]
        return self.replace(
            boxes=self.boxes[start:stop],
            scores=self.scores[start:stop],
            valid=self.valid[start:stop],
            embeddings=emb,
        )
