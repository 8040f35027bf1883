"""Detector front-end without torch: selection helpers, OpenCV detectors on real frames,
streaming with checkpoints, progress bar, masks file, option errors."""

from __future__ import annotations

import doctest
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mhekf_jax.detect import (
    DETECTORS,
    Detector,
    DetectorUnavailable,
    MaskStore,
    detect_frames,
    load_masks,
    logistic_score,
    make_detector,
    parse_resize,
    resized_size,
    save_masks,
)
from mhekf_jax.detect.detector import box_iou, mask_box, nms, select_detections
from mhekf_jax.io import load_detections

DATA = Path(__file__).resolve().parents[3] / "shared" / "data"
CROSSING = DATA / "otb-crossing"
SOCCER = DATA / "otb-soccer"
BREAKDANCE = DATA / "davis2016" / "JPEGImages" / "480p" / "breakdance"


def read_rgb(path: Path) -> np.ndarray:
    cv2 = pytest.importorskip("cv2")
    if not path.is_file():
        pytest.skip(f"{path} is not here")
    return np.ascontiguousarray(cv2.imread(str(path))[:, :, ::-1])


def otb_box(seq: Path, t: int) -> np.ndarray:
    """Ground truth of 0-based frame t as xyxy (OTB files: x, y, w, h; tabs or commas)."""
    line = (seq / "groundtruth_rect.txt").read_text().splitlines()[t]
    x, y, w, h = (float(v) for v in line.replace(",", " ").split())
    return np.array([[x, y, x + w, y + h]])


class FakeDetector(Detector):
    """Deterministic: frame value v gives one box at (v, v) and score v / 255."""

    name = "fake"

    def __init__(self, batch_size: int = 2):
        super().__init__("thing", batch_size=batch_size)
        self.batches: list[int] = []

    def _detect_batch(self, frames):
        self.batches.append(len(frames))
        out = []
        for f in frames:
            v = float(f[0, 0, 0])
            out.append((np.array([[v, v, v + 10, v + 20]]), np.array([v / 255])))
        return out


def frames_of(values, size=(64, 48)):
    w, h = size
    for v in values:
        yield np.full((h, w, 3), v, np.uint8)


# -- helpers ---------------------------------------------------------------------------


def test_logistic_score_is_monotone_in_unit_interval_with_center_at_half():
    raw = np.linspace(-50, 50, 1001)
    s = logistic_score(raw, center=1.0, scale=0.25)
    assert np.all(np.diff(s) >= 0) and s.min() >= 0 and s.max() <= 1
    assert logistic_score(1.0, 1.0, 0.25) == pytest.approx(0.5)
    assert logistic_score(1.0 + 0.25 * np.log(9), 1.0, 0.25) == pytest.approx(0.9)


@pytest.mark.parametrize(
    "text, expected",
    [
        ("2x", 2.0),
        ("0.5", 0.5),
        ("1.5X", 1.5),
        ("640", 640),
        ("640px", 640),
        ("none", None),
        (None, None),
        (0.25, 0.25),
        (320, 320),
    ],
)
def test_parse_resize_reads_scale_and_long_side(text, expected):
    assert parse_resize(text) == expected


@pytest.mark.parametrize("text", ["abc", "-2x", "0", "8", "0x", "nanx", True])
def test_parse_resize_rejects_bad_values(text):
    with pytest.raises(ValueError, match="resize"):
        parse_resize(text)


def test_resized_size_scale_and_long_side():
    assert resized_size(360, 240, 2.0) == (720, 480)
    assert resized_size(854, 480, 640) == (640, 360)
    assert resized_size(240, 360, 720) == (480, 720)
    assert resized_size(5, 3, 0.01) == (1, 1)


