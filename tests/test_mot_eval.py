"""Multi-object scoring (`mhekf_jax.eval.mot`, ``mhekf eval --mot``).

TrackEval and py-motmetrics installed beside OpenCV headless; cases whose scores are worked out
by hand in the comments (not taken from the code under test); the two evaluators against each
other on TUD-Campus; `read_mot`'s errors; the command.

Rows are MOT ``frame,id,x,y,w,h,conf,...``; every box is 100 x 100 px at y = 0 unless said, so
two boxes whose x differ by d overlap with IoU (100 - d) / (100 + d).
"""

from __future__ import annotations

import importlib.util
import json
import math
import os
import re
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import numpy as np
import pytest

from mhekf_jax.eval import mot

ROOT = Path(__file__).resolve().parents[1]
_SHARED = [Path("/work/shared/data"), ROOT.parent / "shared" / "data"]
TUD = next(
    (d / "mot15-tud" / "TUD-Campus" / "gt" / "gt.txt" for d in _SHARED if d.is_dir()),
    _SHARED[-1] / "mot15-tud" / "TUD-Campus" / "gt" / "gt.txt",
)

HAVE_EVALUATORS = all(importlib.util.find_spec(m) for m in ("trackeval", "motmetrics"))
needs_evaluators = pytest.mark.skipif(
    not HAVE_EVALUATORS, reason=f"the 'mot' extra is not installed: {mot.INSTALL}"
)


def box(frame, ident, x, conf=1.0, y=0.0, w=100.0, h=100.0):
    return [frame, ident, x, y, w, h, conf, -1, -1, -1]


def both(gt, res, **kw):
    """(TrackEval's scores, motmetrics' scores) of ``res`` against ``gt``."""
    return mot.evaluate_mot(gt, res, **kw), mot.motmetrics_scores(gt, res)


# --------------------------------------------------------------------------------------------
# (a) installed beside opencv-python-headless


def test_the_evaluators_install_beside_opencv_headless():
    assert metadata.version("opencv-python-headless")
    with pytest.raises(metadata.PackageNotFoundError):
        metadata.version("opencv-python")  # what trackeval's own requirements would pull in
    import cv2

    assert hasattr(cv2, "HOGDescriptor")
    cv2.HOGDescriptor()
    import motmetrics  # noqa: F401
    import trackeval  # noqa: F401

    assert metadata.version("trackeval") == "1.3.0"
    assert metadata.version("motmetrics") == "1.4.0"


def test_pip_check_finds_nothing_but_trackevals_opencv_python_requirement():
    if importlib.util.find_spec("pip") is None:
        pytest.skip("pip is not installed here")
    res = subprocess.run(
        [sys.executable, "-m", "pip", "check"],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "PIP_DISABLE_PIP_VERSION_CHECK": "1"},
    )
    allowed = re.compile(r"trackeval 1\.3\.0 (requires|has requirement) opencv-python\b")
    problems = [
        line
        for line in res.stdout.splitlines()
        if line.strip() and not line.startswith("No broken requirements")
    ]
    others = [line for line in problems if not allowed.match(line)]
    assert not others, f"pip check: {others}\n{res.stderr}"


# --------------------------------------------------------------------------------------------
# (b) cases worked out by hand


@needs_evaluators
def test_results_equal_to_the_ground_truth_score_perfectly(tmp_path, capsys):
    gt = [box(f, i, 150 * i + 5 * f) for f in range(1, 6) for i in (1, 2)]
    res = [[f, 7 if i == 1 else 9, *rest] for f, i, *rest in gt]  # other ids, same boxes
    gt_file, res_file = tmp_path / "gt.txt", tmp_path / "res.txt"
    gt_file.write_text("".join(",".join(f"{v:g}" for v in r) + "\n" for r in gt))
    res_file.write_text("".join(",".join(f"{v:g}" for v in r[:6]) + "\n" for r in res))
    te, mm = both(gt_file, res_file)
    for k in ("HOTA", "DetA", "AssA", "LocA", "IDF1", "IDP", "IDR", "MOTA", "MOTP"):
        assert te[k] == pytest.approx(1.0), k
    assert (te["IDSW"], te["FP"], te["FN"], te["Frag"]) == (0, 0, 0, 0)
    assert (te["MT"], te["ML"], te["GT_IDs"], te["IDs"]) == (2, 0, 2, 2)
    assert te["evaluator"] == "trackeval 1.3.0"
    assert mm == {
        "IDF1": 1.0,
        "MOTA": 1.0,
        "IDSW": 0,
        "FP": 0,
        "FN": 0,
        "evaluator": mm["evaluator"],
    }
    assert mm["evaluator"] == "motmetrics 1.4.0"
    assert capsys.readouterr() == ("", "")  # TrackEval's printing is off and swallowed


