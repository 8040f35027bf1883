"""A real ``mhekf track`` killed (SIGKILL) half-way through writing its output.

Each run is ``python -c SCRIPT``: the script makes the atomic writer's ``open``
(`mhekf_jax.io.atomic`) return a file whose ``write`` writes half of the text, flushes it,
prints a marker and sleeps; it then calls `mhekf_jax.cli.main`. The test kills the process
when the marker appears. The target must then hold the old complete file when there was one,
and nothing when there was none, never a part. With ``--all`` the command writes a pair
(tracks.json, then tracks.txt): killed while writing the second, neither may be new.

The four runs start together (each pays a JAX import and a compile).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

import mhekf_jax as mk
from mhekf_jax.io import save_detections

REPO = Path(__file__).resolve().parents[2]

SCRIPT = r"""
import builtins, os, sys, time
import mhekf_jax.io.atomic as atomic

pause_in = sys.argv[1]  # the write of a file whose name ends so stops half-way


class Paused:
    def __init__(self, f):
        self._f = f

    def write(self, data):
        self._f.write(data[: len(data) // 2])
        self._f.flush()
        os.fsync(self._f.fileno())
        print("PAUSED", flush=True)
        time.sleep(120)

    def __getattr__(self, name):
        return getattr(self._f, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return self._f.__exit__(*exc)


def paused_open(file, mode="r", *args, **kwargs):
    f = builtins.open(file, mode, *args, **kwargs)
    return Paused(f) if "w" in mode and str(file).endswith(pause_in) else f


atomic.open = paused_open  # every mhekf output is written through this module
from mhekf_jax.cli import main

sys.exit(main(sys.argv[2:]))
"""

OLD = {".json": "OLD json, complete\n", ".txt": "OLD txt, complete\n"}

# name -> (the command's extra arguments, its output files, the file whose write pauses,
#          whether old files exist before)
CASES = {
    "track-old-file": (
        ["--capacity", "2", "--context", "0", "--no-adapt"],
        ["t.json"],
        ".json",
        True,
    ),
    "track-no-file": (
        ["--capacity", "2", "--context", "0", "--no-adapt"],
        ["t.json"],
        ".json",
        False,
    ),
    "all-old-pair": (
        ["--all", "--objects", "3", "--online", "--no-adapt"],
        ["t.txt", "t.json"],
        ".txt",
        True,
    ),
    "all-no-pair": (
        ["--all", "--objects", "3", "--online", "--no-adapt"],
        ["t.txt", "t.json"],
        ".txt",
        False,
    ),
}


def _start(folder: Path, dets: Path, extra, outputs, pause_in, old):
    folder.mkdir()
    if old:
        for name in outputs:
            (folder / name).write_text(OLD[Path(name).suffix])
    argv = ["track", str(dets), "-o", str(folder / outputs[0]), "-q", *extra]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.Popen(
        [sys.executable, "-c", SCRIPT, pause_in, *argv],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=REPO,
        env=env,
    )


def _kill_at_marker(proc) -> None:
    for line in proc.stdout:  # ends at EOF if the process exits without pausing
        if line.strip() == "PAUSED":
            proc.send_signal(signal.SIGKILL)
            break
    proc.wait(timeout=120)
    assert proc.returncode == -signal.SIGKILL, (proc.returncode, proc.stderr.read())


@pytest.fixture(scope="module")
def killed(tmp_path_factory):
    """Every case run at once and killed mid-write: name -> its output folder."""
    root = tmp_path_factory.mktemp("kill")
    dets, _ = mk.synthetic.make_scenario("distractors", seed=0, num_frames=8, image_size=(160, 120))
    save_detections(dets, root / "dets.npz")
    procs = {name: _start(root / name, root / "dets.npz", *case) for name, case in CASES.items()}
    try:
        for proc in procs.values():
            _kill_at_marker(proc)
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    return {name: root / name for name in CASES}


@pytest.mark.parametrize("name", list(CASES))
def test_a_killed_write_leaves_the_old_files_or_none(killed, name):
    _, outputs, pause_in, old = CASES[name]
    folder = killed[name]
    for out in outputs:
        path = folder / out
        if old:
            assert path.read_text() == OLD[path.suffix], f"{out} is not the old file any more"
        else:
            assert not path.exists(), f"{out} exists after a killed first write"
    # the kill did interrupt a write: its half-written temporary file is left, hidden
    leftovers = [p for p in folder.iterdir() if p.name not in outputs]
    assert leftovers and all(p.name.startswith(".") and ".tmp" in p.name for p in leftovers)
    assert any(p.suffix == pause_in and p.stat().st_size > 0 for p in leftovers)
