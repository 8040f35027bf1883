"""A seeded single-target world that produces detector-like output, for tests and benchmarks.

One target moves smoothly through the image; a simulated open-vocabulary detector reports, per
frame, a shuffled handful of candidate boxes with confidences: the target (noisy, sometimes
missed, absent while occluded), look-alike distractors on their own smooth tracks (detected
exactly like the target) and uniform clutter (lower scores on average, but overlapping). The
result is a `Detections` (SPEC §1) plus the ground-truth box of the target in every frame.

World model, per frame t (all units pixels and frames):

* **Motion.** Velocity is an Ornstein–Uhlenbeck process (correlation time ``velocity_tau``,
  stationary std ``speed_std`` per axis) plus a soft spring pulling the centre back into the
  image once it is closer than ``boundary_margin`` to an edge; the speed is clipped to
  ``max_speed``. The centre integrates the velocity.
* **Scale.** Log-scale and log-aspect are smooth mean-reverting processes around the object's
  base size (stationary stds ``scale_std``, ``aspect_std``; time constant ``size_tau``), so
  ``w = w0 · exp(scale + aspect)`` and ``h = h0 · exp(scale − aspect)``, clipped to
  ``size_bounds``.
* **Detector.** A visible object is missed with probability ``miss_prob``; otherwise it yields
  a box with centre noise ``N(0, (pos_noise · size)²)`` and log-size noise
  ``N(0, size_noise²)`` and a Beta score of mean ``target_score_mean``.
* **Occlusion.** ``num_occlusions`` contiguous spans (lengths in ``occlusion_length``) during
  which the target yields no detection. A static occluder rectangle covers the target's path
  over the span (shown ``occluder_lead`` frames before and after it); distractors whose
  centre is behind it are not detected either.
* **Distractors.** ``num_distractors`` look-alikes with the target's dynamics and detector
  model. With probability ``distractor_cross_prob`` one's track is anchored to pass close to
  the target at a random frame (simulated forward and backward from there).
* **Clutter.** ``Poisson(clutter_rate)`` boxes per frame, centres uniform over the image,
  log-uniform widths in ``clutter_size_range``, Beta scores of mean ``clutter_score_mean``.
* **Jumps** (off by default). In each frame, with probability ``jump_prob``, an object's
  centre jumps by ``N(0, jump_std²)`` per axis (a teleport: its velocity is kept).
* **Moving camera** (off by default). A shift common to every object, the occluder and the
  clutter (wrapped into the image): its velocity is an Ornstein–Uhlenbeck process (std
  ``camera_speed_std``, correlation time ``camera_tau``) with a spring ``camera_pull`` back to
  no shift, so the view pans and shakes but stays around the scene.

The detector (misses, box-size-relative noise, scores, clutter, the M best kept and shuffled)
is also available on its own: `detect_trajectories` applies it to given true boxes (e.g. real
ground-truth tracks), with the same code as `simulate`.

A frame's detections are shuffled; if more than ``max_detections`` exist, the highest-scoring
ones are kept. Lengths in a `ScenarioConfig` (sizes, speeds, margins) are in pixels of a
640 x 480 reference frame and are scaled by ``sqrt(W · H / (640 · 480))`` to the actual
``image_size``, so a scenario looks the same at any resolution. Each part of the world draws
from its own child stream of ``np.random.default_rng(seed)``, so, for example, changing the
clutter leaves the target's path unchanged.

Example:
    >>> dets, gt = make_scenario("hard", seed=1)
    >>> dets.boxes.shape, gt.shape
    ((150, 24, 4), (150, 4))
    >>> dets, gt, world = make_scenario("occlusion", seed=1, return_world=True)
    >>> bool((world.target_slot[world.occluded] == -1).all())
    True
"""

from __future__ import annotations

import dataclasses
import math
import types
from collections.abc import Mapping

import numpy as np

from mhekf_jax.core.detections import Detections

__all__ = [
    "PRESETS",
    "REFERENCE_IMAGE_SIZE",
    "SOURCE_CLUTTER",
    "SOURCE_PADDING",
    "SOURCE_TARGET",
    "ScenarioConfig",
    "World",
    "MOTION_DETECTOR",
    "MOTION_PRESETS",
    "detect_trajectories",
    "get_config",
    "make_scenario",
    "make_world",
    "simulate",
]

REFERENCE_IMAGE_SIZE = (640, 480)
"""Frame size in which the length knobs of `ScenarioConfig` are expressed."""

SOURCE_TARGET = 0
"""`World.det_source` code of the target's detection (distractor d has code ``1 + d``)."""
SOURCE_CLUTTER = -1
"""`World.det_source` code of a clutter detection."""
SOURCE_PADDING = -2
"""`World.det_source` code of a padding slot."""


