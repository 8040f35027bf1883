"""Traced programs kept on disk: a second process skips tracing the filter (issue 24, item 3).

JAX's persistent compilation cache (which the ``mhekf`` command turns on) keeps XLA's compiled
programs, but a fresh process still traces and lowers the filter's Python (about a second for
`mhekf_jax.track_adaptive`) before it can look one up. A `ProgramStore` keeps, per top-level
call of the library (`mhekf_jax.core.toplevel.TopLevel`) and per key below, the traced program
as a serialized `jax.export.Exported` (StableHLO) with its output structure; a later process
deserializes it and calls it, and its compile is then found in the persistent cache. The
program is the one the call would trace (`jax.export` of the same function on the same
inputs), so its results are the same. `mhekf_jax.sweep`, which compiles its sharded program
ahead of time, keeps it the same way through `ProgramStore.exported`.

The key of a program: the function's module and name; the structure of the arguments and
every array's shape and dtype; every static argument, spelled stably (functions by module and
qualified name, a `functools.partial` by its function and arguments; a lambda, a local
function or an object without a stable spelling makes the call go the usual way, with nothing
stored); JAX's and jaxlib's versions, whether float64 is on,
the top-k backend (`mhekf_jax.native.topk_backend`, ``MHEKF_TOPK``); and a hash of the source of
every module of the package, so an edited or upgraded library never loads a stale program.

Nothing here is on unless a caller installs a store (`mhekf_jax.core.toplevel.use_program_store`):
the ``mhekf`` command does, beside its compilation cache, and turns both off together
(``--no-compile-cache``, ``MHEKF_COMPILE_CACHE=0``). A store that cannot write, a jaxlib whose
export or serialization fails (``flatbuffers`` missing) or a file that cannot be read make the
call go the usual way: the store never changes what a call returns, only how long it takes.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import pickle
from pathlib import Path

import jax
import numpy as np

from mhekf_jax.io.atomic import atomic_write_bytes

__all__ = ["ProgramStore", "source_hash", "stable_spelling"]

_FORMAT = 1  # of the stored file: (format, output treedef, serialized Exported)
_CUSTOM_CALLS = ("mhekf_topk_f32", "mhekf_topk_f64")  # `mhekf_jax.native`'s FFI targets
_SOURCE_HASH: list[str] = []


class Unstable(Exception):
    """A static argument without a spelling that is the same in every process."""


def stable_spelling(x) -> str:
    """A text for ``x`` that is the same in every process (no memory addresses).

    None, bools, numbers and strings by ``repr``; tuples, lists, dicts, named tuples and
    dataclasses by their parts; a module-level function by module and qualified name, a
    `functools.partial` by its function and arguments. Raises
    `Unstable` for anything else (a lambda, a local function, an arbitrary object)."""
    if x is None or isinstance(x, bool | int | float | str | bytes):
        return repr(x)
    if isinstance(x, np.ndarray | np.generic):
        return f"np({x.dtype},{x.shape},{x.tobytes().hex()})"
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        parts = ",".join(
            f"{f.name}={stable_spelling(getattr(x, f.name))}" for f in dataclasses.fields(x)
        )
        return f"{type(x).__module__}.{type(x).__qualname__}({parts})"
    if isinstance(x, tuple) and hasattr(x, "_fields"):
        parts = ",".join(f"{k}={stable_spelling(v)}" for k, v in zip(x._fields, x, strict=True))
        return f"{type(x).__module__}.{type(x).__qualname__}({parts})"
    if isinstance(x, tuple | list):
        return type(x).__name__ + "(" + ",".join(stable_spelling(v) for v in x) + ")"
    if isinstance(x, dict):
        items = sorted((stable_spelling(k), stable_spelling(v)) for k, v in x.items())
        return "dict(" + ",".join(f"{k}:{v}" for k, v in items) + ")"
    if type(x) is functools.partial:  # a stable function with stable arguments (no subclass)
        args = ",".join(map(stable_spelling, (x.func, x.args, x.keywords)))
        return f"functools.partial({args})"
    if callable(x) and hasattr(x, "__qualname__") and hasattr(x, "__module__"):
        name = f"{x.__module__}.{x.__qualname__}"
        if "<" in name:  # <lambda>, <locals>: not the same object in another process
            raise Unstable(name)
        return name
    raise Unstable(type(x).__name__)


def source_hash() -> str:
    """SHA-256 of the package's Python sources (every ``mhekf_jax/**/*.py``, path and bytes),
    computed once per process."""
    if not _SOURCE_HASH:
        root = Path(__file__).resolve().parents[1]
        h = hashlib.sha256()
        for path in sorted(root.rglob("*.py")):
            h.update(str(path.relative_to(root)).encode())
            h.update(path.read_bytes())
        _SOURCE_HASH.append(h.hexdigest())
    return _SOURCE_HASH[0]


def _is_array(x) -> bool:
    """An array leaf whose dtype is its own (a weakly typed one, or a Python number, would
    promote differently inside a program traced for its dtype: such calls are not stored)."""
    return isinstance(x, jax.Array | np.ndarray) and not getattr(x, "weak_type", False)


@functools.cache
def _jaxlib_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("jaxlib")
    except PackageNotFoundError:
        return ""


class ProgramStore:
    """Traced programs of the library's top-level calls, kept as files in ``folder``.

    `call` is what `mhekf_jax.core.toplevel.TopLevel` asks of an installed store: the
    outputs of ``fun(*args, **kwargs)``, or None when the call should go the usual way.
    """

    def __init__(self, folder: str | Path, compiler_options: dict | None = None):
        self.folder = Path(folder)
        self.compiler_options = dict(compiler_options or {})  # unless a call gives its own
        self._loaded: dict[str, tuple] = {}  # key -> (jitted call, output treedef)
        self._refused: set[str] = set()  # keys that failed once: the usual way from then on
        self._exported: dict[str, tuple] = {}  # key -> (Exported, output treedef): `exported`

    def key(self, fun, tree, leaves, static: dict, compiler_options: dict | None = None) -> str:
        """The file name (hex digest) of a call's program; raises `Unstable`."""
        options = self.compiler_options if compiler_options is None else compiler_options
        from mhekf_jax import native, settings

        spec = [
            _FORMAT,
            f"{fun.__module__}.{fun.__qualname__}",
            str(tree),
            [(tuple(x.shape), str(x.dtype)) for x in leaves],
            stable_spelling(static),
            jax.__version__,
            _jaxlib_version(),
            bool(jax.config.jax_enable_x64),
            jax.default_backend(),
            settings.TOPK,
            native.topk_backend(),
            stable_spelling(options),
            source_hash(),
        ]
        return hashlib.sha256(repr(spec).encode()).hexdigest()[:32]

    def call(
        self, fun, args: tuple, kwargs: dict, static_argnames: tuple[str, ...],
        compiler_options: dict | None = None,
    ):  # fmt: skip
        """``fun(*args, **kwargs)`` through the stored program (stored first if new), or None:
        the caller then calls ``fun`` its usual way. ``compiler_options`` (default: the
        store's) compile the program, and are part of its key."""
        options = self.compiler_options if compiler_options is None else dict(compiler_options)
        static = {k: v for k, v in kwargs.items() if k in static_argnames}
        dynamic = {k: v for k, v in kwargs.items() if k not in static_argnames}
        leaves, tree = jax.tree.flatten((args, dynamic))
        key = self._usable_key(fun, tree, leaves, lambda: static, options)
        if key is None:
            return None
        try:
            if key not in self._loaded:
                self._loaded[key] = self._load(key, options) or self._store(
                    key, fun, tree, leaves, static, options
                )
            jitted, out_tree = self._loaded[key]
            return jax.tree.unflatten(out_tree, jitted(*leaves))
        except Exception:  # noqa: BLE001 - any failure: the call goes the usual way
            self._refused.add(key)
            self._loaded.pop(key, None)
            return None

    def exported(self, fun, jitted, args: tuple, static: dict, compiler_options=None):
        """The traced program of ``jitted(*args)`` as ``(jax.export.Exported, output
        treedef)``, read from the store or exported and stored; None when it cannot be kept
        (an argument that is not an array, a static argument without a stable spelling, a
        failure): the caller then lowers ``jitted`` its usual way.

        For a caller that compiles ahead of time with shardings of its own (the sweep's
        program, `mhekf_jax.analysis.sweep`): ``jitted`` is ``fun`` with ``static`` bound;
        the arrays' shardings (their partition and number of devices) are part of the key,
        as ``compiler_options`` (default: the store's) are. The Exported takes and returns the
        flat lists of leaves."""
        options = self.compiler_options if compiler_options is None else dict(compiler_options)
        leaves, tree = jax.tree.flatten(args)

        def keyed():  # with each leaf's partition and number of devices
            layout = [(str(getattr(x.sharding, "spec", None)), len(x.sharding.device_set))
                      if isinstance(x, jax.Array) else None for x in leaves]  # fmt: skip
            return {"static": static, "layout": layout}

        key = self._usable_key(fun, tree, leaves, keyed, options)
        if key is None:
            return None
        try:
            if key not in self._exported:
                got = self._read(key)
                if got is None:

                    def flat(*xs):
                        return jitted(*jax.tree.unflatten(tree, xs))

                    avals = [
                        jax.ShapeDtypeStruct(
                            x.shape, x.dtype, sharding=getattr(x, "sharding", None)
                        )
                        for x in leaves
                    ]
                    got = self._export(key, fun.__name__, flat, avals)
                self._exported[key] = got[1:]
            return self._exported[key]
        except Exception:  # noqa: BLE001 - any failure: the usual way
            self._refused.add(key)
            return None

    def _usable_key(self, fun, tree, leaves, static_of, options) -> str | None:
        """The key of a call's program (`key`, on ``static_of()``), or None when the call must
        go the usual way: an argument that is not an array, a static argument without a
        stable spelling, or a key that failed before."""
        if not all(_is_array(x) for x in leaves):
            return None
        try:
            key = self.key(fun, tree, leaves, static_of(), options)
        except Unstable:
            return None
        return None if key in self._refused else key

    def _path(self, key: str) -> Path:
        return self.folder / f"{key}.exported"

    def _jitted(self, exported, name: str, options: dict):
        def run(*leaves):
            return exported.call(*leaves)

        run.__name__ = run.__qualname__ = name  # the compiled program's name, as `fun`'s
        return jax.jit(run, compiler_options=options or None)

    def _read(self, key: str):
        """``(name, Exported, output treedef)`` of a stored file, or None (none, or unreadable:
        the caller traces again and replaces it)."""
        path = self._path(key)
        if not path.is_file():
            return None
        try:
            fmt, name, out_tree, blob = pickle.loads(path.read_bytes())
            if fmt != _FORMAT:
                return None
            from mhekf_jax import native

            native.available()  # registers the FFI targets a stored program may call
            return name, jax.export.deserialize(blob), out_tree
        except Exception:  # noqa: BLE001 - unreadable: trace again and replace it
            return None

    def _load(self, key: str, options: dict):
        got = self._read(key)
        if got is None:
            return None
        name, exported, out_tree = got
        return self._jitted(exported, name, options), out_tree

    def _export(self, key, name, flat, avals):
        """Export ``flat`` (the flat leaves of the arguments to any pytree) on ``avals`` as a
        program of flat leaves and write it: ``(name, Exported, the output's treedef)``."""
        holder = {}

        def leaves_out(*xs):
            out = flat(*xs)
            out_leaves, holder["tree"] = jax.tree.flatten(out)
            return out_leaves

        leaves_out.__name__ = leaves_out.__qualname__ = name
        checks = [jax.export.DisabledSafetyCheck.custom_call(n) for n in _CUSTOM_CALLS]
        exported = jax.export.export(jax.jit(leaves_out), disabled_checks=checks)(*avals)
        blob = exported.serialize()
        try:
            data = pickle.dumps((_FORMAT, name, holder["tree"], blob))
            atomic_write_bytes(self._path(key), data)
        except OSError:
            pass  # a folder we cannot write: this process still uses the program
        return name, exported, holder["tree"]

    def _store(self, key, fun, tree, leaves, static, options):
        def flat(*xs):
            a, kw = jax.tree.unflatten(tree, xs)
            return fun(*a, **kw, **static)

        avals = [jax.ShapeDtypeStruct(x.shape, x.dtype) for x in leaves]
        name, exported, out_tree = self._export(key, fun.__name__, flat, avals)
        return self._jitted(exported, name, options), out_tree
