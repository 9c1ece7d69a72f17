"""The training state pytree and the optimiser."""

from __future__ import annotations

import dataclasses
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


@struct.dataclass
class Hyperparameters:
    """The optimiser's and the EMA's numbers as scalar arrays: an argument of the compiled train
    step, not constants inside it, so runs that differ only in them (a learning-rate or epoch
    sweep, another seed) share one XLA program and the persistent cache's entry.

    Each field is the ``TrainConfig`` field of the same name (float32; int32 for step counts).
    """

    learning_rate: jax.Array
    adam_b1: jax.Array
    adam_b2: jax.Array
    adam_eps: jax.Array
    weight_decay: jax.Array
    warmup_steps: jax.Array
    num_steps: jax.Array
    ema_power: jax.Array
    ema_max_decay: jax.Array
    ema_inv_gamma: jax.Array
    ema_min_decay: jax.Array
    ema_update_after_step: jax.Array

    @classmethod
    def of(cls, config: TrainConfig) -> "Hyperparameters":
        """``config``'s values as arrays (float32; int32 for the step counts)."""
        def array(name):
            value = getattr(config, name)
            return jnp.asarray(value, jnp.int32 if "step" in name else jnp.float32)
        return cls(**{f.name: array(f.name) for f in dataclasses.fields(cls)})


def learning_rate_schedule(config: TrainConfig | Hyperparameters) -> optax.Schedule:
    """lr(s): linear warm-up from 0 over W = ``warmup_steps``, then cosine decay to 0 at
    N = ``num_steps``:

        lr(s) = peak · s / W                              for s < W,
              = peak · (1 + cos(π · min((s - W) / max(N - W, 1), 1))) / 2   otherwise,

    with peak = ``learning_rate``; the numbers may be arrays (``Hyperparameters``).
    """
    def schedule(step):
        s = jnp.asarray(step, jnp.float32)
        warmup = jnp.asarray(config.warmup_steps, jnp.float32)
        decay = jnp.maximum(jnp.asarray(config.num_steps, jnp.float32) - warmup, 1.0)
        cosine = 0.5 * config.learning_rate * (1.0 + jnp.cos(jnp.pi * jnp.clip((s - warmup) / decay, 0.0, 1.0)))
        return jnp.where(s < warmup, config.learning_rate * s / jnp.maximum(warmup, 1.0), cosine)
    return schedule


def make_optimizer(config: TrainConfig | Hyperparameters) -> optax.GradientTransformation:
    """AdamW (the paper's) on the warm-up + cosine schedule. Its state's structure does not
    depend on the numbers, so ``initial_state`` builds it from the TrainConfig and the step
    updates it with the same numbers as arrays."""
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
