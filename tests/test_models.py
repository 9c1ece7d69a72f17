"""Tests of tfdp_jax.models against hand-computed layer shapes and NumPy references."""

import math

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tfdp_jax.jitting import UNOPTIMISED
from tfdp_jax.models import (
    MLP,
    ConditionalResidualBlock1D,
    ConditionalUnet1D,
    ImageEncoder,
    ResNet18,
    SpatialSoftmax,
    cast_weights,
    sinusoidal_embedding,
    spatial_softmax,
)

TORCHVISION_TRUNK_PARAMS = 11_176_512  # resnet18: 11,689,512 minus the fc layer's 512 * 1000 + 1000
IMAGENET_MEAN = np.array([0.485, 0.456, 0.406])
IMAGENET_STD = np.array([0.229, 0.224, 0.225])


def init_key(seed: int) -> jax.Array:
    """A key for module inits: 'rbg' init programs compile in about half threefry's time on CPU."""
    return jax.random.key(seed, impl="rbg")


def compiled_init(module):
    """``module.init`` compiled unoptimised: it runs once, so its compiling is what costs (as
    ``tfdp_jax.policy.initial_params``)."""
    return jax.jit(module.init, compiler_options=UNOPTIMISED)


def count(params) -> int:
    return sum(int(np.prod(leaf.shape)) for leaf in jax.tree.leaves(params))


def mish(x):
    return x * np.tanh(np.log1p(np.exp(x)))


# ----------------------------------------------------------------------------- ResNet-18 trunk


def resnet18_shapes_by_hand() -> list[tuple[int, ...]]:
    """Parameter shapes of the torchvision ResNet-18 trunk, norms as (C,) scale and bias."""
    shapes = [(7, 7, 3, 64), (64,), (64,)]
    in_width = 64
    for stage, width in enumerate((64, 128, 256, 512)):
        for block in range(2):
            shapes += [(3, 3, in_width, width), (width,), (width,), (3, 3, width, width), (width,), (width,)]
            if stage > 0 and block == 0:  # strided 1x1 projection shortcut
                shapes += [(1, 1, in_width, width), (width,), (width,)]
            in_width = width
    return shapes


@pytest.fixture(scope="module")
def encoder_params():
    return compiled_init(ImageEncoder(pool="avg"))(init_key(0), jnp.zeros((1, 32, 32, 3)))["params"]


@pytest.fixture(scope="module")
def images():
    return jax.random.uniform(jax.random.key(1), (2, 32, 32, 3))


def test_trunk_parameter_count_matches_hand_computation_and_torchvision():
    hand = resnet18_shapes_by_hand()
    assert sum(math.prod(s) for s in hand) == TORCHVISION_TRUNK_PARAMS
    params = jax.eval_shape(ResNet18().init, jax.random.key(0), jnp.zeros((1, 64, 64, 3)))["params"]
    got = [leaf.shape for leaf in jax.tree.leaves(params)]
    assert sorted(got) == sorted(hand)
    assert abs(count(params) - TORCHVISION_TRUNK_PARAMS) <= 0.01 * TORCHVISION_TRUNK_PARAMS
    assert all(leaf.dtype == jnp.float32 for leaf in jax.tree.leaves(params))