@needs_evaluators
def test_one_identity_switch():
    # One object over 6 frames, tracked exactly: id 5 in frames 1-4, id 6 in frames 5-6.
    # CLEAR: TP 6, FN 0, FP 0, IDSW 1 -> MOTA = 1 - 1/6 = 5/6.
    # Identity: best one-to-one 1 -> 5: IDTP 4, IDFN 2, IDFP 2 -> IDF1 = 8 / 12 = 2/3.
    # HOTA (IoU 1 at every alpha): DetA 1; AssA = (4 * 4/6 + 2 * 2/6) / 6 = 5/9.
    gt = [box(f, 1, 10 * f) for f in range(1, 7)]
    res = [box(f, 5 if f <= 4 else 6, 10 * f) for f in range(1, 7)]
    te, mm = both(gt, res)
    assert te["MOTA"] == pytest.approx(5 / 6) and mm["MOTA"] == pytest.approx(5 / 6)
    assert te["IDF1"] == pytest.approx(2 / 3) and mm["IDF1"] == pytest.approx(2 / 3)
    assert te["IDP"] == pytest.approx(2 / 3) and te["IDR"] == pytest.approx(2 / 3)
    assert te["IDSW"] == mm["IDSW"] == 1
    assert te["DetA"] == pytest.approx(1.0) and te["AssA"] == pytest.approx(5 / 9)
    assert te["HOTA"] == pytest.approx(math.sqrt(5 / 9))
    assert (te["Frag"], te["GT_IDs"], te["IDs"]) == (0, 1, 2)


@needs_evaluators
def test_one_false_positive_and_one_missed_object():
    # Objects 1 (x 0) and 2 (x 300) in frames 1-3: 6 ground-truth boxes. Results: 1 exact in
    # all 3 frames, 2 exact in frames 1-2 (missed in 3), and a stray id 9 at x 600 in frame 2.
    # CLEAR: TP 5, FN 1, FP 1, IDSW 0 -> MOTA = 1 - 2/6 = 2/3.
    # Identity: IDTP 5, IDFN 1, IDFP 1 -> IDF1 = 10/12 = 5/6.
    # HOTA: DetA = 5 / (5 + 1 + 1) = 5/7; AssA = (3 * 1 + 2 * 2/3) / 5 = 13/15.
    # Object 2 is tracked in 2/3 <= 80 % of its frames: MT 1 (object 1), ML 0.
    gt = [box(f, i, x) for f in (1, 2, 3) for i, x in ((1, 0), (2, 300))]
    res = [box(f, 1, 0) for f in (1, 2, 3)] + [box(1, 2, 300), box(2, 2, 300), box(2, 9, 600)]
    te, mm = both(gt, res)
    assert (te["FP"], te["FN"], te["IDSW"]) == (1, 1, 0)
    assert (mm["FP"], mm["FN"], mm["IDSW"]) == (1, 1, 0)
    assert te["MOTA"] == pytest.approx(2 / 3) and mm["MOTA"] == pytest.approx(2 / 3)
    assert te["IDF1"] == pytest.approx(5 / 6) and mm["IDF1"] == pytest.approx(5 / 6)
    assert te["DetA"] == pytest.approx(5 / 7) and te["AssA"] == pytest.approx(13 / 15)
    assert te["HOTA"] == pytest.approx(math.sqrt(5 / 7 * 13 / 15))
    assert (te["MT"], te["ML"], te["GT_IDs"], te["IDs"]) == (1, 0, 2, 3)


