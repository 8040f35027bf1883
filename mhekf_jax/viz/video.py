"""Video in and out: one streaming reader for video files and frame folders, an atomic writer.

`open_video` reads an mp4/avi/mov/mkv file (through OpenCV) or a folder of frames (sorted image
files, e.g. DAVIS ``JPEGImages/480p/<seq>/`` or OTB ``<seq>/img/``; an OTB sequence folder
that holds an ``img/`` folder is accepted too). Frames come out one at a time as H x W x 3
``uint8`` RGB arrays; a whole video is never held in memory. `VideoWriter` writes an mp4
(``mp4v`` fourcc) to a temporary file beside the target and moves it into place only when
every frame was written (`mhekf_jax.io.atomic_path`).

OpenCV is imported lazily, inside the functions that need it.

Example:
    >>> import tempfile, numpy as np
    >>> from pathlib import Path
    >>> out = Path(tempfile.mkdtemp()) / "clip.mp4"
    >>> frames = [np.full((48, 64, 3), 40 * i, np.uint8) for i in range(5)]
    >>> _ = write_video(out, frames, fps=10)
    >>> video = open_video(out)
    >>> video.num_frames, video.size, video.fps
    (5, (64, 48), 10.0)
    >>> next(iter(video)).shape
    (48, 64, 3)
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np

__all__ = [
    "DEFAULT_FOLDER_FPS",
    "IMAGE_EXTENSIONS",
    "VIDEO_EXTENSIONS",
    "VideoReader",
    "VideoWriter",
    "open_video",
    "write_video",
]

IMAGE_EXTENSIONS = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")
"""File endings a frame folder's images may have (case-insensitive)."""

VIDEO_EXTENSIONS = (".mp4", ".avi", ".mov", ".mkv", ".m4v", ".webm", ".mpg", ".mpeg")
"""File endings read as video files (others are tried too, but these are expected)."""

DEFAULT_FOLDER_FPS = 30.0
"""Frame rate assumed for a frame folder (which records none) unless one is given."""


def _cv2():
    try:
        import cv2
    except ImportError:  # pragma: no cover - depends on the installation
        raise RuntimeError(
            "video input/output needs OpenCV: pip install 'mhekf-jax[video]'"
        ) from None
    return cv2


def _frame_files(folder: Path) -> list[Path]:
    files = [p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_EXTENSIONS]
    return sorted(files, key=lambda p: _natural_key(p.name))


def _natural_key(name: str):
    # "10.jpg" after "9.jpg": compare digit runs as numbers.
    import re

    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", name)]


class VideoReader:
    """A video file or a folder of frames, read frame by frame.

    Iterating yields H x W x 3 ``uint8`` RGB frames; each iteration starts again at frame 0
    and holds one frame at a time. Use `open_video` to build one.

    Attributes:
        path: the file or folder.
        num_frames: number of frames (for video files, the container's count; a damaged file
            may yield fewer, and iteration then stops early).
        fps: frames per second (the file's; for folders the ``fps`` given, default 30).
        size: (W, H) in pixels.
        is_folder: whether the frames come from image files.

    Example:
        >>> import tempfile, cv2
        >>> folder = Path(tempfile.mkdtemp())
        >>> for i in (1, 2, 10):
        ...     _ = cv2.imwrite(str(folder / f"{i}.png"), np.zeros((24, 32, 3), np.uint8))
        >>> video = open_video(folder, fps=25)
        >>> video.num_frames, video.size, video.fps, [f.name for f in video.files]
        (3, (32, 24), 25.0, ['1.png', '2.png', '10.png'])
    """

    def __init__(self, path: str | os.PathLike, *, fps: float | None = None):
        self.path = Path(path)
        if fps is not None and not (np.isfinite(fps) and fps > 0):
            raise ValueError(f"fps must be a positive number, got {fps!r}")
        if not self.path.exists():
            raise ValueError(f"video not found: {self.path}")
        if self.path.is_dir():
            self._init_folder(fps)
        else:
            self._init_file(fps)

    # -- set-up ----------------------------------------------------------------------------
    def _init_folder(self, fps):
        folder = self.path
        files = _frame_files(folder)
        if not files and (folder / "img").is_dir():  # an OTB sequence folder
            folder = folder / "img"
            files = _frame_files(folder)
        if not files:
            raise ValueError(
                f"no image files ({', '.join(IMAGE_EXTENSIONS)}) in frame folder {self.path}"
            )
        self.is_folder = True
        self.files = files
        first = self._read_image(files[0])
        self.size = (int(first.shape[1]), int(first.shape[0]))
        self.num_frames = len(files)
        self.fps = float(fps) if fps is not None else DEFAULT_FOLDER_FPS

    def _init_file(self, fps):
        cv2 = _cv2()
        cap = cv2.VideoCapture(str(self.path))
        try:
            if not cap.isOpened():
                raise ValueError(f"cannot read video {self.path}: not a video OpenCV can decode")
            ok, frame = cap.read()
            if not ok or frame is None:
                raise ValueError(f"cannot read video {self.path}: it has no readable frame")
            count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
            file_fps = float(cap.get(cv2.CAP_PROP_FPS))
        finally:
            cap.release()
        self.is_folder = False
        self.files = []
        self.size = (int(frame.shape[1]), int(frame.shape[0]))
        self.num_frames = max(count, 1)
        if fps is not None:
            self.fps = float(fps)
        else:
            self.fps = file_fps if np.isfinite(file_fps) and file_fps > 0 else DEFAULT_FOLDER_FPS

    def _read_image(self, file: Path) -> np.ndarray:
        cv2 = _cv2()
        img = cv2.imread(str(file), cv2.IMREAD_COLOR)
        if img is None:
            raise ValueError(f"cannot read image {file}")
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)

    # -- reading ---------------------------------------------------------------------------
    def __len__(self) -> int:
        return self.num_frames

    def __iter__(self) -> Iterator[np.ndarray]:
        if self.is_folder:
            for file in self.files:
                img = self._read_image(file)
                if (img.shape[1], img.shape[0]) != self.size:
                    raise ValueError(
                        f"frame {file} is {img.shape[1]}x{img.shape[0]}, the folder's first "
                        f"frame is {self.size[0]}x{self.size[1]}"
                    )
                yield img
            return
        cv2 = _cv2()
        cap = cv2.VideoCapture(str(self.path))
        try:
            while True:
                ok, frame = cap.read()
                if not ok or frame is None:
                    break
                yield cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
        finally:
            cap.release()

    def __repr__(self) -> str:
        kind = "folder" if self.is_folder else "file"
        return (
            f"VideoReader({str(self.path)!r}, {kind}, num_frames={self.num_frames}, "
            f"size={self.size}, fps={self.fps:g})"
        )


