"""Diffusion-step embedding: sinusoidal features of the step, then an MLP (Diffusion Policy).

The UNet accepts both kinds of time used in this package:
- integer steps (DDPM / DDIM), int dtype, t in {0, ..., K - 1}: embedded as the number t;
- continuous time (flow matching), floating dtype, t in [0, 1]: embedded as
  ``t * continuous_time_scale`` (default 1000), which spreads [0, 1] over the range of
  frequencies the sinusoids resolve, as integer steps of a K = 1000 schedule would.
The choice is made from the dtype at trace time, so a float array of integer step values would be
scaled: pass DDPM / DDIM steps as integers.
"""

import math

import flax.linen as nn
import jax
import jax.numpy as jnp

CONTINUOUS_TIME_SCALE = 1000.0


def diffusion_time(timesteps: jax.Array, continuous_time_scale: float = CONTINUOUS_TIME_SCALE) -> jax.Array:
    """The float32 value embedded for ``timesteps``: t for integer dtypes, t * scale for floats."""
    timesteps = jnp.asarray(timesteps)
    if jnp.issubdtype(timesteps.dtype, jnp.integer):
        return timesteps.astype(jnp.float32)
    return timesteps.astype(jnp.float32) * continuous_time_scale


def sinusoidal_embedding(t: jax.Array, dim: int, max_period: float = 10000.0) -> jax.Array:
    """``[sin(t w_0), ..., sin(t w_{n-1}), cos(t w_0), ..., cos(t w_{n-1})]``, n = dim / 2.

    Frequencies ``w_i = max_period ** (-i / (n - 1))`` run geometrically from 1 to 1 / max_period.

    Args:
      t: (B,) float values.
      dim: even embedding size (>= 4).

    Returns:
      (B, dim) float32.
    """
    if dim % 2 or dim < 4:
        raise ValueError(f"dim must be even and >= 4, got {dim}")
    half = dim // 2
    frequencies = jnp.exp(-math.log(max_period) * jnp.arange(half) / (half - 1))
    angles = t.astype(jnp.float32)[:, None] * frequencies[None, :]
    return jnp.concatenate([jnp.sin(angles), jnp.cos(angles)], axis=-1)


class StepEncoder(nn.Module):
    """(B,) steps -> (B, dim): ``Dense(dim)(mish(Dense(4 dim)(sinusoidal_embedding(time))))``."""

    dim: int = 128
    continuous_time_scale: float = CONTINUOUS_TIME_SCALE
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, timesteps: jax.Array) -> jax.Array:
        x = sinusoidal_embedding(diffusion_time(timesteps, self.continuous_time_scale), self.dim)
        x = nn.Dense(4 * self.dim, dtype=self.dtype, name="hidden")(x)
        return nn.Dense(self.dim, dtype=self.dtype, name="out")(jax.nn.mish(x))