@needs_evaluators
def test_ground_truth_of_confidence_zero_does_not_count():
    # Object 1 (conf 1) in frames 1-3; object 2 (conf 0) at x 300 in frames 1-3, and object 3
    # at x 600 in frame 1 with conf 0.5, which TrackEval truncates to 0: both ignored.
    gt = [box(f, 1, 0) for f in (1, 2, 3)] + [box(f, 2, 300, conf=0) for f in (1, 2, 3)]
    gt.append(box(1, 3, 600, conf=0.5))
    res = [box(f, 1, 0) for f in (1, 2, 3)]
    te, mm = both(gt, res)
    assert (te["MOTA"], te["FN"], te["GT_IDs"], te["IDF1"]) == (1.0, 0, 1, 1.0)
    assert (mm["MOTA"], mm["FN"], mm["IDF1"]) == (1.0, 0, 1.0)
    # MOT15 removes no distractors: a result box on an ignored one is a false positive,
    # so MOTA = 1 - 1/3 (three counted ground-truth boxes).
    te, mm = both(gt, res + [box(1, 4, 300)])
    assert te["FP"] == mm["FP"] == 1
    assert te["MOTA"] == pytest.approx(2 / 3) and mm["MOTA"] == pytest.approx(2 / 3)


@needs_evaluators
def test_a_match_needs_iou_of_at_least_one_half():
    gt = [box(1, 1, 0)]
    # shifted 33 px: IoU = 67/133 = 0.504 -> a match; MOTP = 67/133; HOTA = 1 at the ten
    # alphas 0.05 ... 0.50 and 0 at the nine 0.55 ... 0.95 -> 10/19.
    te, mm = both(gt, [box(1, 1, 33)])
    assert (te["MOTA"], te["FP"], te["FN"], te["IDF1"]) == (1.0, 0, 0, 1.0)
    assert (mm["MOTA"], mm["FP"], mm["FN"], mm["IDF1"]) == (1.0, 0, 0, 1.0)
    assert te["MOTP"] == pytest.approx(67 / 133)
    assert te["HOTA"] == pytest.approx(10 / 19)
    # shifted 34 px: IoU = 66/134 = 0.493 -> no match: FP 1, FN 1, MOTA = 1 - 2/1 = -1;
    # HOTA = 1 at the nine alphas 0.05 ... 0.45 -> 9/19.
    te, mm = both(gt, [box(1, 1, 34)])
    assert (te["MOTA"], te["FP"], te["FN"], te["IDF1"]) == (-1.0, 1, 1, 0.0)
    assert (mm["MOTA"], mm["FP"], mm["FN"], mm["IDF1"]) == (-1.0, 1, 1, 0.0)
    assert te["HOTA"] == pytest.approx(9 / 19)


@needs_evaluators
def test_the_evaluators_differ_on_a_track_resumed_after_a_gap():
    # A (x 0) and B (x 20) overlap with IoU 80/120 = 2/3, frames 1-3. Results: a on A and b on
    # B in frame 1; only b in frame 2; in frame 3 a on A again and b moved to x -20
    # (IoU(A, b) = 2/3, IoU(B, b) = 60/140 = 3/7 < 1/2).
    # TrackEval (as the MOTChallenge devkit) continues only the previous frame's matches: in
    # frame 3 A has none and B-b is too weak, so it maximises IoU: {A-b, B-a} (2/3 + 2/3)
    # over {A-a} (1) -> TP 5, FN 1, FP 0, IDSW 2, MOTA = 1 - 3/6 = 1/2.
    # motmetrics first keeps every earlier correspondence still possible (A-a from frame 1):
    # TP 4, FN 2, FP 1, IDSW 0, MOTA = 1 - 3/6 = 1/2.
    # IDF1 is one global assignment in both: frames with IoU >= 1/2 are A-a 2, A-b 3, B-a 2,
    # B-b 2, best {A-b, B-a} = 5 = IDTP; IDFN 1, IDFP 0 -> IDF1 = 10/11.
    gt = [box(f, i, x) for f in (1, 2, 3) for i, x in ((1, 0), (2, 20))]
    res = [box(1, 1, 0), box(1, 2, 20), box(2, 2, 20), box(3, 1, 0), box(3, 2, -20)]
    te, mm = both(gt, res)
    assert (te["FP"], te["FN"], te["IDSW"]) == (0, 1, 2)
    assert (mm["FP"], mm["FN"], mm["IDSW"]) == (1, 2, 0)
    assert te["MOTA"] == pytest.approx(0.5) and mm["MOTA"] == pytest.approx(0.5)
    assert te["IDF1"] == pytest.approx(10 / 11) and mm["IDF1"] == pytest.approx(10 / 11)


# --------------------------------------------------------------------------------------------
# (c) the two evaluators on a real sequence


