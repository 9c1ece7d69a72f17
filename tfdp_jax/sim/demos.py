"""Expert demonstrations: batched scripted rollouts in MJX, written in the episode format.

An episode is recorded step by step: at control step ``t`` the observation ``o_t`` (three camera
images and the TCP position) is taken, the expert's action ``a_t`` is applied, and the env steps.
A batch of episodes is one jitted ``vmap`` of a ``lax.scan`` over ``env.max_steps`` steps; each
episode is then cut to the expert's own length (``ceil(plan.duration)`` steps) and kept only if
it succeeded. Files: ``episode_NNN.npz`` with ``global``, ``side``, ``wrist`` (T, H, W, 3) uint8,
``ee_pos`` (T, 3) float32, ``action`` (T, 4) float32, ``camera_K`` (3, 3) and ``camera_T_cw``
(4, 4) of the global camera; ``meta.json`` with the task, control rate, image size, action
layout, seed, the attempted / succeeded counts, ``task_config`` (every field of the task's
configuration, ``config_record``, so that a cache can tell demonstrations of another task design
apart), and ``reset_keys``: the PRNG key each episode's scene was reset from
(``episode_reset_key``), so that a policy can be evaluated from the initial states of its own
demonstrations (``experiments.evaluate --demos``).
"""

import dataclasses
import json
import math
import os
import time
from typing import Callable, Optional

import jax
import jax.numpy as jnp
import numpy as np

from tfdp_jax.data.episode import EPISODE_NAME, save_episode
from tfdp_jax.sim import expert
from tfdp_jax.sim.env import Env, State


def config_record(config) -> dict:
    """A task configuration as ``meta.json`` stores it (tuples as lists): comparable with a record
    read back from a file."""
    return json.loads(json.dumps(dataclasses.asdict(config)))


def plan_actions(plan: expert.Plan, steps: int) -> jax.Array:
    """float32[steps, 4], the plan's action at control steps 0..steps-1."""
    return jax.vmap(lambda t: expert.action(plan, t))(jnp.arange(steps))


def rollout(env: Env, state: State, actions: jax.Array, render: bool = True):
    """Steps ``env`` through ``actions`` (T, 4), recording what a policy would see.

    Returns:
      final: the State after T steps.
      trajectory: dict of per-step arrays (leading axis T): ``ee_pos`` (3,) and, if ``render``,
        ``global`` / ``side`` / ``wrist`` (H, W, 3) uint8, all observed *before* the step's action;
        ``action`` (4,) as given; ``success``, ``failed``, ``stage``, ``event_count`` after it.
    """

    def step(s: State, action):
        record = env.observe(s) if render else {"ee_pos": env.tcp_pos(s)}
        s = env.step(s, action)
        record.update(action=action, success=s.success, failed=s.failed, stage=s.stage,
                      event_count=s.event_count)
        return s, record

    return jax.lax.scan(step, state, actions)


def outcome(state: State) -> dict:
    """What a jitted rollout returns of its final ``state``: ``success``, ``failed``, ``stage``,
    ``events``, ``event_count``, ``t``, ``metrics`` and the physics' ``qpos`` and ``qvel``.

    Returning the whole State also returns MJX's contact and constraint arrays; XLA:CPU then keeps
    them in the scan's carry, which made a drawers episode about 10x slower on the 2-core machine.
    """
    fields = {name: getattr(state, name)
              for name in ("success", "failed", "stage", "events", "event_count", "t", "metrics")}
    return dict(fields, qpos=state.data.qpos, qvel=state.data.qvel)


def episode_reset_key(rng: jax.Array) -> jax.Array:
    """The key ``expert_episode(env, rng)`` resets the env with (the other half plans)."""
    return jax.random.split(rng)[0]


def expert_episode(env: Env, rng: jax.Array, render: bool = True):
    """One scripted episode of ``env.max_steps`` steps: ``(outcome, trajectory, plan, camera)``.

    ``outcome`` is ``outcome(final state)``; ``camera`` is the global camera at reset (it is fixed
    in the world).
    """
    k_reset, k_plan = episode_reset_key(rng), jax.random.split(rng)[1]
    state = env.reset(k_reset)
    plan = env.expert_plan(state, k_plan)
    final, trajectory = rollout(env, state, plan_actions(plan, env.max_steps), render)
    return outcome(final), trajectory, plan, env.camera(state, "global")


def default_batch_size() -> int:
    """Episodes per collection rollout: 32 on an accelerator, where batching is nearly free, so
    the paper's 30 demonstrations are one compiled call; 1 on the CPU, where the vmapped physics
    (``mjx.kinematics`` under ``vmap``) costs far more per env-step than a single env's (the
    timings of both are in ``benchmarks/RESULTS.md``)."""
    return 1 if jax.default_backend() == "cpu" else 32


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
    from tfdp_jax.sim import make_env

    batch_size = batch_size or default_batch_size()
    if episodes < 1 or batch_size < 1:
        raise ValueError(f"episodes and batch_size must be >= 1, got {episodes} and {batch_size}")
    env = make_env(task, image_size=image_size, **env_options)
    max_attempts = max_attempts or 2 * episodes + batch_size
    os.makedirs(out_dir, exist_ok=True)
    run_batch = jax.jit(jax.vmap(lambda rng: expert_episode(env, rng, render=True)))
    root = jax.random.PRNGKey(seed)
    attempted = succeeded = batch = 0
    reset_keys = []
    start = time.time()
    while succeeded < episodes and attempted < max_attempts:
        keys = jax.random.split(jax.random.fold_in(root, batch), batch_size)
        final, traj, plan, camera = jax.device_get(run_batch(keys))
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
            reset_keys.append(np.asarray(episode_reset_key(keys[i])).tolist())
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
    with open(os.path.join(out_dir, "meta.json"), "w") as f:
        json.dump(meta, f, indent=2)
    remove_stale_episodes(out_dir, succeeded)
    return meta


def remove_stale_episodes(out_dir: str, count: int) -> None:
    """Deletes ``episode_NNN.npz`` files with NNN >= count: left by an earlier collection into the
    same folder, they are not described by the new ``meta.json``."""
    for name in os.listdir(out_dir):
        match = EPISODE_NAME.match(name)
        if match and int(match.group(1)) >= count:
            os.remove(os.path.join(out_dir, name))
