"""Diffusion Policy's replay buffer: a zarr group (a folder, or a ``.zip`` of one) holding

    data/<key>          array[N, ...]   every episode's frames, concatenated along time
    meta/episode_ends   int[E]          one past each episode's last frame (increasing)

so episode e is frames ``episode_ends[e - 1]:episode_ends[e]`` (from 0 for e = 0) of every array.
Images are uint8[N, H, W, 3]. Read with zarr-python 3, which opens the zarr format 2 folders that
Diffusion Policy writes as well as format 3 ones. Arrays compressed with a codec that numcodecs
lacks (Diffusion Policy's real-robot data may use ``imagecodecs``' JPEG-XL) need that codec
installed and registered first.
"""

from __future__ import annotations

import numpy as np

from tfdp_jax.data.importers.source import ArrayEpisode, SourceFormatError


def _open(path: str):
    import zarr

    try:
        if path.endswith(".zip"):
            return zarr.open_group(zarr.storage.ZipStore(path, mode="r"), mode="r")
        return zarr.open_group(path, mode="r")
    except FileNotFoundError:  # zarr's GroupNotFoundError is one too
        raise SourceFormatError(f"{path}: not a zarr group (a replay buffer holds data/ and "
                                "meta/episode_ends)") from None


def read_zarr_buffer(path: str) -> list[ArrayEpisode]:
    """The episodes of the replay buffer at ``path`` (module docstring), in order."""
    root = _open(path)
    if "data" not in root or "meta" not in root or "episode_ends" not in root["meta"]:
        raise SourceFormatError(f"{path}: a replay buffer needs the group 'data' and the array "
                                f"'meta/episode_ends'; it has {sorted(root.keys())}")
    data = root["data"]
    ends = np.asarray(root["meta"]["episode_ends"][:]).astype(np.int64)
    starts = np.concatenate([[0], ends[:-1]])
    if ends.ndim != 1 or len(ends) == 0 or np.any(ends <= starts):
        raise SourceFormatError(f"{path}: field 'meta/episode_ends' must be increasing positive "
                                f"frame counts, got {ends.tolist()}")
    names = sorted(data.array_keys())

    def lookup(key):
        return data[key] if key in names else None

    return [ArrayEpisode(f"{path} episode {e} (frames {s}:{t})", lookup, lambda: names, int(s), int(t))
            for e, (s, t) in enumerate(zip(starts, ends))]