@needs_evaluators
def test_trackeval_and_motmetrics_agree_on_tud_campus():
    if not TUD.is_file():
        pytest.skip(f"the shared data is not here: {TUD}")
    gt = mot.read_mot(TUD)
    assert gt.shape == (359, 10)
    r = gt.copy()
    r[::5, 2] += 0.3 * r[::5, 4]  # IoU 0.7 / 1.3 = 0.54: still a match
    r[3::11, 2] += 0.45 * r[3::11, 4]  # IoU 0.55 / 1.45 = 0.38: a miss and a false positive
    late = r[:, 0] > 35
    three, four = late & (r[:, 1] == 3), late & (r[:, 1] == 4)
    r[three, 1], r[four, 1] = 4, 3  # ids 3 and 4 swapped halfway
    r = np.delete(r, np.arange(0, len(r), 7), axis=0)  # every 7th row dropped
    te, mm = both(TUD, r, num_frames=71)
    assert te["IDSW"] == mm["IDSW"] >= 2
    assert te["MOTA"] == pytest.approx(mm["MOTA"], abs=1e-12)
    assert te["IDF1"] == pytest.approx(mm["IDF1"], abs=1e-12)
    assert (te["FP"], te["FN"]) == (mm["FP"], mm["FN"])
    assert 0.5 < te["MOTA"] < 0.9 and 0.5 < te["IDF1"] < 0.95 and te["GT_IDs"] == 8
    # Dropping the rows first moves the shifts onto other rows; then two tracks resume after
    # a gap beside another person and the CLEAR counts differ by design (test above), while
    # IDF1, one global assignment, still agrees.
    r2 = np.delete(gt, np.arange(0, len(gt), 7), axis=0)
    r2[::5, 2] += 0.3 * r2[::5, 4]
    r2[3::11, 2] += 0.45 * r2[3::11, 4]
    te, mm = both(gt, r2)
    assert te["IDF1"] == pytest.approx(mm["IDF1"], abs=1e-12)


# --------------------------------------------------------------------------------------------
# (d) reading and checking input


def test_read_mot_pads_to_ten_columns_and_reads_an_empty_file(tmp_path):
    p = tmp_path / "res.txt"
    p.write_text("1,3,10.5,20,30,40\r\n\n2,3,11,20,30,40,0.9,\n")
    rows = mot.read_mot(p)
    assert rows.dtype == np.float64 and rows.shape == (2, 10)
    assert rows[0].tolist() == [1, 3, 10.5, 20, 30, 40, -1, -1, -1, -1]
    assert rows[1, 6] == 0.9
    for text in ("", "\n\n"):
        p.write_text(text)
        assert mot.read_mot(p).shape == (0, 10)


@pytest.mark.parametrize(
    "line, where, what",
    [
        ("1,1,10,20,30", "line 3", "expected 6 to 10 comma-separated fields"),
        ("1,1,10,20,30,40,1,-1,-1,-1,7", "line 3", "got 11"),
        ("1,1,x,20,30,40", "line 3, field 3 (x)", "expected a number, got 'x'"),
        ("0,1,10,20,30,40", "line 3, field 1 (frame)", "1-based"),
        ("1.5,1,10,20,30,40", "line 3, field 1 (frame)", "whole number >= 1"),
        ("1,-2,10,20,30,40", "line 3, field 2 (id)", "whole number >= 0"),
        ("1,1,10,20,-30,40", "line 3, field 5 (w)", "a number >= 0"),
        ("1,1,10,nan,30,40", "line 3, field 4 (y)", "a finite number"),
        ("1,1,10,20,30,40,1,-1,abc", "line 3, field 9 (world y)", "got 'abc'"),
    ],
)
def test_read_mot_errors_name_the_file_line_and_field(tmp_path, line, where, what):
    p = tmp_path / "bad.txt"
    p.write_text(f"1,1,10,20,30,40,1,-1,-1,-1\n\n{line}\n")
    with pytest.raises(ValueError) as e:
        mot.read_mot(p)
    assert str(e.value).startswith(f"{p} {where}")
    assert what in str(e.value)


