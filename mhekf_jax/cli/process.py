"""Process-wide XLA:CPU settings that the ``mhekf`` command makes before JAX starts.

`configure_process` is the first thing ``main`` (`mhekf_jax.cli.main`) does after reading the
command line, so in an ``mhekf`` process it runs before any JAX computation, while XLA's CPU
client has not read its settings yet:

- ``demo`` and ``track`` filter one sequence: the filter's step is a chain of small operations
  that XLA:CPU would spread over its thread pool, and the hand-offs between threads cost more
  than they save. ``PJRT_NPROC=1`` (read by the CPU client when it starts: its thread-pool
  size) runs them on one thread.
- ``sweep`` runs many settings of one sequence: one CPU device per usable core
  (``jax.config.update("jax_num_cpu_devices", n)``) lets `mhekf_jax.analysis.sweep.sweep` give
  each core its share of the settings.
- ``demo``, ``track`` and ``sweep`` also compile with XLA:CPU's older elemental code generator
  (``--xla_cpu_use_fusion_emitters=false`` in ``XLA_FLAGS``): on the filter's many small
  fusions it compiles about twice as fast and runs a little faster
  (``benchmarks/results/bench_step.md``, the fusion-emitter ablation). The library itself
  compiles with XLA's defaults.
- ``demo``, ``track`` and ``sweep`` keep what they compile in JAX's persistent compilation
  cache (`configure_compile_cache`), in the user's cache directory, so a second run of the
  same shape bucket loads its programs instead of compiling them. ``--no-compile-cache`` or
  ``MHEKF_COMPILE_CACHE=0`` turns it off; ``MHEKF_COMPILE_CACHE=DIR`` moves it; a cache the
  user configured for JAX (``JAX_COMPILATION_CACHE_DIR``) is used as it is.
- Every other command is left as it is.

These settings are process-wide (they hold for everything JAX does in the process, and only
take effect before JAX's backend starts), which is why the command sets them for itself and
the library never does: importing `mhekf_jax` or calling `mhekf_jax.track` leaves a user's
program as the user configured it. Only public interfaces are used: an environment variable
and ``jax.config``.

A user's own choice always wins, and is the way to opt out: an existing ``PJRT_NPROC`` (any
value) is kept, an ``XLA_FLAGS`` that names ``xla_cpu_use_fusion_emitters`` is kept, and so
is a CPU device count given by ``--xla_force_host_platform_device_count``
in ``XLA_FLAGS`` or by ``jax_num_cpu_devices`` (``JAX_NUM_CPU_DEVICES`` or
``jax.config.update``). Should JAX's backend have started already (a program that ran JAX
before calling `main` in-process), JAX refuses a new device count; that is skipped quietly and
the process keeps the devices it has. ``PJRT_NPROC`` is then set but no longer read.

A track comes out the same with and without them (``tests/cli/test_process.py`` compares).

Example:
    >>> configure_process("eval")
    {}
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = [
    "EMITTER_FLAG",
    "FILTERING",
    "PROGRAMS",
    "SINGLE_SEQUENCE",
    "THREADS_ENV",
    "configure_compile_cache",
    "configure_process",
    "default_cache_dir",
    "quiet_ffmpeg",
    "usable_cores",
]

SINGLE_SEQUENCE = ("demo", "track")
"""Commands that filter one sequence: XLA:CPU's thread pool gets one thread."""

FILTERING = ("demo", "track", "sweep")
"""Commands that compile the filter: XLA:CPU's elemental code generator."""

EMITTER_FLAG = "--xla_cpu_use_fusion_emitters=false"

THREADS_ENV = "PJRT_NPROC"
"""Read by XLA's CPU client when it starts: the size of its thread pool."""

DEVICE_COUNT_FLAG = "--xla_force_host_platform_device_count"


