"""Checkpoints of packed leaves: the buffers are the per-dtype concatenation of the docstring
(zero-padded to whole chunks), a restore returns every leaf (value, shape, dtype) saved, and a
state of another layout is refused."""

import os
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

import tfdp_jax.training.checkpoint
from tfdp_jax.training import TrainConfig, checkpoint_manager, restore_state, save_state
from tfdp_jax.training.packing import LayoutError, pack, packed_shapes, unpack


@struct.dataclass
class State:
    """A TrainState-like tree (leaves flatten in field order)."""

    count: jax.Array
    params: dict
    rng: jax.Array
    scale: jax.Array
    step: jax.Array


def _tree(rng, extra_leaf=False):
    """A state of mixed dtypes: float32 matrices, int32 and uint32 scalars and keys, a bfloat16
    vector, a 0-d float32."""
    params = {"dense": rng.normal(size=(3, 4)).astype(np.float32),
              "bias": rng.normal(size=(4,)).astype(np.float32),
              "half": jnp.asarray(rng.normal(size=(5,)), jnp.bfloat16)}
    if extra_leaf:
        params["extra"] = np.zeros((2,), np.float32)
    state = State(count=np.array([3], np.int32), params=params,
                  rng=np.array([11, 4_000_000_000], np.uint32), scale=np.float32(0.5), step=np.int32(7))
    return jax.tree.map(jnp.asarray, state)


def _same(a, b):
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        assert x.shape == y.shape and x.dtype == y.dtype
        np.testing.assert_array_equal(np.asarray(x, np.float64), np.asarray(y, np.float64))
    assert jax.tree.structure(a) == jax.tree.structure(b)


def test_each_dtype_is_one_buffer_of_its_leaves_in_flatten_order():
    tree = _tree(np.random.default_rng(0))
    packed = pack(tree)
    assert set(packed) == {"float32", "int32", "uint32", "bfloat16"}
    # by hand, in flatten order: count, params (its keys sorted: bias, dense, half), rng, scale, step
    p = tree.params
    np.testing.assert_array_equal(packed["float32"]["values"], np.concatenate(
        [np.ravel(p["bias"]), np.ravel(p["dense"]), [tree.scale]]))
    np.testing.assert_array_equal(packed["float32"]["sizes"], [4, 12, 1])
    np.testing.assert_array_equal(packed["int32"]["values"], [3, 7])
    np.testing.assert_array_equal(packed["uint32"]["values"], [11, 4_000_000_000])
    assert packed["bfloat16"]["values"].dtype == jnp.bfloat16
    shapes = packed_shapes(jax.eval_shape(lambda: tree))
    assert jax.tree.map(lambda s: (s.shape, s.dtype), shapes) == jax.tree.map(
        lambda a: (a.shape, a.dtype), packed)


def test_a_buffer_longer_than_one_chunk_ends_in_zeros_up_to_whole_chunks():
    tree = _tree(np.random.default_rng(3))
    packed = pack(tree, chunk_bytes=16)  # chunks of 4 float32, 4 int32 or uint32, 8 bfloat16
    p = tree.params
    # by hand: 17 float32 values > 4, padded to 20 with zeros; the others fit one chunk, unpadded
    np.testing.assert_array_equal(packed["float32"]["values"], np.concatenate(
        [np.ravel(p["bias"]), np.ravel(p["dense"]), [tree.scale], np.zeros(3, np.float32)]))
    np.testing.assert_array_equal(packed["float32"]["sizes"], [4, 12, 1])
    np.testing.assert_array_equal(packed["int32"]["values"], [3, 7])
    np.testing.assert_array_equal(packed["uint32"]["values"], [11, 4_000_000_000])
    np.testing.assert_array_equal(np.asarray(packed["bfloat16"]["values"], np.float32),
                                  np.asarray(p["half"], np.float32))
    shapes = packed_shapes(jax.eval_shape(lambda: tree), chunk_bytes=16)
    assert jax.tree.map(lambda s: (s.shape, s.dtype), shapes) == jax.tree.map(
        lambda a: (a.shape, a.dtype), packed)
    _same(unpack(packed, tree), tree)
    packed["float32"]["values"] = packed["float32"]["values"][:16]
    with pytest.raises(LayoutError, match=r"float32 buffer holds 16 values, fewer than its leaves' 17"):
        unpack(packed, tree)