def open_video(path: str | os.PathLike, *, fps: float | None = None) -> VideoReader:
    """Open a video file or a frame folder for streaming.

    Args:
        path: an mp4/avi/... file, a folder of image files, or an OTB sequence folder with
            an ``img/`` folder inside.
        fps: frame rate; overrides a file's, and is the rate of a folder (default 30).

    Returns:
        A `VideoReader`.

    Raises:
        ValueError: naming the path, when it does not exist, holds no images, or is not a
            video OpenCV can decode.

    Example:
        >>> open_video("/nonexistent.mp4")
        Traceback (most recent call last):
        ...
        ValueError: video not found: /nonexistent.mp4
    """
    return VideoReader(path, fps=fps)


class VideoWriter:
    """Write RGB frames to an mp4 (``mp4v``), atomically: use it as a context manager.

    The file appears at ``path`` only when the ``with`` block ends without an exception; an
    existing file stays untouched until then. Frames must all have the size (W, H) given.

    Args:
        path: output file (``.mp4``; parents are created).
        fps: frames per second.
        size: (W, H) of every frame.
        fourcc: the four-character codec code (default ``"mp4v"``).

    Example:
        >>> import tempfile
        >>> out = Path(tempfile.mkdtemp()) / "a.mp4"
        >>> with VideoWriter(out, fps=5, size=(32, 16)) as w:
        ...     for i in range(3):
        ...         w.write(np.zeros((16, 32, 3), np.uint8))
        >>> open_video(out).num_frames
        3
    """

    def __init__(
        self, path: str | os.PathLike, *, fps: float, size: tuple[int, int], fourcc: str = "mp4v"
    ):
        self.path = Path(path)
        self.fps = float(fps)
        self.size = (int(size[0]), int(size[1]))
        if not (np.isfinite(self.fps) and self.fps > 0):
            raise ValueError(f"fps must be a positive number, got {fps!r}")
        if min(self.size) <= 0:
            raise ValueError(f"size must be a positive (W, H), got {size!r}")
        self.fourcc = fourcc
        self.frames_written = 0
        self._stack: contextlib.ExitStack | None = None
        self._writer = None

    def __enter__(self) -> VideoWriter:
        from mhekf_jax.io import atomic_path

        cv2 = _cv2()
        stack = contextlib.ExitStack()
        tmp = stack.enter_context(atomic_path(self.path))
        writer = cv2.VideoWriter(
            str(tmp), cv2.VideoWriter_fourcc(*self.fourcc), self.fps, self.size
        )
        if not writer.isOpened():
            stack.close()
            raise RuntimeError(f"cannot open a video writer for {self.path} ({self.fourcc})")
        self._stack, self._writer = stack, writer
        return self

    def write(self, frame: np.ndarray) -> None:
        """Append one H x W x 3 ``uint8`` RGB frame."""
        if self._writer is None:
            raise RuntimeError("VideoWriter.write outside its 'with' block")
        frame = np.asarray(frame)
        if frame.shape != (self.size[1], self.size[0], 3):
            raise ValueError(
                f"frame of shape {frame.shape} does not match the video size "
                f"{self.size[0]}x{self.size[1]} (expected {(self.size[1], self.size[0], 3)})"
            )
        cv2 = _cv2()
        self._writer.write(cv2.cvtColor(np.ascontiguousarray(frame, np.uint8), cv2.COLOR_RGB2BGR))
        self.frames_written += 1

    def __exit__(self, exc_type, exc, tb):
        writer, stack = self._writer, self._stack
        self._writer = self._stack = None
        if writer is not None:
            writer.release()
        if stack is not None:
            return stack.__exit__(exc_type, exc, tb)
        return False


def write_video(
    path: str | os.PathLike, frames: Iterable[np.ndarray], *, fps: float, fourcc: str = "mp4v"
) -> Path:
    """Write an iterable of RGB frames to an mp4 atomically; the size comes from frame 0.

    Returns the path. Raises ValueError when ``frames`` is empty.
    """
    it = iter(frames)
    try:
        first = np.asarray(next(it))
    except StopIteration:
        raise ValueError(f"no frames to write to {path}") from None
    with VideoWriter(path, fps=fps, size=(first.shape[1], first.shape[0]), fourcc=fourcc) as w:
        w.write(first)
        for frame in it:
            w.write(frame)
    return Path(path)
