"""What an importer reads from one recorded episode, whatever the dataset's format.

A source episode answers three questions by key (the dataset's own names):

    vector(key)                    float[T] or float[T, D]   a per-frame quantity (state, action)
    frame_size(key)                (width, height)           a camera's images, before resizing
    frames(key, height, width)     uint8[T, height, width, 3] a camera's images, area-resized

``ArrayEpisode`` serves formats that keep each quantity as one array with time first (a zarr
replay buffer's slice of its concatenated arrays, a robomimic demo group's datasets); images must
be stored uint8[T, H, W, 3]. Errors name the file and the key.
"""

from __future__ import annotations

from typing import Callable, Iterable, Protocol

import numpy as np

from tfdp_jax.data.importers.resize import resize_image


class SourceFormatError(ValueError):
    """A user's dataset lacks a key, or a key's array has the wrong shape or type."""


class SourceEpisode(Protocol):
    where: str
    """The file and episode, e.g. 'DIR/replay.zarr episode 3', for error messages."""

    def vector(self, key: str) -> np.ndarray: ...

    def frame_size(self, key: str) -> tuple[int, int]: ...

    def frames(self, key: str, height: int, width: int) -> np.ndarray: ...


def resize_frames(frames: Iterable[np.ndarray], height: int, width: int) -> np.ndarray:
    """uint8[T, height, width, 3] from uint8[H, W, 3] frames, each area-resampled."""
    return np.stack([resize_image(np.asarray(f), height, width) for f in frames])


class ArrayEpisode:
    """Frames ``start:stop`` of arrays found by ``lookup(key)`` (None where there is none).

    Args:
      where: the file and episode, for errors.
      lookup: key -> an array-like with time first (numpy, zarr, h5py), or None.
      keys: the keys there are, listed in an error about a missing one.
      start, stop: this episode's frames along the arrays' first axis (stop None: to the end
        of each array; the importer checks that the fields agree in length).
    """

    def __init__(self, where: str, lookup: Callable[[str], object], keys: Callable[[], list[str]],
                 start: int = 0, stop: int | None = None):
        self.where, self._lookup, self._keys = where, lookup, keys
        self.start, self.stop = start, stop

    def _array(self, key: str):
        array = self._lookup(key)
        if array is None:
            raise SourceFormatError(f"{self.where}: key '{key}' is missing; there are "
                                    f"{', '.join(sorted(self._keys()))}")
        frames = self.start + 1 if self.stop is None else self.stop
        if len(array.shape) < 1 or array.shape[0] < frames:
            raise SourceFormatError(f"{self.where}: key '{key}' must have at least {frames} "
                                    f"frames along its first axis, got shape {tuple(array.shape)}")
        return array

    def vector(self, key: str) -> np.ndarray:
        array = self._array(key)
        if len(array.shape) > 2:
            raise SourceFormatError(f"{self.where}: key '{key}' must have shape (T,) or (T, D), "
                                    f"got {tuple(array.shape)}")
        return np.asarray(array[self.start:self.stop])

    def frame_size(self, key: str) -> tuple[int, int]:
        array = self._array(key)
        if len(array.shape) != 4 or array.shape[3] != 3 or array.dtype != np.uint8:
            raise SourceFormatError(f"{self.where}: key '{key}' must be images uint8[T, H, W, 3], "
                                    f"got {array.dtype}{list(array.shape)}")
        return int(array.shape[2]), int(array.shape[1])

    def frames(self, key: str, height: int, width: int) -> np.ndarray:
        self.frame_size(key)
        return resize_frames(np.asarray(self._array(key)[self.start:self.stop]), height, width)