def test_trunk_group_norms_hold_16_channels_per_group(encoder_params, images):
    trunk = ResNet18()
    _, state = trunk.apply(
        {"params": encoder_params["trunk"]},
        images,
        capture_intermediates=lambda module, _: isinstance(module, nn.GroupNorm),
        mutable=["intermediates"],
    )
    outputs = [leaf for leaf in jax.tree.leaves(state["intermediates"])]
    assert len(outputs) == 1 + 8 * 2 + 3  # stem, two per block, three projection shortcuts
    for y in outputs:
        y = np.asarray(y, np.float64)
        b, c = y.shape[0], y.shape[-1]
        groups16 = y.reshape(b, -1, c // 16, 16)
        # At init the affine is the identity: each 16-channel group is standardised per example.
        np.testing.assert_allclose(groups16.mean(axis=(1, 3)), 0.0, atol=1e-4)
        np.testing.assert_allclose(groups16.var(axis=(1, 3)), 1.0, atol=2e-2)
        # ...but not each half of it, so the groups are not smaller than 16 channels.
        groups8 = y.reshape(b, -1, c // 8, 8)
        assert np.abs(groups8.mean(axis=(1, 3))).max() > 1e-2


def test_trunk_feature_map_shapes():
    params = jax.eval_shape(ResNet18().init, jax.random.key(0), jnp.zeros((1, 32, 32, 3)))
    # size -> floor((size - 1) / 2) + 1 five times: 128 -> 4, 115 -> 4, 96 -> 3, 32 -> 1.
    for size, mapped in ((128, 4), (115, 4), (96, 3), (32, 1)):
        out = jax.eval_shape(ResNet18().apply, params, jnp.zeros((2, size, size, 3)))
        assert out.shape == (2, mapped, mapped, 512) and out.dtype == jnp.float32


def test_imagenet_normalisation_flag(encoder_params, images):
    trunk_params = {"params": encoder_params["trunk"]}
    with_norm = ResNet18(normalize_imagenet=True).apply(trunk_params, images)
    by_hand = ResNet18(normalize_imagenet=False).apply(trunk_params, (images - IMAGENET_MEAN) / IMAGENET_STD)
    np.testing.assert_allclose(with_norm, by_hand, rtol=1e-4, atol=1e-5)
    raw = ResNet18(normalize_imagenet=False).apply(trunk_params, images)
    assert np.abs(np.asarray(raw - with_norm)).max() > 1e-2


def test_trunk_rejects_bad_shapes(encoder_params):
    with pytest.raises(ValueError, match=r"\(B, H, W, 3\)"):
        ResNet18().apply({"params": encoder_params["trunk"]}, jnp.zeros((2, 32, 32, 4)))


# ----------------------------------------------------------------------------- image encoder


def test_avg_encoder_is_mean_of_trunk_map_and_folds_leading_axes(encoder_params, images):
    encoder = ImageEncoder(pool="avg")
    features = jax.jit(encoder.apply)({"params": encoder_params}, images)
    feature_map = np.asarray(ResNet18().apply({"params": encoder_params["trunk"]}, images))
    assert features.shape == (2, 512) and features.dtype == jnp.float32
    np.testing.assert_allclose(features, feature_map.mean(axis=(1, 2)), rtol=1e-5, atol=1e-6)
    stacked = jnp.stack([images, images[::-1]], axis=1)  # (B=2, T=2, H, W, 3)
    per_step = encoder.apply({"params": encoder_params}, stacked)
    assert per_step.shape == (2, 2, 512)
    np.testing.assert_allclose(per_step[:, 0], features, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(per_step[:, 1], features[::-1], rtol=1e-4, atol=1e-5)


def test_spatial_softmax_encoder_shape_and_rejects_unknown_pool(images):
    encoder = ImageEncoder(pool="spatial_softmax", num_keypoints=32)
    params = jax.eval_shape(encoder.init, jax.random.key(0), images)
    assert count(params) == TORCHVISION_TRUNK_PARAMS + 512 * 32 + 32
    assert jax.eval_shape(encoder.apply, params, images).shape == (2, 64)
    with pytest.raises(ValueError, match="pool"):
        ImageEncoder(pool="max").init(jax.random.key(0), images)


def test_narrow_trunk_gives_its_last_width_as_features(images):
    encoder = ImageEncoder(stage_widths=(16, 32, 48, 64))
    params = jax.eval_shape(encoder.init, jax.random.key(0), images)
    assert jax.eval_shape(encoder.apply, params, images).shape == (2, 64)


def test_bfloat16_encoder_stays_close_to_float32(encoder_params, images):
    reference = ImageEncoder(dtype=jnp.float32).apply({"params": encoder_params}, images)
    low = jax.jit(ImageEncoder(dtype=jnp.bfloat16).apply)({"params": encoder_params}, images)
    assert low.dtype == jnp.float32
    error = np.linalg.norm(np.asarray(low - reference)) / np.linalg.norm(np.asarray(reference))
    assert error < 0.05


# ----------------------------------------------------------------------------- spatial softmax


def spatial_softmax_numpy(features, temperature):
    b, h, w, k = features.shape
    out = np.zeros((b, k, 2))
    for n in range(b):
        for c in range(k):
            logits = features[n, :, :, c] / temperature
            p = np.exp(logits - logits.max())
            p /= p.sum()
            for i in range(h):
                for j in range(w):
                    out[n, c, 0] += p[i, j] * (-1 + 2 * j / (w - 1))
                    out[n, c, 1] += p[i, j] * (-1 + 2 * i / (h - 1))
    return out


def test_spatial_softmax_against_numpy():
    features = np.asarray(jax.random.normal(jax.random.key(2), (2, 5, 7, 3))) * 3
    got = jax.jit(spatial_softmax, static_argnums=1)(features, 0.5)
    np.testing.assert_allclose(got, spatial_softmax_numpy(features, 0.5), atol=1e-5)
    # A single dominant position puts the keypoint on it: row 4 (y = 1), column 0 (x = -1).
    peaked = np.zeros((1, 5, 7, 1))
    peaked[0, 4, 0, 0] = 100.0
    np.testing.assert_allclose(spatial_softmax(peaked), [[[-1.0, 1.0]]], atol=1e-6)


def test_spatial_softmax_module_is_1x1_conv_then_keypoints():
    features = np.asarray(jax.random.normal(jax.random.key(3), (2, 4, 6, 8)))
    module = SpatialSoftmax(num_keypoints=3)
    params = module.init(init_key(4), features)["params"]
    kernel = np.asarray(params["keypoint_conv"]["kernel"])[0, 0]  # (8, 3)
    maps = features @ kernel + np.asarray(params["keypoint_conv"]["bias"])
    expected = spatial_softmax_numpy(maps, 1.0).reshape(2, 6)  # (x0, y0, x1, y1, x2, y2)
    np.testing.assert_allclose(module.apply({"params": params}, features), expected, atol=1e-5)


# ----------------------------------------------------------------------------- MLP


def test_mlp_against_numpy():
    x = np.asarray(jax.random.normal(jax.random.key(7), (5, 3)))
    module = MLP(widths=(8, 4))
    params = module.init(init_key(8), x)["params"]
    hidden = np.maximum(x @ np.asarray(params["dense0"]["kernel"]) + np.asarray(params["dense0"]["bias"]), 0)
    expected = hidden @ np.asarray(params["dense1"]["kernel"]) + np.asarray(params["dense1"]["bias"])
    np.testing.assert_allclose(module.apply({"params": params}, x), expected, rtol=1e-5, atol=1e-6)


# ----------------------------------------------------------------------------- 1-D UNet

SMALL_DIMS = (16, 32, 64)
ACTION_DIM, COND_DIM, EMBED_DIM = 4, 6, 16


def unet_parameter_count_by_hand(dims, action_dim, cond_dim, embed_dim, kernel=5):
    """Diffusion Policy's ConditionalUnet1D, counted layer by layer."""

    def conv(k, cin, cout):
        return k * cin * cout + cout

    def block(cin, cout):  # conv + GroupNorm (scale, bias)
        return conv(kernel, cin, cout) + 2 * cout

    def residual(cin, cout):
        film = (embed_dim + cond_dim) * 2 * cout + 2 * cout
        return block(cin, cout) + block(cout, cout) + film + (conv(1, cin, cout) if cin != cout else 0)

    total = embed_dim * 4 * embed_dim + 4 * embed_dim + 4 * embed_dim * embed_dim + embed_dim
    width = action_dim
    for level, d in enumerate(dims):
        total += residual(width, d) + residual(d, d) + (conv(3, d, d) if level < len(dims) - 1 else 0)
        width = d
    total += 2 * residual(dims[-1], dims[-1])
    for level in range(len(dims) - 1, 0, -1):  # up: concat with down level `level`, go to dims[level-1]
        d = dims[level - 1]
        total += residual(2 * dims[level], d) + residual(d, d) + conv(4, d, d)
    return total + block(dims[0], dims[0]) + conv(1, dims[0], action_dim)


@pytest.fixture(scope="module")
def unet():
    module = ConditionalUnet1D(down_dims=SMALL_DIMS, step_embed_dim=EMBED_DIM)
    sample = jnp.zeros((2, 8, ACTION_DIM))
    params = compiled_init(module)(init_key(10), sample, jnp.zeros((2,), jnp.int32), jnp.zeros((2, COND_DIM)))
    return module, params, jax.jit(module.apply)


@pytest.fixture(scope="module")
def unet_inputs():
    k1, k2 = jax.random.split(jax.random.key(11))
    return jax.random.normal(k1, (2, 8, ACTION_DIM)), jax.random.normal(k2, (2, COND_DIM))


@pytest.mark.parametrize("dims", [SMALL_DIMS, (512, 1024, 2048), (256, 512, 1024)])
def test_unet_parameter_count_matches_hand_computation(dims):
    module = ConditionalUnet1D(down_dims=dims, step_embed_dim=EMBED_DIM if dims == SMALL_DIMS else 128)
    embed = module.step_embed_dim
    params = jax.eval_shape(
        module.init, jax.random.key(0), jnp.zeros((1, 8, ACTION_DIM)), jnp.zeros((1,), jnp.int32), jnp.zeros((1, COND_DIM))
    )
    assert count(params) == unet_parameter_count_by_hand(dims, ACTION_DIM, COND_DIM, embed)


@pytest.mark.parametrize("horizon", [8, 16])
def test_unet_output_shape(unet, unet_inputs, horizon):
    _, params, apply = unet
    sample = jnp.tile(unet_inputs[0], (1, horizon // 8, 1))
    out = apply(params, sample, jnp.array([3, 7]), unet_inputs[1])
    assert out.shape == (2, horizon, ACTION_DIM) and out.dtype == jnp.float32
    assert np.all(np.isfinite(out))


def test_unet_horizon_8_goes_8_4_2_and_back(unet, unet_inputs):
    module, params, _ = unet
    _, state = jax.eval_shape(
        lambda p, x, t, c: module.apply(
            p, x, t, c, capture_intermediates=lambda m, _: "sample" in (m.name or ""), mutable=["intermediates"]
        ),
        params,
        unet_inputs[0],
        jnp.array([3, 7]),
        unet_inputs[1],
    )
    shapes = {name: value["__call__"][0].shape for name, value in state["intermediates"].items()}
    assert shapes == {
        "down0_downsample": (2, 4, 16),
        "down1_downsample": (2, 2, 32),
        "up0_upsample": (2, 4, 32),
        "up1_upsample": (2, 8, 16),
    }


@pytest.mark.parametrize("horizon", [6, 10])
def test_unet_requires_horizon_multiple_of_4(unet, horizon):
    _, params, _ = unet
    with pytest.raises(ValueError, match="multiple of 4"):
        unet[0].apply(params, jnp.zeros((2, horizon, ACTION_DIM)), jnp.array([1, 2]), jnp.zeros((2, COND_DIM)))


def test_unet_rejects_bad_condition_and_time_shapes(unet):
    module, params, _ = unet
    sample = jnp.zeros((2, 8, ACTION_DIM))
    with pytest.raises(ValueError, match="global_cond"):
        module.apply(params, sample, jnp.array([1, 2]), jnp.zeros((3, COND_DIM)))
    with pytest.raises(ValueError, match="timesteps"):
        module.apply(params, sample, jnp.array([1, 2, 3]), jnp.zeros((2, COND_DIM)))


def test_unet_depends_on_condition_and_time_per_example(unet, unet_inputs):
    _, params, apply = unet
    sample, cond = unet_inputs
    steps = jnp.array([3, 7])
    base = np.asarray(apply(params, sample, steps, cond))

    def changed(out):  # which examples' outputs moved
        return [bool(np.abs(np.asarray(out)[n] - base[n]).max() > 1e-4) for n in range(2)]

    assert changed(apply(params, sample, steps, cond.at[0].add(1.0))) == [True, False]
    assert changed(apply(params, sample, jnp.array([3, 50]), cond)) == [False, True]
    flow = np.asarray(apply(params, sample, jnp.array([0.2, 0.6]), cond))
    assert np.abs(np.asarray(apply(params, sample, jnp.array([0.2, 0.9]), cond))[1] - flow[1]).max() > 1e-4
    # Float t is embedded as t * 1000, integer steps as they are: t = 0.003, 0.007 == steps 3, 7.
    np.testing.assert_allclose(apply(params, sample, jnp.array([0.003, 0.007]), cond), base, rtol=1e-4, atol=1e-5)


def test_bfloat16_unet_stays_close_to_float32(unet, unet_inputs):
    _, params, apply = unet
    sample, cond = unet_inputs
    reference = apply(params, sample, jnp.array([3, 7]), cond)
    low_module = ConditionalUnet1D(down_dims=SMALL_DIMS, step_embed_dim=EMBED_DIM, dtype=jnp.bfloat16)
    low = jax.jit(low_module.apply)(params, sample, jnp.array([3, 7]), cond)
    assert low.dtype == jnp.float32
    error = np.linalg.norm(np.asarray(low - reference)) / np.linalg.norm(np.asarray(reference))
    assert error < 0.05


def test_weights_cast_once_give_the_layers_own_casts_bit_for_bit(unet, unet_inputs):
    """A bfloat16 UNet fed ``cast_weights``' parameters computes exactly what it computes from the
    float32 ones (each layer casts them itself); only the kernels of its bfloat16 layers change."""
    _, params, _ = unet
    sample, cond = unet_inputs
    low = ConditionalUnet1D(down_dims=SMALL_DIMS, step_embed_dim=EMBED_DIM, dtype=jnp.bfloat16)
    cast = cast_weights(params["params"], jnp.bfloat16)
    apply = jax.jit(low.apply)
    np.testing.assert_array_equal(apply({"params": cast}, sample, jnp.array([3, 7]), cond),
                                  apply(params, sample, jnp.array([3, 7]), cond))
    dtypes = {jax.tree_util.keystr(path): leaf.dtype
              for path, leaf in jax.tree_util.tree_leaves_with_path(cast)}
    assert dtypes["['final_conv']['kernel']"] == jnp.float32
    assert dtypes["['down0_res0']['block0']['conv']['kernel']"] == jnp.bfloat16
    assert dtypes["['down0_res0']['film']['kernel']"] == jnp.bfloat16
    assert all(dtype == jnp.float32 for name, dtype in dtypes.items() if not name.endswith("['kernel']"))
    kernels = [name for name in dtypes if name.endswith("['kernel']")]
    assert sum(dtypes[name] == jnp.bfloat16 for name in kernels) == len(kernels) - 1


# ----------------------------------------------------------------------------- FiLM block and step embedding


def conv1d_numpy(x, kernel, bias):
    """'same' 1-D convolution, x (T, C_in), kernel (k, C_in, C_out)."""
    k = kernel.shape[0]
    padded = np.pad(x, ((k // 2, k // 2), (0, 0)))
    return np.stack([sum(padded[t + j] @ kernel[j] for j in range(k)) for t in range(x.shape[0])]) + bias


def group_norm_numpy(x, groups, scale, bias, eps=1e-5):
    t, c = x.shape
    g = x.reshape(t, groups, c // groups)
    g = (g - g.mean(axis=(0, 2), keepdims=True)) / np.sqrt(g.var(axis=(0, 2), keepdims=True) + eps)
    return g.reshape(t, c) * scale + bias


def test_film_residual_block_against_numpy():
    """Diffusion Policy's block, FiLM = mish(concat(step, c)) W + b, against the split block fed
    the step features and the condition's rows mish(c) W_c."""
    x = np.asarray(jax.random.normal(jax.random.key(12), (2, 6, 8)))
    step = np.asarray(jax.random.normal(jax.random.key(13), (2, 5)))
    cond = np.asarray(jax.random.normal(jax.random.key(16), (2, 7)))
    block = ConditionalResidualBlock1D(features=16, kernel_size=5, n_groups=8)
    params = jax.eval_shape(block.init, jax.random.key(14), x, step)["params"]
    leaves, tree = jax.tree.flatten(params)  # random values for every parameter, norms included
    rng = np.random.default_rng(15)
    params = jax.tree.unflatten(tree, [0.5 * rng.standard_normal(leaf.shape).astype(np.float32) for leaf in leaves])
    p = jax.tree.map(np.asarray, params)
    w_cond = 0.5 * rng.standard_normal((7, 32)).astype(np.float32)
    w_film = np.concatenate([p["film"]["kernel"], w_cond])  # the rows of concat(step, cond)

    def conv_block(h, name):
        h = conv1d_numpy(h, p[name]["conv"]["kernel"], p[name]["conv"]["bias"])
        return mish(group_norm_numpy(h, 8, p[name]["norm"]["scale"], p[name]["norm"]["bias"]))

    expected = []
    for n in range(2):
        film = mish(np.concatenate([step[n], cond[n]])) @ w_film + p["film"]["bias"]
        y = conv_block(x[n], "block0") * film[:16] + film[16:]
        shortcut = x[n] @ p["shortcut"]["kernel"][0] + p["shortcut"]["bias"]
        expected.append(conv_block(y, "block1") + shortcut)
    got = jax.jit(block.apply)({"params": params}, x, step, mish(cond) @ w_cond)
    np.testing.assert_allclose(got, np.stack(expected), rtol=1e-4, atol=1e-4)


def test_unet_conditioning_once_equals_conditioning_every_call(unet, unet_inputs):
    module, params, apply = unet
    sample, cond = unet_inputs
    conditioning = module.apply(params, cond, method=ConditionalUnet1D.condition)
    assert conditioning.shape == (2, sum(module.film_widths))
    assert module.film_widths == tuple(2 * w for w in (16, 16, 32, 32, 64, 64, 64, 64, 32, 32, 16, 16))
    np.testing.assert_allclose(apply(params, sample, jnp.array([3, 7]), conditioning=conditioning),
                               apply(params, sample, jnp.array([3, 7]), cond), rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="not both"):
        module.apply(params, sample, jnp.array([3, 7]), cond, conditioning=conditioning)
    with pytest.raises(ValueError, match="conditioning must have shape"):
        module.apply(params, sample, jnp.array([3, 7]), conditioning=conditioning[:, :-1])


def test_sinusoidal_embedding_against_formula():
    t = np.array([0.0, 1.0, 37.0, 99.0])
    dim, half = 8, 4
    expected = np.zeros((4, dim))
    for n, tn in enumerate(t):
        for i in range(half):
            w = 10000.0 ** (-i / (half - 1))
            expected[n, i], expected[n, half + i] = np.sin(tn * w), np.cos(tn * w)
    np.testing.assert_allclose(sinusoidal_embedding(jnp.asarray(t), dim), expected, atol=1e-5)


def test_split_film_rows_start_like_one_dense_over_the_concatenation():
    """Each row of DP's FiLM Dense over concat(step, c) has variance 1 / (E + G) at init."""
    module = ConditionalUnet1D(down_dims=(64, 128, 256), step_embed_dim=64)
    g = 1000
    params = compiled_init(module)(init_key(3), jnp.zeros((1, 8, ACTION_DIM)), jnp.zeros((1,), jnp.int32),
                                   jnp.zeros((1, g)))["params"]
    step_rows = np.concatenate([np.ravel(p["film"]["kernel"]) for name, p in params.items() if "_res" in name])
    condition_rows = np.ravel(params["condition_film"]["kernel"])
    for rows in (step_rows, condition_rows):
        np.testing.assert_allclose(rows.var(), 1.0 / (64 + g), rtol=0.05)
