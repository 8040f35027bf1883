"""The optional compiled extension ``mhekf_jax.native._topk`` (the metadata is in pyproject.toml).

pip compiles the native top-k kernel (``mhekf_jax/native/topk.cc``, an XLA FFI handler, and
``_topk_module.cc``, which hands it to Python) when the package is installed, editable or not;
nothing is ever compiled at import or on first call. The headers are jaxlib's (``include/``
beside its package, found without importing it; jaxlib is in ``[build-system] requires``).

The build is portable (no ``-march=native``: select.h picks AVX-512/AVX2/plain per CPU at load
time with ``target_clones``), then, where the toolchain cannot do that, retried with
``-DMHEKF_NO_CLONES``. Without a C++ compiler, without jaxlib's headers, or when both tries
fail, one warning line is printed and the package installs without the extension:
`mhekf_jax.native.available` is then False and ``lax.top_k`` is used. The compiler's own output
is kept quiet (its first error is in the warning); ``MHEKF_BUILD_VERBOSE=1`` shows all of it.
"""

from __future__ import annotations

import contextlib
import importlib.util
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext as _build_ext
from setuptools.errors import BaseError, CCompilerError, ExecError, PlatformError

NATIVE = "mhekf_jax/native"
EXTENSION = "mhekf_jax.native._topk"

# -ffp-contract=off, -fno-trapping-math: as the kernel was always built (no fused multiply-adds;
# branch-free selects so the loops vectorise). -fvisibility=hidden: only PyInit__topk is
# exported (Python's PyMODINIT_FUNC marks it); the handlers reach Python as capsules.
FLAGS = [
    "-std=c++17",
    "-O3",
    "-g0",
    "-fPIC",
    "-fvisibility=hidden",
    "-ffp-contract=off",
    "-fno-trapping-math",
    "-w",
]
TRIES = [
    ("the portable build", []),
    ("the build without per-CPU clones (-DMHEKF_NO_CLONES)", [("MHEKF_NO_CLONES", None)]),
]
ERROR_LINE = re.compile(r"(^|[\s:])(fatal )?error:", re.IGNORECASE)  # gcc's and clang's
BUILD_ERRORS = (
    CCompilerError,
    ExecError,
    PlatformError,
    BaseError,
    OSError,
    subprocess.SubprocessError,
)


def jaxlib_version() -> str:
    """The version of the jaxlib whose headers are used (the build environment's), or ''."""
    try:
        from importlib.metadata import PackageNotFoundError, version
    except ImportError:  # pragma: no cover - Python < 3.8
        return ""
    try:
        return version("jaxlib")
    except PackageNotFoundError:
        return ""


def jaxlib_include() -> str | None:
    """jaxlib's C++ header folder (``xla/ffi/api/ffi.h`` in it), found without importing jax."""
    try:
        spec = importlib.util.find_spec("jaxlib")
    except (ImportError, ValueError):
        return None
    for folder in (spec.submodule_search_locations or []) if spec is not None else []:
        include = Path(folder) / "include"
        if (include / "xla" / "ffi" / "api" / "ffi.h").is_file():
            return str(include)
    return None


@contextlib.contextmanager
def quiet_output(box: list[str]):
    """Send this process's and its children's stdout/stderr to a file; its text lands in box."""
    if os.environ.get("MHEKF_BUILD_VERBOSE"):
        yield
        return
    sys.stdout.flush()
    sys.stderr.flush()
    with tempfile.TemporaryFile() as sink:
        try:
            saved = [os.dup(1), os.dup(2)]
        except OSError:  # no usable stdout/stderr descriptors: nothing to keep quiet
            yield
            return
        try:
            os.dup2(sink.fileno(), 1)
            os.dup2(sink.fileno(), 2)
            yield
        finally:
            sys.stdout.flush()
            sys.stderr.flush()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            for fd in saved:
                os.close(fd)
            sink.seek(0)
            box.append(sink.read().decode(errors="replace"))


def summary(error: BaseException, output: str) -> str:
    """One short line for why a try failed: the compiler's first error, else the exception."""
    for line in output.splitlines():
        if ERROR_LINE.search(line):
            return line.strip()[:300]
    cause = error.args[0] if error.args else error
    if isinstance(cause, subprocess.CalledProcessError):
        program = cause.cmd[0] if isinstance(cause.cmd, list | tuple) else cause.cmd
        return f"{Path(str(program)).name} exited with status {cause.returncode}"
    return (str(error) or type(error).__name__).strip().splitlines()[0][:300]


def warn(reason: str) -> None:
    print(
        f"WARNING: mhekf-jax: the optional native top-k extension ({EXTENSION}) was not built "
        f"({reason}); installing without it, lax.top_k is used instead.",
        file=sys.stderr,
        flush=True,
    )


class build_ext(_build_ext):
    """build_ext whose extension is optional: a failed build warns once and is left out."""

    def run(self):
        self._requested_inplace = bool(self.inplace)  # setuptools' run() resets it meanwhile
        try:
            super().run()
        except BUILD_ERRORS as e:  # no usable compiler at all (before any extension was tried)
            for ext in list(self.extensions):
                self._leave_out(ext, summary(e, ""))

    def build_extensions(self):
        self.check_extensions_list(self.extensions)
        for ext in list(self.extensions):
            reason = self._build_optional(ext)
            if reason is not None:
                self._leave_out(ext, reason)

    def _build_optional(self, ext: Extension) -> str | None:
        """Build ``ext`` (each of TRIES in turn); None when built, else why it was not."""
        include = jaxlib_include()
        if include is None:
            return "jaxlib's C++ headers (jaxlib/include/xla/ffi/api/ffi.h) were not found"
        if include not in ext.include_dirs:
            ext.include_dirs.append(include)
        failed = []
        built_for = ("MHEKF_JAXLIB_VERSION", '"' + jaxlib_version().replace('"', "") + '"')
        for label, macros in TRIES:
            ext.define_macros = [*macros, built_for]
            ext.extra_compile_args = list(FLAGS)
            box: list[str] = []
            try:
                with quiet_output(box):
                    self.build_extension(ext)
            except BUILD_ERRORS as e:
                failed.append((label, summary(e, "".join(box))))
                continue
            return None
        return f"{' and '.join(label for label, _ in failed)} failed: {failed[-1][1]}"

    def _leave_out(self, ext: Extension, reason: str) -> None:
        """Drop ``ext`` from this build (so nothing copies or lists it) and any stale copy."""
        if ext in self.extensions:
            self.extensions.remove(ext)
        stale = [Path(self.get_ext_fullpath(ext.name))]
        if getattr(self, "_requested_inplace", False):
            package_dir = Path(__file__).resolve().parent.joinpath(*ext.name.split(".")[:-1])
            stale.append(package_dir / Path(self.get_ext_filename(ext.name)).name)
        for path in stale:
            with contextlib.suppress(OSError):
                path.unlink()
        warn(reason)


setup(
    ext_modules=[
        Extension(
            EXTENSION,
            sources=[f"{NATIVE}/_topk_module.cc", f"{NATIVE}/topk.cc"],
            depends=[f"{NATIVE}/select.h"],
            language="c++",
        )
    ],
    cmdclass={"build_ext": build_ext},
    # The C++ sources are in the sdist (MANIFEST.in), not in the installed package.
    exclude_package_data={"mhekf_jax.native": ["*.cc", "*.h"]},
)
