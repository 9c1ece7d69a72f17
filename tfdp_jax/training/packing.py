"""A pytree's leaves packed into one flat buffer per dtype, for checkpoints of few arrays.

orbax writes each array of a pytree as its own tensorstore entry, at a fixed cost per array:
a TrainState holds params, EMA params and AdamW's two moments, four copies of every network
leaf, so even the smoke networks' state is about 1600 arrays (15 MB), and the cost per array
dominates a save (``benchmarks/RESULTS.md``, "Checkpoints"). Packed, the same state is three
buffers (float32, int32, uint32) and their size lists. For leaves x_1 .. x_L (tree-flatten order)
the buffer of dtype d is

    buffer_d = concat(ravel(x_i) for i with dtype(x_i) = d)        (d = float32, int32, ...)

with ``sizes_d = [size(x_i) for those i]`` (int32) beside it, so that a restore can check the
layout leaf by leaf before it cuts the buffers back into ``like``'s shapes.

A store that writes a buffer in chunks may need its length to be a whole number of chunks: orbax
chunks an array only along divisors of its length, so a buffer of 100,000,015 float32 (= 5 x
20,000,003) asked for 64 MiB chunks gets chunks of 5 elements, 20 million of them
(``benchmarks/RESULTS.md``, "Checkpoints"). With ``chunk_bytes`` = B, a buffer longer than
c = B / itemsize elements ends in zeros up to the next multiple of c; a restore ignores what
follows the leaves.
"""

from __future__ import annotations

import jax
import numpy as np


class LayoutError(ValueError):
    """A packed tree does not have the leaves (dtypes and sizes) of the tree it should fill."""


def _groups(leaves) -> dict[str, list[int]]:
    """Leaf indices per dtype name, in tree-flatten order."""
    groups: dict[str, list[int]] = {}
    for i, leaf in enumerate(leaves):
        groups.setdefault(np.dtype(leaf.dtype).name, []).append(i)
    return groups


def _sizes(leaves, indices) -> list[int]:
    return [int(np.prod(leaves[i].shape, dtype=np.int64)) for i in indices]


def padded_length(count: int, dtype, chunk_bytes: int | None) -> int:
    """The length of a buffer of ``count`` elements of ``dtype``: ``count`` itself when
    ``chunk_bytes`` is None or the buffer fits one chunk of c = chunk_bytes / itemsize elements,
    else ``count`` rounded up to a multiple of c."""
    if chunk_bytes is None:
        return count
    per_chunk = max(chunk_bytes // np.dtype(dtype).itemsize, 1)
    return count if count <= per_chunk else -(-count // per_chunk) * per_chunk


def packed_shapes(like, chunk_bytes: int | None = None) -> dict[str, dict[str, jax.ShapeDtypeStruct]]:
    """The shapes and dtypes of ``pack(tree, chunk_bytes)`` for any ``tree`` shaped like ``like``
    (arrays or ``jax.ShapeDtypeStruct`` leaves): ``{d: {'values': (padded length,) d,
    'sizes': (count,) int32}}``."""
    leaves = jax.tree.leaves(like)
    return {name: {"values": jax.ShapeDtypeStruct(
                       (padded_length(sum(_sizes(leaves, indices)), name, chunk_bytes),), np.dtype(name)),
                   "sizes": jax.ShapeDtypeStruct((len(indices),), np.int32)}
            for name, indices in _groups(leaves).items()}


def pack(tree, chunk_bytes: int | None = None) -> dict[str, dict[str, np.ndarray]]:
    """``{d: {'values': buffer_d, 'sizes': sizes_d}}`` of ``tree``'s leaves, on the host (one
    transfer from the devices), each buffer zero-padded to whole chunks of ``chunk_bytes`` when it
    is longer than one."""
    leaves = [np.asarray(leaf) for leaf in jax.device_get(jax.tree.leaves(tree))]
    packed = {}
    for name, indices in _groups(leaves).items():
        sizes = _sizes(leaves, indices)
        total = sum(sizes)
        values = np.zeros(padded_length(total, name, chunk_bytes), np.dtype(name))
        np.concatenate([leaves[i].ravel() for i in indices], out=values[:total])
        packed[name] = {"values": values, "sizes": np.array(sizes, np.int32)}
    return packed


def unpack(packed: dict, like):
    """The tree of ``like``'s structure, shapes and dtypes holding ``packed``'s values (host
    arrays, put on the default device in one transfer); what follows the leaves in a buffer (its
    padding) is ignored.

    Raises:
      LayoutError: naming the dtype, and the first leaf whose size differs, when ``packed`` was
        not packed from a tree of ``like``'s layout (or its buffer is shorter than its leaves).
    """
    leaves, treedef = jax.tree.flatten(like)
    groups = _groups(leaves)
    if set(packed) != set(groups):
        raise LayoutError(f"the packed tree holds dtypes {sorted(packed)}, expected {sorted(groups)}")
    values = [None] * len(leaves)
    for name, indices in groups.items():
        buffer, sizes = np.asarray(packed[name]["values"]), np.asarray(packed[name]["sizes"])
        expected = _sizes(leaves, indices)
        if sizes.shape != (len(expected),) or not np.array_equal(sizes, expected):
            first = next((k for k, (a, b) in enumerate(zip(sizes, expected)) if a != b),
                         min(len(sizes), len(expected)))
            raise LayoutError(f"the packed {name} leaves ({len(sizes)}) differ from the expected "
                              f"{len(expected)} in size from leaf {first} on")
        if buffer.shape[0] < sum(expected):
            raise LayoutError(f"the packed {name} buffer holds {buffer.shape[0]} values, fewer than "
                              f"its leaves' {sum(expected)}")
        offsets = np.concatenate([[0], np.cumsum(expected)])
        for k, i in enumerate(indices):
            values[i] = buffer[offsets[k]:offsets[k + 1]].reshape(leaves[i].shape)
    return jax.device_put(jax.tree.unflatten(treedef, values))