@dataclasses.dataclass(frozen=True)
class ScenarioConfig:
    """Every knob of the synthetic world; presets are named instances (see `PRESETS`).

    Lengths are pixels of the 640 x 480 reference frame (scaled to ``image_size``), times are
    frames. Ranges are ``(low, high)`` pairs.

    Attributes:
        name: label of the configuration (a preset's name, or "custom").
        num_frames: T, number of frames.
        image_size: (W, H) in pixels.
        fps: frames per second (metadata only; the dynamics are per frame).
        max_detections: M, detection slots per frame (highest scores kept beyond it).
        target_size: base (w, h) of the target.
        size_bounds: (min, max) of any object's width and height.
        speed_std: stationary std of each velocity component (px / frame).
        velocity_tau: correlation time of the velocity (frames).
        max_speed: speed limit (px / frame).
        boundary_margin: distance from the image edge where the pull inwards starts.
        boundary_pull: spring constant of that pull (1 / frame²).
        scale_std: stationary std of the log-scale.
        aspect_std: stationary std of the log-aspect (half the log of w / h change).
        size_tau: time constant of the scale and aspect processes (frames).
        pos_noise: detector centre noise std as a fraction of the box width / height.
        size_noise: detector log-size noise std.
        miss_prob: probability that a visible object is not detected in a frame.
        target_score_mean: mean of the Beta score of target and distractor detections.
        target_score_concentration: a + b of that Beta (larger: narrower).
        num_occlusions: number of occlusion spans of the target.
        occlusion_length: (min, max) length of a span (frames).
        occlusion_warmup: frames at the start without any occlusion.
        occluder_lead: frames the occluder is shown before and after each span.
        occluder_margin: padding of the occluder rectangle around the occluded path.
        num_distractors: number of look-alike objects.
        distractor_cross_prob: probability that a distractor's track passes the target.
        distractor_size_spread: std of the log of a distractor's base size / the target's.
        clutter_rate: mean number of clutter boxes per frame (Poisson).
        clutter_score_mean: mean of the Beta score of clutter.
        clutter_score_concentration: a + b of that Beta.
        clutter_size_range: (min, max) clutter width (log-uniform).
        clutter_aspect_std: std of the log of a clutter box's h / w ratio around the target's.
        jump_prob: per-frame probability that an object's centre jumps (0: no jumps).
        jump_std: std of a jump per axis.
        camera_speed_std: stationary std of each component of the camera shift's velocity
            (px / frame; 0: static camera).
        camera_tau: correlation time of that velocity (frames).
        camera_pull: spring constant pulling the shift back to zero (1 / frame²).

    Example:
        >>> cfg = ScenarioConfig(num_frames=10)
        >>> cfg.replace(clutter_rate=3.0).clutter_rate
        3.0
    """

    name: str = "custom"
    num_frames: int = 150
    image_size: tuple[int, int] = REFERENCE_IMAGE_SIZE
    fps: float = 30.0
    max_detections: int = 8
    # target motion and shape
    target_size: tuple[float, float] = (60.0, 90.0)
    size_bounds: tuple[float, float] = (16.0, 240.0)
    speed_std: float = 3.0
    velocity_tau: float = 20.0
    max_speed: float = 10.0
    boundary_margin: float = 80.0
    boundary_pull: float = 0.02
    scale_std: float = 0.2
    aspect_std: float = 0.05
    size_tau: float = 20.0
    # detector on target and distractors
    pos_noise: float = 0.03
    size_noise: float = 0.05
    miss_prob: float = 0.02
    target_score_mean: float = 0.7
    target_score_concentration: float = 20.0
    # occlusion
    num_occlusions: int = 0
    occlusion_length: tuple[int, int] = (8, 20)
    occlusion_warmup: int = 10
    occluder_lead: int = 5
    occluder_margin: float = 10.0
    # distractors
    num_distractors: int = 0
    distractor_cross_prob: float = 0.75
    distractor_size_spread: float = 0.15
    # clutter
    clutter_rate: float = 0.3
    clutter_score_mean: float = 0.25
    clutter_score_concentration: float = 10.0
    clutter_size_range: tuple[float, float] = (20.0, 200.0)
    clutter_aspect_std: float = 0.4
    # motion classes beyond the smooth walker (off by default: MOTION_PRESETS use them)
    jump_prob: float = 0.0
    jump_std: float = 0.0
    camera_speed_std: float = 0.0
    camera_tau: float = 10.0
    camera_pull: float = 0.01

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):  # normalise list-like values to tuples
            value = getattr(self, f.name)
            if isinstance(value, list | np.ndarray):
                object.__setattr__(self, f.name, tuple(value))
        self._validate()

    def _validate(self) -> None:
        def fail(field: str, what: str) -> None:
            raise ValueError(f"ScenarioConfig field '{field}' {what}, got {getattr(self, field)!r}")

        def pair(field: str, positive: bool = True) -> None:
            value = getattr(self, field)
            if len(value) != 2:
                fail(field, "must be a pair")
            lo, hi = value
            if (lo <= 0 if positive else lo < 0) or hi < lo:
                fail(field, "must be a range (low, high) with 0 < low <= high")

        if len(self.image_size) != 2 or min(self.image_size) <= 0:
            fail("image_size", "must be a positive pair (W, H)")
        for field in ("target_size", "size_bounds", "clutter_size_range"):
            pair(field)
        pair("occlusion_length")
        for field in (
            "num_frames",
            "num_occlusions",
            "occlusion_warmup",
            "occluder_lead",
            "num_distractors",
        ):
            if int(getattr(self, field)) != getattr(self, field) or getattr(self, field) < 0:
                fail(field, "must be a non-negative integer")
        if int(self.max_detections) != self.max_detections or self.max_detections < 1:
            fail("max_detections", "must be a positive integer")
        for field in (
            "fps",
            "velocity_tau",
            "size_tau",
            "camera_tau",
            "target_score_concentration",
            "clutter_score_concentration",
        ):
            if not getattr(self, field) > 0:
                fail(field, "must be positive")
        for field in (
            "speed_std",
            "max_speed",
            "boundary_margin",
            "boundary_pull",
            "scale_std",
            "aspect_std",
            "pos_noise",
            "size_noise",
            "occluder_margin",
            "distractor_size_spread",
            "clutter_rate",
            "clutter_aspect_std",
            "jump_std",
            "camera_speed_std",
            "camera_pull",
        ):
            if not getattr(self, field) >= 0:
                fail(field, "must be non-negative")
        for field in ("miss_prob", "distractor_cross_prob", "jump_prob"):
            if not 0 <= getattr(self, field) <= 1:
                fail(field, "must be a probability in [0, 1]")
        for field in ("target_score_mean", "clutter_score_mean"):
            if not 0 < getattr(self, field) < 1:
                fail(field, "must lie in (0, 1)")

    @property
    def length_scale(self) -> float:
        """Factor from reference-frame pixels to ``image_size`` pixels."""
        w, h = self.image_size
        return math.sqrt(w * h / (REFERENCE_IMAGE_SIZE[0] * REFERENCE_IMAGE_SIZE[1]))

    def replace(self, **changes) -> ScenarioConfig:
        """A copy with some fields replaced; unknown names raise ValueError listing the known.

        Example:
            >>> ScenarioConfig().replace(num_frames=5).num_frames
            5
        """
        known = [f.name for f in dataclasses.fields(self)]
        unknown = sorted(set(changes) - set(known))
        if unknown:
            raise ValueError(
                f"unknown ScenarioConfig field(s) {unknown}; known fields: {', '.join(known)}"
            )
        return dataclasses.replace(self, **changes)


