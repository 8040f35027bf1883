"""Overlay frames, the overlay video and the trajectory plot."""

from __future__ import annotations

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")

import mhekf_jax as mk  # noqa: E402
from mhekf_jax.core.detections import Detections  # noqa: E402
from mhekf_jax.io.tracks import TrackRecord  # noqa: E402
from mhekf_jax.viz.render import (  # noqa: E402
    COLORS,
    auto_scale,
    hypothesis_weights,
    plot_trajectory,
    render_frame,
    render_video,
    top_detection_boxes,
)
from mhekf_jax.viz.video import open_video  # noqa: E402

SIZE, T = (160, 120), 16


@pytest.fixture(scope="module")
def scene():
    # the same shapes as in test_trackio and test_cli: one compilation per test process
    dets, gt = mk.synthetic.make_scenario(
        "clutter", seed=1, num_frames=T, image_size=SIZE, max_detections=6
    )
    return dets, gt, mk.track(dets, capacity=8, init_box=gt[0])


def _black(n=T):
    return (np.zeros((SIZE[1], SIZE[0], 3), np.uint8) for _ in range(n))


def test_top_detection_is_the_highest_valid_score_and_nan_without_detections():
    d = Detections.from_frames(
        [([[1, 1, 2, 2], [5, 5, 2, 2]], [0.4, 0.9]), ([], []), ([[7, 7, 2, 2]], [0.1])],
        image_size=(10, 10),
    )
    top = top_detection_boxes(d)
    assert top[0].tolist() == [5, 5, 2, 2] and top[2].tolist() == [7, 7, 2, 2]
    assert np.isnan(top[1]).all()


def test_hypothesis_weights_sum_per_detection_and_split_off_predict_only():
    rec = TrackRecord(
        np.zeros((1, 4)),
        np.zeros((1, 4, 4)),
        np.array([True]),
        np.array([4]),
        weights=np.array([[0.4, 0.3, 0.2, 0.1, 0.0]]),
        det_index=np.array([[2, 2, -1, 0, -1]]),
    )
    per_slot, predict_only = hypothesis_weights(rec, 0, 3)
    np.testing.assert_allclose(per_slot, [0.1, 0.0, 0.7])
    assert predict_only == pytest.approx(0.2)


def test_render_frame_draws_the_map_box_without_touching_the_input(scene):
    dets, gt, out = scene
    frame = np.zeros((SIZE[1], SIZE[0], 3), np.uint8)
    img = render_frame(frame, 5, dets, out, gt=gt)
    assert img.shape == frame.shape and not frame.any()
    green = np.all(img == np.array(COLORS["map"], np.uint8), axis=-1)
    assert green.any()


def test_side_by_side_is_twice_as_wide_with_the_raw_panel_left(scene):
    dets, gt, out = scene
    img = render_frame(np.zeros((SIZE[1], SIZE[0], 3), np.uint8), 5, dets, out, side_by_side=True)
    assert img.shape == (SIZE[1], 2 * SIZE[0], 3)
    orange = np.all(img == np.array(COLORS["raw_top"], np.uint8), axis=-1)
    green = np.all(img == np.array(COLORS["map"], np.uint8), axis=-1)
    assert orange[:, : SIZE[0]].any() and not orange[:, SIZE[0] :].any()
    assert green[:, SIZE[0] :].any() and not green[:, : SIZE[0]].any()


@pytest.mark.parametrize(
    "side_by_side, scale, width",
    [(False, None, SIZE[0]), (True, None, 2 * SIZE[0]), (True, 2, 4 * SIZE[0])],
)
def test_render_video_writes_a_readable_mp4_with_every_frame(
    tmp_path, scene, side_by_side, scale, width, capsys
):
    dets, gt, out = scene
    n = render_video(
        _black(),
        dets,
        out,
        tmp_path / "o.mp4",
        fps=10,
        side_by_side=side_by_side,
        gt=gt,
        scale=scale,
        progress=True,
    )
    video = open_video(tmp_path / "o.mp4")
    assert n == T and sum(1 for _ in video) == T
    assert video.size[0] == width and video.fps == 10.0
    assert capsys.readouterr().err.startswith(f"rendering {T}/{T} frames in ")


def test_render_video_stops_at_num_frames(tmp_path, scene):
    dets, _, out = scene
    assert render_video(_black(), dets, out, tmp_path / "o.mp4", num_frames=4) == 4
    assert open_video(tmp_path / "o.mp4").num_frames == 4


def test_render_video_without_frames_is_an_error_and_writes_nothing(tmp_path, scene):
    dets, _, out = scene
    with pytest.raises(ValueError, match="no frames"):
        render_video(iter(()), dets, out, tmp_path / "o.mp4")
    assert list(tmp_path.iterdir()) == []


def test_a_track_without_hypotheses_renders(tmp_path, scene):
    dets, _, out = scene
    rec = TrackRecord(
        np.asarray(out.map_box, float),
        np.full((T, 4, 4), np.nan),
        np.asarray(out.tracking),
        np.ones(T, int),
    )
    assert render_video(_black(), dets, rec, tmp_path / "o.mp4", side_by_side=True) == T


def test_auto_scale_makes_small_frames_at_least_480_tall():
    assert auto_scale((360, 240)) == 2.0 and auto_scale((1280, 720)) == 1.0


def test_trajectory_png_is_written(tmp_path, scene):
    dets, gt, out = scene
    path = plot_trajectory(dets, out, tmp_path / "traj.png", gt=gt)
    img = cv2.imread(str(path))
    assert img is not None and img.shape[1] > img.shape[0] > 100
    assert [p.name for p in tmp_path.iterdir()] == ["traj.png"]


def test_docstring_examples_run():
    import doctest

    from mhekf_jax.viz import render as module

    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0 and result.failed == 0
