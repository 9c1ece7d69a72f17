"""Conditional 1-D temporal UNet with FiLM conditioning (Janner et al. 2022; Chi et al. 2023).

Input a noisy action sequence (B, horizon, A), the diffusion time, and a global condition (the
observation features); output (B, horizon, A) (the predicted noise, sample or velocity).

Structure, for down dims (d_0, ..., d_{L-1}) (default (512, 1024, 2048), L = 3):
  cond = concat(StepEncoder(t), global_cond)                              (B, D)
  down level l: two residual blocks to width d_l; levels 0..L-2 then halve the horizon
                (conv 3, stride 2), the last level does not;      T -> T/2 -> ... -> T/2^(L-1)
  mid: two residual blocks at d_{L-1}
  up level i = 0..L-2: concat the output of down level L-1-i (same resolution), two residual
                blocks to width d_{L-2-i}, double the horizon (transposed conv 4, stride 2)
  final: conv block at d_0, 1x1 conv to A.
The output of down level 0 is not reused, as in Diffusion Policy. Hence the horizon must be a
multiple of 2^(L-1): 4 for three levels (horizon 8: 8 -> 4 -> 2 -> 4 -> 8).

Residual block (FiLM): ``y = block(x)``, ``(s, b) = Dense(2 C)(mish(cond))``,
``out = block(s * y + b) + shortcut(x)``; a block is conv(kernel) -> GroupNorm(n_groups) -> Mish,
the shortcut a 1x1 conv when the width changes.

``dtype`` sets the computation of the convolutions and dense layers (float32 or bfloat16);
parameters stay float32, GroupNorm runs in float32 (``norm.py``) and so does the final 1x1
projection, so the output is float32.
"""

from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

from tfdp_jax.models.embedding import CONTINUOUS_TIME_SCALE, StepEncoder
from tfdp_jax.models.norm import group_norm_by_count


class Conv1dBlock(nn.Module):
    """``mish(GroupNorm(conv_k(x)))``, 'same' padding: (B, T, C_in) -> (B, T, features)."""

    features: int
    kernel_size: int
    n_groups: int
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        pad = self.kernel_size // 2
        x = nn.Conv(self.features, (self.kernel_size,), padding=((pad, pad),), dtype=self.dtype, name="conv")(x)
        return jax.nn.mish(group_norm_by_count(self.n_groups, "norm")(x))


class ConditionalResidualBlock1D(nn.Module):
    """FiLM residual block: (B, T, C_in), (B, D) -> (B, T, features)."""

    features: int
    kernel_size: int
    n_groups: int
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, x: jax.Array, cond: jax.Array) -> jax.Array:
        y = Conv1dBlock(self.features, self.kernel_size, self.n_groups, self.dtype, name="block0")(x)
        film = nn.Dense(2 * self.features, dtype=self.dtype, name="film")(jax.nn.mish(cond))
        scale, bias = jnp.split(film.astype(jnp.float32)[:, None, :], 2, axis=-1)
        y = Conv1dBlock(self.features, self.kernel_size, self.n_groups, self.dtype, name="block1")(scale * y + bias)
        shortcut = x
        if x.shape[-1] != self.features:
            shortcut = nn.Conv(self.features, (1,), dtype=self.dtype, name="shortcut")(x)
        return y + shortcut.astype(jnp.float32)


class ConditionalUnet1D(nn.Module):
    """(B, horizon, A) sample, (B,) or () time, (B, G) condition -> (B, horizon, A) float32.

    Attributes:
      down_dims: widths of the levels; (512, 1024, 2048) by default, (256, 512, 1024) smaller.
      kernel_size: temporal kernel of the convolution blocks.
      n_groups: GroupNorm groups (every width must be a multiple).
      step_embed_dim: size of the sinusoidal step embedding and of its MLP's output.
      continuous_time_scale: float t in [0, 1] is embedded as t * scale; integer steps as they
        are (``embedding.py``).
      dtype: computation dtype (float32 or bfloat16).
    """

    down_dims: Sequence[int] = (512, 1024, 2048)
    kernel_size: int = 5
    n_groups: int = 8
    step_embed_dim: int = 128
    continuous_time_scale: float = CONTINUOUS_TIME_SCALE
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, sample: jax.Array, timesteps: jax.Array, global_cond: jax.Array | None = None) -> jax.Array:
        batch = self._check(sample, timesteps, global_cond)
        levels = len(self.down_dims)

        def residual(width, name):
            return ConditionalResidualBlock1D(width, self.kernel_size, self.n_groups, self.dtype, name=name)

        timesteps = jnp.broadcast_to(jnp.asarray(timesteps), (batch,))
        cond = StepEncoder(self.step_embed_dim, self.continuous_time_scale, self.dtype, name="step_encoder")(timesteps)
        cond = cond.astype(jnp.float32)
        if global_cond is not None:
            cond = jnp.concatenate([cond, global_cond.astype(jnp.float32)], axis=-1)

        x = sample.astype(jnp.float32)
        skips = []
        for level, width in enumerate(self.down_dims):
            x = residual(width, f"down{level}_res0")(x, cond)
            x = residual(width, f"down{level}_res1")(x, cond)
            if level > 0:
                skips.append(x)
            if level < levels - 1:
                x = nn.Conv(width, (3,), strides=(2,), padding=((1, 1),), dtype=self.dtype, name=f"down{level}_downsample")(x)
        x = residual(self.down_dims[-1], "mid_res0")(x, cond)
        x = residual(self.down_dims[-1], "mid_res1")(x, cond)
        for level, width in enumerate(reversed(self.down_dims[:-1])):
            x = jnp.concatenate([x.astype(jnp.float32), skips.pop()], axis=-1)
            x = residual(width, f"up{level}_res0")(x, cond)
            x = residual(width, f"up{level}_res1")(x, cond)
            x = nn.ConvTranspose(width, (4,), strides=(2,), padding=((2, 2),), dtype=self.dtype, name=f"up{level}_upsample")(x)
        x = Conv1dBlock(self.down_dims[0], self.kernel_size, self.n_groups, self.dtype, name="final_block")(x)
        return nn.Conv(sample.shape[-1], (1,), dtype=jnp.float32, name="final_conv")(x)

    def _check(self, sample, timesteps, global_cond) -> int:
        """Validate the shapes at trace time; return the batch size."""
        if sample.ndim != 3:
            raise ValueError(f"sample must have shape (B, horizon, A), got {sample.shape}")
        batch, horizon, _ = sample.shape
        multiple = 2 ** (len(self.down_dims) - 1)
        if horizon % multiple:
            raise ValueError(
                f"sample's horizon must be a multiple of {multiple} for {len(self.down_dims)} levels, got {horizon}"
            )
        if jnp.shape(timesteps) not in ((), (batch,)):
            raise ValueError(f"timesteps must have shape () or ({batch},), got {jnp.shape(timesteps)}")
        if global_cond is not None and (global_cond.ndim != 2 or global_cond.shape[0] != batch):
            raise ValueError(f"global_cond must have shape ({batch}, G), got {global_cond.shape}")
        return batch