_BASE = ScenarioConfig()

PRESETS: Mapping[str, ScenarioConfig] = types.MappingProxyType(
    {
        "easy": _BASE.replace(name="easy"),
        "clutter": _BASE.replace(
            name="clutter",
            max_detections=20,
            pos_noise=0.05,
            size_noise=0.08,
            miss_prob=0.05,
            target_score_mean=0.6,
            clutter_rate=8.0,
            clutter_score_mean=0.45,
            clutter_score_concentration=8.0,
        ),
        "occlusion": _BASE.replace(
            name="occlusion",
            pos_noise=0.05,
            size_noise=0.08,
            miss_prob=0.05,
            num_occlusions=3,
            clutter_rate=0.5,
        ),
        "distractors": _BASE.replace(
            name="distractors",
            pos_noise=0.05,
            size_noise=0.08,
            miss_prob=0.05,
            target_score_mean=0.6,
            num_distractors=2,
            clutter_rate=0.5,
        ),
        "hard": _BASE.replace(
            name="hard",
            max_detections=24,
            pos_noise=0.06,
            size_noise=0.1,
            miss_prob=0.08,
            target_score_mean=0.55,
            target_score_concentration=12.0,
            num_occlusions=3,
            num_distractors=3,
            clutter_rate=6.0,
            clutter_score_mean=0.4,
            clutter_score_concentration=8.0,
        ),
    }
)
"""The named configurations: ``easy``, ``clutter``, ``occlusion``, ``distractors``, ``hard``."""

MOTION_DETECTOR = types.MappingProxyType(
    {
        "pos_noise": 0.05,
        "size_noise": 0.08,
        "miss_prob": 0.05,
        "target_score_mean": 0.6,
        "clutter_rate": 1.0,
    }
)
"""The simulated detector of `MOTION_PRESETS` (the `ScenarioConfig` fields it sets: the noise,
misses and scores of "distractors", one clutter box a frame), also the detector that
``benchmarks/robust.py`` runs on real trajectories with `detect_trajectories`."""

MOTION_PRESETS: Mapping[str, ScenarioConfig] = types.MappingProxyType(
    {
        # a fast vehicle: high speed, long velocity correlation
        "fast": _BASE.replace(
            name="fast",
            **MOTION_DETECTOR,
            speed_std=9.0,
            velocity_tau=60.0,
            max_speed=24.0,
            boundary_pull=0.05,
        ),
        # sudden turns and stops: the velocity decorrelates within a few frames
        "turns": _BASE.replace(
            name="turns", **MOTION_DETECTOR, speed_std=7.0, velocity_tau=3.0, max_speed=16.0
        ),
        # abrupt jumps of the position (about one every 25 frames, ~60 px per axis)
        "jumps": _BASE.replace(name="jumps", **MOTION_DETECTOR, jump_prob=0.04, jump_std=60.0),
        # growing and shrinking quickly: a large, fast scale process
        "zoom": _BASE.replace(
            name="zoom", **MOTION_DETECTOR, scale_std=0.6, size_tau=6.0, size_bounds=(12.0, 360.0)
        ),
        # a moving camera: one panning / shaking shift of everything in the image
        "camera": _BASE.replace(
            name="camera", **MOTION_DETECTOR, camera_speed_std=6.0, camera_tau=8.0
        ),
    }
)
"""Motion classes the smooth walker of `PRESETS` does not cover: ``fast``, ``turns``,
``jumps``, ``zoom``, ``camera`` (each with the detector of ``distractors`` and one clutter
box per frame on average, no distractors). They are kept apart from `PRESETS` because they
break its smooth-motion invariants on purpose; `get_config` and `make_scenario` take their
names as well."""


def _preset_names() -> list[str]:
    return [*PRESETS, *MOTION_PRESETS]