def usable_cores() -> int:
    """The cores this process may run on (its CPU affinity), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # pragma: no cover - a platform without affinity
        return os.cpu_count() or 1


def _devices_chosen_by_user() -> bool:
    """Whether the user fixed the CPU device count (``XLA_FLAGS`` or ``jax_num_cpu_devices``)."""
    if DEVICE_COUNT_FLAG in os.environ.get("XLA_FLAGS", ""):
        return True
    import jax

    return jax.config.jax_num_cpu_devices != -1  # -1: JAX's default, one CPU device


def quiet_ffmpeg() -> None:
    """Silence FFmpeg's own log lines (``OPENCV_FFMPEG_LOGLEVEL=-8``) for the whole process.

    A broken video makes FFmpeg print lines such as "moov atom not found" that would duplicate
    the command's one-line error. A user's own ``OPENCV_FFMPEG_LOGLEVEL`` wins. Read by OpenCV
    when it is imported, so `main` calls this before any command runs.
    """
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")


def configure_process(command: str) -> dict[str, object]:
    """Make XLA:CPU's process-wide settings for the ``mhekf`` sub-command ``command``.

    ``demo``/``track``: ``PJRT_NPROC=1`` unless ``PJRT_NPROC`` is set. ``sweep``: one CPU
    device per usable core unless the user chose a device count. All three: `EMITTER_FLAG`
    added to ``XLA_FLAGS`` unless it names the option already. Other commands: nothing.
    Call it before any JAX computation (the module docstring says why and how to opt out).

    Returns what it changed, e.g. ``{"PJRT_NPROC": "1"}`` or ``{"jax_num_cpu_devices": 2}``
    (empty when nothing changed).
    """
    changed: dict[str, object] = {}
    flags = os.environ.get("XLA_FLAGS", "")
    if command in FILTERING and "xla_cpu_use_fusion_emitters" not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} {EMITTER_FLAG}".strip()
        changed["XLA_FLAGS"] = os.environ["XLA_FLAGS"]
    if command in SINGLE_SEQUENCE:
        if THREADS_ENV not in os.environ:
            os.environ[THREADS_ENV] = "1"
            changed[THREADS_ENV] = "1"
    elif command == "sweep" and not _devices_chosen_by_user():
        import jax

        n = usable_cores()
        try:
            jax.config.update("jax_num_cpu_devices", n)
        except RuntimeError:  # JAX's backend has started: it keeps the devices it has
            return changed
        changed["jax_num_cpu_devices"] = n
    return changed


CACHE_OFF = ("0", "off", "no", "false")
"""Values of ``MHEKF_COMPILE_CACHE`` that turn the command's compilation cache off."""

PROGRAMS = "mhekf-programs"
"""The subfolder of the compilation cache where the command keeps its traced programs."""
CACHE_ON = ("", "1", "on", "yes", "true")
"""Values of ``MHEKF_COMPILE_CACHE`` that keep it in `default_cache_dir` (any other is a
folder)."""


def default_cache_dir() -> Path:
    """The command's compilation cache: ``$XDG_CACHE_HOME/mhekf-jax/jax``, else
    ``~/.cache/mhekf-jax/jax``."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "mhekf-jax" / "jax"


def configure_compile_cache(command: str, enabled: bool = True) -> str | None:
    """Turn on JAX's persistent compilation cache for the ``mhekf`` sub-command ``command``.

    Only the commands that compile the filter (`FILTERING`) use it, and only when ``enabled``
    (``--no-compile-cache`` passes ``False``) and ``MHEKF_COMPILE_CACHE`` (read once by
    `mhekf_jax.settings`) is not one of `CACHE_OFF`. The folder is ``MHEKF_COMPILE_CACHE``
    when that names one, else `default_cache_dir`; a cache folder the user gave JAX
    (``JAX_COMPILATION_CACHE_DIR`` or ``jax.config``) is kept as it is. Every program is kept
    however short its compile (``jax_persistent_cache_min_compile_time_secs`` 0, unless the
    user set ``JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS``). JAX keys each entry on the
    program, the compile options and flags, the backend and JAX's version, so a program that
    changed is compiled again, never loaded stale.

    A folder that cannot be created leaves the command without a cache (it still runs).
    Returns the folder in use, or None when there is none. The setting is JAX's and holds for
    the rest of the process: a program that calls `main` in-process keeps the cache on after
    it (and JAX ignores a folder set after the process compiled its first program).
    """
    from mhekf_jax import settings

    if command not in FILTERING or not enabled or settings.COMPILE_CACHE.lower() in CACHE_OFF:
        return None
    import jax

    if jax.config.jax_compilation_cache_dir:  # the user's own cache
        return _keep_programs(str(jax.config.jax_compilation_cache_dir))
    value = settings.COMPILE_CACHE
    folder = default_cache_dir() if value.lower() in CACHE_ON else Path(value).expanduser()
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    jax.config.update("jax_compilation_cache_dir", str(folder))
    if "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS" not in os.environ:
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    return _keep_programs(str(folder))


def _keep_programs(folder: str) -> str:
    """Beside the compiled programs, the traced ones: `mhekf_jax.io.programs.ProgramStore` in
    ``FOLDER/mhekf-programs``, so a second run neither traces nor compiles the filter (JAX's
    cache only reads its own ``*-cache`` files there). Returns ``folder``."""
    from mhekf_jax.core.toplevel import CPU_COMPILER_OPTIONS, use_program_store
    from mhekf_jax.io.programs import ProgramStore

    use_program_store(ProgramStore(Path(folder) / PROGRAMS, CPU_COMPILER_OPTIONS))
    return folder
