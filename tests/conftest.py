"""Shared fixtures: float64 switching and small random detection sets.

The suite's own process settings (the library never sets any): unless the caller set
``XLA_FLAGS``, XLA:CPU compiles with its elemental emitters and LLVM optimisation level 0.
The suite is compile-bound (hundreds of small distinct configurations), and these settings
compile about 3x faster while the tests' short runs take longer by less than that
(``benchmarks/results/bench_suite.md``); the computation itself, what every test checks,
is the same. Subprocesses the tests start (CLI runs, notebook kernels) inherit them.
``MHEKF_COMPILE_CACHE=0`` (unless set): the ``mhekf`` runs of the tests, in-process or not,
keep no compilation cache in the user's home (``tests/cli/test_compile_cache.py`` turns it on
in folders of its own).
"""

from __future__ import annotations

import gc
import os

EMITTERS = "--xla_cpu_use_fusion_emitters=false"
SUITE_XLA_FLAGS = f"{EMITTERS} --xla_backend_optimization_level=0"
os.environ.setdefault("XLA_FLAGS", SUITE_XLA_FLAGS)
os.environ.setdefault("MHEKF_COMPILE_CACHE", "0")

import jax  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from mhekf_jax.core.detections import Detections  # noqa: E402

IMAGE = (640, 480)


# The longest tests (each 10-50 s under ``-n 2``; all but the docs build run in processes of
# their own), started first: pytest-xdist hands tests out in collection order, and one of
# these near the end (most sit in the last files collected) keeps one worker busy while the
# other has nothing left. Only the order changes, never what runs.
SLOW_FIRST = (
    "tests/test_notebooks.py::test_notebook_executes_without_error[04_hindsight_and_tuning]",
    "tests/core/test_long_run.py::",
    "tests/test_notebooks.py::test_notebook_executes_without_error[03_parameter_sweeps]",
    "tests/test_notebooks.py::test_notebook_executes_without_error[02_real_sequence]",
    "tests/viz/test_demo.py::test_demo_end_to_end_writes_its_files_and_prints_accuracy",
    "tests/test_notebooks.py::test_notebook_executes_without_error[05_open_vocabulary_detectors]",
    "tests/test_docs.py::test_api_reference_documents_every_public_name",
    "tests/test_notebooks.py::test_notebook_executes_without_error[07_motion_regimes]",
    "tests/analysis/test_distributed.py::",
    "tests/analysis/test_sweep.py::test_sharded_on_four_cpu_devices_equals_one",
    "tests/test_notebooks.py::test_notebook_executes_without_error[01_quickstart]",
)


def _slow_rank(item) -> int:
    return next(
        (i for i, prefix in enumerate(SLOW_FIRST) if item.nodeid.startswith(prefix)),
        len(SLOW_FIRST),
    )


def pytest_collection_modifyitems(items):
    """`SLOW_FIRST` to the front, longest first; every other test keeps its place."""
    items[:] = sorted(items, key=_slow_rank)  # a stable sort


MAX_MAPPINGS = 20_000
"""Release compiled programs after a module only once the worker holds this many memory
mappings: under a third of the kernel's default limit (`_release_compiled_programs`). In a
full run on 2026-12-25 one module added at most about 12,400 mappings to a worker (the most
a worker held was 27,394), so a worker stays under about 32,000."""


def _mappings() -> int:
    """This process's memory mappings (lines of /proc/self/maps), or −1 where unknown."""
    try:
        with open("/proc/self/maps", "rb") as f:
            return sum(1 for _ in f)
    except OSError:
        return -1


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    """Drop JAX's compiled programs after a test module once the worker holds many of them.

    Each compiled XLA:CPU executable holds a few memory mappings of machine code; a test worker
    that keeps every program of the whole suite alive reaches the kernel's default limit of
    65,530 mappings per process (``vm.max_map_count``), and the next compile then crashes
    inside XLA (seen as a segfault in ``backend_compile_and_load``). So after a module whose
    worker holds `MAX_MAPPINGS` or more (or where the count is unknown) every cache is
    cleared; below it the programs stay, and a later module that runs the same configuration
    (or the same operation outside a jit) reuses them instead of tracing, lowering and
    compiling it again. A module whose tests count compiled programs starts from none with
    `fresh_caches`.
    """
    yield
    if 0 <= _mappings() < MAX_MAPPINGS:
        return
    _clear_compiled()
    gc.collect()


def _clear_compiled():
    """Every JAX cache, and the sweep's own cache of compiled programs."""
    jax.clear_caches()
    from mhekf_jax.analysis import sweep

    sweep._EXECUTABLES.clear()


@pytest.fixture(scope="module")
def fresh_caches():
    """No compiled program at the start of a module that counts them (`pytestmark =
    pytest.mark.usefixtures("fresh_caches")`): an earlier module's program of the same shape
    would make a check that a call compiles nothing new pass without proving it."""
    _clear_compiled()