@dataclasses.dataclass(frozen=True, eq=False)
class World:
    """One simulated sequence: the detections and everything a renderer or metric needs.

    Attributes:
        config: the `ScenarioConfig` it was simulated from.
        seed: the seed used.
        detections: the detector output (`Detections`, query "target", detector "synthetic").
        target_boxes: [T, 4] true target box (cx, cy, w, h), defined in every frame.
        distractor_boxes: [T, D, 4] true distractor boxes.
        occluded: [T] bool, True inside an occlusion span of the target.
        occluder_boxes: [T, 4] occluder rectangle (cx, cy, w, h), NaN where none is shown.
        target_slot: [T] detection slot holding the target, -1 if it was not detected.
        distractor_slots: [T, D] detection slot of each distractor, -1 if not detected.
        det_source: [T, M] who produced each slot: `SOURCE_TARGET` (0), distractor d (1 + d),
            `SOURCE_CLUTTER` (-1) or `SOURCE_PADDING` (-2).

    Example:
        >>> world = make_world("distractors", seed=3, num_frames=20)
        >>> world.distractor_boxes.shape, world.num_distractors
        ((20, 2, 4), 2)
    """

    config: ScenarioConfig
    seed: int
    detections: Detections
    target_boxes: np.ndarray
    distractor_boxes: np.ndarray
    occluded: np.ndarray
    occluder_boxes: np.ndarray
    target_slot: np.ndarray
    distractor_slots: np.ndarray
    det_source: np.ndarray

    @property
    def gt_boxes(self) -> np.ndarray:
        """Alias of ``target_boxes``: [T, 4] ground truth (cx, cy, w, h)."""
        return self.target_boxes

    @property
    def target_visible(self) -> np.ndarray:
        """[T] bool: the target has a detection (False while occluded, missed or cut off)."""
        return self.target_slot >= 0

    @property
    def distractor_visible(self) -> np.ndarray:
        """[T, D] bool: each distractor has a detection."""
        return self.distractor_slots >= 0

    @property
    def occluder_visible(self) -> np.ndarray:
        """[T] bool: an occluder rectangle is shown."""
        return np.isfinite(self.occluder_boxes).all(-1)

    @property
    def num_frames(self) -> int:
        """T, the number of frames."""
        return int(self.target_boxes.shape[0])

    @property
    def num_distractors(self) -> int:
        """D, the number of distractors (look-alikes of the target)."""
        return int(self.distractor_boxes.shape[1])

    @property
    def image_size(self) -> tuple[int, int]:
        """(W, H) pixels, that of the detections."""
        return self.detections.image_size

    def summary(self) -> dict[str, float]:
        """Per-sequence statistics: detections per frame, target detection rate, etc.

        Example:
            >>> s = make_world("easy", seed=0).summary()
            >>> s["target_detected_frac"] > 0.9
            True
        """
        valid = self.detections.valid
        scores = self.detections.scores
        t_len = max(self.num_frames, 1)

        def mean_score(mask: np.ndarray) -> float:
            return float(scores[mask].mean()) if mask.any() else math.nan

        return {
            "detections_per_frame": float(valid.sum() / t_len),
            "max_detections_in_frame": int(valid.sum(1).max(initial=0)),
            "target_detected_frac": float(self.target_visible.sum() / t_len),
            "occluded_frac": float(self.occluded.sum() / t_len),
            "clutter_per_frame": float((self.det_source == SOURCE_CLUTTER).sum() / t_len),
            "distractor_dets_per_frame": float((self.det_source >= 1).sum() / t_len),
            "target_score_mean": mean_score(self.det_source == SOURCE_TARGET),
            "distractor_score_mean": mean_score(self.det_source >= 1),
            "clutter_score_mean": mean_score(self.det_source == SOURCE_CLUTTER),
        }


# ---------------------------------------------------------------------------------------------
# configuration lookup and public entry points


def get_config(
    preset: str | ScenarioConfig = "easy",
    *,
    num_frames: int | None = None,
    image_size: tuple[int, int] | None = None,
    max_detections: int | None = None,
    **overrides,
) -> ScenarioConfig:
    """The preset's `ScenarioConfig` with fields replaced.

    Args:
        preset: a name in `PRESETS` or `MOTION_PRESETS`, or a `ScenarioConfig`.
        num_frames: T (None keeps the preset's).
        image_size: (W, H) (None keeps the preset's).
        max_detections: M (None keeps the preset's).
        **overrides: any other `ScenarioConfig` field.

    Raises:
        ValueError: for an unknown preset or field name (listing the known ones) or a bad value.

    Example:
        >>> get_config("clutter", num_frames=30, clutter_rate=2.0).clutter_rate
        2.0
    """
    if isinstance(preset, ScenarioConfig):
        config = preset
    elif isinstance(preset, str) and preset in PRESETS:
        config = PRESETS[preset]
    elif isinstance(preset, str) and preset in MOTION_PRESETS:
        config = MOTION_PRESETS[preset]
    else:
        raise ValueError(f"unknown preset {preset!r}; presets: {', '.join(_preset_names())}")
    named = {"num_frames": num_frames, "image_size": image_size, "max_detections": max_detections}
    overrides.update({k: v for k, v in named.items() if v is not None})
    return config.replace(**overrides) if overrides else config


def make_world(
    preset: str | ScenarioConfig = "easy",
    seed: int = 0,
    *,
    num_frames: int | None = None,
    image_size: tuple[int, int] | None = None,
    max_detections: int | None = None,
    **overrides,
) -> World:
    """Simulate the preset (with overrides, see `get_config`) into a `World`.

    Example:
        >>> world = make_world("occlusion", seed=2, num_frames=60)
        >>> world.detections.num_frames, bool(world.occluded.any())
        (60, True)
    """
    config = get_config(
        preset,
        num_frames=num_frames,
        image_size=image_size,
        max_detections=max_detections,
        **overrides,
    )
    return simulate(config, seed)


