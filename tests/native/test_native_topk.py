"""The optional native top-k extension (`mhekf_jax.native`): lax.top_k's indices, bit for bit,
and an install that goes on without it when it cannot be built (setup.py)."""

from __future__ import annotations

import os
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mhekf_jax import native

ROOT = Path(__file__).resolve().parents[2]
WARNING = "WARNING: mhekf-jax: the optional native top-k extension"

needs_native = pytest.mark.skipif(
    not native.available(),
    reason=f"native top-k extension not built: {native.unavailable_reason()}",
)

# Row lengths: tiny, around the kernel's 128-key pivot sample, and long enough that a batch of
# them is spread over XLA's CPU threads.
SIZES = (1, 7, 200, 20_000)


def rows(seed: int, shape: tuple[int, ...], dtype) -> np.ndarray:
    """Random rows with many ties, +-inf and both signed zeros (no NaN)."""
    rng = np.random.default_rng(seed)
    x = rng.standard_normal(shape)
    pick = rng.random(shape)
    x = np.where(pick < 0.35, np.round(x * 2) / 2, x)  # ties: a few repeated values
    x = np.where((pick >= 0.35) & (pick < 0.45), 0.0, x)
    x = np.where((pick >= 0.45) & (pick < 0.55), -0.0, x)
    x = np.where((pick >= 0.55) & (pick < 0.60), -np.inf, x)
    x = np.where((pick >= 0.60) & (pick < 0.62), np.inf, x)
    return x.astype(dtype)


def ks(n: int) -> list[int]:
    return sorted({k for k in (1, 5, n) if k <= n})


_LAX_TOP_K = jax.jit(jax.lax.top_k, static_argnums=1)  # one program per shape and k


def expected(x, k: int) -> np.ndarray:
    return np.asarray(_LAX_TOP_K(x, k)[1])


def check(got, x, k: int) -> None:
    got = np.asarray(got)
    assert got.dtype == np.int32
    assert got.shape == x.shape[:-1] + (k,)
    np.testing.assert_array_equal(got, expected(x, k))


def test_rows_have_what_they_should():
    x = rows(0, (4, 2000), np.float32)
    assert np.isneginf(x).any() and np.isposinf(x).any() and not np.isnan(x).any()
    zeros = x[x == 0]
    assert np.signbit(zeros).any() and (~np.signbit(zeros)).any()
    assert np.unique(x).size < x.size / 2  # plenty of ties


@pytest.fixture(params=["float32", "float64"])
def dtype(request):
    if request.param == "float64":
        with jax.enable_x64(True):
            yield jnp.float64
    else:
        yield jnp.float32


@needs_native
@pytest.mark.parametrize("n", SIZES)
def test_jit_matches_lax_top_k(dtype, n):
    x = jnp.asarray(rows(n, (n,), dtype))
    assert x.dtype == dtype
    for k in ks(n):
        check(jax.jit(native.topk_indices, static_argnums=1)(x, k), x, k)


@needs_native
@pytest.mark.parametrize("n", SIZES)
def test_vmap_one_batch_axis(dtype, n):
    batch = 3 if n < 20_000 else 4
    x = jnp.asarray(rows(10 + n, (batch, n), dtype))
    for k in ks(n):
        check(jax.jit(jax.vmap(lambda r, k=k: native.topk_indices(r, k)))(x), x, k)
    # the batch axis last: vmap moves it to the front for the kernel
    k = ks(n)[-1]
    got = jax.vmap(lambda r: native.topk_indices(r, k), in_axes=1)(x.T)
    check(got, x, k)


@needs_native
@pytest.mark.parametrize("n", (7, 200))
def test_vmap_two_batch_axes(dtype, n):
    x = jnp.asarray(rows(20 + n, (2, 3, n), dtype))
    for k in ks(n):
        per_row = lambda r, k=k: native.topk_indices(r, k)  # noqa: E731
        check(jax.jit(jax.vmap(jax.vmap(per_row)))(x), x, k)
        check(jax.jit(native.topk_indices, static_argnums=1)(x, k), x, k)  # leading dims


@needs_native
def test_all_equal_and_all_inf_rows(dtype):
    for fill in (0.0, -0.0, -np.inf, np.inf, 1.5):
        x = jnp.full((2, 300), fill, dtype)
        for k in (1, 5, 300):
            check(native.topk_indices(x, k), x, k)


