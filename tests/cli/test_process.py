"""`mhekf_jax.cli.process`: the process-wide XLA:CPU settings `mhekf` makes before JAX starts.

Each setting only takes effect in a fresh process, so the effects are checked in
subprocesses started as the ``mhekf`` entry point starts (the ``main`` of `mhekf_jax.cli.main`
first, JAX afterwards); the in-process tests check what is left alone.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import mhekf_jax as mk
from mhekf_jax.cli import process
from mhekf_jax.io import save_detections
from mhekf_jax.io.tracks import load_track

CORES = len(os.sched_getaffinity(0))
EMIT = process.EMITTER_FLAG
USER_SETTINGS = ("PJRT_NPROC", "JAX_NUM_CPU_DEVICES", "XLA_FLAGS")

# `mhekf ARGS...` as the console script runs it, then what the process ended up with.
# TUNE=0 stands `configure_process` down, for the run without the tuning.
ENTRY = """
    import importlib, json, os, sys
    from mhekf_jax.cli import process
    entry = importlib.import_module("mhekf_jax.cli.main")  # the package's `main` is the function
    if os.environ.get("TUNE") == "0":
        process.configure_process = lambda command: {}
    rc = entry.main(sys.argv[1:])
    import jax
    print(json.dumps({"rc": rc, "PJRT_NPROC": os.environ.get("PJRT_NPROC"),
                      "devices": len(jax.devices()), "XLA_FLAGS": os.environ.get("XLA_FLAGS")}))
"""

# configure_process alone (as `main` calls it), then what JAX starts with.
CONFIGURE = """
    import json, os, sys
    from mhekf_jax.cli.process import configure_process
    changed = configure_process(sys.argv[1])
    import jax
    print(json.dumps({"changed": changed, "PJRT_NPROC": os.environ.get("PJRT_NPROC"),
                      "devices": len(jax.devices())}))
"""


def start(code, *args, **env):
    """A Python subprocess running ``code`` with ``args``, without the user settings of
    this environment except those in ``env``."""
    full = {k: v for k, v in os.environ.items() if k not in USER_SETTINGS}
    full.update(env, JAX_PLATFORMS="cpu")
    return subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent(code), *map(str, args)],
        env=full,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def result(proc):
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err[-2000:]
    return json.loads(out.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def seq(tmp_path_factory):
    d = tmp_path_factory.mktemp("seq")
    dets, gt = mk.synthetic.make_scenario("clutter", seed=1, num_frames=24, max_detections=6)
    save_detections(dets, d / "dets.npz")
    xywh = np.concatenate([gt[:, :2] - gt[:, 2:] / 2, gt[:, 2:]], 1)
    (d / "gt.txt").write_text("".join(",".join(f"{v:.3f}" for v in r) + "\n" for r in xywh))
    (d / "grid.json").write_text(json.dumps({"meas_std_pos": [3, 8]}))
    return d


def test_track_runs_on_one_thread_and_one_device_with_the_same_track(seq):
    args = ["track", seq / "dets.npz", "--capacity", "8", "--no-adapt", "-q", "-o"]
    tuned = start(ENTRY, *args, seq / "tuned.json")
    plain = start(ENTRY, *args, seq / "plain.json", TUNE="0")
    got, ref = result(tuned), result(plain)
    assert got == {"rc": 0, "PJRT_NPROC": "1", "devices": 1, "XLA_FLAGS": process.EMITTER_FLAG}
    assert ref == {"rc": 0, "PJRT_NPROC": None, "devices": 1, "XLA_FLAGS": None}
    a, b = load_track(seq / "tuned.json"), load_track(seq / "plain.json")
    assert a.tracking.any()
    for name in ("map_box", "tracking", "n_active", "det_index"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def test_sweep_gets_one_cpu_device_per_usable_core(seq):
    out = seq / "sweep"
    got = result(
        start(
            ENTRY,
            "sweep",
            seq / "dets.npz",
            "--gt",
            seq / "gt.txt",
            "--grid",
            seq / "grid.json",
            "--capacity",
            "2",
            "-o",
            out,
        )
    )
    assert got == {"rc": 0, "PJRT_NPROC": None, "devices": CORES, "XLA_FLAGS": process.EMITTER_FLAG}
    assert f"on {CORES} cpu device(s)" in (out / "sweep_results.md").read_text()


@pytest.mark.parametrize(
    "command, env, want",
    [
        (
            "demo",
            {},
            {"changed": {"PJRT_NPROC": "1", "XLA_FLAGS": EMIT}, "PJRT_NPROC": "1", "devices": 1},
        ),
        ("eval", {}, {"changed": {}, "PJRT_NPROC": None, "devices": 1}),
        (
            "track",
            {"PJRT_NPROC": "2"},
            {"changed": {"XLA_FLAGS": EMIT}, "PJRT_NPROC": "2", "devices": 1},
        ),
        (
            "track",
            {"XLA_FLAGS": "--xla_cpu_use_fusion_emitters=true"},
            {"changed": {"PJRT_NPROC": "1"}, "PJRT_NPROC": "1", "devices": 1},
        ),
        (
            "sweep",
            {"XLA_FLAGS": "--xla_force_host_platform_device_count=3"},
            {
                "changed": {"XLA_FLAGS": f"--xla_force_host_platform_device_count=3 {EMIT}"},
                "PJRT_NPROC": None,
                "devices": 3,
            },
        ),
        (
            "sweep",
            {"JAX_NUM_CPU_DEVICES": "3"},
            {"changed": {"XLA_FLAGS": EMIT}, "PJRT_NPROC": None, "devices": 3},
        ),
    ],
    ids=[
        "demo",
        "eval-unchanged",
        "users-threads",
        "users-emitter-flag",
        "users-xla-flags",
        "users-jax-config",
    ],
)
def test_a_users_own_settings_are_kept_and_other_commands_change_nothing(command, env, want):
    assert result(start(CONFIGURE, command, **env)) == want


def test_sweep_after_jax_started_is_skipped_without_an_error(monkeypatch):
    import jax
    import jax.numpy as jnp

    jnp.zeros(()).block_until_ready()
    for name in USER_SETTINGS:
        monkeypatch.delenv(name, raising=False)
    if jax.config.jax_num_cpu_devices != -1:
        pytest.skip("this test process was given a CPU device count")
    devices = len(jax.devices())
    monkeypatch.setenv("XLA_FLAGS", EMIT)
    assert process.configure_process("sweep") == {}
    assert len(jax.devices()) == devices and jax.config.jax_num_cpu_devices == -1


def test_track_keeps_an_existing_pjrt_nproc_and_sets_a_missing_one(monkeypatch):
    monkeypatch.setenv("PJRT_NPROC", "4")
    monkeypatch.setenv("XLA_FLAGS", EMIT)
    assert process.configure_process("track") == {} and os.environ["PJRT_NPROC"] == "4"
    monkeypatch.delenv("PJRT_NPROC")
    assert process.configure_process("track") == {"PJRT_NPROC": "1"}
    assert os.environ["PJRT_NPROC"] == "1"  # monkeypatch puts the original back
    assert process.usable_cores() == CORES