def make_scenario(
    preset: str | ScenarioConfig = "easy",
    seed: int = 0,
    *,
    num_frames: int | None = None,
    image_size: tuple[int, int] | None = None,
    max_detections: int | None = None,
    return_world: bool = False,
    **overrides,
):
    """Detections and ground truth of a seeded synthetic sequence.

    Args:
        preset: a name in `PRESETS` ("easy", "clutter", "occlusion", "distractors", "hard") or
            `MOTION_PRESETS` ("fast", "turns", "jumps", "zoom", "camera"), or a
            `ScenarioConfig`.
        seed: seed of ``np.random.default_rng``; the same seed gives identical output.
        num_frames: T (None keeps the preset's, 150).
        image_size: (W, H) (None keeps the preset's, 640 x 480).
        max_detections: M, slots per frame (None keeps the preset's).
        return_world: also return the `World` (for rendering and metrics).
        **overrides: any other `ScenarioConfig` field.

    Returns:
        ``(detections, gt_boxes)`` with ``gt_boxes`` a float64 [T, 4] (cx, cy, w, h) array of
        the true target box, or ``(detections, gt_boxes, world)`` with ``return_world``.

    Raises:
        ValueError: for an unknown preset or field name (listing the known ones) or a bad value.

    Example:
        >>> dets, gt = make_scenario("clutter", seed=0, num_frames=40, max_detections=12)
        >>> dets.boxes.shape, gt.dtype
        ((40, 12, 4), dtype('float64'))
        >>> make_scenario("nope")
        Traceback (most recent call last):
        ...
        ValueError: unknown preset 'nope'; presets: easy, clutter, occlusion, distractors, hard, ...
    """
    world = make_world(
        preset,
        seed,
        num_frames=num_frames,
        image_size=image_size,
        max_detections=max_detections,
        **overrides,
    )
    gt = world.target_boxes.copy()
    if return_world:
        return world.detections, gt, world
    return world.detections, gt


# ---------------------------------------------------------------------------------------------
# simulation


def _beta(rng: np.random.Generator, mean: float, concentration: float, size) -> np.ndarray:
    return rng.beta(mean * concentration, (1.0 - mean) * concentration, size=size)


def _simulate_centres(
    rng: np.random.Generator, p0: np.ndarray, v0: np.ndarray, steps: int, cfg: ScenarioConfig
) -> np.ndarray:
    """Centres [steps + 1, N, 2] of N objects from p0, v0 [N, 2] (scaled pixels).

    With ``jump_prob`` > 0 each step may add a jump to the position (drawn after the motion
    noise, so a config without jumps draws exactly what it always did).
    """
    s = cfg.length_scale
    w, h = cfg.image_size
    margin = np.minimum(cfg.boundary_margin * s, 0.5 * np.array([w, h], dtype=np.float64))
    lo, hi = margin, np.array([w, h], dtype=np.float64) - margin
    a = math.exp(-1.0 / cfg.velocity_tau)
    kick = math.sqrt(1.0 - a * a) * cfg.speed_std * s
    max_speed = cfg.max_speed * s
    noise = rng.standard_normal((steps, *p0.shape))
    jumps = None
    if cfg.jump_prob > 0:
        jump_at = rng.random((steps, *p0.shape[:-1], 1)) < cfg.jump_prob
        jumps = np.where(jump_at, rng.standard_normal((steps, *p0.shape)) * cfg.jump_std * s, 0.0)
    out = np.empty((steps + 1, *p0.shape))
    p, v = p0.astype(np.float64), v0.astype(np.float64)
    out[0] = p
    for k in range(steps):
        excess = p - np.clip(p, lo, hi)
        v = a * v + kick * noise[k] - cfg.boundary_pull * excess
        speed = np.linalg.norm(v, axis=-1, keepdims=True)
        v = v * np.minimum(1.0, max_speed / np.maximum(speed, 1e-12))
        p = p + v
        if jumps is not None:
            p = p + jumps[k]
        out[k + 1] = p
    return out


def _camera_shift(rng: np.random.Generator, t_len: int, cfg: ScenarioConfig) -> np.ndarray:
    """[T, 2] image shift of a moving camera: OU velocity, a spring back to zero, shift 0 at 0."""
    s = cfg.length_scale
    a = math.exp(-1.0 / cfg.camera_tau)
    kick = math.sqrt(1.0 - a * a) * cfg.camera_speed_std * s
    noise = rng.standard_normal((t_len, 2))
    out = np.zeros((t_len, 2))
    if t_len == 0:
        return out
    u = noise[0] * cfg.camera_speed_std * s
    for k in range(1, t_len):
        u = a * u + kick * noise[k] - cfg.camera_pull * out[k - 1]
        out[k] = out[k - 1] + u
    return out


def _simulate_sizes(
    rng: np.random.Generator, base: np.ndarray, t_len: int, cfg: ScenarioConfig
) -> np.ndarray:
    """Sizes [T, N, 2] around base sizes [N, 2] (scaled pixels), stationary from frame 0.

    Log-scale and log-aspect are an AR(1) process passed through a second AR(1) low-pass of
    the same time constant (smooth, mean-reverting); a burn-in makes frame 0 stationary.
    """
    b = math.exp(-1.0 / cfg.size_tau)
    burn = int(math.ceil(5 * cfg.size_tau))
    # the std that gives the low-passed output the stationary std asked for
    std = np.array([cfg.scale_std, cfg.aspect_std]) * (1 + b) / math.sqrt(1 + b * b)
    noise = rng.standard_normal((burn + t_len, base.shape[0], 2)) * std
    x = noise[0]
    y = x.copy()
    z = np.empty((t_len, base.shape[0], 2))  # (log-scale, log-aspect)
    for k in range(1, burn + t_len):
        x = b * x + math.sqrt(1.0 - b * b) * noise[k]
        y = b * y + (1.0 - b) * x
        if k >= burn:
            z[k - burn] = y
    log_wh = np.stack([z[..., 0] + z[..., 1], z[..., 0] - z[..., 1]], axis=-1)
    lo, hi = (v * cfg.length_scale for v in cfg.size_bounds)
    return np.clip(base * np.exp(log_wh), lo, hi)


