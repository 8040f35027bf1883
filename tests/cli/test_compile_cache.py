"""The ``mhekf`` command's persistent compilation cache (`mhekf_jax.cli.process`).

Each run is a fresh process, as a user's second ``mhekf track`` is: the first fills the cache
folder (compiled programs, and the traced ones in its ``mhekf-programs``), the second finds
every program there (it adds and rewrites nothing) and writes the same track;
``--no-compile-cache`` and ``MHEKF_COMPILE_CACHE=0`` keep nothing.
"""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

import mhekf_jax as mk
from mhekf_jax.cli import process
from mhekf_jax.core.toplevel import use_program_store
from mhekf_jax.io import save_detections
from mhekf_jax.io.tracks import load_track

CACHE_SETTINGS = ("MHEKF_COMPILE_CACHE", "JAX_COMPILATION_CACHE_DIR", "XDG_CACHE_HOME")


@pytest.fixture(scope="module")
def sequences(tmp_path_factory):
    """Two detection files: 20 frames, and its first 19 (the same frame bucket)."""
    folder = tmp_path_factory.mktemp("cache")
    dets, _ = mk.synthetic.make_scenario("clutter", seed=2, num_frames=20, max_detections=5)
    save_detections(dets, folder / "dets.npz")
    save_detections(dets.slice_frames(0, 19), folder / "shorter.npz")
    return folder / "dets.npz", folder / "shorter.npz"


@pytest.fixture(scope="module")
def dets(sequences):
    return sequences[0]


