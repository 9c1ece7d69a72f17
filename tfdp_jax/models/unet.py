"""Conditional 1-D temporal UNet with FiLM conditioning (Janner et al. 2022; Chi et al. 2023).

Input a noisy action sequence (B, horizon, A), the diffusion time, and a global condition (the
observation features); output (B, horizon, A) (the predicted noise, sample or velocity).

Structure, for down dims (d_0, ..., d_{L-1}) (default (512, 1024, 2048), L = 3):
  e = StepEncoder(t)                                                      (B, E)
  down level l: two residual blocks to width d_l; levels 0..L-2 then halve the horizon
                (conv 3, stride 2), the last level does not;      T -> T/2 -> ... -> T/2^(L-1)
  mid: two residual blocks at d_{L-1}
  up level i = 0..L-2: concat the output of down level L-1-i (same resolution), two residual
                blocks to width d_{L-2-i}, double the horizon (transposed conv 4, stride 2)
  final: conv block at d_0, 1x1 conv to A.
The output of down level 0 is not reused, as in Diffusion Policy. Hence the horizon must be a
multiple of 2^(L-1): 4 for three levels (horizon 8: 8 -> 4 -> 2 -> 4 -> 8).

Residual block (FiLM): ``y = block(x)``, ``(s, b) = Dense(2 C)(mish(concat(e, c)))`` for the
global condition c, ``out = block(s * y + b) + shortcut(x)``; a block is conv(kernel) ->
GroupNorm(n_groups) -> Mish, the shortcut a 1x1 conv when the width changes.

The FiLM Dense is split by its input rows, exactly (mish acts elementwise):

    Dense(mish(concat(e, c))) = mish(e) W_e + b + mish(c) W_c,

and the c-terms of all blocks are one Dense, ``condition(c)`` -> (B, Σ 2 C_i). The condition is
constant while a sample is denoised, so ``Policy`` computes it once per observation and the
denoising steps pass it as ``conditioning=``: with a 6336-wide condition the W_c are 185 M of
the 429 M parameters, which every denoising step would otherwise re-read (and re-multiply). The
parameter count is Diffusion Policy's.

``dtype`` sets the computation of the convolutions and dense layers (float32 or bfloat16);
parameters stay float32, GroupNorm runs in float32 (``norm.py``) and so does the final 1x1
projection, so the output is float32. Every layer casts its float32 weights to ``dtype`` when it
is called, so a sampler's loop would cast all of them again at every denoising step;
``cast_weights`` does it once, beforehand, with bit-identical outputs.

``conv_impl`` picks how every convolution computes (``conv1d.py``): "xla", XLA's convolution, or
"matmul", im2col matmuls. The parameters are the same either way (flax's ``nn.Conv`` /
``nn.ConvTranspose``'s, under the same names), so one parameter tree serves both.
"""

from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from tfdp_jax.models.conv1d import Conv1d, ConvTranspose1d
from tfdp_jax.models.embedding import CONTINUOUS_TIME_SCALE, StepEncoder
from tfdp_jax.models.norm import group_norm_by_count


FINAL_CONV = "final_conv"
FLOAT32_LAYERS = (FINAL_CONV,)
"""The layers of ``ConditionalUnet1D`` that compute in float32 whatever its ``dtype``."""


def cast_weights(params, dtype):
    """The UNet's parameters with the kernels of its ``dtype`` layers cast to ``dtype``.

    A kernel that is already ``dtype`` passes a layer's own cast unchanged, so
    ``apply(cast_weights(params, dtype), ...)`` equals ``apply(params, ...)`` bit for bit, and a
    loop over denoising steps reads the cast weights (half the bytes in bfloat16) instead of
    casting the float32 ones at every step. Biases and GroupNorm's scales (1-D, a few kB) stay
    float32, as do the kernels of ``FLOAT32_LAYERS``.

    Args:
      params: ``ConditionalUnet1D``'s parameters (the dict under 'params').
      dtype: its computation dtype.
    """
    def cast(path, leaf):
        names = [getattr(entry, "key", None) for entry in path]
        if names[-1] != "kernel" or any(name in FLOAT32_LAYERS for name in names):
            return leaf
        return leaf.astype(dtype)

    return jax.tree_util.tree_map_with_path(cast, params)