def _start_state(rng: np.random.Generator, n: int, cfg: ScenarioConfig):
    """Centres uniform in the inner image region and stationary velocities, [n, 2] each."""
    s = cfg.length_scale
    wh = np.array(cfg.image_size, dtype=np.float64)
    margin = np.minimum(cfg.boundary_margin * s, 0.5 * wh)
    p0 = margin + rng.random((n, 2)) * (wh - 2 * margin)
    v0 = rng.standard_normal((n, 2)) * cfg.speed_std * s
    return p0, v0


def _occlusion_spans(rng: np.random.Generator, cfg: ScenarioConfig) -> list[tuple[int, int]]:
    """Non-overlapping [start, stop) spans after the warm-up, separated by >= 1 frame."""
    t_len, k = cfg.num_frames, cfg.num_occlusions
    lengths = rng.integers(cfg.occlusion_length[0], cfg.occlusion_length[1] + 1, size=k)
    offsets_u = rng.random(k)
    avail = t_len - cfg.occlusion_warmup
    while k and avail - lengths[:k].sum() - (k - 1) < 0:  # drop spans that do not fit
        k -= 1
    if k == 0:
        return []
    lengths = lengths[:k]
    free = avail - int(lengths.sum()) - (k - 1)
    offsets = np.sort(np.floor(offsets_u[:k] * (free + 1)).astype(int))
    starts = cfg.occlusion_warmup + offsets + np.concatenate([[0], np.cumsum(lengths + 1)[:-1]])
    return [(int(a), int(a + n)) for a, n in zip(starts, lengths, strict=True)]


def _noisy_boxes(rng: np.random.Generator, boxes: np.ndarray, cfg: ScenarioConfig) -> np.ndarray:
    """Detector noise on true boxes [..., 4]: centre ~ size, multiplicative size."""
    eps = rng.standard_normal(boxes.shape)
    wh = boxes[..., 2:]
    centre = boxes[..., :2] + cfg.pos_noise * wh * eps[..., :2]
    size = wh * np.exp(cfg.size_noise * eps[..., 2:])
    return np.concatenate([centre, size], axis=-1)


def _detect_objects(
    rng: np.random.Generator, objects: np.ndarray, hidden: np.ndarray, cfg: ScenarioConfig
):
    """The detector on true boxes [T, N, 4]: (detected [T, N], noisy boxes, scores [T, N]).

    An object is detected where it is not ``hidden`` and not missed (``miss_prob``); every
    object (target or look-alike) has the same noise model and score distribution.
    """
    detected = ~hidden & (rng.random(hidden.shape) >= cfg.miss_prob)
    boxes = _noisy_boxes(rng, objects, cfg)
    scores = _beta(rng, cfg.target_score_mean, cfg.target_score_concentration, hidden.shape)
    return detected, boxes, scores


def _clutter(
    rng: np.random.Generator,
    t_len: int,
    cfg: ScenarioConfig,
    aspect: float,
    shift: np.ndarray | None = None,
):
    """Poisson clutter: (counts [T], boxes [sum(counts), 4], scores), frames in order.

    Centres uniform over the image (moved by ``shift`` [T, 2] of their frame and wrapped back
    into the image when given), log-uniform widths, heights ``aspect`` times the width with a
    log-normal spread.
    """
    s = cfg.length_scale
    counts = rng.poisson(cfg.clutter_rate, size=t_len)
    n_clutter = int(counts.sum())
    wh = np.array(cfg.image_size, dtype=np.float64)
    c_centre = rng.random((n_clutter, 2)) * wh
    lo, hi = (math.log(v * s) for v in cfg.clutter_size_range)
    c_w = np.exp(lo + (hi - lo) * rng.random(n_clutter))
    c_h = c_w * aspect * np.exp(cfg.clutter_aspect_std * rng.standard_normal(n_clutter))
    c_scores = _beta(rng, cfg.clutter_score_mean, cfg.clutter_score_concentration, n_clutter)
    if shift is not None:
        c_centre = np.mod(c_centre + np.repeat(shift, counts, axis=0), wh)
    c_boxes = np.concatenate([c_centre, c_w[:, None], c_h[:, None]], axis=-1)
    return counts, c_boxes, c_scores


def _assemble_frames(
    rng: np.random.Generator,
    detected: np.ndarray,
    obj_boxes: np.ndarray,
    obj_scores: np.ndarray,
    counts: np.ndarray,
    c_boxes: np.ndarray,
    c_scores: np.ndarray,
    m: int,
):
    """Per frame: the detected objects and the clutter, the ``m`` best kept, shuffled.

    Returns (boxes [T, m, 4], scores [T, m], valid [T, m], source [T, m]) with source 0 for
    object 0 (the target), 1 + d for object 1 + d, `SOURCE_CLUTTER`, `SOURCE_PADDING`.
    """
    t_len, n_obj = detected.shape
    boxes = np.zeros((t_len, m, 4))
    scores = np.zeros((t_len, m))
    valid = np.zeros((t_len, m), dtype=bool)
    source = np.full((t_len, m), SOURCE_PADDING, dtype=np.int64)
    obj_source = np.arange(n_obj)  # 0 = target, 1 + d = distractor d
    c_start = np.concatenate([[0], np.cumsum(counts)])
    for t in range(t_len):
        seen = detected[t]
        clutter = slice(c_start[t], c_start[t + 1])
        f_boxes = np.concatenate([obj_boxes[t, seen], c_boxes[clutter]])
        f_scores = np.concatenate([obj_scores[t, seen], c_scores[clutter]])
        f_source = np.concatenate(
            [obj_source[seen], np.full(counts[t], SOURCE_CLUTTER, dtype=np.int64)]
        )
        keep = np.argsort(-f_scores, kind="stable")[:m]
        keep = keep[rng.permutation(keep.size)]
        n = keep.size
        boxes[t, :n], scores[t, :n], source[t, :n] = f_boxes[keep], f_scores[keep], f_source[keep]
        valid[t, :n] = True
    return boxes, scores, valid, source


