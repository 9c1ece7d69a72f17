"""Poolings from a (B, h, w, C) feature map to a (B, F) feature vector."""

import flax.linen as nn
import jax
import jax.numpy as jnp


def global_average_pool(features: jax.Array) -> jax.Array:
    """Mean over the spatial positions, in float32: (B, h, w, C) -> (B, C)."""
    return jnp.mean(features.astype(jnp.float32), axis=(-3, -2))


def spatial_softmax(features: jax.Array, temperature: float = 1.0) -> jax.Array:
    """Expected image coordinates of each channel's softmax over positions (Levine et al. 2016).

    For channel c, ``p_c(i, j) = softmax_{i,j}(features[i, j, c] / temperature)`` over the h x w
    grid, and the keypoint is ``(sum_ij p_c(i, j) x_j, sum_ij p_c(i, j) y_i)`` with
    ``x_j = -1 + 2 j / (w - 1)`` (left to right) and ``y_i = -1 + 2 i / (h - 1)`` (top to bottom),
    so both lie in [-1, 1] (a size-1 axis has the coordinate 0).

    Args:
      features: (B, h, w, K).
      temperature: softmax temperature (> 0).

    Returns:
      (B, K, 2) keypoints, each (x, y), float32.
    """
    batch, height, width, channels = features.shape
    logits = features.astype(jnp.float32).reshape(batch, height * width, channels) / temperature
    weights = jax.nn.softmax(logits, axis=1).reshape(batch, height, width, channels)
    ys = jnp.linspace(-1.0, 1.0, height) if height > 1 else jnp.zeros((1,))
    xs = jnp.linspace(-1.0, 1.0, width) if width > 1 else jnp.zeros((1,))
    expected_x = jnp.einsum("bhwk,w->bk", weights, xs)
    expected_y = jnp.einsum("bhwk,h->bk", weights, ys)
    return jnp.stack([expected_x, expected_y], axis=-1)


class SpatialSoftmax(nn.Module):
    """A 1x1 convolution to ``num_keypoints`` maps, then their spatial-softmax keypoints.

    (B, h, w, C) -> (B, 2 * num_keypoints) laid out (x_0, y_0, x_1, y_1, ...), float32; with the
    default 32 keypoints, 64 features (robomimic's / Diffusion Policy's keypoint pooling).
    """

    num_keypoints: int = 32
    temperature: float = 1.0
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, features: jax.Array) -> jax.Array:
        maps = nn.Conv(self.num_keypoints, (1, 1), dtype=self.dtype, name="keypoint_conv")(features)
        keypoints = spatial_softmax(maps, self.temperature)
        return keypoints.reshape(keypoints.shape[0], 2 * self.num_keypoints)