@needs_native
def test_k_out_of_range_is_a_trace_time_error():
    with pytest.raises(ValueError, match="k=6"):
        native.topk_indices(jnp.zeros(5, jnp.float32), 6)


@needs_native
def test_backend_line():
    assert native.topk_backend() == "top-k: native CPU kernel (mhekf_jax.native._topk)"
    assert native.unavailable_reason() == ""


def test_kernel_built_for_another_jaxlib_is_not_used(monkeypatch):
    """The extension records its build jaxlib; with any other jaxlib it is reported unavailable
    (the FFI structs could differ), before any FFI target is registered."""
    monkeypatch.setattr(native, "_jaxlib_version", lambda: "0.0.0-other")
    ok, why = native._load.__wrapped__()
    assert not ok
    assert "built against jaxlib" in why and "0.0.0-other" in why and "reinstall" in why


def _build_ext(tmp_path: Path, **env: str) -> subprocess.CompletedProcess:
    """``setup.py build_ext`` into temporary folders (never in place), with ``env`` added."""
    pytest.importorskip("setuptools", reason="building the extension needs setuptools")
    full_env = {**os.environ, **env}
    full_env.pop("MHEKF_BUILD_VERBOSE", None)
    lib, temp = tmp_path / "lib", tmp_path / "temp"
    return subprocess.run(
        [
            sys.executable,
            "setup.py",
            "build_ext",
            "--build-lib",
            str(lib),
            "--build-temp",
            str(temp),
        ],
        cwd=ROOT,
        env=full_env,
        capture_output=True,
        text=True,
        timeout=300,
    )


def _no_extension_built(tmp_path: Path) -> None:
    built = [
        p
        for p in tmp_path.rglob("*")
        if p.name.startswith("_topk") and p.is_file() and p.suffix in (".so", ".pyd", ".dylib")
    ]
    assert built == []


def _one_warning(done: subprocess.CompletedProcess) -> str:
    assert done.returncode == 0, done.stdout + done.stderr
    lines = [line for line in (done.stdout + done.stderr).splitlines() if WARNING in line]
    assert len(lines) == 1, done.stdout + done.stderr
    return lines[0]


def test_build_falls_back_without_a_working_compiler(tmp_path):
    done = _build_ext(tmp_path, CC="false", CXX="false")
    line = _one_warning(done)
    assert "lax.top_k is used instead" in line
    _no_extension_built(tmp_path)


def test_build_falls_back_without_jaxlib_headers(tmp_path):
    fake = tmp_path / "fake" / "jaxlib"  # a jaxlib with no include/ folder, found first
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text("")
    pythonpath = os.pathsep.join(filter(None, [str(fake.parent), os.environ.get("PYTHONPATH")]))
    done = _build_ext(tmp_path, PYTHONPATH=pythonpath)
    line = _one_warning(done)
    assert "jaxlib's C++ headers" in line
    _no_extension_built(tmp_path)


@pytest.mark.slow
@pytest.mark.skipif(os.name != "posix", reason="the stand-in compiler is a POSIX shell script")
def test_build_retries_without_per_cpu_clones(tmp_path):
    """A toolchain that cannot build the portable try (no target_clones, say) gets the second."""
    real = os.environ.get("CXX", "c++")
    if not shutil.which(real):
        pytest.skip(f"no C++ compiler ({real})")
    cxx = tmp_path / "cxx"
    cxx.write_text(
        "#!/bin/sh\n"
        'case "$*" in *MHEKF_NO_CLONES*|*-shared*) exec ' + shlex.quote(real) + ' "$@";; esac\n'
        'echo "cxx: error: no target_clones here" >&2; exit 1\n'
    )
    cxx.chmod(0o755)
    done = _build_ext(tmp_path, CXX=str(cxx))
    assert done.returncode == 0, done.stdout + done.stderr
    assert WARNING not in done.stdout + done.stderr
    (built,) = (tmp_path / "lib").rglob("_topk*")
    # load that very file (not whatever mhekf_jax the path finds first)
    probe = (
        "import importlib.util, sys\n"
        "spec = importlib.util.spec_from_file_location('mhekf_jax.native._topk', sys.argv[1])\n"
        "m = importlib.util.module_from_spec(spec); spec.loader.exec_module(m)\n"
        "print(m.NO_CLONES, type(m.topk_f32()).__name__, type(m.topk_f64()).__name__)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", probe, str(built)], capture_output=True, text=True, timeout=60
    )
    assert out.stdout.split() == ["1", "PyCapsule", "PyCapsule"], out.stdout + out.stderr
