"""Ground-truth loaders on the shared real files and on malformed temporary files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mhekf_jax.data.groundtruth import load_groundtruth, mot_track_lengths

DATA = Path(__file__).resolve().parents[3] / "shared" / "data"
if not DATA.exists():
    DATA = Path("/work/shared/data")
needs_data = pytest.mark.skipif(not DATA.exists(), reason="shared data not present")


@needs_data
@pytest.mark.parametrize(
    ("name", "length", "first_xywh"),
    [("otb-crossing", 120, [205, 151, 17, 50]), ("otb-soccer", 392, [302, 135, 67, 81])],
)
def test_otb_real_files_tab_and_comma(name, length, first_xywh):
    gt = load_groundtruth(DATA / name / "groundtruth_rect.txt")
    x, y, w, h = first_xywh
    assert gt.shape == (length, 4) and gt.dtype == np.float64
    np.testing.assert_array_equal(gt[0], [x + w / 2, y + h / 2, w, h])
    assert np.isfinite(gt).all()


@needs_data
def test_davis_mask_box_is_tight_with_plus_one_size():
    from PIL import Image

    folder = DATA / "davis2016" / "Annotations" / "480p" / "bmx-trees"
    gt = load_groundtruth(folder)
    assert gt.shape == (80, 4) and np.isfinite(gt).all()
    mask = np.asarray(Image.open(folder / "00000.png")) > 0
    rows, cols = np.nonzero(mask)
    w, h = cols.max() - cols.min() + 1, rows.max() - rows.min() + 1
    np.testing.assert_array_equal(gt[0], [cols.min() + w / 2, rows.min() + h / 2, w, h])


@needs_data
def test_mot_real_file_one_id_one_based_frames():
    path = DATA / "mot15-tud" / "TUD-Campus" / "gt" / "gt.txt"
    assert mot_track_lengths(path) == {1: 24, 2: 48, 3: 63, 4: 71, 5: 71, 6: 9, 7: 48, 8: 25}
    gt = load_groundtruth(path, target_id=1, num_frames=71)
    assert gt.shape == (71, 4) and np.isfinite(gt).all(1).sum() == 24
    np.testing.assert_array_equal(gt[0], [399 + 121 / 2, 182 + 229 / 2, 121, 229])
    with pytest.raises(ValueError, match="target_id"):
        load_groundtruth(path)
    with pytest.raises(ValueError, match="no rows for target_id=99"):
        load_groundtruth(path, target_id=99)


def test_otb_absent_rows_and_space_separator(tmp_path):
    p = tmp_path / "groundtruth_rect.txt"
    p.write_text("1 2 4 6\nNaN,NaN,NaN,NaN\n0,0,0,0\r\n3\t4\t2\t2\n\n")
    gt = load_groundtruth(p, num_frames=5)
    assert gt.shape == (5, 4)
    np.testing.assert_array_equal(gt[0], [3, 5, 4, 6])
    assert np.isnan(gt[1:3]).all() and np.isnan(gt[4]).all()
    np.testing.assert_array_equal(gt[3], [4, 5, 2, 2])


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("1,2,3,4\n1,2,3\n", "line 2: expected 4 values"),
        ("1,2,3,4\n1,x,3,4\n", "line 2: field 'y' is not a number"),
        ("1,2,-3,4\n", "line 1: negative width"),
        ("1,2,3,4\n\n1,2,3,4\n", "line 2: empty line"),
        ("1,2,inf,4\n", "line 1: field 'w' is not finite"),
    ],
)
def test_otb_malformed_names_file_and_line(tmp_path, text, match):
    p = tmp_path / "groundtruth_rect.txt"
    p.write_text(text)
    with pytest.raises(ValueError, match=match) as e:
        load_groundtruth(p)
    assert str(p) in str(e.value)


def test_otb_longer_than_num_frames_is_an_error(tmp_path):
    p = tmp_path / "g.txt"
    p.write_text("1,2,3,4\n1,2,3,4\n")
    with pytest.raises(ValueError, match="line 2: .*num_frames=1"):
        load_groundtruth(p, num_frames=1)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("0,1,1,1,5,5,1,-1,-1,-1\n", "line 1: field 'frame' must be an integer >= 1"),
        ("1,1,1,1,5\n", "line 1: expected at least 6"),
        ("1,1,1,1,5,a,1\n", "line 1: field 'h' is not a number"),
        ("1,1,1,1,5,5,1\n1,1,1,1,5,5,1\n", "line 2: id 1 appears twice in frame 1"),
        ("1,1,1,1,-5,5,1\n", "line 1: negative width"),
    ],
)
def test_mot_malformed_names_file_and_line(tmp_path, text, match):
    p = tmp_path / "gt.txt"
    p.write_text(text)
    with pytest.raises(ValueError, match=match):
        load_groundtruth(p, target_id=1)


def test_mot_skips_conf_zero_and_fills_gaps(tmp_path):
    p = tmp_path / "gt.txt"
    p.write_text("1,7,0,0,4,4,1,1,1\n2,7,9,9,4,4,0,1,1\n3,7,2,0,4,4,1,1,1\n")
    gt = load_groundtruth(p, target_id=7)
    assert gt.shape == (3, 4) and np.isnan(gt[1]).all()
    with pytest.raises(ValueError, match="beyond num_frames=2"):
        load_groundtruth(p, target_id=7, num_frames=2)


def test_davis_empty_mask_is_nan_and_label_selects_object(tmp_path):
    from PIL import Image

    m0 = np.zeros((10, 12), np.uint8)
    m0[2:5, 3:9] = 1
    m0[7, 0] = 2
    Image.fromarray(m0).save(tmp_path / "00000.png")
    Image.fromarray(np.zeros((10, 12), np.uint8)).save(tmp_path / "00001.png")
    gt = load_groundtruth(tmp_path, target_id=1)
    np.testing.assert_array_equal(gt[0], [3 + 3, 2 + 1.5, 6, 3])
    assert np.isnan(gt[1]).all()
    assert load_groundtruth(tmp_path)[0, 3] == 6  # all labels: rows 2..7


def test_missing_path_and_bad_format(tmp_path):
    with pytest.raises(FileNotFoundError):
        load_groundtruth(tmp_path / "nope.txt")
    with pytest.raises(ValueError, match="no .png"):
        load_groundtruth(tmp_path)
    (tmp_path / "g.txt").write_text("1,2,3,4\n")
    with pytest.raises(ValueError, match="format must be one of"):
        load_groundtruth(tmp_path / "g.txt", format="xml")
    (tmp_path / "bad.png").write_bytes(b"not a png")
    with pytest.raises(ValueError, match="cannot read the mask"):
        load_groundtruth(tmp_path)