def mhekf(dets, out, home, *flags, check_track=True, **env):
    """``mhekf track`` in a fresh process with ``home`` as XDG_CACHE_HOME; the track (None
    unless ``check_track``)."""
    full = {k: v for k, v in os.environ.items() if k not in CACHE_SETTINGS}
    full.update(env, XDG_CACHE_HOME=str(home), JAX_PLATFORMS="cpu")
    cmd = [sys.executable, "-m", "mhekf_jax", "track", str(dets), "-o", str(out), "-q"]
    cmd += ["--capacity", "4", "--context", "2", *flags]
    done = subprocess.run(cmd, env=full, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    return load_track(out) if check_track else None


def entries(folder):
    """{file name: (size, mtime_ns)} of a cache folder."""
    return {p.name: (p.stat().st_size, p.stat().st_mtime_ns) for p in folder.iterdir()}


def test_a_second_run_compiles_nothing_and_writes_the_same_track(sequences, tmp_path):
    # the first run is of the first 19 frames, the second of all 20: lengths of one frame
    # bucket (`mhekf_jax.core.detections.frame_bucket`; 20 is the bucket's own), so the same
    # programs, and a causal filter's track of 19 frames is the first 19 frames of 20's
    dets, shorter = sequences
    first = mhekf(shorter, tmp_path / "a.json", tmp_path)
    folder = tmp_path / "mhekf-jax" / "jax"  # XDG_CACHE_HOME/mhekf-jax/jax
    assert folder.is_dir()
    kept = entries(folder)
    # one target adapts by default: the filter's program is the vmapped one of track_adaptive
    assert any(name.startswith("jit__vmapped_track") for name in kept), sorted(kept)
    programs = entries(folder / process.PROGRAMS)  # the traced ones (mhekf_jax.io.programs)
    assert any(name.endswith(".exported") for name in programs), sorted(programs)
    second = mhekf(dets, tmp_path / "b.json", tmp_path)
    assert entries(folder) == kept  # every program found: nothing compiled, nothing rewritten
    assert entries(folder / process.PROGRAMS) == programs  # nothing traced again
    for name in ("map_box", "tracking", "n_active", "det_index"):
        a, b = getattr(first, name), getattr(second, name)
        assert len(a) == 19 and len(b) == 20, name
        np.testing.assert_array_equal(a, b[:19], err_msg=name)


def test_every_instance_of_a_nearby_length_compiles_nothing(sequences, tmp_path):
    dets, shorter = sequences
    mhekf(shorter, tmp_path / "a.txt", tmp_path, "--all", check_track=False)
    folder = tmp_path / "mhekf-jax" / "jax"
    kept, programs = entries(folder), entries(folder / process.PROGRAMS)
    assert any(name.startswith("jit__objects_settings_fn") for name in kept), sorted(kept)
    assert any(name.endswith(".exported") for name in programs), sorted(programs)
    mhekf(dets, tmp_path / "b.txt", tmp_path, "--all", check_track=False)
    assert entries(folder) == kept and entries(folder / process.PROGRAMS) == programs


def test_a_second_sweep_of_a_nearby_length_traces_and_compiles_nothing(sequences, tmp_path):
    # `mhekf sweep` pads T to its bucket and keeps the chunk program in the program store
    # (`mhekf_jax.analysis.sweep._from_store`) on as many devices as the machine's cores
    from mhekf_jax.core.detections import convert_boxes

    dets, shorter = sequences
    _, truth = mk.synthetic.make_scenario("clutter", seed=2, num_frames=20, max_detections=5)
    rows = [",".join(f"{v:.3f}" for v in r) + "\n" for r in convert_boxes(truth, "cxcywh", "xywh")]
    (tmp_path / "gt20.txt").write_text("".join(rows))
    (tmp_path / "gt19.txt").write_text("".join(rows[:19]))
    (tmp_path / "grid.json").write_text('{"meas_std_pos": [3, 8]}')
    full = {k: v for k, v in os.environ.items() if k not in CACHE_SETTINGS}
    full.update(XDG_CACHE_HOME=str(tmp_path), JAX_PLATFORMS="cpu")

    def run(path, t):
        cmd = [sys.executable, "-m", "mhekf_jax", "sweep", str(path), "--gt"]
        cmd += [str(tmp_path / f"gt{t}.txt"), "--grid", str(tmp_path / "grid.json")]
        cmd += ["--capacity", "4", "--init-from-gt", "-q", "-o", str(tmp_path / f"out{t}")]
        done = subprocess.run(cmd, env=full, capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stderr[-2000:]

    run(shorter, 19)
    folder = tmp_path / "mhekf-jax" / "jax"
    kept, programs = entries(folder), entries(folder / process.PROGRAMS)
    assert any(name.endswith(".exported") for name in programs), sorted(programs)
    run(dets, 20)
    assert entries(folder) == kept  # every program found: nothing compiled, nothing rewritten
    assert entries(folder / process.PROGRAMS) == programs  # nothing traced again
    assert "2 settings, 20 frames," in (tmp_path / "out20" / "sweep_results.md").read_text()


@pytest.mark.parametrize(
    ("flags", "env"), [(("--no-compile-cache",), {}), ((), {"MHEKF_COMPILE_CACHE": "0"})]
)
def test_the_flag_and_the_environment_turn_it_off(dets, tmp_path, flags, env):
    mhekf(dets, tmp_path / "a.json", tmp_path, *flags, **env)
    assert not (tmp_path / "mhekf-jax").exists()


def test_the_environment_moves_it_and_other_commands_keep_none(dets, tmp_path):
    mhekf(dets, tmp_path / "a.json", tmp_path, MHEKF_COMPILE_CACHE=str(tmp_path / "mine"))
    assert any((tmp_path / "mine").iterdir()) and not (tmp_path / "mhekf-jax").exists()
    assert process.configure_compile_cache("eval") is None
    assert process.configure_compile_cache("track", enabled=False) is None


@pytest.mark.parametrize("value", ["1", "on"])
def test_on_values_mean_the_default_folder_not_a_folder_named_so(tmp_path, monkeypatch, value):
    from mhekf_jax import settings

    monkeypatch.setattr(settings, "COMPILE_CACHE", value)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "home"))
    import jax

    before = jax.config.jax_compilation_cache_dir
    try:
        got = process.configure_compile_cache("track")
        if before is None:  # the folder was ours to choose
            assert got == str(tmp_path / "home" / "mhekf-jax" / "jax")
        assert not (tmp_path / value).exists()
    finally:
        jax.config.update("jax_compilation_cache_dir", before)
        use_program_store(None)  # configure_compile_cache installed one for the process
