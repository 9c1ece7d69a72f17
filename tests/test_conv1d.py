"""Tests of tfdp_jax.models.conv1d against NumPy loops over the convolutions' definitions, and of
the UNet's ``conv_impl``: both forms share one parameter tree and compute the same function."""

import dataclasses
import functools

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments import train
from tfdp_jax.jitting import UNOPTIMISED
from tfdp_jax.models import ConditionalUnet1D
from tfdp_jax.models.conv1d import IMPLS, Conv1d, ConvTranspose1d
from tfdp_jax.policy import PolicyNetwork
from tfdp_jax.policy.config import SMOKE

C_IN, C_OUT, T = 6, 5, 8


def conv_numpy(x, kernel, bias, stride, padding):
    """``y[n, t] = Σ_j x[n, t s + j - p_lo] K[j] + b``, x zero outside its rows, in float64 loops."""
    batch, length, _ = x.shape
    taps = kernel.shape[0]
    low, high = padding
    out = np.empty((batch, (length + low + high - taps) // stride + 1, kernel.shape[2]))
    for n in range(batch):
        for t in range(out.shape[1]):
            out[n, t] = bias
            for j in range(taps):
                row = t * stride + j - low
                if 0 <= row < length:
                    out[n, t] += x[n, row] @ kernel[j]
    return out


def conv_transpose_numpy(x, kernel, bias, stride, padding):
    """flax's ConvTranspose (``transpose_kernel=False``): x dilated by the stride (stride - 1
    zero rows between its rows), padded by ``padding``, convolved with stride 1."""
    batch, length, channels = x.shape
    dilated = np.zeros((batch, (length - 1) * stride + 1, channels))
    dilated[:, ::stride] = x
    return conv_numpy(dilated, kernel, bias, 1, padding)


CASES = {  # name: (layer, flax's layer, kernel size, stride, padding, NumPy reference)
    "kernel5_same": (Conv1d, nn.Conv, 5, 1, (2, 2), conv_numpy),
    "kernel1": (Conv1d, nn.Conv, 1, 1, (0, 0), conv_numpy),
    "kernel3_stride2": (Conv1d, nn.Conv, 3, 2, (1, 1), conv_numpy),
    "transposed_kernel4_stride2": (ConvTranspose1d, nn.ConvTranspose, 4, 2, (2, 2), conv_transpose_numpy),
}


def _layers(name):
    """The case's layer in each impl, and flax's."""
    ours, flax_layer, size, stride, padding, _ = CASES[name]
    layers = {impl: ours(C_OUT, size, stride, padding, impl=impl) for impl in IMPLS}
    layers["flax"] = flax_layer(C_OUT, (size,), strides=(stride,), padding=(padding,))
    return layers


@pytest.fixture(scope="module")
def layer_runs():
    """Per case: random params (non-zero bias), the input, and {impl or 'flax': output, init}, all
    computed in one compiled program (unoptimised: it runs once)."""
    x = jax.random.normal(jax.random.key(0), (2, T, C_IN))
    rng = np.random.default_rng(1)
    params = {}
    for name in CASES:
        shapes = jax.eval_shape(_layers(name)["xla"].init, jax.random.key(0), x)
        params[name] = jax.tree.map(lambda s: rng.standard_normal(s.shape).astype(np.float32), shapes)

    @functools.partial(jax.jit, compiler_options=UNOPTIMISED)
    def run(params, x, key):
        return {name: {impl: (layer.apply(params[name], x), layer.init(key, x))
                       for impl, layer in _layers(name).items()} for name in CASES}

    return params, np.asarray(x), jax.tree.map(np.asarray, run(params, x, jax.random.key(2)))


@pytest.mark.parametrize("name", CASES)
def test_each_impl_against_a_numpy_loop_over_the_definition(layer_runs, name):
    params, x, runs = layer_runs
    *_, size, stride, padding, reference = CASES[name]
    p = params[name]["params"]
    expected = reference(x.astype(np.float64), p["kernel"], p["bias"], stride, padding)
    assert expected.shape[1] == {1: T, 2: T // 2 if reference is conv_numpy else 2 * T}[stride]
    for impl in (*IMPLS, "flax"):  # flax's own layer only as a check of the reference
        np.testing.assert_allclose(runs[name][impl][0], expected, rtol=1e-5, atol=1e-5, err_msg=impl)


@pytest.mark.parametrize("name", CASES)
def test_each_impl_initialises_flax_s_parameters(layer_runs, name):
    """Same names, shapes, dtypes and (from the same key) values as flax's layer."""
    _, _, runs = layer_runs
    flax_params = runs[name]["flax"][1]
    assert jax.tree.map(lambda a: (a.shape, a.dtype), flax_params) == {
        "params": {"kernel": (CASES[name][2:3] + (C_IN, C_OUT), np.float32), "bias": ((C_OUT,), np.float32)}}
    for impl in IMPLS:
        jax.tree.map(np.testing.assert_array_equal, runs[name][impl][1], flax_params)


def test_dtype_is_applied_as_flax_does():
    """Input, kernel and bias cast to ``dtype``: a bfloat16 output from float32 parameters."""
    x = jnp.ones((1, T, C_IN))
    for impl in IMPLS:
        for layer in (Conv1d(C_OUT, 3, padding=(1, 1), dtype=jnp.bfloat16, impl=impl),
                      ConvTranspose1d(C_OUT, 4, 2, (2, 2), dtype=jnp.bfloat16, impl=impl)):
            out, params = jax.eval_shape(layer.init_with_output, jax.random.key(0), x)
            assert out.dtype == jnp.bfloat16 and params["params"]["kernel"].dtype == jnp.float32
    with pytest.raises(ValueError, match="impl must be one of"):
        Conv1d(C_OUT, 3, impl="fft").init(jax.random.key(0), x)


def test_the_unet_has_one_parameter_tree_and_one_function_for_both_impls():
    """Two levels (16, 32) have every kind of convolution: the blocks', the 1x1 shortcuts and final
    projection, one downsampling and one upsampling (three levels only repeat them, and compile
    for longer)."""
    sample = jax.random.normal(jax.random.key(3), (2, 8, 4))
    cond = jax.random.normal(jax.random.key(4), (2, 12))
    steps = jnp.array([3, 7])

    def unet(impl, dtype=jnp.float32):
        return ConditionalUnet1D(down_dims=(16, 32), step_embed_dim=16, dtype=dtype, conv_impl=impl)

    trees = {impl: jax.eval_shape(unet(impl).init, jax.random.key(0), sample, steps, cond) for impl in IMPLS}
    assert trees["xla"] == trees["matmul"]
    assert trees["xla"]["params"]["up0_upsample"]["kernel"].shape == (4, 16, 16)
    rng = np.random.default_rng(5)  # random values for every parameter, biases and norms included
    params = jax.tree.map(lambda s: (rng.standard_normal(s.shape) / np.sqrt(np.prod(s.shape[:-1]))
                                     ).astype(np.float32), trees["xla"])

    @functools.partial(jax.jit, compiler_options=UNOPTIMISED)
    def outputs(params):
        return {(impl, dtype.__name__): unet(impl, dtype).apply(params, sample, steps, cond)
                for impl in IMPLS for dtype in (jnp.float32, jnp.bfloat16)}

    out = jax.tree.map(np.asarray, outputs(params))
    for dtype, rtol in (("float32", 1e-5), ("bfloat16", 1e-2)):
        xla, matmul = out["xla", dtype], out["matmul", dtype]
        assert matmul.dtype == np.float32
        assert np.linalg.norm(matmul - xla) <= rtol * np.linalg.norm(xla), dtype


def test_the_policy_configuration_picks_the_unet_conv_impl_and_refuses_unknown_ones():
    args = train.parse_args(["--data", "unused", "--preset", "smoke", "--set", "policy.unet_conv_impl=matmul"])
    policy, _ = train.build_configs(args)
    assert policy.unet_conv_impl == "matmul" and SMOKE.unet_conv_impl == "auto"
    assert PolicyNetwork(policy).bind({}).unet.conv_impl == "matmul"
    xla = dataclasses.replace(SMOKE, unet_conv_impl="xla")
    assert PolicyNetwork(xla).bind({}).unet.conv_impl == "xla"
    assert PolicyNetwork(SMOKE).bind({}).unet.conv_impl == "matmul"  # 'auto' on the CPU
    with pytest.raises(ValueError, match=r"unet_conv_impl must be one of \('auto', 'xla', 'matmul'\), got 'fft'"):
        dataclasses.replace(SMOKE, unet_conv_impl="fft")
