"""Denoising error per diffusion step: how precisely the trained epsilon network recovers a
demonstrated action chunk from a noised copy of it.

For the window at current frame t of a demonstration (its observations o and its action chunk
x0 = normalize(a_{t - n_obs + 1 .. t - n_obs + H}), cut as training cuts it) and a diffusion step
k of the K training steps:

    x_k     = sqrt(abar_k) x0 + sqrt(1 - abar_k) eps,      eps ~ N(0, I)
    eps_hat = network(o, x_k, k)
    x0_hat  = (x_k - sqrt(1 - abar_k) eps_hat) / sqrt(abar_k),  clipped to [-1, 1] where the
              sampler clips its x0 estimates (``clip_sample``)

and it reports the epsilon error mean((eps_hat - eps)^2) over the chunk (the training loss at
step k) and x0_hat's executed slice, a_{t .. t + n_action - 1}, in world units, for
``tfdp_jax.eval.open_loop.position_error`` against the demonstration. A sampler's result is
bounded by these one-step estimates, so they separate the network's precision from the
sampler's. The images are cropped as inference does (the centre crop) or, with
``random_crop``, as training does (each image its own uniformly placed crop); with crop fraction
1 the two are the same.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from tfdp_jax.data import Dataset, window_indices
from tfdp_jax.data.augment import center_crop, random_crop
from tfdp_jax.diffusion.forward_process import add_noise, predict_x0
from tfdp_jax.eval.open_loop import map_windows


def denoising_errors(policy, params, dataset: Dataset, frames: np.ndarray,
                     timesteps: Sequence[int], rng: jax.Array, *, random_crop_images: bool = False,
                     batch_size: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """The one-step denoising error of every window at every diffusion step.

    Args:
      policy: a Policy with an epsilon-predicting sampler (ddpm or ddim), or any object with its
        ``config``, ``normalizer``, ``sampler.schedule``, ``condition`` and ``denoiser``.
      params: its (EMA) parameters.
      dataset: the demonstrations, rendered with the policy's TraceRendering.
      frames: int[N] current frames (indices into the dataset's frames).
      timesteps: the diffusion steps k to measure, each in [0, K).
      rng: the root key; window i draws its noise (and crops) from ``split(rng, N)[i]``, the
        same noise at every k, whatever the batch.
      random_crop_images: crop as training does instead of the centre crop of inference.
      batch_size: windows per call of the compiled function.

    Returns:
      (epsilon MSE float32[N, S], x0_hat's executed slice float32[N, S, n_action_steps, A] in
      world units), S = len(timesteps).
    """
    cfg = policy.config
    if cfg.sampler == "flow":
        raise ValueError("flow matching predicts a velocity, not epsilon: the denoising error "
                         "per diffusion step needs a ddpm or ddim policy")
    num_train_steps = policy.sampler.schedule.num_steps
    steps = np.asarray(timesteps, np.int32)
    if steps.ndim != 1 or not len(steps) or steps.min() < 0 or steps.max() >= num_train_steps:
        raise ValueError(f"timesteps must be diffusion steps in 0-{num_train_steps - 1}, "
                         f"got {list(timesteps)}")
    first = cfg.obs_steps - 1

    @jax.jit
    def batch(params, dataset, frames, keys):
        def one(t, key):
            crop_key, noise_key = jax.random.split(key)
            obs, act = window_indices(dataset, t, cfg.obs_steps, cfg.prediction_horizon)
            stream_keys = jax.random.split(crop_key, len(cfg.streams))
            window = {}
            for stream_key, stream in zip(stream_keys, cfg.streams):
                images = dataset.images[stream][obs]
                window[stream] = (random_crop(stream_key, images, *cfg.crop_size)
                                  if random_crop_images else center_crop(images, *cfg.crop_size))[None]
            window["ee_pos"] = dataset.ee_pos[obs][None]
            conditioning = policy.condition(params, window)
            x0 = policy.normalizer.normalize_action(dataset.action[act])[None]
            eps = jax.random.normal(noise_key, x0.shape, x0.dtype)
            schedule = policy.sampler.schedule

            def at(k):
                k = jnp.full((1,), k, jnp.int32)
                x_k = add_noise(schedule, x0, eps, k)
                eps_hat = policy.denoiser(params, conditioning)(x_k, k)
                x0_hat = predict_x0(x_k, eps_hat, schedule.alphas_cumprod[k][:, None, None])
                if cfg.clip_sample:
                    x0_hat = jnp.clip(x0_hat, -1.0, 1.0)
                executed = policy.normalizer.unnormalize_action(x0_hat[0])[first:first + cfg.n_action_steps]
                return jnp.mean(jnp.square(eps_hat - eps)), executed

            return jax.vmap(at)(jnp.asarray(steps))
        return jax.vmap(one)(frames, keys)

    return map_windows(lambda f, k: batch(params, dataset, f, k), frames, rng, batch_size)