def _detections(boxes, scores, valid, cfg: ScenarioConfig) -> Detections:
    return Detections.from_arrays(
        boxes,
        scores,
        valid,
        image_size=cfg.image_size,
        box_format="cxcywh",
        fps=cfg.fps,
        query="target",
        detector="synthetic",
    )


def simulate(config: ScenarioConfig, seed: int = 0) -> World:
    """Simulate one sequence of ``config`` with ``np.random.default_rng(seed)``.

    Example:
        >>> w1 = simulate(PRESETS["easy"].replace(num_frames=12), seed=5)
        >>> w2 = simulate(PRESETS["easy"].replace(num_frames=12), seed=5)
        >>> bool((w1.detections.boxes == w2.detections.boxes).all())
        True
    """
    cfg = config
    t_len, d_num, m = cfg.num_frames, cfg.num_distractors, cfg.max_detections
    s = cfg.length_scale
    # the 8th stream (camera) leaves the first seven as they were with spawn(7)
    streams = np.random.default_rng(seed).spawn(8)
    r_target, r_size, r_occ, r_dist, r_det, r_clutter, r_order, r_camera = streams

    # -- target -----------------------------------------------------------------------------
    base = np.array(cfg.target_size, dtype=np.float64) * s
    p0, v0 = _start_state(r_target, 1, cfg)
    centres = _simulate_centres(r_target, p0, v0, max(t_len - 1, 0), cfg)[:t_len, 0]
    sizes = _simulate_sizes(r_size, base[None], t_len, cfg)[:, 0]
    target = np.concatenate([centres, sizes], axis=-1).reshape(t_len, 4)

    # -- occlusion spans and occluder rectangles ----------------------------------------------
    occluded = np.zeros(t_len, dtype=bool)
    occluder = np.full((t_len, 4), np.nan)
    for start, stop in _occlusion_spans(r_occ, cfg):
        occluded[start:stop] = True
        path = target[start:stop]
        x0 = (path[:, 0] - path[:, 2] / 2).min() - cfg.occluder_margin * s
        y0 = (path[:, 1] - path[:, 3] / 2).min() - cfg.occluder_margin * s
        x1 = (path[:, 0] + path[:, 2] / 2).max() + cfg.occluder_margin * s
        y1 = (path[:, 1] + path[:, 3] / 2).max() + cfg.occluder_margin * s
        shown = slice(max(start - cfg.occluder_lead, 0), stop + cfg.occluder_lead)
        occluder[shown] = [(x0 + x1) / 2, (y0 + y1) / 2, x1 - x0, y1 - y0]

    # -- distractors ------------------------------------------------------------------------
    d_base = base * np.exp(cfg.distractor_size_spread * r_dist.standard_normal((d_num, 1)))
    d_p0, d_v0 = _start_state(r_dist, d_num, cfg)
    crosses = (r_dist.random(d_num) < cfg.distractor_cross_prob) & (t_len > 0)
    t_cross = np.where(crosses, r_dist.integers(0, max(t_len, 1), size=d_num), 0)
    offset = r_dist.standard_normal((d_num, 2)) * 0.5 * base
    if t_len:
        d_p0 = np.where(crosses[:, None], target[t_cross, :2] + offset, d_p0)
    steps = max(t_len - 1, 0)
    forward = _simulate_centres(r_dist, d_p0, d_v0, steps, cfg)
    backward = _simulate_centres(r_dist, d_p0, -d_v0, steps, cfg)
    rel = np.arange(t_len)[:, None] - t_cross[None, :]  # [T, D] frames after the anchor
    cols = np.arange(d_num)[None, :]
    d_centres = np.where(
        (rel >= 0)[..., None],
        forward[np.maximum(rel, 0), cols],
        backward[np.maximum(-rel, 0), cols],
    )
    d_sizes = _simulate_sizes(r_dist, d_base, t_len, cfg)
    distractors = np.concatenate([d_centres, d_sizes], axis=-1).reshape(t_len, d_num, 4)

    # -- moving camera: the scene above is in world coordinates, shift it into the image ------
    shift = None
    if cfg.camera_speed_std > 0:
        shift = _camera_shift(r_camera, t_len, cfg)
        move = np.concatenate([shift, np.zeros_like(shift)], axis=-1)  # [T, 4]: centres only
        target, distractors, occluder = target + move, distractors + move[:, None], occluder + move

    # -- detector: target and distractors share the model --------------------------------------
    objects = np.concatenate([target[:, None], distractors], axis=1)  # [T, 1 + D, 4]
    behind = np.zeros((t_len, 1 + d_num), dtype=bool)
    behind[:, 0] = occluded
    with np.errstate(invalid="ignore"):  # NaN occluder rows compare False
        half = occluder[:, None, 2:] / 2
        inside = (np.abs(objects[..., :2] - occluder[:, None, :2]) <= half).all(-1)
    behind[:, 1:] = inside[:, 1:]
    detected, obj_boxes, obj_scores = _detect_objects(r_det, objects, behind, cfg)

    # -- clutter ------------------------------------------------------------------------------
    aspect = cfg.target_size[1] / cfg.target_size[0]
    counts, c_boxes, c_scores = _clutter(r_clutter, t_len, cfg, aspect, shift)

    # -- assemble frames: keep the M best, shuffle -------------------------------------------
    boxes, scores, valid, source = _assemble_frames(
        r_order, detected, obj_boxes, obj_scores, counts, c_boxes, c_scores, m
    )

    target_slot = _slot_of(source, SOURCE_TARGET)
    distractor_slots = np.array([_slot_of(source, 1 + d) for d in range(d_num)], dtype=np.int64)
    return World(
        config=cfg,
        seed=seed,
        detections=_detections(boxes, scores, valid, cfg),
        target_boxes=target,
        distractor_boxes=distractors,
        occluded=occluded,
        occluder_boxes=occluder,
        target_slot=target_slot,
        distractor_slots=distractor_slots.T.reshape(t_len, d_num),
        det_source=source,
    )


