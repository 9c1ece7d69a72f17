"""Expert demonstrations -> a dataset folder in the episode format (``tfdp_jax.data.episode``).

``collect_demos`` rolls the task's scripted expert out in batches (``tfdp_jax.sim.demos``) and
keeps the successful episodes: ``episode_NNN.npz`` with ``global``, ``side``, ``wrist``
(T, H, W, 3) uint8, ``ee_pos`` (T, 3) float32, ``action`` (T, 4) float32, ``camera_K`` (3, 3) and
``camera_T_cw`` (4, 4) of the global camera; ``meta.json`` with the task, control rate, image size,
action layout, seed, the attempted / succeeded counts, ``task_config`` (every field of the task's
configuration, ``config_record``, so that a cache can tell demonstrations of another task design
apart), and ``reset_keys``: the PRNG key each episode's scene was reset from
(``episode_reset_key``), so that a policy can be evaluated from the initial states of its own
demonstrations (``experiments.evaluate --demos``). Both go through the format's one writer
(``save_episode``, ``save_meta``): validated and atomic.
"""

import contextlib
import math
import os
import time
from typing import Callable, Optional

import jax
import numpy as np

from tfdp_jax.data.episode import EPISODE_NAME, save_episode, save_meta
from tfdp_jax.sim import make_env
from tfdp_jax.sim.demos import config_record, default_batch_size, episode_reset_key, expert_episodes


def collect_demos(
    task: str,
    episodes: int,
    out_dir: str,
    seed: int = 0,
    image_size: int = 128,
    batch_size: Optional[int] = None,
    max_attempts: Optional[int] = None,
    progress: Optional[Callable[[dict], None]] = None,
    **env_options,
) -> dict:
    """Rolls out the task's expert in batches until ``episodes`` successful demos are written.

    Args:
      task: a name of ``tfdp_jax.sim.TASKS``.
      episodes: successful episodes to write (``episode_000.npz`` ..).
      out_dir: the dataset folder (created).
      seed: PRNG seed; batch ``b`` uses ``fold_in(PRNGKey(seed), b)``.
      image_size: camera image side (pixels).
      batch_size: episodes per jitted, vmapped rollout (default ``default_batch_size()``).
      max_attempts: stop after this many rollouts (default 2 * episodes + batch_size).
      progress: called after each batch with dict(batch, attempted, succeeded, elapsed_s, eta_s).
      **env_options: passed to ``make_env``.

    Returns:
      The ``meta.json`` contents.
    """
    batch_size = batch_size or default_batch_size()
    if episodes < 1 or batch_size < 1:
        raise ValueError(f"episodes and batch_size must be >= 1, got {episodes} and {batch_size}")
    env = make_env(task, image_size=image_size, **env_options)
    max_attempts = max_attempts or 2 * episodes + batch_size
    os.makedirs(out_dir, exist_ok=True)
    # meta.json, written last, marks a complete collection: an earlier one's must not describe
    # the mix of its episodes and ours that an interrupt would leave
    with contextlib.suppress(FileNotFoundError):
        os.remove(os.path.join(out_dir, "meta.json"))
    root = jax.random.PRNGKey(seed)
    attempted = succeeded = batch = 0
    reset_keys = []
    start = time.time()
    while succeeded < episodes and attempted < max_attempts:
        keys = jax.random.split(jax.random.fold_in(root, batch), batch_size)
        final, traj, plan, camera = jax.device_get(expert_episodes(env, keys))
        batch_reset_keys = np.asarray(jax.vmap(episode_reset_key)(keys))
        for i in range(batch_size):
            if succeeded >= episodes:
                break
            attempted += 1
            if not final["success"][i]:
                continue
            length = min(int(math.ceil(float(plan.ends[i, -1]))), env.max_steps)
            arrays = {name: traj[name][i, :length] for name in env.camera_names}
            arrays.update(
                ee_pos=traj["ee_pos"][i, :length].astype(np.float32),
                action=traj["action"][i, :length].astype(np.float32),
                camera_K=np.asarray(camera.K[i], np.float32),
                camera_T_cw=np.asarray(camera.T_cw[i], np.float32),
            )
            save_episode(os.path.join(out_dir, f"episode_{succeeded:03d}.npz"), arrays,
                         compressed=False)
            reset_keys.append(batch_reset_keys[i].tolist())
            succeeded += 1
        batch += 1
        if progress is not None:
            elapsed = time.time() - start
            rate = max(succeeded, 1) / elapsed
            progress(dict(batch=batch, attempted=attempted, succeeded=succeeded, elapsed_s=elapsed,
                          eta_s=max(episodes - succeeded, 0) / rate))
    meta = dict(
        task=task,
        control_hz=1.0 / env.control_dt,
        image_size=env.image_size,
        action_layout=list(env.action_layout),
        cameras=list(env.camera_names),
        seed=seed,
        attempted=attempted,
        succeeded=succeeded,
        task_config=config_record(env.config),
        reset_keys=reset_keys,
    )
    save_meta(out_dir, meta)
    remove_stale_episodes(out_dir, succeeded)
    return meta


def remove_stale_episodes(out_dir: str, count: int) -> None:
    """Deletes ``episode_NNN.npz`` files with NNN >= count: left by an earlier collection into the
    same folder, they are not described by the new ``meta.json``."""
    for name in os.listdir(out_dir):
        match = EPISODE_NAME.match(name)
        if match and int(match.group(1)) >= count:
            os.remove(os.path.join(out_dir, name))
