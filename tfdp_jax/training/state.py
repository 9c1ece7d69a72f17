"""The training state pytree and the optimiser."""

from __future__ import annotations

import functools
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
    """Fresh parameters (from ``config.seed``), their EMA copy and the optimiser state, at step 0.

    Two compiled programs, neither holding the seed (an argument of each): the policy's
    initialisation (``Policy.init``, shared by every run and test of the same network) and the
    state around the parameters (``initial_state``), which no optimiser hyperparameter enters.
    """
    init_key, rng = jax.random.split(jax.random.PRNGKey(config.seed))
    return initial_state(policy.init(init_key), rng, config)


@functools.partial(jax.jit, static_argnums=2)
def initial_state(params, rng: jax.Array, config: TrainConfig) -> TrainState:
    """The TrainState at step 0 around ``params``: an EMA copy and AdamW's initial state (its
    moments at zero; the optimiser's hyperparameters do not enter, so configurations that differ
    in them compile one program)."""
    return TrainState(step=jnp.zeros((), jnp.int32), params=params, ema_params=jax.tree.map(jnp.copy, params),
                      opt_state=make_optimizer(config).init(params), rng=rng)