def detect_trajectories(
    target_boxes,
    others=None,
    *,
    image_size: tuple[int, int],
    fps: float = 30.0,
    config: ScenarioConfig | None = None,
    seed: int = 0,
    max_detections: int | None = None,
    return_source: bool = False,
):
    """The simulated detector of `simulate` applied to given true boxes (e.g. real tracks).

    The target and each look-alike in ``others`` are detected exactly as in `simulate`:
    missed with probability ``miss_prob``, centre noise ``N(0, (pos_noise · size)²)``,
    log-size noise ``N(0, size_noise²)``, Beta scores of mean ``target_score_mean``; plus
    ``Poisson(clutter_rate)`` clutter boxes per frame (their h / w around the target's median
    aspect); then the ``max_detections`` best of a frame are kept and shuffled. The motion,
    occlusion and distractor knobs of ``config`` are not used: the boxes given are the world.

    Args:
        target_boxes: [T, 4] true (cx, cy, w, h) of the target; a row with a NaN (or w or
            h <= 0) is a frame where it is absent or occluded: no detection of it.
        others: optional [N, T, 4] true boxes of look-alikes (NaN rows: absent).
        image_size: (W, H) pixels (sets the clutter area and the length scale of the
            clutter sizes; replaces the config's).
        fps: frame rate of the returned `Detections` (metadata).
        config: the detector knobs (a `ScenarioConfig`; default ``ScenarioConfig()``).
        seed: seed of ``np.random.default_rng``; the same seed gives identical output.
        max_detections: M, slots per frame (the best kept); None (default): as many as the
            busiest frame needs, so nothing is dropped (the config's M is not used).
        return_source: also return the [T, M] source code of each slot (0 target, 1 + n
            look-alike n, `SOURCE_CLUTTER`, `SOURCE_PADDING`).

    Returns:
        A `Detections` (query "target", detector "synthetic"), or ``(detections, source)``.

    Example:
        >>> gt = np.tile([[100.0, 100.0, 40.0, 80.0]], (5, 1))
        >>> gt[2] = np.nan
        >>> d, src = detect_trajectories(gt, image_size=(320, 240), seed=1, return_source=True)
        >>> d.num_frames, bool((src[2] == SOURCE_TARGET).any())
        (5, False)
    """
    target = np.asarray(target_boxes, dtype=np.float64)
    if target.ndim != 2 or target.shape[1] != 4:
        raise ValueError(f"target_boxes must be [T, 4], got {list(target.shape)}")
    t_len = target.shape[0]
    if others is None:
        others = np.zeros((0, t_len, 4))
    others = np.asarray(others, dtype=np.float64)
    if others.ndim != 3 or others.shape[1:] != (t_len, 4):
        raise ValueError(f"others must be [N, T, 4] with T = {t_len}, got {list(others.shape)}")
    cfg = (config if config is not None else ScenarioConfig()).replace(
        image_size=tuple(int(v) for v in image_size), fps=float(fps), num_frames=t_len
    )
    r_det, r_clutter, r_order = np.random.default_rng(seed).spawn(3)

    objects = np.concatenate([target[:, None], others.transpose(1, 0, 2)], axis=1)
    with np.errstate(invalid="ignore"):
        present = np.isfinite(objects).all(-1) & (objects[..., 2:] > 0).all(-1)
    safe = np.where(present[..., None], objects, np.array([0.0, 0.0, 1.0, 1.0]))
    detected, obj_boxes, obj_scores = _detect_objects(r_det, safe, ~present, cfg)

    shown = present[:, 0]
    aspect = (
        float(np.median(target[shown, 3] / target[shown, 2]))
        if shown.any()
        else cfg.target_size[1] / cfg.target_size[0]
    )
    counts, c_boxes, c_scores = _clutter(r_clutter, t_len, cfg, aspect)
    m = max_detections
    if m is None:
        m = max(int((detected.sum(1) + counts).max(initial=0)), 1)
    boxes, scores, valid, source = _assemble_frames(
        r_order, detected, obj_boxes, obj_scores, counts, c_boxes, c_scores, int(m)
    )
    dets = _detections(boxes, scores, valid, cfg.replace(max_detections=int(m)))
    return (dets, source) if return_source else dets


def _slot_of(source: np.ndarray, code: int) -> np.ndarray:
    """[T] slot index whose source is ``code``, -1 where none."""
    hit = source == code
    return np.where(hit.any(-1), hit.argmax(-1), -1).astype(np.int64)
