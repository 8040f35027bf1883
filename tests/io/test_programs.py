"""Traced programs kept on disk (`mhekf_jax.io.programs`): what a stored program returns is
what the call returns without a store, field for field; what has no stable spelling, or a
file that cannot be read, goes the usual way."""

from __future__ import annotations

import dataclasses
import functools

import jax
import numpy as np
import pytest

import mhekf_jax as mk
from mhekf_jax.core.filter import make_config
from mhekf_jax.core.toplevel import CPU_COMPILER_OPTIONS, program_store, use_program_store
from mhekf_jax.io import programs
from mhekf_jax.io.programs import ProgramStore, Unstable, stable_spelling

pytest.importorskip("flatbuffers")  # jax.export's serialization


@pytest.fixture
def store_in(tmp_path):
    """Install a fresh store on ``tmp_path / name``; none after the test."""

    def install(name="programs"):
        store = ProgramStore(tmp_path / name, CPU_COMPILER_OPTIONS)
        use_program_store(store)
        return store

    yield install
    use_program_store(None)


def _run():
    dets, gt = mk.synthetic.make_scenario("clutter", seed=4, num_frames=12, max_detections=5)
    return mk.track(dets, capacity=4, context=2, init_box=gt[0])


def _same(a, b):
    for name in a._fields:
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None) == (y is None), name
        if x is not None:
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y), err_msg=name)


def test_a_stored_program_gives_the_same_track_and_a_new_store_loads_it(store_in):
    usual = _run()
    first = store_in()
    stored = _run()
    files = sorted(first.folder.glob("*.exported"))
    assert len(files) == 1 and len(first._loaded) == 1 and not first._refused
    second = store_in()  # as a new process would: nothing in memory, the file on disk
    stamp = files[0].stat().st_mtime_ns
    loaded = _run()
    assert len(second._loaded) == 1 and files[0].stat().st_mtime_ns == stamp  # read, not written
    assert sorted(second.folder.glob("*.exported")) == files
    _same(usual, stored)
    _same(usual, loaded)


def test_a_stored_sweep_program_gives_the_same_metrics_and_a_new_store_loads_it(
    store_in, monkeypatch
):
    from mhekf_jax.analysis import sweep as sweep_module

    dets, gt = mk.synthetic.make_scenario("clutter", seed=4, num_frames=12, max_detections=5)
    grid = {"meas_std_pos": [2.0, 8.0]}

    def run():
        sweep_module._EXECUTABLES.clear()  # as a new process: nothing compiled in memory
        r = mk.sweep(dets, gt, grid, capacity=4, context=2, init_box=gt[0], progress=False)
        return np.stack([r.auc, r.mean_iou, r.log_evidence, r.frames_lost])

    usual = run()
    first = store_in()
    stored = run()
    files = sorted(first.folder.glob("*.exported"))
    assert len(files) == 1 and len(first._exported) == 1 and not first._refused
    second = store_in()
    stamp = files[0].stat().st_mtime_ns

    class Untraceable:  # the chunk function, which a hit must neither call nor lower
        def __call__(self, *args):
            raise AssertionError("the sweep's program was traced again")

        lower = __call__

    monkeypatch.setattr(sweep_module, "_chunk_function", lambda *args: Untraceable())
    loaded = run()
    assert len(second._exported) == 1 and files[0].stat().st_mtime_ns == stamp
    np.testing.assert_array_equal(stored, usual)
    np.testing.assert_array_equal(loaded, usual)


def test_how_the_arrays_are_split_is_part_of_an_exported_programs_key(store_in):
    from jax.sharding import Mesh, NamedSharding
    from jax.sharding import PartitionSpec as P

    store = store_in()
    mesh = Mesh(np.array(jax.devices()[:1]), ("settings",))
    jitted = jax.jit(lambda x: 2 * x)
    x = np.arange(4.0, dtype=np.float32)
    for spec in (P("settings"), P(), P("settings")):
        exported, _ = store.exported(
            _run, jitted, (jax.device_put(x, NamedSharding(mesh, spec)),), {}
        )
        (out,) = exported.call(x)  # the flat leaves
        np.testing.assert_array_equal(out, 2 * x)
    assert len(store._exported) == 2 and len(list(store.folder.glob("*.exported"))) == 2