class Conv1dBlock(nn.Module):
    """``mish(GroupNorm(conv_k(x)))``, 'same' padding: (B, T, C_in) -> (B, T, features)."""

    features: int
    kernel_size: int
    n_groups: int
    dtype: jnp.dtype = jnp.float32
    conv_impl: str = "xla"

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        pad = self.kernel_size // 2
        x = Conv1d(self.features, self.kernel_size, padding=(pad, pad), dtype=self.dtype, impl=self.conv_impl,
                   name="conv")(x)
        return jax.nn.mish(group_norm_by_count(self.n_groups, "norm")(x))


def split_film_init(other_fan_in: int):
    """LeCun-normal for the rows of a FiLM Dense that sees part of a concatenation: the variance
    1 / (fan_in + other_fan_in) that one Dense over the whole concatenation would have."""
    def init(key, shape, dtype=jnp.float32):
        scale = shape[0] / (shape[0] + other_fan_in)
        return nn.initializers.variance_scaling(scale, "fan_in", "truncated_normal")(key, shape, dtype)
    return init


class ConditionalResidualBlock1D(nn.Module):
    """FiLM residual block: (B, T, C_in), (B, E) step features [, (B, 2 features) condition term]
    -> (B, T, features); the FiLM is ``Dense(mish(step)) + condition_film``.

    ``condition_width`` (G) only sets the initialisation of the step rows (``split_film_init``).
    """

    features: int
    kernel_size: int
    n_groups: int
    dtype: jnp.dtype = jnp.float32
    condition_width: int = 0
    conv_impl: str = "xla"

    @nn.compact
    def __call__(self, x: jax.Array, step: jax.Array, condition_film: jax.Array | None = None) -> jax.Array:
        block = (self.features, self.kernel_size, self.n_groups, self.dtype, self.conv_impl)
        y = Conv1dBlock(*block, name="block0")(x)
        film = nn.Dense(2 * self.features, dtype=self.dtype, kernel_init=split_film_init(self.condition_width),
                        name="film")(jax.nn.mish(step)).astype(jnp.float32)
        if condition_film is not None:
            film = film + condition_film.astype(jnp.float32)
        scale, bias = jnp.split(film[:, None, :], 2, axis=-1)
        y = Conv1dBlock(*block, name="block1")(scale * y + bias)
        shortcut = x
        if x.shape[-1] != self.features:
            shortcut = Conv1d(self.features, 1, dtype=self.dtype, impl=self.conv_impl, name="shortcut")(x)
        return y + shortcut.astype(jnp.float32)


