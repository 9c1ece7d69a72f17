"""The training state pytree and the optimiser."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import struct

from tfdp_jax.policy import Policy
from tfdp_jax.training.config import TrainConfig


@struct.dataclass
class TrainState:
    """Everything a run needs to continue exactly.

    Attributes:
      step: int32[] optimiser updates done.
      params: the network's parameters.
      ema_params: their exponential moving average (used for inference).
      opt_state: AdamW's state.
      rng: the run's base key (uint32[2]); step s, example i draw from
        fold_in(fold_in(rng, s), i), so it never changes.
    """

    step: jax.Array
    params: Any
    ema_params: Any
    opt_state: Any
    rng: jax.Array


def learning_rate_schedule(config: TrainConfig) -> optax.Schedule:
    """Linear warm-up from 0 over ``warmup_steps``, then cosine decay to 0 at ``num_steps``."""
    return optax.warmup_cosine_decay_schedule(
        init_value=0.0, peak_value=config.learning_rate, warmup_steps=config.warmup_steps,
        decay_steps=max(config.num_steps, config.warmup_steps + 1), end_value=0.0)


def make_optimizer(config: TrainConfig) -> optax.GradientTransformation:
    """AdamW (the paper's) on the warm-up + cosine schedule."""
    return optax.adamw(learning_rate_schedule(config), b1=config.adam_b1, b2=config.adam_b2,
                       eps=config.adam_eps, weight_decay=config.weight_decay)


def create_train_state(policy: Policy, config: TrainConfig) -> TrainState:
    """Fresh parameters (from ``config.seed``), their EMA copy and the optimiser state, at step 0."""
    return train_state_initializer(policy, config)(jax.random.PRNGKey(config.seed))


def train_state_initializer(policy: Policy, config: TrainConfig):
    """The jitted ``create(key: uint32[2]) -> TrainState`` behind ``create_train_state``.

    The seed's key is the program's argument rather than a constant in it, so that runs which
    differ only in their seed (or in the optimiser's hyperparameters, which initialisation does
    not read) compile one XLA program, which the persistent compilation cache then shares.
    """
    @jax.jit
    def create(key: jax.Array) -> TrainState:
        init_key, rng = jax.random.split(key)
        params = policy.init(init_key)
        return TrainState(step=jnp.zeros((), jnp.int32), params=params,
                          ema_params=jax.tree.map(jnp.copy, params),
                          opt_state=make_optimizer(config).init(params), rng=rng)
    return create
