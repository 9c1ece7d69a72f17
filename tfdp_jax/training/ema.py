"""Exponential moving average of the weights with Diffusion Policy's warm-up.

After optimiser update number n (n = 0 for the first), with k = max(0, n - update_after - 1),

    decay(n) = 0                                              if k = 0,
             = clip(1 - (1 + k / inv_gamma)^(-power), min_decay, max_decay)   otherwise,
    ema     <- decay · ema + (1 - decay) · params,

so the EMA starts as a copy of the weights and its memory grows like k^power (power 0.75 reaches
0.999 after ~10k steps, and is capped at 0.9999).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from tfdp_jax.training.config import TrainConfig


def ema_decay(update: jax.Array, config: TrainConfig) -> jax.Array:
    """decay(n) for update number ``update`` (an int32 scalar); ``config`` is a TrainConfig or its
    numbers as arrays (``state.Hyperparameters``)."""
    k = jnp.maximum(update - config.ema_update_after_step - 1, 0).astype(jnp.float32)
    value = 1.0 - (1.0 + k / config.ema_inv_gamma) ** (-config.ema_power)
    value = jnp.clip(value, config.ema_min_decay, config.ema_max_decay)
    return jnp.where(k > 0, value, 0.0)


def ema_update(ema_params, params, decay: jax.Array):
    """decay · ema + (1 - decay) · params, leaf by leaf."""
    return jax.tree.map(lambda e, p: decay * e + (1.0 - decay) * p, ema_params, params)
