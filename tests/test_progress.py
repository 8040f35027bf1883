"""`mhekf_jax.progress`: tqdm's bar on a terminal, at most one line elsewhere, off on request;
and the long calls and commands that use it (fit, sweep, `mhekf detect`, `mhekf sweep`)."""

from __future__ import annotations

import io
import json
import re
import sys
import time

import numpy as np
import pytest

import mhekf_jax as mk
from mhekf_jax.progress import Bar

# tqdm's counts and times: "2/4 [00:00<00:00, 99.50 frames/s" (elapsed<left, rate)
COUNTS = r"{done}/{total} \[\d\d:\d\d<\d\d:\d\d, +[0-9.]+ {unit}/s"


class Tty(io.StringIO):
    """A stream that says it is a terminal."""

    def isatty(self):
        return True


def test_bar_on_a_terminal_shows_done_total_rate_and_time_left():
    out = Tty()
    bar = Bar(4, "work", unit="frames", stream=out, mininterval=0)
    for _ in range(2):
        time.sleep(0.002)
        bar.update()
    mid = out.getvalue()
    assert re.search(r"work: +50%\|", mid), mid
    assert re.search(COUNTS.format(done=2, total=4, unit="frames"), mid), mid
    bar.update(2)
    bar.close()
    text = out.getvalue()
    assert "\r" in text and text.endswith("\n") and text.count("\n") == 1
    assert re.search(COUNTS.format(done=4, total=4, unit="frames"), text), text


@pytest.mark.parametrize("progress", [None, True])
def test_away_from_a_terminal_nothing_redraws_and_at_most_one_line(progress):
    out = io.StringIO()
    with Bar(3, "work", unit="frames", progress=progress, stream=out, mininterval=0) as bar:
        for _ in range(3):
            bar.update()
            bar.set_postfix(loss=0.5)
    text = out.getvalue()
    assert "\r" not in text
    if progress is None:  # auto: a log gets nothing
        assert text == ""
    else:
        assert text.count("\n") == 1 and text.endswith("\n")
        assert text.startswith("work 3/3 frames in 00:00 (") and text.endswith(", loss=0.5\n")


def test_a_long_loop_in_a_log_writes_a_plain_line_of_the_counts_every_log_interval():
    out = io.StringIO()
    with Bar(3, "detect", unit="frames", progress=True, stream=out, log_interval=0) as bar:
        for _ in range(3):
            bar.update()
    lines = out.getvalue().splitlines()
    assert "\r" not in out.getvalue()
    assert [ln.split(" in ")[0] for ln in lines] == [
        "detect 1/3 frames",
        "detect 2/3 frames",
        "detect 3/3 frames",
        "detect 3/3 frames",  # the summary at the end
    ]


def test_progress_false_writes_nothing_even_on_a_terminal():
    out = Tty()
    with Bar(3, "work", progress=False, stream=out) as bar:
        bar.update(3)
    assert out.getvalue() == "" and bar.mode == "off"


def test_a_loop_ended_by_an_error_writes_no_summary_line():
    out = io.StringIO()
    with pytest.raises(KeyError), Bar(3, "work", progress=True, stream=out) as bar:
        bar.update()
        raise KeyError("x")
    assert out.getvalue() == ""


def test_progress_must_be_none_or_a_bool():
    with pytest.raises(TypeError, match="progress must be None, True or False"):
        Bar(3, progress=lambda done, total: None)


def test_write_puts_a_message_above_the_bar():
    out = Tty()
    bar = Bar(2, "work", stream=out, mininterval=0)
    bar.update()
    bar.write("note")
    bar.update()
    bar.close()
    text = out.getvalue()
    assert "\rnote\n" in text and text.index("note") < text.rindex("2/2")


# -- the long calls ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def scene():
    dets, gt = mk.synthetic.make_scenario("easy", seed=2, num_frames=6, max_detections=2)
    return dets, gt


