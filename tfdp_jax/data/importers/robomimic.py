"""robomimic's HDF5 datasets: one file holding

    data/demo_<i>/actions        float[T, A]
    data/demo_<i>/obs/<key>      float[T, D] or uint8[T, H, W, 3] (images, e.g. agentview_image)

Keys are paths inside a demo group: 'obs/robot0_eef_pos', 'obs/agentview_image', 'actions'.
Demos are taken in the order of their number i. robomimic's actions are often deltas for an
operational-space controller: the episode format needs absolute targets (x, y, z), so map
positions that are absolute (e.g. the next frame's end-effector position) or convert first.
"""

from __future__ import annotations

import re

from tfdp_jax.data.importers.source import ArrayEpisode, SourceFormatError

_DEMO = re.compile(r"^demo_(\d+)$")


def read_robomimic(path: str) -> list[ArrayEpisode]:
    """The demos of the robomimic file at ``path`` (module docstring), by demo number.

    The file stays open while the returned episodes are read (it closes with the process or the
    garbage collector).
    """
    import h5py

    try:
        handle = h5py.File(path, "r")
    except OSError as e:
        raise SourceFormatError(f"{path}: not a readable HDF5 file ({e})") from None
    if "data" not in handle:
        raise SourceFormatError(f"{path}: a robomimic file needs the group 'data' of demo_<i> "
                                f"groups; it has {sorted(handle.keys())}")
    demos = sorted((int(m.group(1)), name) for name in handle["data"] if (m := _DEMO.match(name)))
    if not demos:
        raise SourceFormatError(f"{path}: group 'data' holds no demo_<i> group")
    episodes = []
    for _, name in demos:
        group = handle["data"][name]

        def lookup(key, group=group):
            node = group.get(key)
            return node if isinstance(node, h5py.Dataset) else None

        def keys(group=group):
            found = []
            group.visititems(lambda k, node: found.append(k) if isinstance(node, h5py.Dataset) else None)
            return found

        episodes.append(ArrayEpisode(f"{path} data/{name}", lookup, keys))
    return episodes