@needs_evaluators
def test_bad_arrays_and_impossible_sequences_are_value_errors():
    gt = [box(1, 1, 0), box(2, 1, 0)]
    with pytest.raises(ValueError, match=r"results row 1 \(from 0\), column 1 \(frame\)"):
        mot.evaluate_mot(gt, [box(1, 1, 0), box(0, 1, 0)])
    with pytest.raises(ValueError, match=r"expected an array \[N, >= 6\]"):
        mot.evaluate_mot(gt, np.zeros((2, 5)))
    with pytest.raises(ValueError, match="id 1 has more than one box in frame 2"):
        mot.motmetrics_scores(gt, [box(2, 1, 0), box(2, 1, 50)])
    with pytest.raises(ValueError, match="frame 2 is past the sequence's 1 frames"):
        mot.evaluate_mot(gt, gt, num_frames=1)
    with pytest.raises(ValueError, match="seq_name"):
        mot.evaluate_mot(gt, gt, seq_name="../up")
    assert mot.evaluate_mot(gt, np.empty((0, 6)))["FN"] == 2  # no results at all: all missed


def test_a_missing_evaluator_is_an_import_error_with_the_install_commands(monkeypatch):
    monkeypatch.setitem(sys.modules, "trackeval", None)
    monkeypatch.setitem(sys.modules, "motmetrics", None)
    for fn in (mot.evaluate_mot, mot.motmetrics_scores):
        with pytest.raises(ImportError) as e:
            fn([box(1, 1, 0)], [box(1, 1, 0)])
        assert "python3 -m pip install --no-deps trackeval==1.3.0" in str(e.value)
        assert "motmetrics==1.4.0" in str(e.value)


# --------------------------------------------------------------------------------------------
# (e) the command


@pytest.fixture
def seq(tmp_path):
    """SEQ/gt/gt.txt (the one-switch case) and SEQ/seqinfo.ini with seqLength 8."""
    (tmp_path / "SEQ" / "gt").mkdir(parents=True)
    gt = tmp_path / "SEQ" / "gt" / "gt.txt"
    gt.write_text("".join(f"{f},1,{10 * f},0,100,100,1,-1,-1,-1\n" for f in range(1, 7)))
    (tmp_path / "SEQ" / "seqinfo.ini").write_text("[Sequence]\nname=SEQ\nseqLength=8\n")
    res = tmp_path / "res.txt"
    res.write_text("".join(f"{f},{5 if f <= 4 else 6},{10 * f},0,100,100,1\n" for f in range(1, 7)))
    return gt, res


def run_cli(argv, capsys):
    from mhekf_jax import cli

    try:
        rc = cli.main([str(a) for a in argv])
    except SystemExit as e:  # argparse usage errors
        rc = e.code
    out, err = capsys.readouterr()
    return rc, out, err


@needs_evaluators
def test_cli_mot_prints_the_table_and_writes_json(seq, tmp_path, capsys):
    gt, res = seq
    out_json = tmp_path / "out" / "mot.json"
    rc, out, err = run_cli(["eval", "--mot", res, "--gt", gt, "--json", out_json], capsys)
    assert rc == 0, err
    for word in ("HOTA", "IDF1", "MOTA", "IDSW", "DetA", "AssA", "FP", "FN", "8 frames"):
        assert word in out
    scores = json.loads(out_json.read_text())
    assert scores["num_frames"] == 8  # seqLength of SEQ/seqinfo.ini
    assert scores["MOTA"] == pytest.approx(5 / 6) and scores["IDSW"] == 1
    assert scores["IDF1"] == pytest.approx(2 / 3) and scores["evaluator"] == "trackeval 1.3.0"


def test_cli_mot_malformed_results_name_the_line_without_a_traceback(seq, tmp_path, capsys):
    gt, _ = seq
    bad = tmp_path / "bad.txt"
    bad.write_text("1,1,10,0,100,100\n2,1,ten,0,100,100\n")
    rc, out, err = run_cli(["eval", "--mot", bad, "--gt", gt], capsys)
    assert rc == 2
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert f"{bad} line 2, field 3 (x)" in err and err.startswith("mhekf eval: error:")


def test_cli_mot_without_the_evaluator_says_how_to_install_it(seq, monkeypatch, capsys):
    gt, res = seq
    monkeypatch.setitem(sys.modules, "trackeval", None)
    rc, _, err = run_cli(["eval", "--mot", res, "--gt", gt], capsys)
    assert rc == 1 and "Traceback" not in err
    assert "--no-deps trackeval==1.3.0" in err
