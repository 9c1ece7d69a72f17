"""Expert demonstrations: batched scripted rollouts in MJX (``tfdp_jax.data.collect`` writes them).

An episode is recorded step by step: at control step ``t`` the observation ``o_t`` (three camera
images and the TCP position) is taken, the expert's action ``a_t`` is applied, and the env steps.
A batch of episodes is reset and planned in one jitted call and rolled out in another, a ``vmap``
of a ``lax.scan`` over ``env.max_steps`` steps (``recorded_rollout``); each episode is then cut
to the expert's own length (``ceil(plan.ends[-1])`` steps, when it reaches its last waypoint) and kept only if it succeeded
(``tfdp_jax.data.collect.collect_demos`` writes the kept ones as a dataset).
"""

import dataclasses
import functools
import json

import jax
import jax.numpy as jnp

from tfdp_jax.sim import compiling, expert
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
    """The key an expert episode of ``rng`` resets the env with (the other half plans)."""
    return jax.random.split(rng)[0]


def expert_start(env: Env, rng: jax.Array) -> tuple[State, expert.Plan]:
    """The reset state of episode ``rng`` (from ``episode_reset_key(rng)``) and the expert's plan
    for it (from the key's other half)."""
    state = env.reset(episode_reset_key(rng))
    return state, env.expert_plan(state, jax.random.split(rng)[1])


@functools.partial(compiling.jit, static_argnums=(0, 3))
def recorded_rollout(env: Env, state: State, actions: jax.Array, render: bool = True):
    """``rollout`` of ``actions`` (T, 4) from ``state``, compiled (by ``compiling.jit``: on the CPU
    with the physics substeps looped): ``(outcome(final), trajectory)``.

    One program per (env, T, render), the largest of collection: the expert's episodes run it
    with their plan's actions, and any scripted action sequence of the same length (a test of a
    task's rules) runs the same program, which the persistent compilation cache compiles once.
    """
    final, trajectory = rollout(env, state, actions, render)
    return outcome(final), trajectory


def _expert_setup(env: Env, rng: jax.Array):
    """Episode ``rng``'s reset state, the expert's plan, its ``env.max_steps`` actions and the
    global camera at reset (it is fixed in the world)."""
    state, plan = expert_start(env, rng)
    return state, plan, plan_actions(plan, env.max_steps), env.camera(state, "global")


_expert_setup_one = jax.jit(_expert_setup, static_argnums=0)


@functools.partial(jax.jit, static_argnums=0)
def _expert_setups(env: Env, keys: jax.Array):
    return jax.vmap(lambda rng: _expert_setup(env, rng))(keys)


@functools.partial(compiling.jit, static_argnums=(0, 3))
def _recorded_rollouts(env: Env, states: State, actions: jax.Array, render: bool):
    return jax.vmap(lambda s, a: recorded_rollout(env, s, a, render))(states, actions)


def expert_episodes(env: Env, keys: jax.Array, render: bool = True):
    """The scripted episodes of ``keys`` (B, 2), each of ``env.max_steps`` steps:
    ``(outcome, trajectory, plan, camera)``, every output with a leading axis B.

    ``outcome`` is ``outcome(final state)``; ``camera`` is the global camera at reset. Two
    compiled programs per (env, B, render), which collection and tests share through the
    persistent cache: the resets and plans, and the rollouts (``recorded_rollout``, vmapped for
    B > 1). A batch of one runs the single env (XLA:CPU runs MJX's batched kernels slower than a
    single env's, even for one env; see ``default_batch_size``).
    """
    if keys.shape[0] == 1:
        state, plan, actions, camera = _expert_setup_one(env, keys[0])
        final, trajectory = recorded_rollout(env, state, actions, render)
        return jax.tree.map(lambda x: x[None], (final, trajectory, plan, camera))
    states, plans, actions, cameras = _expert_setups(env, keys)
    finals, trajectories = _recorded_rollouts(env, states, actions, render)
    return finals, trajectories, plans, cameras


def default_batch_size() -> int:
    """Episodes per collection rollout: 32 on an accelerator, where batching is nearly free, so
    the paper's 30 demonstrations are one compiled call; 1 on the CPU, where the vmapped physics
    (``mjx.kinematics`` under ``vmap``) costs far more per env-step than a single env's (the
    timings of both are in ``benchmarks/RESULTS.md``)."""
    return 1 if jax.default_backend() == "cpu" else 32
