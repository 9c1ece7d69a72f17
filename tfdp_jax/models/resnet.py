"""ResNet-18 convolutional trunk (He et al. 2016) with GroupNorm in place of BatchNorm.

As torchvision's ``resnet18`` minus its global pooling and classifier, i.e. the trunk Diffusion
Policy uses per camera, with every BatchNorm replaced by a GroupNorm of 16 channels per group
(64-channel layers: 4 groups, 128: 8, 256: 16, 512: 32). GroupNorm has the same affine parameters
as BatchNorm (a scale and a bias per channel), so the trunk has torchvision's 11,176,512
parameters. GroupNorm keeps no batch statistics, so the trunk behaves the same in training and at
inference and under any data-parallel split.

Layout, for an (B, H, W, 3) input (padding as torchvision, so spatial sizes match it):
  stem: conv 7x7/2 (64) - GN - ReLU - max-pool 3x3/2            -> (B, H/4,  W/4,  64)
  stage 1..4: two BasicBlocks each, widths 64, 128, 256, 512;
  stages 2..4 start with stride 2                                -> (B, H/32, W/32, 512)
(each "/2" rounds up: size -> floor((size - 1) / 2) + 1). A 128x128 image gives a 4x4x512 map.
"""

from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

from tfdp_jax.models.norm import group_norm_by_size

CHANNELS_PER_GROUP = 16
STAGE_WIDTHS = (64, 128, 256, 512)
BLOCKS_PER_STAGE = 2
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)

# torchvision's initialisation: He-normal on fan-out for every convolution.
_conv_init = nn.initializers.variance_scaling(2.0, "fan_out", "truncated_normal")


def _conv(features: int, kernel: int, stride: int, dtype, name: str) -> nn.Conv:
    """A bias-free square convolution padded as torchvision pads it (kernel // 2 each side)."""
    pad = kernel // 2
    return nn.Conv(
        features,
        (kernel, kernel),
        strides=(stride, stride),
        padding=((pad, pad), (pad, pad)),
        use_bias=False,
        kernel_init=_conv_init,
        dtype=dtype,
        name=name,
    )


class BasicBlock(nn.Module):
    """``relu(GN(conv3x3(relu(GN(conv3x3(x))))) + shortcut(x))``.

    The shortcut is the identity, or a strided 1x1 convolution and GN when the block changes
    width or resolution. (B, H, W, C_in) -> (B, ceil(H / stride), ceil(W / stride), features).
    """

    features: int
    stride: int = 1
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        y = _conv(self.features, 3, self.stride, self.dtype, "conv1")(x)
        y = nn.relu(group_norm_by_size(CHANNELS_PER_GROUP, "norm1")(y))
        y = _conv(self.features, 3, 1, self.dtype, "conv2")(y)
        y = group_norm_by_size(CHANNELS_PER_GROUP, "norm2")(y)
        shortcut = x
        if self.stride != 1 or x.shape[-1] != self.features:
            shortcut = _conv(self.features, 1, self.stride, self.dtype, "shortcut_conv")(x)
            shortcut = group_norm_by_size(CHANNELS_PER_GROUP, "shortcut_norm")(shortcut)
        return nn.relu(y + shortcut)


class ResNet18(nn.Module):
    """ResNet-18-GN trunk: (B, H, W, 3) floats in [0, 1] -> (B, h, w, 512) float32 feature map.

    Attributes:
      normalize_imagenet: subtract ImageNet's per-channel mean and divide by its std first
        (``(x - mean) / std``), as pretrained-style trunks expect.
      dtype: computation dtype of the convolutions (float32 or bfloat16); parameters stay
        float32, GroupNorm runs and returns float32 (see ``norm.py``). The map is float32.
      stage_widths: channels of the stem and the four stages, ResNet-18's (64, 128, 256, 512) by
        default; narrower multiples of 16 (e.g. (16, 32, 64, 128)) make a cheap trunk for smoke
        runs on a CPU. The map has ``stage_widths[-1]`` channels.
    """

    normalize_imagenet: bool = True
    dtype: jnp.dtype = jnp.float32
    stage_widths: Sequence[int] = STAGE_WIDTHS

    @nn.compact
    def __call__(self, images: jax.Array) -> jax.Array:
        if images.ndim != 4 or images.shape[-1] != 3:
            raise ValueError(f"images must have shape (B, H, W, 3), got {images.shape}")
        x = images.astype(jnp.float32)
        if self.normalize_imagenet:
            x = (x - jnp.asarray(IMAGENET_MEAN)) / jnp.asarray(IMAGENET_STD)
        x = _conv(self.stage_widths[0], 7, 2, self.dtype, "stem_conv")(x)
        x = nn.relu(group_norm_by_size(CHANNELS_PER_GROUP, "stem_norm")(x))
        x = nn.max_pool(x, (3, 3), strides=(2, 2), padding=((1, 1), (1, 1)))
        for stage, width in enumerate(self.stage_widths):
            for block in range(BLOCKS_PER_STAGE):
                stride = 2 if stage > 0 and block == 0 else 1
                x = BasicBlock(width, stride, self.dtype, name=f"stage{stage + 1}_block{block}")(x)
        return x.astype(jnp.float32)
