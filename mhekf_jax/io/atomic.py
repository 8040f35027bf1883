"""Atomic file writes: a failing or killed writer leaves the old file or none, never a part.

Each writer writes a temporary file beside the target and ``os.replace``-s it into place, so
an existing file stays intact until the new one is complete. `atomic_paths` does the same for
several files that belong together, renaming them only once all are written. A process killed
mid-write (SIGKILL) cannot remove its temporary file: a hidden ``.NAME.XXXXXXXX.tmp.EXT`` may
remain beside the target, which itself is never partial.
"""

from __future__ import annotations

import contextlib
import os
import secrets
import stat
from collections.abc import Iterator
from pathlib import Path
from typing import IO

__all__ = ["atomic_path", "atomic_paths", "atomic_open", "atomic_write_text", "atomic_write_bytes"]


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, *, fsync: bool = True) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; move it onto ``path`` when the block succeeds.

    The temporary file exists (empty) in the same directory and ends with the same suffix, so
    writers that pick the format from the name (``np.savez``, ``cv2.VideoWriter``) work. When
    the block raises, the temporary file is removed and ``path`` is untouched (an old file
    stays as it was). Parent directories are created. An existing file's permission bits are
    kept.

    Args:
        path: the final file.
        fsync: flush the file (and its directory) to disk before and after the rename.

    Example:
        >>> import tempfile
        >>> import numpy as np
        >>> out = Path(tempfile.mkdtemp()) / "sub" / "a.npy"
        >>> with atomic_path(out) as tmp:
        ...     np.save(tmp, np.arange(3))
        >>> np.load(out).tolist()
        [0, 1, 2]
    """
    with atomic_paths(path, fsync=fsync) as (tmp,):
        yield tmp


@contextlib.contextmanager
def atomic_paths(*paths: str | os.PathLike, fsync: bool = True) -> Iterator[list[Path]]:
    """`atomic_path` for several files that belong together: one temporary path each, all
    moved into place only after the block has written every one of them.

    A failure or a kill while any of them is written leaves every old file as it was (or
    none), never a new file beside an old one. The renames run one after the other at the
    end; only a kill in the microseconds between two of them could still mix the sets.

    Example:
        >>> import tempfile
        >>> folder = Path(tempfile.mkdtemp())
        >>> with atomic_paths(folder / "a.txt", folder / "b.txt") as (a, b):
        ...     _ = a.write_text("1"), b.write_text("2")
        >>> sorted(p.name for p in folder.iterdir())
        ['a.txt', 'b.txt']
    """
    paths = [Path(p) for p in paths]
    if len(set(paths)) != len(paths):
        raise ValueError(f"atomic_paths: the same path twice in {[str(p) for p in paths]}")
    tmps: list[Path] = []
    try:
        for path in paths:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmps.append(_reserve_temp(path))
        yield list(tmps)
        for tmp, path in zip(tmps, paths, strict=True):
            if fsync:
                with open(tmp, "rb") as f:
                    os.fsync(f.fileno())
            with contextlib.suppress(FileNotFoundError):
                os.chmod(tmp, stat.S_IMODE(os.stat(path).st_mode))
        for tmp, path in zip(tmps, paths, strict=True):
            os.replace(tmp, path)
    except BaseException:
        for tmp in tmps:
            with contextlib.suppress(OSError):
                tmp.unlink()
        raise
    if fsync:
        for folder in dict.fromkeys(p.parent for p in paths):
            _fsync_dir(folder)


@contextlib.contextmanager
def atomic_open(
    path: str | os.PathLike, mode: str = "w", *, encoding: str | None = None, fsync: bool = True
) -> Iterator[IO]:
    """Open a temporary file for writing; it replaces ``path`` when the block succeeds.

    Args:
        path: the final file.
        mode: ``"w"`` (text, UTF-8 unless ``encoding``) or ``"wb"`` (binary).
        encoding: text encoding.
        fsync: as in `atomic_path`.

    Example:
        >>> import json
        >>> import tempfile
        >>> out = Path(tempfile.mkdtemp()) / "a.json"
        >>> with atomic_open(out) as f:
        ...     json.dump({"a": 1}, f)
        >>> out.read_text()
        '{"a": 1}'
    """
    if mode not in ("w", "wt", "wb"):
        raise ValueError(f"mode must be 'w', 'wt' or 'wb', got {mode!r}")
    if "b" not in mode and encoding is None:
        encoding = "utf-8"
    with atomic_path(path, fsync=fsync) as tmp, open(tmp, mode, encoding=encoding) as f:
        yield f


def atomic_write_text(path: str | os.PathLike, text: str, *, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` atomically (see `atomic_path`) and return the path.

    Example:
        >>> import tempfile
        >>> p = atomic_write_text(Path(tempfile.mkdtemp()) / "x.txt", "hello\\n")
        >>> p.read_text()
        'hello\\n'
    """
    with atomic_open(path, "w", encoding=encoding) as f:
        f.write(text)
    return Path(path)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (see `atomic_path`) and return the path.

    Example:
        >>> import tempfile
        >>> atomic_write_bytes(Path(tempfile.mkdtemp()) / "x.bin", b"ab").read_bytes()
        b'ab'
    """
    with atomic_open(path, "wb") as f:
        f.write(data)
    return Path(path)


def _reserve_temp(path: Path) -> Path:
    # O_EXCL with mode 0o666 lets the umask set the permissions, like a plain open() would.
    for _ in range(100):
        tmp = path.with_name(f".{path.stem}.{secrets.token_hex(4)}.tmp{path.suffix}")
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        except FileExistsError:
            continue
        os.close(fd)
        return tmp
    raise FileExistsError(f"could not create a temporary file beside {path}")


def _fsync_dir(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:  # not supported everywhere (e.g. Windows)
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