def test_unpack_restores_every_leaf_and_refuses_another_layout():
    rng = np.random.default_rng(1)
    tree = _tree(rng)
    _same(unpack(pack(tree), tree), tree)
    with pytest.raises(LayoutError, match=r"float32 leaves \(3\) differ from the expected 4 in size from leaf 2 on"):
        unpack(pack(tree), _tree(rng, extra_leaf=True))
    reshaped = tree.replace(scale=jnp.zeros((2,), jnp.float32))  # same leaves, one of another size
    with pytest.raises(LayoutError, match="float32 leaves .* from leaf 2 on"):
        unpack(pack(tree), reshaped)
    without_bf16 = jax.tree.map(lambda x: x.astype(jnp.float32) if x.dtype == jnp.bfloat16 else x, tree)
    with pytest.raises(LayoutError, match=r"dtypes \['bfloat16', 'float32', 'int32', 'uint32'\]"):
        unpack(pack(tree), without_bf16)


def test_a_checkpoint_restores_the_state_saved_and_holds_two_arrays_per_dtype(tmp_path):
    tree = _tree(np.random.default_rng(2))
    manager = checkpoint_manager(str(tmp_path), TrainConfig())
    save_state(manager, tree)
    assert manager.latest_step() == 7  # the state's own step
    _same(restore_state(manager, jax.eval_shape(lambda: tree)), tree)
    _same(restore_state(checkpoint_manager(str(tmp_path), TrainConfig()), tree, step=7), tree)
    metadata = manager.item_metadata(7)
    assert {dtype: set(arrays) for dtype, arrays in metadata.items()} == {
        d: {"values", "sizes"} for d in ("float32", "int32", "uint32", "bfloat16")}
    folder = os.path.join(str(tmp_path), "checkpoints", "7")
    # orbax itself restores a buffer of any length: the sizes catch the extra leaf
    with pytest.raises(LayoutError, match=re.escape(f"{folder}: the packed float32 leaves")):
        restore_state(manager, _tree(np.random.default_rng(2), extra_leaf=True))
    without_bf16 = jax.tree.map(lambda x: x.astype(jnp.float32) if x.dtype == jnp.bfloat16 else x, tree)
    with pytest.raises(LayoutError, match=re.escape(
            f"{folder}: holds buffers of dtypes ['bfloat16', 'float32', 'int32', 'uint32'], expected "
            "['float32', 'int32', 'uint32'] (the state of another configuration)")):
        restore_state(manager, without_bf16)


def test_a_checkpoint_stores_a_long_buffer_in_chunks_of_the_chunk_size(tmp_path, monkeypatch):
    """orbax chunks an array along divisors of its length: 1029 = 3 x 7^3 float32 in chunks of at
    most 256 would be chunks of 147; padded to 1280 they are chunks of 256."""
    monkeypatch.setattr(tfdp_jax.training.checkpoint, "CHUNK_BYTES", 1024)
    rng = np.random.default_rng(4)
    tree = _tree(rng).replace(params={"w": jnp.asarray(rng.normal(size=(1028,)), jnp.float32)})
    manager = checkpoint_manager(str(tmp_path), TrainConfig())
    save_state(manager, tree)
    stored = manager.item_metadata(7)["float32"]["values"]
    assert stored.shape == (1280,) and stored.storage.chunk_shape == (256,)
    _same(restore_state(manager, jax.eval_shape(lambda: tree)), tree)


def test_the_host_array_handler_is_orbax_s_own_where_it_has_no_copy_option(monkeypatch):
    """orbax 0.12.4 (on the GPU machine) has no ``deepcopy_host_arrays``: importing the checkpoints
    failed there; the handler is then orbax's default one, which copies."""
    import orbax.checkpoint as ocp

    class CopyingHandler(ocp.type_handlers.NumpyHandler):
        def __init__(self, **options):
            if options:
                raise TypeError(f"unexpected keyword argument {next(iter(options))!r}")
            super().__init__()

    monkeypatch.setattr(ocp.type_handlers, "NumpyHandler", CopyingHandler)
    assert type(tfdp_jax.training.checkpoint._numpy_handler()) is CopyingHandler
