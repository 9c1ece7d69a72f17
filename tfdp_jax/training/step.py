"""One training step, data-parallel under ``jax.pmap``, sampling its own batch on the device.

With D devices and a global batch B (B / D per device), device d takes the global example
indices i = d·B/D, ..., (d + 1)·B/D - 1, and example i of step s draws everything from

    key(s, i) = fold_in(fold_in(rng, s), i)  ->  (window key: frame + crops, noise key),

so the global batch, its augmentation and its noise depend on (seed, step, i) only. Each device
averages its examples' losses, and ``lax.pmean`` averages gradients and metrics over devices;
equal shards make that the global-batch mean, so D devices reproduce one device up to the order
of float reductions.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from tfdp_jax.data import Dataset, sample_windows
from tfdp_jax.policy import Normalizer, Policy, PolicyConfig
from tfdp_jax.training.ema import ema_decay, ema_update
from tfdp_jax.training.state import Hyperparameters, TrainState, learning_rate_schedule, make_optimizer

AXIS = "batch"


def replicate(tree, devices):
    """One copy of every leaf per device, stacked on a new leading device axis (pmap's layout).

    Each device receives its own copy straight from the source (no host-side stacking), as
    (D, ...) arrays sharded over a one-axis mesh of ``devices``.
    """
    sharding = NamedSharding(Mesh(np.asarray(devices), (AXIS,)), PartitionSpec(AXIS))

    def one(leaf):
        leaf = jnp.asarray(leaf)
        copies = [jax.device_put(leaf[None], device) for device in devices]
        return jax.make_array_from_single_device_arrays((len(devices),) + leaf.shape, sharding, copies)

    return jax.tree.map(one, tree)


def example_keys(rng: jax.Array, step: jax.Array, indices: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(window keys, noise keys), each (n, 2), of global examples ``indices`` at ``step``."""
    step_key = jax.random.fold_in(rng, step)
    keys = jax.vmap(lambda i: jax.random.split(jax.random.fold_in(step_key, i)))(indices)
    return keys[:, 0], keys[:, 1]


def make_train_step(policy_config: PolicyConfig, action_dim: int, batch_size: int,
                    devices: Sequence[jax.Device]):
    """The step ``(state, dataset, normalizer, hyperparameters) -> (state, metrics)`` pmapped over
    ``devices``, for a global batch of ``batch_size``.

    All four arguments carry a leading device axis (``replicate(x, devices)``); the state is
    donated. The normaliser and the optimiser's and EMA's numbers (``Hyperparameters.of(config)``)
    are arguments, not constants, so one compiled step serves any dataset of the same shapes and
    any learning rate, schedule length, warm-up or EMA setting: the step is cached on the policy's
    (hashable) configuration, the batch and the devices. Metrics ('loss', 'grad_norm',
    'learning_rate', 'ema_decay') are float32 scalars per device, equal on all devices.
    """
    if batch_size % len(devices):
        raise ValueError(f"batch_size must be a multiple of the {len(devices)} devices, got "
                         f"{batch_size}")
    return _pmapped_step(policy_config, action_dim, batch_size, tuple(devices))


@functools.lru_cache(maxsize=16)
def _pmapped_step(policy_config: PolicyConfig, action_dim: int, batch_size: int, devices):
    per_device = batch_size // len(devices)
    cfg = policy_config

    def step(state: TrainState, dataset: Dataset, normalizer: Normalizer, hyper: Hyperparameters):
        policy = Policy(normalizer=normalizer, config=cfg, action_dim=action_dim)
        first = jax.lax.axis_index(AXIS) * per_device
        window_keys, noise_keys = example_keys(state.rng, state.step,
                                               first + jnp.arange(per_device))
        window = sample_windows(dataset, window_keys, cfg.obs_steps, cfg.prediction_horizon,
                                cfg.crop_size)

        def loss_fn(params):
            return jnp.mean(policy.loss_per_example(params, window, noise_keys))

        loss, grads = jax.value_and_grad(loss_fn)(state.params)
        grads, loss = jax.lax.pmean((grads, loss), AXIS)
        updates, opt_state = make_optimizer(hyper).update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        decay = ema_decay(state.step, hyper)
        metrics = {"loss": loss, "grad_norm": optax.tree.norm(grads),
                   "learning_rate": learning_rate_schedule(hyper)(state.step), "ema_decay": decay}
        return state.replace(step=state.step + 1, params=params,
                             ema_params=ema_update(state.ema_params, params, decay),
                             opt_state=opt_state), metrics

    return jax.pmap(step, axis_name=AXIS, donate_argnums=0, devices=devices)
