"""A small multilayer perceptron (e.g. for the end-effector position)."""

from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp


class MLP(nn.Module):
    """``Dense -> relu -> ... -> Dense`` with the given widths: (..., D) -> (..., widths[-1]).

    The last layer has no activation. Computes in ``dtype``; parameters and output are float32.
    """

    widths: Sequence[int] = (64, 64)
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for i, width in enumerate(self.widths):
            x = nn.Dense(width, dtype=self.dtype, name=f"dense{i}")(x)
            if i < len(self.widths) - 1:
                x = nn.relu(x)
        return x.astype(jnp.float32)