def test_fit_on_a_terminal_counts_steps_and_shows_each_steps_loss(scene, monkeypatch):
    import jax.numpy as jnp

    from mhekf_jax.analysis import fit as fit_module

    # the filter's loss and gradient replaced by given values (compiling them takes ~20 s):
    # what is checked is the loop's progress, step by step, with the loss of each step
    losses = iter([3.0, 2.0, 1.0])

    def value_and_grad(theta, *args, **kwargs):
        loss = jnp.asarray(next(losses))
        return (loss, (loss, loss)), {k: jnp.zeros_like(v) for k, v in theta.items()}

    def value(theta, *args, **kwargs):
        return jnp.asarray(0.5), (jnp.asarray(0.5), jnp.asarray(0.5))

    monkeypatch.setattr(fit_module, "_value_and_grad", value_and_grad)
    monkeypatch.setattr(fit_module, "_value", value)
    dets, gt = scene
    tty = Tty()
    monkeypatch.setattr(sys, "stderr", tty)
    res = mk.fit(dets, steps=3, capacity=2, init_box=gt[0], fields=["meas_std_pos"], progress=True)
    monkeypatch.undo()
    assert res.loss.tolist() == [3.0, 2.0, 1.0, 0.5]
    text = tty.getvalue()
    assert "fit (compiling):" in text and re.search(r"fit: 100%\|", text), text
    assert re.search(COUNTS.format(done=3, total=3, unit="steps") + r", loss=1\]\n$", text), text


def test_sweep_counts_settings_on_a_terminal_and_its_command_is_quiet_with_q(
    scene, tmp_path, monkeypatch, capsys
):
    from mhekf_jax.analysis.sweep import sweep
    from mhekf_jax.cli import sweep as sweep_cli
    from mhekf_jax.core.detections import convert_boxes

    dets, gt = scene
    grid = {"meas_std_pos": [3.0, 8.0], "gate": [9.0, 1e9]}
    tty = Tty()
    kw = dict(capacity=1, context=0, init_box=gt[0], chunk_size=2)  # the cheapest compile
    sweep(dets, gt, grid, **kw)
    assert capsys.readouterr().err == ""  # auto, and stderr is no terminal: nothing
    monkeypatch.setattr(sys, "stderr", tty)
    sweep(dets, gt, grid, **kw)  # auto on a terminal
    monkeypatch.undo()
    text = tty.getvalue()
    assert "sweep (compiling):" in text and re.search(r"sweep: 100%\|", text), text
    assert re.search(COUNTS.format(done=4, total=4, unit="settings"), text), text

    mk.io.save_detections(dets, tmp_path / "dets.npz")
    xywh = convert_boxes(gt, "cxcywh", "xywh")
    (tmp_path / "gt.txt").write_text("".join(",".join(f"{v:.3f}" for v in r) + "\n" for r in xywh))
    (tmp_path / "grid.json").write_text(json.dumps(grid))
    x, y, w, h = xywh[0]
    argv = [
        "sweep",
        str(tmp_path / "dets.npz"),
        "--gt",
        str(tmp_path / "gt.txt"),
        "--grid",
        str(tmp_path / "grid.json"),
        "--capacity",
        "1",
        "--context",
        "0",
        "--chunk-size",
        "2",
        "--init-box",
        f"{x},{y},{w},{h}",
        "-o",
        str(tmp_path / "out"),
    ]
    assert sweep_cli.main(argv) == 0
    err = capsys.readouterr().err
    assert err.startswith("sweep 4/4 settings in ") and err.count("\n") == 1 and "\r" not in err
    assert sweep_cli.main([*argv, "--quiet"]) == 0
    assert capsys.readouterr().err == ""


def test_detect_command_shows_a_bar_on_a_terminal_and_nothing_with_quiet(
    tmp_path, monkeypatch, capsys
):
    cv2 = pytest.importorskip("cv2")
    from mhekf_jax import cli

    frames = tmp_path / "frames"
    frames.mkdir()
    for i in range(3):
        cv2.imwrite(str(frames / f"{i}.png"), np.full((48, 64, 3), 40 * i, np.uint8))
    argv = ["detect", str(frames), "--query", "face", "--detector", "haar-face"]
    for quiet in (False, True):
        tty = Tty()
        monkeypatch.setattr(sys, "stderr", tty)
        out = tmp_path / f"dets{int(quiet)}.npz"
        rc = cli.main([*argv, "-o", str(out), *(["--quiet"] if quiet else [])])
        monkeypatch.undo()
        assert rc == 0 and mk.io.load_detections(out).num_frames == 3
        text = tty.getvalue()
        if quiet:
            assert text == ""
        else:
            assert re.search(r"detect \[haar-face\]: 100%\|", text), text
            assert re.search(COUNTS.format(done=3, total=3, unit="frames"), text), text
    capsys.readouterr()