def test_select_detections_clips_thresholds_suppresses_and_caps():
    boxes = np.array(
        [
            [-5, -5, 20, 20],  # clipped to [0, 0, 20, 20]
            [1, 1, 20, 20],  # overlaps the first: suppressed by NMS
            [30, 30, 30, 40],  # zero width: dropped
            [50, 5, 70, 25],
            [80, 5, 200, 30],  # clipped to x1 = 100
            [10, 30, 20, 40],  # score below threshold
        ],
        dtype=float,
    )
    scores = np.array([0.9, 0.95, 0.8, 0.6, 0.7, 0.1])
    keep, clipped = select_detections(
        boxes, scores, (100, 50), score_threshold=0.2, nms_iou=0.5, max_detections=3
    )
    assert keep.tolist() == [1, 4, 3]  # best first; 0 is suppressed by 1
    assert clipped[4].tolist() == [80, 5, 100, 30]
    keep, _ = select_detections(boxes, scores, (100, 50))
    assert keep.tolist() == [1, 0, 4, 3, 5]


def test_nms_keeps_disjoint_boxes_and_box_iou_is_symmetric():
    b = np.array([[0, 0, 10, 10], [20, 0, 30, 10], [0, 0, 10, 10.5]])
    assert sorted(nms(b, np.array([0.1, 0.2, 0.3]), 0.5).tolist()) == [1, 2]
    iou = box_iou(b, b)
    assert np.allclose(iou, iou.T) and np.allclose(np.diag(iou), 1)


def test_mask_box_is_tight_with_exclusive_far_edges():
    m = np.zeros((10, 12), bool)
    m[2, 3] = m[6, 8] = True
    assert mask_box(m).tolist() == [3, 2, 9, 7]
    assert mask_box(np.zeros((4, 4), bool)) is None


# -- make_detector -----------------------------------------------------------------------


def test_make_detector_defaults_queries_of_opencv_detectors():
    assert make_detector("hog").query == "person"
    assert make_detector("haar-face").query == "face"
    assert set(DETECTORS) == {"grounding-dino-sam", "grounding-dino", "owlv2", "hog", "haar-face"}


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(name="yolo"), "unknown detector 'yolo'; choose one of grounding-dino-sam"),
        (dict(name="hog", win_size=3), "detector 'hog' has no option 'win_size'"),
        (dict(name="hog", model_id="x"), "takes no model id"),
        (dict(name="hog", batch_size=0), "batch_size"),
        (dict(name="hog", score_threshold=2), "score_threshold"),
        (dict(name="hog", resize="2x"), "resize"),
        (dict(name="hog", query=""), "query"),
        (dict(name="grounding-dino"), "needs a text query"),
    ],
)
def test_make_detector_rejects_bad_options_in_one_line(kwargs, match):
    with pytest.raises(ValueError, match=match) as e:
        make_detector(**kwargs)
    assert "\n" not in str(e.value)


def test_opencv_detector_warns_for_a_query_it_cannot_answer():
    with pytest.warns(UserWarning, match="finds upright people whatever the query"):
        make_detector("hog", "red car")


def test_haar_bad_cascade_is_unavailable_in_one_sentence(tmp_path):
    with pytest.raises(DetectorUnavailable, match="could not be loaded: give a cascade XML"):
        make_detector("haar-face", model_id=str(tmp_path / "nope.xml"))