class ConditionalUnet1D(nn.Module):
    """(B, horizon, A) sample, (B,) or () time, (B, G) condition -> (B, horizon, A) float32.

    ``apply(params, sample, t, global_cond)`` does it all; for many steps on one condition,
    ``film = apply(params, global_cond, method=ConditionalUnet1D.condition)`` once, then
    ``apply(params, sample, t, conditioning=film)`` per step (the same result).

    Attributes:
      down_dims: widths of the levels; (512, 1024, 2048) by default, (256, 512, 1024) smaller.
      kernel_size: temporal kernel of the convolution blocks.
      n_groups: GroupNorm groups (every width must be a multiple).
      step_embed_dim: size of the sinusoidal step embedding and of its MLP's output.
      continuous_time_scale: float t in [0, 1] is embedded as t * scale; integer steps as they
        are (``embedding.py``).
      dtype: computation dtype (float32 or bfloat16).
      conv_impl: how the convolutions compute, "xla" or "matmul" (``conv1d.IMPLS``); the same
        parameters either way.
    """

    down_dims: Sequence[int] = (512, 1024, 2048)
    kernel_size: int = 5
    n_groups: int = 8
    step_embed_dim: int = 128
    continuous_time_scale: float = CONTINUOUS_TIME_SCALE
    dtype: jnp.dtype = jnp.float32
    conv_impl: str = "xla"

    @property
    def film_widths(self) -> tuple[int, ...]:
        """2 C of every residual block, in the order the blocks run (down, mid, up)."""
        down = [w for w in self.down_dims for _ in range(2)]
        mid = [self.down_dims[-1]] * 2
        up = [w for w in reversed(self.down_dims[:-1]) for _ in range(2)]
        return tuple(2 * w for w in down + mid + up)

    def setup(self):
        self.condition_film = nn.Dense(sum(self.film_widths), use_bias=False, dtype=self.dtype,
                                       kernel_init=split_film_init(self.step_embed_dim))

    def condition(self, global_cond: jax.Array) -> jax.Array:
        """mish(c) W_c of every block, concatenated: (B, G) -> (B, Σ 2 C_i) float32."""
        if global_cond.ndim != 2:
            raise ValueError(f"global_cond must have shape (B, G), got {global_cond.shape}")
        return self.condition_film(jax.nn.mish(global_cond.astype(jnp.float32))).astype(jnp.float32)

    @nn.compact
    def __call__(self, sample: jax.Array, timesteps: jax.Array, global_cond: jax.Array | None = None, *,
                 conditioning: jax.Array | None = None) -> jax.Array:
        batch = self._check(sample, timesteps, global_cond, conditioning)
        levels = len(self.down_dims)
        condition_width = 0  # for the initialisation, which always sees global_cond
        if global_cond is not None:
            condition_width = global_cond.shape[-1]
            conditioning = self.condition(global_cond)
        if conditioning is None:
            films = iter([None] * len(self.film_widths))
        else:
            films = iter(jnp.split(conditioning, np.cumsum(self.film_widths)[:-1], axis=-1))

        def residual(width, name):
            return ConditionalResidualBlock1D(width, self.kernel_size, self.n_groups, self.dtype,
                                              condition_width, self.conv_impl, name=name)

        timesteps = jnp.broadcast_to(jnp.asarray(timesteps), (batch,))
        step = StepEncoder(self.step_embed_dim, self.continuous_time_scale, self.dtype, name="step_encoder")(timesteps)
        step = step.astype(jnp.float32)

        x = sample.astype(jnp.float32)
        skips = []
        for level, width in enumerate(self.down_dims):
            x = residual(width, f"down{level}_res0")(x, step, next(films))
            x = residual(width, f"down{level}_res1")(x, step, next(films))
            if level > 0:
                skips.append(x)
            if level < levels - 1:
                x = Conv1d(width, 3, strides=2, padding=(1, 1), dtype=self.dtype, impl=self.conv_impl,
                           name=f"down{level}_downsample")(x)
        x = residual(self.down_dims[-1], "mid_res0")(x, step, next(films))
        x = residual(self.down_dims[-1], "mid_res1")(x, step, next(films))
        for level, width in enumerate(reversed(self.down_dims[:-1])):
            x = jnp.concatenate([x.astype(jnp.float32), skips.pop()], axis=-1)
            x = residual(width, f"up{level}_res0")(x, step, next(films))
            x = residual(width, f"up{level}_res1")(x, step, next(films))
            x = ConvTranspose1d(width, 4, strides=2, padding=(2, 2), dtype=self.dtype, impl=self.conv_impl,
                                name=f"up{level}_upsample")(x)
        x = Conv1dBlock(self.down_dims[0], self.kernel_size, self.n_groups, self.dtype, self.conv_impl,
                        name="final_block")(x)
        return Conv1d(sample.shape[-1], 1, dtype=jnp.float32, impl=self.conv_impl, name=FINAL_CONV)(x)

    def _check(self, sample, timesteps, global_cond, conditioning) -> int:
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
        if conditioning is not None:
            if global_cond is not None:
                raise ValueError("pass global_cond or its conditioning, not both")
            if conditioning.shape != (batch, sum(self.film_widths)):
                raise ValueError(f"conditioning must have shape ({batch}, {sum(self.film_widths)}) "
                                 f"(ConditionalUnet1D.condition), got {conditioning.shape}")
        return batch
