"""`mhekf_jax.compile.configure_cpu`: process-wide XLA:CPU settings, set before JAX starts."""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import mhekf_jax as mk
from mhekf_jax import compile as mk_compile


def run_python(code, **env):
    full = {k: v for k, v in os.environ.items() if k not in ("PJRT_NPROC", "JAX_NUM_CPU_DEVICES")}
    full.update(env)
    full.setdefault("JAX_PLATFORMS", "cpu")
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], env=full,
                          capture_output=True, text=True, timeout=300)


def test_configure_cpu_after_start_changes_nothing(monkeypatch):
    mk.track(mk.synthetic.make_scenario("easy", seed=0, num_frames=3)[0], capacity=2)
    monkeypatch.delenv("PJRT_NPROC", raising=False)
    before = os.environ.get("XLA_FLAGS")
    got = mk_compile.configure_cpu(devices=3)
    assert "PJRT_NPROC" not in os.environ
    assert os.environ.get("XLA_FLAGS") == before
    import jax

    assert got.devices == len(jax.local_devices()) and got.threads is None
    assert got.loops_hoisted == mk_compile.loops_hoisted()


@pytest.mark.parametrize("kwargs", [{"threads": 0}, {"devices": 0}, {"threads": 1.5}])
def test_configure_cpu_rejects_bad_counts(kwargs):
    with pytest.raises(ValueError, match=next(iter(kwargs))):
        mk_compile.configure_cpu(**kwargs)


CONFIGURED = """
    import json, os, numpy as np
    import mhekf_jax as mk
    setup = mk.compile.configure_cpu(**json.loads(os.environ["KWARGS"]))
    import jax
    d, _ = mk.synthetic.make_scenario("clutter", seed=1, num_frames=40)
    out = mk.track(d, capacity=8)
    print(json.dumps({"setup": list(setup), "env": os.environ.get("PJRT_NPROC"),
                      "devices": len(jax.devices()), "hoisted": mk.compile.loops_hoisted(),
                      "map_box": np.asarray(out.map_box).tolist(),
                      "parent": np.asarray(out.parent).tolist()}))
"""


@pytest.mark.parametrize(
    "kwargs, want",
    [({}, {"threads": 1, "devices": 1, "hoisted": True}),
     ({"devices": 2, "hoist": False, "threads": None}, {"threads": None, "devices": 2,
                                                       "hoisted": False})],
    ids=["single", "sweep"],
)
def test_configure_cpu_before_start_takes_effect_and_keeps_the_track(kwargs, want):
    done = run_python(CONFIGURED, KWARGS=json.dumps(kwargs), XLA_FLAGS="")
    assert done.returncode == 0, done.stderr[-2000:]
    got = json.loads(done.stdout.strip().splitlines()[-1])
    assert got["setup"] == [want["hoisted"], want["threads"], want["devices"]]
    assert got["env"] == (None if want["threads"] is None else str(want["threads"]))
    assert got["devices"] == want["devices"] and got["hoisted"] == want["hoisted"]
    d, _ = mk.synthetic.make_scenario("clutter", seed=1, num_frames=40)
    ref = mk.track(d, capacity=8)
    np.testing.assert_array_equal(np.asarray(got["parent"]), np.asarray(ref.parent))
    np.testing.assert_array_equal(np.asarray(got["map_box"]), np.asarray(ref.map_box))


def test_configure_cpu_keeps_a_users_own_settings():
    done = run_python(CONFIGURED, KWARGS=json.dumps({"devices": 2}), PJRT_NPROC="2",
                      XLA_FLAGS="--xla_force_host_platform_device_count=3")
    assert done.returncode == 0, done.stderr[-2000:]
    got = json.loads(done.stdout.strip().splitlines()[-1])
    assert got["env"] == "2" and got["devices"] == 3 and got["setup"][1:] == [2, 3]


CLI = """
    import json, os
    from mhekf_jax import cli
    cli._configure_cpu(os.environ["COMMAND"])
    import jax
    print(json.dumps([os.environ.get("PJRT_NPROC"), len(jax.devices())]))
"""


@pytest.mark.parametrize(
    "command, defaults, want",
    [("track", "", ["1", 1]), ("sweep", "", ["1", mk_compile.usable_cores()]),
     ("eval", "", [None, 1]), ("track", "1", [None, 1])],
    ids=["track", "sweep", "eval", "track-xla-defaults"],
)
def test_cli_configures_cpu_per_command(command, defaults, want):
    done = run_python(CLI, COMMAND=command, MHEKF_XLA_DEFAULTS=defaults, XLA_FLAGS="")
    assert done.returncode == 0, done.stderr[-2000:]
    assert json.loads(done.stdout.strip().splitlines()[-1]) == want
