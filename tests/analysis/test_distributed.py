"""`mhekf_jax.sweep` across processes: two CPU processes, as on a cluster, match one process.

The test starts two worker processes on this machine that form one JAX cluster through
``jax.distributed.initialize`` (the coordinator on a free local port; CPU collectives by gloo,
JAX's default on CPU), each with two CPU devices: four devices in all, two per process. Both
run the same `sweep` (six settings in chunks of four, so the last chunk is padded; two
sequences of different lengths and slot counts) and write what they got to a file. Each
process must hold every setting's metrics, equal to those of the same `sweep` run here in
one process on one device.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pytest

import mhekf_jax as mk
from mhekf_jax.analysis.sweep import METRICS, sweep

ROOT = Path(__file__).resolve().parents[2]
TIMEOUT_S = 120
GRID = {"meas_rel_pos": [0.02, 0.05, 0.15], "accel_rel_pos": [2.0, 8.0]}
# context=0 (the SPEC filter) compiles in half the time of the default; the sharding, the
# inputs and the gather under test are the same for every filter
SWEEP_ARGS = dict(capacity=4, context=0, chunk_size=4)

pytestmark = pytest.mark.slow  # about 10 s: three JAX processes, three compiles

WORKER = r"""
import json, sys
import numpy as np
import jax

port, pid, inputs, out = sys.argv[1], int(sys.argv[2]), sys.argv[3], sys.argv[4]
jax.distributed.initialize(
    coordinator_address=f"localhost:{port}", num_processes=2, process_id=pid
)
from mhekf_jax.analysis.sweep import sweep
from mhekf_jax.core.detections import Detections

spec = json.loads(sys.argv[5])
data = np.load(inputs)
cases = []
for k in range(int(data["num"])):
    dets = Detections.from_arrays(
        data[f"boxes{k}"], data[f"scores{k}"], data[f"valid{k}"],
        image_size=tuple(int(v) for v in data[f"size{k}"]),
    )
    cases.append((dets, data[f"gt{k}"], data[f"init{k}"]))
res = sweep(cases, grid=spec["grid"], **spec["args"])

# the memory check decides the same on every process: process 1 has little room, so both refuse
from mhekf_jax.analysis import sweep as sweep_lib
from mhekf_jax.core import memory

memory._ALWAYS_FITS = 0
memory.available_memory = lambda device=None: 10**12 if pid == 0 else 1000
need = memory.sweep_memory(40, 12, settings=2, sequences=2, capacity=4, context=0)
try:
    sweep_lib._check_memory(need, jax.devices())
    refused = False
except memory.InsufficientMemoryError:
    refused = True
np.savez(
    out,
    refused=refused,
    process_count=jax.process_count(),
    local_devices=jax.local_device_count(),
    num_devices=res.timing["num_devices"],
    settings=json.dumps(res.settings),
    **{m: getattr(res, m) for m in spec["metrics"]},
    **{f"per_{m}": res.per_sequence[m] for m in spec["metrics"]},
)
"""


def _cases():
    a = mk.synthetic.make_scenario("hard", seed=1, num_frames=40)
    b = mk.synthetic.make_scenario("clutter", seed=2, num_frames=25, max_detections=12)
    return [(dets, gt, gt[0]) for dets, gt in (a, b)]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def _worker_env() -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAX_NUM_CPU_DEVICES")}
    env["XLA_FLAGS"] = "--xla_force_host_platform_device_count=2"  # two devices per process
    env["JAX_PLATFORMS"] = "cpu"
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH")) if p)
    return env


def _start_workers(tmp_path: Path, inputs: Path):
    """Start the two workers; returns (processes, their log files, their result files)."""
    script = tmp_path / "worker.py"
    script.write_text(WORKER)
    spec = json.dumps({"grid": GRID, "args": SWEEP_ARGS, "metrics": list(METRICS)})
    port = _free_port()
    outs = [tmp_path / f"result{i}.npz" for i in range(2)]
    logs = [open(tmp_path / f"worker{i}.log", "w") for i in range(2)]
    procs = [
        subprocess.Popen(
            [sys.executable, str(script), str(port), str(i), str(inputs), str(outs[i]), spec],
            stdout=logs[i],
            stderr=subprocess.STDOUT,
            env=_worker_env(),
            cwd=tmp_path,
        )
        for i in range(2)
    ]
    return procs, logs, outs


def _wait_for(procs, logs, tmp_path: Path, started: float) -> None:
    """Wait for both workers until ``TIMEOUT_S`` after ``started``; kill them on a timeout
    and fail with the tail of their logs unless both exited 0."""
    deadline = started + TIMEOUT_S
    try:
        for p in procs:
            p.wait(timeout=max(deadline - time.monotonic(), 1))
    except subprocess.TimeoutExpired:
        pass
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
        for f in logs:
            f.close()
    failed = [i for i, p in enumerate(procs) if p.returncode != 0]
    if failed:
        tails = {i: (tmp_path / f"worker{i}.log").read_text()[-3000:] for i in range(len(procs))}
        raise AssertionError(
            f"worker(s) {failed} failed or timed out (return codes "
            f"{[p.returncode for p in procs]}); logs: {tails}"
        )


def test_two_processes_sweep_gives_every_process_the_one_process_result(tmp_path):
    cases = _cases()
    inputs = tmp_path / "inputs.npz"
    arrays = {"num": len(cases)}
    for k, (dets, gt, box) in enumerate(cases):
        arrays.update(
            {
                f"boxes{k}": dets.boxes,
                f"scores{k}": dets.scores,
                f"valid{k}": dets.valid,
                f"size{k}": np.array(dets.image_size),
                f"gt{k}": gt,
                f"init{k}": box,
            }
        )
    np.savez(inputs, **arrays)

    started = time.monotonic()
    procs, logs, outs = _start_workers(tmp_path, inputs)
    try:  # while the workers run: the same sweep here, in one process on one device
        single = sweep(cases, grid=GRID, devices=jax.devices()[:1], **SWEEP_ARGS)
    finally:
        _wait_for(procs, logs, tmp_path, started)
    assert single.timing["num_devices"] == 1 and len(single) == 6

    for i, out in enumerate(outs):
        got = np.load(out)
        # a real cluster: 2 processes, 2 devices each, the settings sharded over all 4
        assert (int(got["process_count"]), int(got["local_devices"])) == (2, 2), i
        assert bool(got["refused"]), f"process {i} did not refuse where process 1 has no room"
        assert int(got["num_devices"]) == 4, i
        assert json.loads(str(got["settings"])) == single.settings, i
        for m in METRICS:
            # every process holds all six settings (gathered), equal to the one-process run
            np.testing.assert_allclose(got[m], single.metric(m), rtol=1e-6, atol=1e-6)
            np.testing.assert_allclose(
                got[f"per_{m}"], single.per_sequence[m], rtol=1e-6, atol=1e-6
            )
    # the sweep distinguishes the settings (a wrong gather or order would show)
    assert len(set(np.round(single.auc, 6))) >= 3
