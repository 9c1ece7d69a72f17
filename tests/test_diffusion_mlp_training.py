"""A small MLP trained with each sampler's `loss` learns both modes of a 1-D Gaussian mixture.

Data: x0 ~ 0.5 N(-0.5, 0.1^2) + 0.5 N(0.5, 0.1^2). One epsilon model is trained with the DDPM
loss and sampled by DDPM (100 steps) and DDIM (10 steps); one velocity model is trained with the
flow-matching loss and sampled by Euler (10 steps).
"""

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from tfdp_jax.diffusion import make_sampler

TRAIN_STEPS = 2000
BATCH = 256


class TimeConditionedMLP(nn.Module):
    """(x (B, 1), time in [0, 1] (B,)) -> (B, 1), with sinusoidal features of the time."""

    @nn.compact
    def __call__(self, x, time):
        phases = time[:, None] * jnp.pi * jnp.arange(1, 9, dtype=jnp.float32)
        h = jnp.concatenate([x, jnp.sin(phases), jnp.cos(phases)], axis=-1)
        for _ in range(3):
            h = nn.silu(nn.Dense(64)(h))
        return nn.Dense(1)(h)


def mixture_data(rng, batch):
    mode_key, noise_key = jax.random.split(rng)
    centres = jnp.where(jax.random.bernoulli(mode_key, 0.5, (batch, 1)), 0.5, -0.5)
    return centres + 0.1 * jax.random.normal(noise_key, (batch, 1))


def train(sampler, time_scale, seed=0):
    """Adam on sampler.loss for TRAIN_STEPS steps in one jitted scan; returns the denoiser."""
    model = TimeConditionedMLP()
    params = model.init(jax.random.key(seed), jnp.zeros((1, 1)), jnp.zeros((1,)))
    optimizer = optax.adam(3e-3)

    def loss_fn(params, rng):
        data_key, loss_key = jax.random.split(rng)
        denoise_fn = lambda x, t: model.apply(params, x, t * time_scale)
        return sampler.loss(denoise_fn, loss_key, mixture_data(data_key, BATCH))

    def step(carry, rng):
        params, opt_state = carry
        grads = jax.grad(loss_fn)(params, rng)
        updates, opt_state = optimizer.update(grads, opt_state, params)
        return (optax.apply_updates(params, updates), opt_state), None

    keys = jax.random.split(jax.random.key(seed + 1), TRAIN_STEPS)
    (params, _), _ = jax.jit(lambda p: jax.lax.scan(step, (p, optimizer.init(p)), keys))(params)
    return lambda x, t: model.apply(params, x, t * time_scale)


@pytest.fixture(scope="module")
def epsilon_model():
    return train(make_sampler("ddpm"), time_scale=1.0 / 100)


@pytest.fixture(scope="module")
def velocity_model():
    return train(make_sampler("flow"), time_scale=1.0)


def assert_both_modes(samples):
    x = np.asarray(samples).ravel()
    upper = x > 0
    assert 0.25 <= upper.mean() <= 0.75, f"mode split {upper.mean():.3f}"
    assert abs(x[upper].mean() - 0.5) < 0.1 and abs(x[~upper].mean() + 0.5) < 0.1


@pytest.mark.parametrize("kind", ["ddpm", "ddim"])
def test_trained_epsilon_model_samples_both_modes(epsilon_model, kind):
    sampler = make_sampler(kind)
    sample = jax.jit(lambda rng: sampler.sample(epsilon_model, rng, (2048, 1)))
    assert_both_modes(sample(jax.random.key(2)))


def test_trained_velocity_model_samples_both_modes(velocity_model):
    sampler = make_sampler("flow")
    sample = jax.jit(lambda rng: sampler.sample(velocity_model, rng, (2048, 1)))
    assert_both_modes(sample(jax.random.key(3)))
