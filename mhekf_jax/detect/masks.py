"""Segmentation masks of detections, stored compactly beside a `Detections` file.

Each mask is cropped to its tight box and bit-packed, so a sequence's masks cost about as much
as their area / 8 bytes. The npz file holds, for N masks:

==============  ===========  ===============================================================
array           shape        content
==============  ===========  ===============================================================
``frame``       [N] int      0-based frame of the mask
``slot``        [N] int      its detection slot in that frame (the `Detections` slot)
``box``         [N, 4] int   crop (x0, y0, x1, y1), x1 / y1 exclusive; all 0 for an empty mask
``offset``      [N + 1] int  mask n's bits are ``bits[offset[n]:offset[n + 1]]``
``bits``        [B] uint8    ``np.packbits`` of each crop, row-major
``image_size``  [2] int      (W, H)
``num_frames``  scalar int   T
==============  ===========  ===============================================================
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from mhekf_jax.detect.detector import mask_box


class MaskStore:
    """Masks of a sequence, kept cropped and bit-packed; frames are appended in order.

    Example:
        >>> m = np.zeros((1, 4, 6), bool); m[0, 1:3, 2:5] = True
        >>> store = MaskStore((6, 4)); store.append(m); store.append(np.zeros((0, 4, 6), bool))
        >>> store.num_frames, int(store.frame(0).sum()), store.frame(1).shape
        (2, 6, (0, 4, 6))
    """

    def __init__(self, image_size: tuple[int, int]):
        self.image_size = (int(image_size[0]), int(image_size[1]))
        self.num_frames = 0
        self._frame: list[int] = []
        self._slot: list[int] = []
        self._box: list[list[int]] = []
        self._bits: list[np.ndarray] = []

    def append(self, masks: np.ndarray) -> None:
        """Add the next frame's masks, bool [n, H, W] (n may be 0)."""
        w, h = self.image_size
        masks = np.asarray(masks, dtype=bool).reshape(-1, h, w)
        for slot, m in enumerate(masks):
            box = mask_box(m)
            x0, y0, x1, y1 = (0, 0, 0, 0) if box is None else (int(v) for v in box)
            self._frame.append(self.num_frames)
            self._slot.append(slot)
            self._box.append([x0, y0, x1, y1])
            self._bits.append(np.packbits(m[y0:y1, x0:x1]))
        self.num_frames += 1

    def frame(self, t: int) -> np.ndarray:
        """Full-size bool masks [n_t, H, W] of frame t, in slot order."""
        w, h = self.image_size
        rows = [n for n, f in enumerate(self._frame) if f == t]
        out = np.zeros((len(rows), h, w), dtype=bool)
        for k, n in enumerate(rows):
            x0, y0, x1, y1 = self._box[n]
            size = (y1 - y0) * (x1 - x0)
            crop = np.unpackbits(self._bits[n], count=size).astype(bool)
            out[k, y0:y1, x0:x1] = crop.reshape(y1 - y0, x1 - x0)
        return out

    def save(self, path: str | os.PathLike) -> Path:
        """Write the npz file atomically and return its path."""
        from mhekf_jax.io import atomic_open

        lengths = [b.size for b in self._bits]
        with atomic_open(path, "wb") as f:
            np.savez_compressed(
                f,
                frame=np.asarray(self._frame, dtype=np.int64),
                slot=np.asarray(self._slot, dtype=np.int64),
                box=np.asarray(self._box, dtype=np.int64).reshape(-1, 4),
                offset=np.concatenate([[0], np.cumsum(lengths, dtype=np.int64)]),
                bits=np.concatenate(self._bits) if self._bits else np.zeros(0, np.uint8),
                image_size=np.asarray(self.image_size, dtype=np.int64),
                num_frames=np.int64(self.num_frames),
            )
        return Path(path)

    @classmethod
    def load(cls, path: str | os.PathLike) -> MaskStore:
        """Read a file written by `save`.

        Raises:
            FileNotFoundError: no such file.
            ValueError: not a mask file, naming the file and what is missing or inconsistent.
        """
        path = Path(path)
        keys = ("frame", "slot", "box", "offset", "bits", "image_size", "num_frames")
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {k: data[k] for k in keys}
        except FileNotFoundError:
            raise
        except (OSError, ValueError, KeyError) as e:
            raise ValueError(f"{path}: not a mask file ({e})") from None
        n = arrays["frame"].shape[0]
        if not (
            arrays["slot"].shape == (n,)
            and arrays["box"].shape == (n, 4)
            and arrays["offset"].shape == (n + 1,)
            and arrays["offset"][-1] == arrays["bits"].size
        ):
            raise ValueError(f"{path}: mask arrays have inconsistent shapes")
        store = cls(tuple(arrays["image_size"].tolist()))
        store.num_frames = int(arrays["num_frames"])
        store._frame = arrays["frame"].tolist()
        store._slot = arrays["slot"].tolist()
        store._box = arrays["box"].tolist()
        off = arrays["offset"]
        store._bits = [arrays["bits"][off[i] : off[i + 1]] for i in range(n)]
        return store


def save_masks(masks_per_frame, path: str | os.PathLike, image_size) -> Path:
    """Write one bool array [n_t, H, W] per frame to ``path`` (see the module docstring)."""
    store = MaskStore(image_size)
    for m in masks_per_frame:
        store.append(m)
    return store.save(path)


def load_masks(path: str | os.PathLike) -> MaskStore:
    """Read a mask file; ``.frame(t)`` gives frame t's bool masks [n_t, H, W]."""
    return MaskStore.load(path)
