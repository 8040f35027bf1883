"""Sweeps: one vmapped computation equals a loop of `track` + `evaluate`, in every layout."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import numpy as np
import pytest

import mhekf_jax as mk
from mhekf_jax.analysis import sweep as sweep_module
from mhekf_jax.analysis.sweep import METRICS, SweepResult, single_target, sweep
from mhekf_jax.cli import sweep as sweep_cli
from mhekf_jax.eval import metrics

pytestmark = pytest.mark.usefixtures("fresh_caches")  # it counts compiled programs

GRID = {"meas_std_pos": [3.0, 8.0], "accel_std_pos": [0.5, 2.0], "clutter_density": [1e-11, 1e-8]}


@pytest.fixture(scope="module")
def scenes():
    out = []
    for seed, t_len in ((0, 24), (1, 18)):
        d, g = mk.synthetic.make_scenario(
            "distractors", seed=seed, num_frames=t_len, max_detections=6 + seed
        )
        out.append((d, g))
    return out


def loop_metrics(d, g, settings, init_box, capacity=4):
    """The oracle: one `track` + `evaluate` per setting."""
    base = mk.Params.default(d.image_size)
    rows = []
    for s in settings:
        out = mk.track(d, base.replace(**s), capacity=capacity, init_box=init_box)
        rows.append(metrics.evaluate(out, g))
    return {m: np.array([r[m] for r in rows]) for m in METRICS}


@pytest.fixture(scope="module")
def single(scenes):
    """float64 sweep of scene 0 with its loop oracle (shared: compiling is the slow part)."""
    d, g = scenes[0]
    with jax.enable_x64(True):
        res = sweep(d, g, GRID, capacity=4, init_box=g[0], chunk_size=8)
        want = loop_metrics(d, g, res.settings, g[0])
    return res, want


def test_sweep_equals_loop_of_track_and_evaluate(single):
    res, want = single
    assert len(res) == 8 and res.settings[1] == {
        "meas_std_pos": 3.0,
        "accel_std_pos": 0.5,
        "clutter_density": 1e-8,
    }
    assert res.timing["num_chunks"] == 1
    for m in METRICS:
        np.testing.assert_allclose(res.metric(m), want[m], atol=1e-9, err_msg=m)
    assert res.auc.min() < res.auc.max()  # the grid matters: not a vacuous comparison


def test_chunked_with_padded_last_chunk_equals_unchunked(scenes, single, x64):
    d, g = scenes[0]
    chunked = sweep(d, g, GRID, capacity=4, init_box=g[0], chunk_size=3)
    assert chunked.timing["num_chunks"] == 3 and chunked.timing["chunk_size"] == 3
    for m in METRICS:
        np.testing.assert_allclose(chunked.metric(m), single[0].metric(m), atol=1e-12)


def test_repeated_sweep_reuses_the_executable_and_takes_batched_params(scenes, single, x64):
    d, g = scenes[0]
    res, _ = single
    again = sweep(d, g, res.params, capacity=4, init_box=g[0], chunk_size=8)
    assert again.timing["cached_executable"]
    assert again.settings == res.settings  # the varying fields of a batched Params
    np.testing.assert_array_equal(again.auc, res.auc)


def test_the_package_exports_the_function():
    import importlib

    module = importlib.import_module("mhekf_jax.analysis.sweep")
    assert mk.sweep is module.sweep and callable(mk.sweep)
    assert module.SweepResult is SweepResult


def test_multi_sequence_pads_t_and_m_and_averages(scenes, single, x64):
    cases = [(d, g, g[0]) for d, g in scenes]
    res = sweep(cases, None, GRID, capacity=4, chunk_size=8)
    assert res.per_sequence["auc"].shape == (8, 2)
    d, g = scenes[1]
    alone = loop_metrics(d, g, res.settings, g[0])
    for m in METRICS:  # padding frames (T 18 -> 24) and slots (M 6 -> 7) change nothing
        np.testing.assert_allclose(res.per_sequence[m][:, 0], single[1][m], atol=1e-9)
        np.testing.assert_allclose(res.per_sequence[m][:, 1], alone[m], atol=1e-9)
    np.testing.assert_allclose(res.auc, res.per_sequence["auc"].mean(1))


def test_pad_frames_runs_the_bucket_with_the_same_metrics_and_shares_its_program(scenes, x64):
    # T = 17 runs as frame_bucket(17) = 18 frames (empty ones, counted in no metric), and a
    # sweep of 18 frames then reuses that program
    d, g = scenes[1]
    short = d.slice_frames(0, 17)
    plain = sweep(short, g[:17], GRID, capacity=4, init_box=g[0], chunk_size=8)
    padded = sweep(short, g[:17], GRID, capacity=4, init_box=g[0], chunk_size=8, pad_frames=True)
    assert plain.timing["num_frames"] == 17 and padded.timing["num_frames"] == 18
    for m in (*METRICS, "log_evidence"):
        np.testing.assert_allclose(padded.metric(m), plain.metric(m), atol=1e-9, err_msg=m)
    assert plain.auc.min() < plain.auc.max()  # the grid matters: not a vacuous comparison
    full = sweep(d, g, GRID, capacity=4, init_box=g[0], chunk_size=8, pad_frames=True)
    assert full.timing["num_frames"] == 18 and full.timing["cached_executable"]


def test_best_table_and_pivot():
    r = SweepResult(
        [{"a": 1.0, "b": 1.0}, {"a": 1.0, "b": 2.0}, {"a": 2.0, "b": 1.0}, {"a": 2.0, "b": 2.0}],
        None,
        np.array([0.1, 0.4, 0.3, 0.2]),
        np.zeros(4),
        np.zeros(4),
        np.array([3.0, 1.0, 0.0, 2.0]),
        {},
        {},
    )
    assert r.best()["index"] == 1 and r.best("frames_lost")["setting"] == {"a": 2.0, "b": 1.0}
    table = r.to_table(top=2).splitlines()
    assert len(table) == 4 and table[2].startswith("| 1 | 2 | 0.4000")
    assert r.to_table("csv").splitlines()[0] == "a,b,auc,precision20,mean_iou,frames_lost"
    v1, v2, t = r.pivot("a", "b")
    assert v1 == [1.0, 2.0] and t.tolist() == [[0.1, 0.4], [0.3, 0.2]]


def test_bad_inputs_raise(scenes):
    d, g = scenes[0]
    with pytest.raises(ValueError, match="unknown Params field"):
        sweep(d, g, {"nope": [1.0]})
    with pytest.raises(ValueError, match="every sequence has an init_box or none"):
        sweep([(d, g, g[0]), (d, g, None)], None, GRID)
    with pytest.raises(ValueError, match="gt must be"):
        sweep(d, g[:-1], GRID)
    with pytest.raises(ValueError, match="non-empty list"):
        sweep(d, g, {"gate": []})


def test_single_target_crops_to_the_gt_span(scenes):
    d, g = scenes[0]
    g = g.copy()
    g[:4] = np.nan
    g[-2:] = np.nan
    case = single_target(d, g)
    assert case.dets.num_frames == d.num_frames - 6
    np.testing.assert_array_equal(case.init_box, g[4])


def test_sharded_on_four_cpu_devices_equals_one(tmp_path):
    script = textwrap.dedent(
        """
        import json, sys
        import jax
        import mhekf_jax as mk
        from mhekf_jax.analysis.sweep import sweep
        assert len(jax.devices()) == 4, jax.devices()
        cases = []
        for seed in (0, 1):
            d, g = mk.synthetic.make_scenario("clutter", seed=seed, num_frames=15)
            cases.append((d, g, None))  # also covers the no-init_box path
        grid = {"meas_std_pos": [2.0, 4.0, 8.0], "gate": [9.0, 16.0, 1e9]}
        out = {}
        for name, devs in (("four", None), ("one", jax.devices()[:1])):
            r = sweep(cases, None, grid, capacity=4, chunk_size=5, devices=devs)
            out[name] = [r.auc.tolist(), r.mean_iou.tolist(), r.timing["num_devices"],
                         r.timing["chunk_size"]]
        from mhekf_jax.analysis import sweep as sw
        texts = [exe.as_text() for exe in sw._EXECUTABLES.values()]
        out["gathers"] = sum(t.count("all-gather") for t in texts)
        print(json.dumps(out))
        """
    )
    # the suite's own compile settings (tests/conftest.py) stay on: they change no result
    flags = f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=4"
    env = dict(os.environ, XLA_FLAGS=flags.strip(), JAX_PLATFORMS="cpu")
    proc = subprocess.run(
        [sys.executable, "-c", script],
        capture_output=True,
        text=True,
        env=env,
        timeout=240,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["four"][2] == 4 and out["four"][3] == 8 and out["one"][2] == 1
    assert out["gathers"] == 0  # each device filters its own settings: nothing is gathered
    np.testing.assert_allclose(out["four"][0], out["one"][0], atol=1e-6)
    np.testing.assert_allclose(out["four"][1], out["one"][1], atol=1e-6)


# -- the CLI ---------------------------------------------------------------------------------


@pytest.fixture
def files(tmp_path, scenes):
    from mhekf_jax.core.detections import convert_boxes

    d, g = scenes[1]
    mk.io.save_detections(d, tmp_path / "dets.npz")
    xywh = convert_boxes(g, "cxcywh", "xywh")
    (tmp_path / "gt.txt").write_text("".join(",".join(f"{v:.3f}" for v in r) + "\n" for r in xywh))
    (tmp_path / "grid.json").write_text(json.dumps({"meas_std_pos": [3, 8], "gate": [9, 1e9]}))
    return tmp_path


def test_cli_writes_table_csv_and_heatmap(files, capsys):
    out = files / "out"
    rc = sweep_cli.main(
        [
            "sweep",
            str(files / "dets.npz"),
            "--gt",
            str(files / "gt.txt"),
            "--grid",
            str(files / "grid.json"),
            "--capacity",
            "4",
            "--init-from-gt",
            "--heatmap",
            "meas_std_pos,gate",
            "-o",
            str(out),
        ]
    )
    assert rc == 0
    assert "best auc" in capsys.readouterr().out
    md = (out / "sweep_results.md").read_text()
    assert "| meas_std_pos | gate | auc |" in md
    assert len((out / "sweep_results.csv").read_text().splitlines()) == 5
    assert (out / "sweep_heatmap.png").read_bytes()[:4] == b"\x89PNG"


def test_cli_pads_the_frames_and_reports_the_sequences_own(files, capsys, monkeypatch):
    # `mhekf sweep` runs T at its bucket (one sweep per process: the compilation cache then
    # serves nearby lengths) and reports the frames of the sequence, not of the bucket
    d = mk.io.load_detections(files / "dets.npz")
    mk.io.save_detections(d.slice_frames(0, 17), files / "short.npz")
    seen = []

    def spy(*args, **kwargs):
        seen.append(kwargs.get("pad_frames"))
        return sweep(*args, **kwargs)

    monkeypatch.setattr(sweep_module, "sweep", spy)  # the command imports it when it runs
    gt17 = files / "gt17.txt"
    gt17.write_text("".join((files / "gt.txt").read_text().splitlines(keepends=True)[:17]))
    out = files / "out17"
    args = ["sweep", str(files / "short.npz"), "--gt", str(gt17)]
    args += ["--grid", str(files / "grid.json"), "--capacity", "4", "--init-from-gt"]
    assert sweep_cli.main([*args, "-o", str(out)]) == 0
    assert seen == [True]
    assert "4 settings, 17 frames," in (out / "sweep_results.md").read_text()


@pytest.mark.parametrize(
    ("extra", "rc", "match"),
    [
        (["--init-box", "1,2,3"], 2, "--init-box must be 4"),
        (["--heatmap", "gate"], 2, "--heatmap needs two"),
        (["--heatmap", "gate,dt"], 2, "not a field of the grid"),
        (["--grid", "GRIDBAD"], 2, "unknown Params field 'nope'"),
        (["--gt", "MISSING"], 2, "not found"),
        (["-o", "OUTFILE"], 1, ""),
    ],
)
def test_cli_errors_are_one_line_with_exit_status(files, capsys, extra, rc, match):
    (files / "bad.json").write_text('{"nope": [1]}')
    args = [
        "sweep",
        str(files / "dets.npz"),
        "--gt",
        str(files / "gt.txt"),
        "--grid",
        str(files / "grid.json"),
        "--capacity",
        "4",
        "-o",
        str(files / "o"),
        *extra,
    ]
    args = [str(files / "bad.json") if a == "GRIDBAD" else a for a in args]
    args = [str(files / "missing.txt") if a == "MISSING" else a for a in args]
    (files / "file").write_text("")  # an output "folder" that is a file: the write fails
    args = [str(files / "file") if a == "OUTFILE" else a for a in args]
    assert sweep_cli.main(args) == rc
    err = capsys.readouterr().err.strip()
    assert match in err and "\n" not in err and err.startswith("mhekf sweep: error:")


def test_cli_add_parser_is_usable_by_a_parent_cli():
    import argparse

    sub = argparse.ArgumentParser(prog="mhekf").add_subparsers(dest="command")
    p = sweep_cli.add_parser(sub)
    a = p.parse_args(["d", "--gt", "g", "--grid", "j", "--init-box", "1,2,3,4", "--id", "3"])
    assert a.init_box == "1,2,3,4" and a.id == 3 and Path(a.output) == Path(".")


@pytest.mark.parametrize(
    "options", [{}, {"xla_cpu_no_such_option_ever": 1}], ids=["xla-defaults", "unknown-option"]
)
def test_cpu_compiler_option_changes_no_result(scenes, monkeypatch, options):
    """The sweep's own compile option (elemental emitters) gives the same metrics as XLA's
    defaults; an option a jaxlib does not know falls back to the defaults."""
    from mhekf_jax.analysis import sweep as sweep_module

    d, g = scenes[1]
    grid = {"meas_std_pos": [3.0, 8.0]}
    sweep_module._EXECUTABLES.clear()
    with_option = sweep(d, g, grid, capacity=4, init_box=g[0])
    monkeypatch.setattr(sweep_module, "CPU_COMPILER_OPTIONS", options)
    sweep_module._EXECUTABLES.clear()
    other = sweep(d, g, grid, capacity=4, init_box=g[0])
    sweep_module._EXECUTABLES.clear()
    for m in METRICS:
        np.testing.assert_allclose(
            getattr(with_option, m), getattr(other, m), rtol=1e-5, atol=1e-6, err_msg=m
        )


def test_sweep_carries_appearance_embeddings(scenes, x64):
    # a grid over appearance_weight must change what the filter sees (it once dropped them)
    d, g = scenes[0]
    rng = np.random.default_rng(3)
    emb = rng.normal(size=(d.num_frames, d.max_detections, 6))
    de = d.with_embeddings(emb)
    grid = {"appearance_weight": [0.0, 3.0]}
    res = sweep(de, g, grid, capacity=4, init_box=g[0])
    base = mk.Params.default(d.image_size, fps=d.fps)
    for i, s in enumerate(res.settings):
        out = mk.track(de, base.replace(**s), capacity=4, init_box=g[0])
        want = metrics.evaluate(out, g)
        for m in METRICS:
            np.testing.assert_allclose(res.metric(m)[i], want[m], atol=1e-9, err_msg=m)
    plain = sweep(d, g, grid, capacity=4, init_box=g[0])
    np.testing.assert_allclose(res.metric("mean_iou")[0], plain.metric("mean_iou")[0], atol=1e-9)
    with pytest.raises(ValueError, match="embeddings"):
        sweep([(de, g, g[0]), (d, g, g[0])], None, grid, capacity=4)
