"""Image encoder: the ResNet-18-GN trunk followed by a pooling, one per camera stream."""

from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

from tfdp_jax.models.pooling import SpatialSoftmax, global_average_pool
from tfdp_jax.models.resnet import STAGE_WIDTHS, ResNet18

POOLS = ("avg", "spatial_softmax")


class ImageEncoder(nn.Module):
    """(..., H, W, 3) floats in [0, 1] -> (..., F) float32 features.

    Any leading dimensions (batch, observation steps) are folded into one batch for the trunk.

    Attributes:
      pool: 'avg' (global average pooling, F = 512; Diffusion Policy's image default) or
        'spatial_softmax' (a 1x1 conv to ``num_keypoints`` maps and their expected coordinates,
        F = 2 * num_keypoints = 64 by default).
      num_keypoints: keypoints of the spatial softmax (ignored by 'avg').
      normalize_imagenet: apply ImageNet mean / std normalisation inside the trunk.
      dtype: computation dtype (float32 or bfloat16); parameters and outputs stay float32.
      stage_widths: the trunk's widths (``ResNet18``); 'avg' gives F = stage_widths[-1].
    """

    pool: str = "avg"
    num_keypoints: int = 32
    normalize_imagenet: bool = True
    dtype: jnp.dtype = jnp.float32
    stage_widths: Sequence[int] = STAGE_WIDTHS

    @nn.compact
    def __call__(self, images: jax.Array) -> jax.Array:
        if self.pool not in POOLS:
            raise ValueError(f"pool must be one of {POOLS}, got {self.pool!r}")
        if images.ndim < 4 or images.shape[-1] != 3:
            raise ValueError(f"images must have shape (..., H, W, 3) with a batch axis, got {images.shape}")
        leading = images.shape[:-3]
        feature_map = ResNet18(self.normalize_imagenet, self.dtype, self.stage_widths, name="trunk")(
            images.reshape((-1,) + images.shape[-3:])
        )
        if self.pool == "avg":
            features = global_average_pool(feature_map)
        else:
            features = SpatialSoftmax(self.num_keypoints, dtype=self.dtype, name="pool")(feature_map)
        return features.reshape(leading + features.shape[-1:])
