"""The forward (noising) process shared by DDPM and DDIM, and their common training loss
(``EpsilonTraining``, the methods both samplers inherit).

Convention: at step t in [0, K - 1],
    x_t = sqrt(abar_t) x0 + sqrt(1 - abar_t) eps,   eps ~ N(0, I),
and the denoiser predicts eps: `denoise_fn(x_t, t) -> eps_hat`, with t int32 of shape (B,).
"""

from typing import Callable

import jax
import jax.numpy as jnp

from tfdp_jax.diffusion.batch_shapes import check_batch, mean_per_example, per_example
from tfdp_jax.diffusion.schedules import NoiseSchedule

DenoiseFn = Callable[[jax.Array, jax.Array], jax.Array]  # (x_t (B, ...), t (B,) int32) -> eps


def add_noise(
    schedule: NoiseSchedule, x0: jax.Array, noise: jax.Array, t: jax.Array
) -> jax.Array:
    """x_t = sqrt(abar_t) x0 + sqrt(1 - abar_t) noise, for x0, noise (B, ...) and t (B,) int."""
    abar = per_example(schedule.alphas_cumprod[t], x0)
    return jnp.sqrt(abar) * x0 + jnp.sqrt(1.0 - abar) * noise


def predict_x0(x_t: jax.Array, eps: jax.Array, abar_t: jax.Array) -> jax.Array:
    """Inverts the forward process: x0_hat = (x_t - sqrt(1 - abar_t) eps) / sqrt(abar_t)."""
    return (x_t - jnp.sqrt(1.0 - abar_t) * eps) / jnp.sqrt(abar_t)


def epsilon_loss_per_example(
    schedule: NoiseSchedule, denoise_fn: DenoiseFn, rng: jax.Array, x0: jax.Array
) -> jax.Array:
    """Per-example epsilon-prediction error, (B, ...) -> (B,).

    t ~ U{0, ..., K - 1} and eps ~ N(0, I) independently per example; the error of example b is
    the mean over its elements of (denoise_fn(x_t, t) - eps)^2.
    """
    check_batch(x0)
    step_key, noise_key = jax.random.split(rng)
    t = jax.random.randint(step_key, (x0.shape[0],), 0, schedule.num_steps, dtype=jnp.int32)
    noise = jax.random.normal(noise_key, x0.shape, x0.dtype)
    prediction = denoise_fn(add_noise(schedule, x0, noise, t), t)
    return mean_per_example(jnp.square(prediction - noise))


class EpsilonTraining:
    """The training side shared by DDPM and DDIM: subclasses hold a ``schedule`` (NoiseSchedule)."""

    schedule: NoiseSchedule

    @property
    def num_train_steps(self) -> int:
        return self.schedule.num_steps

    def loss_per_example(self, denoise_fn: DenoiseFn, rng: jax.Array, x0: jax.Array) -> jax.Array:
        """Epsilon-prediction error of each example, (B, ...) -> (B,); see `forward_process`."""
        return epsilon_loss_per_example(self.schedule, denoise_fn, rng, x0)

    def loss(self, denoise_fn: DenoiseFn, rng: jax.Array, x0: jax.Array) -> jax.Array:
        """Mean squared error of the epsilon prediction over the batch: a scalar."""
        return jnp.mean(self.loss_per_example(denoise_fn, rng, x0))
