"""Open-loop error: the policy's executed actions on demonstration windows against the demonstration.

For every current frame t of the chosen demonstrations the policy sees the demonstration's own
observation window, cut exactly as training cuts it (``tfdp_jax.data.window_indices``: frames
t - n_obs + 1 .. t clipped to the episode; the trace views rendered open loop by the Dataset) and
returns its executed slice (``Policy.predict_action``, which centre-crops the images):

    â_{t+k},  k = 0 .. n_action_steps - 1,   compared with the demonstration's a_{t+k}
    (the same frames as training's action window at offsets n_obs - 1 .., clipped to the episode).

The error of a window is the mean over its executed steps of the position error,

    e_t = (1 / n_action) Σ_k |â_{t+k, xyz} - a_{t+k, xyz}|       (metres; reported in cm)

and the grip error (1 / n_action) Σ_k |â_{t+k, grip} - a_{t+k, grip}| is kept apart. Baselines
use the same formula with â replaced by a rule:

    hold   â_{t+k} = p_t, the current end-effector position, for every k
    nn     the executed slice of the training window nearest in ee_pos (``nearest.py``)

All windows go through ONE jitted function (``vmap`` over a fixed-size batch of windows, the
last batch padded), so the policy compiles once whatever the number of windows.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from tfdp_jax.data import Dataset, window_indices


def executed_frames(data, frames: np.ndarray, obs_steps: int, horizon: int,
                    n_action_steps: int) -> np.ndarray:
    """int32[N, n_action_steps], the frames of the executed slice of each window (clipped).

    ``data`` is anything with ``episode_start`` and ``episode_end`` per frame (a Dataset).
    """
    _, act = jax.vmap(lambda t: window_indices(data, t, obs_steps, horizon))(jnp.asarray(frames))
    return np.asarray(act[:, obs_steps - 1:obs_steps - 1 + n_action_steps])


def predict_windows(policy, params, dataset: Dataset, frames: np.ndarray, rng: jax.Array,
                    batch_size: int = 64,
                    on_batch: Callable[[int, int], None] | None = None) -> np.ndarray:
    """The policy's executed slice on the demonstration's window at each frame.

    Args:
      policy: a Policy (or any object with its ``config`` and ``predict_action``).
      params: its (EMA) parameters.
      dataset: the demonstrations, rendered with the policy's TraceRendering.
      frames: int[N] current frames (indices into the dataset's frames).
      rng: the sampler's root key; window i samples with ``split(rng, N)[i]`` whatever the batch.
      batch_size: windows per call of the compiled function.
      on_batch: called with (windows done, N) after each batch.

    Returns:
      float32[N, n_action_steps, A] in world units.
    """
    cfg = policy.config

    @jax.jit
    def batch(params, dataset, frames, keys):
        def one(t, key):
            obs, _ = window_indices(dataset, t, cfg.obs_steps, cfg.prediction_horizon)
            window = {stream: dataset.images[stream][obs] for stream in cfg.streams}
            window["ee_pos"] = dataset.ee_pos[obs]
            return policy.predict_action(params, window, key)
        return jax.vmap(one)(frames, keys)

    return map_windows(lambda f, k: batch(params, dataset, f, k), frames, rng, batch_size, on_batch)


def map_windows(batch_fn: Callable, frames: np.ndarray, rng: jax.Array, batch_size: int,
                on_batch: Callable[[int, int], None] | None = None):
    """``batch_fn(frames int32[b], keys (b, 2))`` (a compiled function of b windows) over all
    ``frames`` in batches of b = ``batch_size``, the last padded with the first frame, so that one
    program serves any N. Window i draws from ``split(rng, N)[i]`` whatever the batch;
    ``on_batch(done, N)`` is called after each batch.

    Returns:
      ``batch_fn``'s outputs (a pytree of [b, ...] arrays) joined into NumPy arrays [N, ...].
    """
    frames = np.asarray(frames, np.int32)
    num = len(frames)
    keys = jax.random.split(rng, num)
    padded = -(-num // batch_size) * batch_size
    frames = np.concatenate([frames, np.full(padded - num, frames[0], np.int32)])
    keys = jnp.concatenate([keys, jnp.repeat(keys[:1], padded - num, axis=0)])
    out = []
    for start in range(0, padded, batch_size):
        stop = start + batch_size
        out.append(jax.device_get(batch_fn(frames[start:stop], keys[start:stop])))
        if on_batch is not None:
            on_batch(min(stop, num), num)
    return jax.tree.map(lambda *parts: np.concatenate(parts)[:num], *out)


def position_error(predicted: np.ndarray, target: np.ndarray) -> np.ndarray:
    """float64[N]: mean over the executed steps of |predicted_xyz - target_xyz| (metres).

    Args:
      predicted: float[N, n_action_steps, >= 3] (or float[N, 3], held for every step).
      target: float[N, n_action_steps, >= 3].
    """
    predicted = np.asarray(predicted, np.float64)
    if predicted.ndim == 2:
        predicted = predicted[:, None]
    return np.linalg.norm(predicted[..., :3] - np.asarray(target, np.float64)[..., :3], axis=-1).mean(-1)


def grip_error(predicted: np.ndarray, target: np.ndarray) -> np.ndarray:
    """float64[N]: mean over the executed steps of |predicted_grip - target_grip| (action column 3)."""
    return np.abs(np.asarray(predicted, np.float64)[..., 3] - np.asarray(target, np.float64)[..., 3]).mean(-1)


def summarize(errors: dict[str, np.ndarray | None], labels: np.ndarray, stage_names,
              scale: float = 100.0) -> dict:
    """Mean and median error per stage and overall, times ``scale`` (100: metres -> cm).

    Args:
      errors: method -> float[N] per-window errors, or None for a method not available.
      labels: int[N] each window's stage (index into ``stage_names``).
      stage_names: the stages' names.
      scale: 100 for position errors in metres (reported in cm), 1 for grip errors.

    Returns:
      {'stages': {name: {'windows': n, method: {'mean', 'median'} or None}},
       'overall': the same over all windows}; a stage with no window has None for every method.
    """
    def row(mask):
        entry = {"windows": int(mask.sum())}
        for method, error in errors.items():
            if error is None or not mask.any():
                entry[method] = None
            else:
                entry[method] = {"mean": float(scale * error[mask].mean()),
                                 "median": float(scale * np.median(error[mask]))}
        return entry

    labels = np.asarray(labels)
    return {"stages": {name: row(labels == i) for i, name in enumerate(stage_names)},
            "overall": row(np.ones(len(labels), bool))}
