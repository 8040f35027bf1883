"""Video reader and writer: round trips, frame folders (incl. the shared OTB/DAVIS data), errors."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")

from mhekf_jax.viz.video import VideoWriter, open_video, write_video  # noqa: E402

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data"
OTB = DATA / "otb-crossing" / "img"
DAVIS = DATA / "davis2016" / "JPEGImages" / "480p" / "bmx-trees"


def _frames(n=6, size=(64, 48)):
    w, h = size
    out = []
    for i in range(n):
        f = np.zeros((h, w, 3), np.uint8)
        f[..., 0] = 30 * i  # red ramps over time, green and blue constant: checks RGB order
        f[..., 1] = 200
        f[..., 2] = 50
        out.append(f)
    return out


def test_mp4_round_trip_keeps_count_size_fps_and_rgb_order(tmp_path):
    frames = _frames()
    path = write_video(tmp_path / "clip.mp4", frames, fps=12)
    video = open_video(path)
    assert (video.num_frames, video.size, video.fps) == (6, (64, 48), 12.0)
    back = list(video)
    assert len(back) == 6
    for a, b in zip(frames, back, strict=True):
        assert b.dtype == np.uint8 and b.shape == (48, 64, 3)
        assert np.abs(a.astype(int) - b.astype(int)).mean(axis=(0, 1)).max() < 12


def test_reader_iterates_again_from_the_start(tmp_path):
    video = open_video(write_video(tmp_path / "c.mp4", _frames(4), fps=5))
    assert sum(1 for _ in video) == sum(1 for _ in video) == 4


def test_writer_leaves_no_file_when_the_block_fails(tmp_path):
    out = tmp_path / "a.mp4"
    out.write_bytes(b"old")
    with pytest.raises(RuntimeError, match="boom"), VideoWriter(out, fps=5, size=(32, 16)) as w:
        w.write(np.zeros((16, 32, 3), np.uint8))
        raise RuntimeError("boom")
    assert out.read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.mp4"]


def test_writer_rejects_a_frame_of_the_wrong_size(tmp_path):
    with (
        pytest.raises(ValueError, match="does not match"),
        VideoWriter(tmp_path / "a.mp4", fps=5, size=(32, 16)) as w,
    ):
        w.write(np.zeros((10, 10, 3), np.uint8))
    assert not (tmp_path / "a.mp4").exists()


def test_frame_folder_sorts_naturally_and_takes_fps(tmp_path):
    for i in (10, 2, 1):
        img = np.full((24, 32, 3), i, np.uint8)
        cv2.imwrite(str(tmp_path / f"{i}.png"), img)
    (tmp_path / "notes.txt").write_text("not a frame")
    video = open_video(tmp_path, fps=25)
    assert [f.name for f in video.files] == ["1.png", "2.png", "10.png"]
    assert (video.num_frames, video.size, video.fps) == (3, (32, 24), 25.0)
    assert [int(f[0, 0, 0]) for f in video] == [1, 2, 10]
    assert open_video(tmp_path).fps == 30.0


def test_frame_folder_with_a_frame_of_another_size_names_it(tmp_path):
    cv2.imwrite(str(tmp_path / "1.png"), np.zeros((24, 32, 3), np.uint8))
    cv2.imwrite(str(tmp_path / "2.png"), np.zeros((20, 32, 3), np.uint8))
    with pytest.raises(ValueError, match="2.png"):
        list(open_video(tmp_path))


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda d: d / "missing.mp4", "video not found"),
        (lambda d: d, "no image files"),
        (
            lambda d: (d / "fake.mp4").write_text("not a video") and d / "fake.mp4",
            "cannot read video",
        ),
    ],
    ids=["missing", "empty-folder", "not-a-video"],
)
def test_bad_input_raises_valueerror_naming_the_path(tmp_path, make, match):
    path = make(tmp_path)
    with pytest.raises(ValueError, match=match) as e:
        open_video(path)
    assert str(path) in str(e.value)


@pytest.mark.skipif(not OTB.is_dir(), reason="shared OTB data not present")
def test_otb_img_folder_streams_rgb_frames():
    video = open_video(OTB)
    assert (video.num_frames, video.size) == (120, (360, 240))
    first, second = itertools.islice(video, 2)
    assert first.shape == (240, 360, 3) and first.dtype == np.uint8
    bgr = cv2.imread(str(OTB / "0001.jpg"))
    assert np.array_equal(first, bgr[..., ::-1])
    assert not np.array_equal(first, second)
    assert open_video(OTB.parent).num_frames == 120  # the sequence folder: its img/ is used


@pytest.mark.skipif(not DAVIS.is_dir(), reason="shared DAVIS data not present")
def test_davis_jpeg_folder_opens():
    video = open_video(DAVIS)
    assert video.num_frames > 0 and video.size == (854, 480)
    assert next(iter(video)).shape == (480, 854, 3)


def test_docstring_examples_run():
    import doctest

    from mhekf_jax.viz import video as module

    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0 and result.failed == 0
