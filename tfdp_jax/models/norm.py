"""The GroupNorm used by every network here, always computed and returned in float32.

GroupNorm normalises each example over (spatial positions, channels of one group):
``y = (x - mean_g) / sqrt(var_g + eps) * scale + bias``. Its statistics and its output are float32
even when the surrounding convolutions compute in bfloat16 (the next layer casts back), because
variance in bfloat16 loses the small differences that normalisation divides by.
"""

import flax.linen as nn
import jax.numpy as jnp

EPSILON = 1e-5  # as torch.nn.GroupNorm, which Diffusion Policy's networks used


def group_norm_by_size(channels_per_group: int, name: str | None = None) -> nn.GroupNorm:
    """GroupNorm whose groups hold ``channels_per_group`` channels each (ResNet trunk: 16)."""
    return nn.GroupNorm(
        num_groups=None, group_size=channels_per_group, epsilon=EPSILON, dtype=jnp.float32, name=name
    )


def group_norm_by_count(num_groups: int, name: str | None = None) -> nn.GroupNorm:
    """GroupNorm with a fixed number of groups (the 1-D UNet: 8)."""
    return nn.GroupNorm(num_groups=num_groups, epsilon=EPSILON, dtype=jnp.float32, name=name)