def test_import_mhekf_jax_detect_loads_no_cv2_torch_or_transformers():
    code = (
        "import sys, mhekf_jax, mhekf_jax.detect; "
        "print([m for m in ('cv2', 'torch', 'transformers') if m in sys.modules])"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


# -- OpenCV detectors on real frames ---------------------------------------------------


def test_hog_finds_the_otb_crossing_pedestrian_at_2x():
    frame = read_rgb(CROSSING / "img" / "0040.jpg")  # 360 x 240, person 20 x 45 px
    boxes, scores = make_detector("hog", resize=2.0)([frame])[0]
    assert boxes.shape[1] == 4 and np.all((scores > 0) & (scores < 1))
    assert np.all(boxes[:, 2] <= 360) and np.all(boxes[:, 3] <= 240)
    assert box_iou(boxes, otb_box(CROSSING, 39)).max() >= 0.3


def test_hog_boxes_map_back_to_original_pixels():
    cv2 = pytest.importorskip("cv2")
    frame = read_rgb(BREAKDANCE / "00000.jpg")  # 854 x 480 with spectators
    det = make_detector("hog", resize=0.5)
    boxes, weights = det.raw_weights(frame)
    small = cv2.resize(frame, (427, 240), interpolation=cv2.INTER_AREA)
    rects, w = cv2.HOGDescriptor.detectMultiScale(det._hog, small, **det._params)
    assert len(boxes) == len(rects) > 0
    expected = np.asarray(rects, float) * [854 / 427, 480 / 240, 854 / 427, 480 / 240]
    expected[:, 2:] += expected[:, :2]
    assert np.allclose(boxes, expected) and np.allclose(weights, np.ravel(w))
    b, s = det([frame])[0]
    assert np.allclose(np.sort(s)[::-1], s) and b[:, 2].max() > 427  # original pixels


def test_hog_on_otb_crossing_frames_gives_a_loadable_detections_file(tmp_path):
    frames = [read_rgb(CROSSING / "img" / f"{t:04d}.jpg") for t in (38, 39, 40)]
    out = tmp_path / "crossing.json"
    det = make_detector("hog", resize=2.0, batch_size=2)
    dets = detect_frames(
        iter(frames), det, image_size=(360, 240), fps=30, num_frames=3, out_path=out
    )
    back = load_detections(out)
    assert back.num_frames == dets.num_frames == 3 and back.image_size == (360, 240)
    assert back.detector == "hog" and back.query == "person" and back.valid.any()
    assert np.allclose(back.boxes[back.valid], dets.boxes[dets.valid])


def test_haar_finds_the_otb_soccer_face():
    frame = read_rgb(SOCCER / "img" / "0177.jpg")  # 640 x 360
    boxes, scores = make_detector("haar-face")([frame])[0]
    assert np.all((scores > 0) & (scores < 1))
    assert box_iou(boxes, otb_box(SOCCER, 176)).max() >= 0.5


def test_haar_scores_are_the_documented_logistic_of_level_weights():
    frame = read_rgb(BREAKDANCE / "00000.jpg")
    det = make_detector("haar-face", max_detections=None, resize=0.75)
    _, weights = det.raw_weights(frame)
    _, scores = det([frame])[0]
    assert len(weights) > 0
    assert np.allclose(np.sort(scores), np.sort(logistic_score(weights, 4.5, 1.5)))


@pytest.mark.parametrize("name", ["hog", "haar-face"])
@pytest.mark.parametrize("shape", [(1, 1, 3), (48, 64, 3), (127, 63, 3)])
def test_opencv_detectors_on_frames_smaller_than_their_window_find_nothing(name, shape):
    boxes, scores = make_detector(name)([np.zeros(shape, np.uint8)])[0]
    assert boxes.shape == (0, 4) and scores.shape == (0,)


def test_detector_rejects_a_frame_that_is_not_rgb_uint8():
    with pytest.raises(ValueError, match="frame 1: expected an H x W x 3 uint8 RGB array"):
        make_detector("hog")([np.zeros((8, 8, 3), np.uint8), np.zeros((8, 8), np.uint8)])


# -- streaming ---------------------------------------------------------------------------


def test_detect_frames_runs_in_batches_and_keeps_frame_order(tmp_path):
    det = FakeDetector(batch_size=2)
    out = tmp_path / "d.npz"
    dets = detect_frames(
        frames_of([10, 20, 30, 40, 50]),
        det,
        image_size=(64, 48),
        fps=25,
        progress=False,
        out_path=out,
    )
    assert det.batches == [2, 2, 1]
    assert dets.num_frames == 5 and dets.fps == 25 and dets.detector == "fake"
    assert dets.query == "thing" and dets.image_size == (64, 48)
    assert dets.frame(2)[0].tolist() == [[35, 39, 10, 18]]  # clipped to H = 48, as cxcywh
    saved = load_detections(out)
    assert np.array_equal(saved.boxes, dets.boxes) and np.array_equal(saved.valid, dets.valid)


def test_detect_frames_checkpoints_a_loadable_prefix(tmp_path):
    out = tmp_path / "d.json"
    seen = []

    def frames():
        for t, frame in enumerate(frames_of([1, 2, 3, 4, 5, 6, 7])):
            if t == 6:
                seen.append(load_detections(out).num_frames)
            yield frame

    detect_frames(
        frames(),
        FakeDetector(2),
        image_size=(64, 48),
        fps=30,
        progress=False,
        out_path=out,
        checkpoint_every=4,
    )
    assert seen == [4] and load_detections(out).num_frames == 7


def test_detect_frames_saves_the_done_frames_when_interrupted(tmp_path):
    out = tmp_path / "d.npz"

    def frames():
        yield from frames_of([1, 2, 3])
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        detect_frames(
            frames(),
            FakeDetector(2),
            image_size=(64, 48),
            fps=30,
            progress=False,
            out_path=out,
            checkpoint_every=0,
        )
    assert load_detections(out).num_frames == 2  # frame 2 was waiting for its batch


def test_detect_frames_rejects_a_frame_of_another_size():
    with pytest.raises(ValueError, match="frame 1: size 32x48 differs from image_size 64x48"):
        detect_frames(
            [np.zeros((48, 64, 3), np.uint8), np.zeros((48, 32, 3), np.uint8)],
            FakeDetector(),
            image_size=(64, 48),
            fps=30,
            progress=False,
        )


def test_detect_frames_of_an_empty_video_gives_zero_frames(tmp_path):
    dets = detect_frames(iter([]), FakeDetector(), image_size=(64, 48), fps=30, progress=False)
    assert dets.num_frames == 0


def test_detect_frames_masks_path_needs_a_mask_detector(tmp_path):
    with pytest.raises(ValueError, match="masks_path needs a detector that keeps masks"):
        detect_frames(
            frames_of([1]),
            FakeDetector(),
            image_size=(64, 48),
            fps=30,
            progress=False,
            masks_path=tmp_path / "m.npz",
        )


def test_detect_frames_with_progress_writes_one_summary_line_to_a_log(capsys):
    kw = dict(image_size=(64, 48), fps=30, num_frames=3)
    detect_frames(frames_of([1, 2, 3]), FakeDetector(), progress=True, **kw)
    err = capsys.readouterr().err
    assert err.startswith("detect [fake] 3/3 frames in ") and err.count("\n") == 1
    assert "\r" not in err
    detect_frames(frames_of([1, 2, 3]), FakeDetector(), **kw)  # auto: no terminal, nothing
    assert capsys.readouterr().err == ""


# -- masks file --------------------------------------------------------------------------


def test_masks_round_trip_through_the_npz_file(tmp_path):
    rng = np.random.default_rng(0)
    frames = [rng.uniform(size=(n, 24, 32)) < 0.1 for n in (2, 0, 3)]
    frames[2][1] = False  # an empty mask
    path = save_masks(frames, tmp_path / "m.npz", (32, 24))
    store = load_masks(path)
    assert store.num_frames == 3 and store.image_size == (32, 24)
    for t, m in enumerate(frames):
        assert np.array_equal(store.frame(t), m)


def test_masks_load_rejects_another_file(tmp_path):
    np.savez(tmp_path / "x.npz", a=np.zeros(3))
    with pytest.raises(ValueError, match="not a mask file"):
        MaskStore.load(tmp_path / "x.npz")


def test_detect_module_docstring_examples_run():
    import mhekf_jax.detect as pkg
    from mhekf_jax.detect import detector, masks, opencv_detectors, registry, stream

    for mod in (pkg, detector, masks, opencv_detectors, registry, stream):
        result = doctest.testmod(mod, optionflags=doctest.ELLIPSIS)
        assert result.failed == 0, mod.__name__


def test_detector_batches_runs_of_one_frame_size():
    det = FakeDetector(batch_size=3)
    frames = [np.zeros((48, 64, 3), np.uint8)] * 2 + [np.zeros((40, 64, 3), np.uint8)] * 4
    assert len(det(frames)) == 6 and det.batches == [2, 3, 1]