def test_an_unreadable_file_is_traced_again_and_replaced(store_in):
    usual = _run()
    store = store_in()
    _run()
    (path,) = store.folder.glob("*.exported")
    path.write_bytes(b"not a program")
    store_in()
    _same(usual, _run())
    assert path.read_bytes() != b"not a program"


def test_another_library_source_is_another_program(store_in, monkeypatch):
    store = store_in()
    _run()
    monkeypatch.setattr(programs, "_SOURCE_HASH", ["an edited library"])
    store_in()
    _run()
    assert len(list(store.folder.glob("*.exported"))) == 2


def test_a_program_is_kept_under_the_options_it_was_compiled_with(store_in):
    store = store_in()
    _same(_run(), _run())  # context 2: the light options, stored then loaded in memory
    dets, gt = mk.synthetic.make_scenario("clutter", seed=4, num_frames=12, max_detections=5)
    mk.track(dets, capacity=4, context=0, init_box=gt[0])  # no context objects
    keys = sorted(store._loaded)
    assert len(keys) == 2
    # the same call keyed under either set of options gives two different programs
    leaves, tree = jax.tree.flatten(((np.ones(2),), {}))
    a = store.key(_run, tree, leaves, {}, CPU_COMPILER_OPTIONS)
    b = store.key(
        _run, tree, leaves, {}, {**CPU_COMPILER_OPTIONS, "xla_backend_optimization_level": 1}
    )
    assert a != b and store.key(_run, tree, leaves, {}) == a


def test_no_store_unless_one_is_installed():
    assert program_store() is None  # the library never installs one


def test_stable_spelling_has_no_addresses_and_refuses_what_has_none():
    spelled = stable_spelling(make_config(capacity=16, context=16))
    assert "0x" not in spelled and "constant_velocity" in spelled and "capacity=16" in spelled
    assert stable_spelling({"b": (1.0, "x"), "a": None}) == "dict('a':None,'b':tuple(1.0,'x'))"
    subclass = type("Bound", (functools.partial,), {})  # may call differently: not spelled
    for bad in (lambda x: x, object(), functools.partial(lambda x, k: x, k=1), subclass(min, 1)):
        with pytest.raises(Unstable):
            stable_spelling(bad)


def test_a_partial_is_spelled_by_its_function_and_arguments():
    bound = functools.partial(stable_spelling, 1.5, k=(2, "x"))
    name = "mhekf_jax.io.programs.stable_spelling"
    assert stable_spelling(bound) == f"functools.partial({name},tuple(1.5),dict('k':tuple(2,'x')))"
    assert stable_spelling(functools.partial(stable_spelling, 2.5)) != stable_spelling(bound)


def test_the_detector_bias_model_is_stored_and_loaded(store_in):
    """Its functions are module-level ones bound by `functools.partial` (frac, time), so
    ``mhekf track --model detector_bias`` keeps its program like ``cv`` (it used to be
    refused, as a local function is); another (frac, time) is another program."""
    dets, gt = mk.synthetic.make_scenario("clutter", seed=4, num_frames=12, max_detections=5)

    def run(model="detector_bias"):
        return mk.track(dets, capacity=4, context=2, init_box=gt[0], model=model)

    usual = run()
    first = store_in()
    stored = run()
    files = sorted(first.folder.glob("*.exported"))
    assert len(files) == 1 and not first._refused
    second = store_in()
    loaded = run()
    assert len(second._loaded) == 1 and sorted(second.folder.glob("*.exported")) == files
    _same(usual, stored)
    _same(usual, loaded)
    other = run(mk.models.detector_bias(frac=0.25))
    assert len(sorted(second.folder.glob("*.exported"))) == 2
    assert not np.array_equal(np.asarray(other.map_box), np.asarray(usual.map_box))


def test_a_local_model_goes_the_usual_way(store_in):
    base = mk.models.constant_velocity(separable=False)
    local = dataclasses.replace(base, f=lambda m, dt: base.f(m, dt))  # this test's own
    dets, gt = mk.synthetic.make_scenario("easy", seed=1, num_frames=8, max_detections=3)
    usual = mk.track(dets, capacity=2, model=local, init_box=gt[0], context=0)
    store = store_in()
    _same(usual, mk.track(dets, capacity=2, model=local, init_box=gt[0], context=0))
    assert not store.folder.exists() or not list(store.folder.glob("*.exported"))