@pytest.fixture
def cli_env():
    """In-process `mhekf_jax.cli.main` sets PJRT_NPROC and XLA_FLAGS for some commands
    (`mhekf_jax.cli.process`): put them back after the test."""
    saved = {k: os.environ.get(k) for k in ("PJRT_NPROC", "XLA_FLAGS")}
    yield
    for k, v in saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


@pytest.fixture
def x64():
    """float64 on for one test (the library never switches it itself)."""
    with jax.enable_x64(True):
        yield


def random_dets(
    seed: int,
    num_frames: int = 30,
    num_det: int = 5,
    *,
    pad: int = 0,
    image_size=IMAGE,
    p_valid: float = 0.8,
) -> tuple[Detections, np.ndarray]:
    """A target on a smooth path plus clutter, random validity, ``pad`` extra padding slots.

    Returns (detections, true boxes [T, 4]).
    """
    rng = np.random.default_rng(seed)
    w, h = image_size
    t = np.arange(num_frames)
    gt = np.stack(
        [
            w / 2 + 0.3 * w * np.sin(t / 15 + seed),
            h / 2 + 0.3 * h * np.cos(t / 20 + seed),
            40 + 5 * np.sin(t / 10),
            60 + 5 * np.cos(t / 10),
        ],
        axis=-1,
    )
    m = num_det + pad
    boxes = np.zeros((num_frames, m, 4))
    boxes[:, :, 0] = rng.uniform(0, w, (num_frames, m))
    boxes[:, :, 1] = rng.uniform(0, h, (num_frames, m))
    boxes[:, :, 2:] = rng.uniform(10, 80, (num_frames, m, 2))
    scores = rng.uniform(0, 1, (num_frames, m))
    valid = rng.uniform(size=(num_frames, m)) < p_valid
    if num_det > 0:
        slot = rng.integers(0, num_det, num_frames)
        boxes[t, slot] = gt + rng.normal(0, 3, gt.shape)
        scores[t, slot] = rng.uniform(0.5, 1, num_frames)
    valid[:, num_det:] = False
    return Detections.from_arrays(boxes, scores, valid, image_size=image_size), gt


def clean_sequence(num_frames: int = 40, seed: int = 0):
    """One detection per frame (score 1) on a smooth path with 2 px noise: (dets, boxes [T, 4])."""
    rng = np.random.default_rng(seed)
    t = np.arange(num_frames)
    gt = np.stack([100 + 4 * t, 200 + 2 * t + 0.05 * t**2, 50 + 0.2 * t, 80 - 0.1 * t], -1)
    boxes = gt + rng.normal(0, 2.0, gt.shape)
    dets = Detections.from_arrays(boxes[:, None], np.ones((num_frames, 1)), image_size=IMAGE)
    return dets, boxes


def assert_outputs_alike(got, want, fields=None, *, rtol=1e-4, atol=1e-3):
    """Two NamedTuples of outputs (`Track`, `Objects`) alike in ``fields`` (default all): the
    same fields None, the same shapes, integer fields exactly, float fields to ``rtol``/``atol``
    (NaN where NaN)."""
    for name in want._fields if fields is None else fields:
        a, b = getattr(got, name), getattr(want, name)
        assert (a is None) == (b is None), name
        if a is None:
            continue
        a, b = np.asarray(a), np.asarray(b)
        assert a.shape == b.shape, name
        if a.dtype.kind in "biu":
            np.testing.assert_array_equal(a, b, err_msg=name)
        else:
            np.testing.assert_allclose(a, b, rtol=rtol, atol=atol, equal_nan=True, err_msg=name)


def assert_layouts_agree(mb, md, mean, cov, params, y, noise_scale=None, rtol=1e-9, atol=1e-10):
    """A blockwise Model ``mb`` and its dense twin ``md`` agree through the Model interface:
    predict (from ``mean`` and ``cov``, in ``mb``'s layout; with the regimes' ``noise_scale``),
    innovate, the likelihood of boxes ``y`` [M, 4], the mean update and the reported box."""
    import chex
    import jax.numpy as jnp

    a_mean, a_cov = mb.predict(mean, cov, params, noise_scale)
    b_mean, b_cov = md.predict(mean, mb.to_dense(cov), params, noise_scale)
    chex.assert_trees_all_close(a_mean, b_mean, rtol=1e-12)
    chex.assert_trees_all_close(mb.to_dense(a_cov), b_cov, rtol=rtol, atol=atol)
    ia, ib = mb.innovate(a_mean, a_cov, params), md.innovate(b_mean, b_cov, params)
    chex.assert_trees_all_close(mb.to_dense(ia.cov_post), ib.cov_post, rtol=rtol, atol=atol)
    y = jnp.asarray(y)
    chex.assert_trees_all_close(mb.log_likelihood(ia, y), md.log_likelihood(ib, y), rtol=rtol)
    ys = jnp.stack([y[0]] * mean.shape[0])
    chex.assert_trees_all_close(
        mb.update_mean(a_mean, ia, ys), md.update_mean(b_mean, ib, ys), rtol=rtol
    )
    chex.assert_trees_all_close(
        mb.observe(a_mean, a_cov), md.observe(b_mean, b_cov), rtol=rtol, atol=atol
    )
