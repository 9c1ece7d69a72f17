"""Training windows cut from the device-resident dataset inside ``jit``.

A window around a current frame t of an episode [s, e) holds, as Diffusion Policy does,

    observations  o_{t - n_obs + 1}, ..., o_t                     (n_obs_steps frames)
    actions       a_{t - n_obs + 1}, ..., a_{t - n_obs + horizon}  (horizon frames)

with indices clipped to [s, e - 1]: before the episode the first observation (and action) is
repeated, after it the last action is repeated. The current frame t is uniform over all N frames,
so episodes weigh by their length, like Diffusion Policy's uniform choice among windows (which
differs only in never making the last few frames current).

Images can be random-cropped (each image of the window its own offset, as Diffusion Policy's
crop randomiser does for every frame), so the window's images are (crop_h, crop_w).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from tfdp_jax.data.dataset import Dataset
from tfdp_jax.data.augment import random_crop


def window_indices(dataset: Dataset, t: jax.Array, n_obs_steps: int, horizon: int):
    """The clipped frame indices (int32[n_obs_steps], int32[horizon]) of the window at frame t."""
    first = t - (n_obs_steps - 1)
    start, end = dataset.episode_start[t], dataset.episode_end[t] - 1
    obs = jnp.clip(first + jnp.arange(n_obs_steps), start, end)
    act = jnp.clip(first + jnp.arange(horizon), start, end)
    return obs, act


def sample_window(dataset: Dataset, rng: jax.Array, n_obs_steps: int, horizon: int,
                  crop_size: tuple[int, int] | None = None) -> dict[str, jax.Array]:
    """One training window drawn with one key.

    Args:
      dataset: the device-resident dataset.
      rng: a PRNG key; the window (frame and crops) is a function of it alone.
      n_obs_steps, horizon: the window's lengths (static).
      crop_size: (crop_h, crop_w) of a random crop of every image, or None for no crop.

    Returns:
      {stream: uint8[n_obs_steps, h, w, 3] for every image stream of the dataset,
       'ee_pos': float32[n_obs_steps, 3], 'action': float32[horizon, A]}.
    """
    frame_key, crop_key = jax.random.split(rng)
    t = jax.random.randint(frame_key, (), 0, dataset.num_frames)
    obs, act = window_indices(dataset, t, n_obs_steps, horizon)
    window = {name: images[obs] for name, images in dataset.images.items()}
    if crop_size is not None:
        keys = jax.random.split(crop_key, len(window))
        window = {name: random_crop(key, images, *crop_size)
                  for key, (name, images) in zip(keys, sorted(window.items()))}
    window["ee_pos"] = dataset.ee_pos[obs]
    window["action"] = dataset.action[act]
    return window


def sample_windows(dataset: Dataset, keys: jax.Array, n_obs_steps: int, horizon: int,
                   crop_size: tuple[int, int] | None = None) -> dict[str, jax.Array]:
    """One independent window per key: ``sample_window`` vmapped over ``keys`` (a batch of B
    PRNG keys), so that a window depends on its own key alone (the training step derives each
    example's key from the global example index, whatever the device split).

    Returns the window dict with a leading batch axis B on every entry.
    """
    if n_obs_steps < 1 or horizon < n_obs_steps:
        raise ValueError(f"need horizon >= n_obs_steps >= 1, got n_obs_steps={n_obs_steps}, "
                         f"horizon={horizon}")
    return jax.vmap(lambda key: sample_window(dataset, key, n_obs_steps, horizon, crop_size))(keys)
