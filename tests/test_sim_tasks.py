"""The contract every registered task keeps (Playground's loop over ``ALL_ENVS``): ``reset`` and
``step`` under ``jit`` and ``vmap``, finite states, the scripted expert's success, and the MA²
window (an observation window that recurs with a different future in every demonstration).

A task added to ``tfdp_jax.sim.TASKS`` is tested here by itself. One compiled single-env rollout
(32x32 images) per task is shared by the tests; on CPU, looping it over seeds is faster than
vmapping MJX. A short vmapped run checks batching against it.
"""

import dataclasses

import jax
import numpy as np
import pytest

from tfdp_jax.sim import TASKS, Env, demos, make_env

SEEDS = 8
BATCH = 2
BATCH_STEPS = 6
IMAGE = 32


@pytest.fixture(scope="module", params=sorted(TASKS))
def task(request):
    """(name, spec, env, reset_and_plan, the single rollouts of the expert on SEEDS seeds)."""
    name = request.param
    env = make_env(name, image_size=IMAGE)

    def reset_and_plan(rng):
        k_reset, k_plan = jax.random.split(rng)
        state = env.reset(k_reset)
        plan = env.expert_plan(state, k_plan)
        return state, plan, demos.plan_actions(plan, env.max_steps)

    reset_and_plan = jax.jit(reset_and_plan)
    def rollout(state, actions):
        final, traj = demos.rollout(env, state, actions, render=True)
        return demos.outcome(final), traj

    rollout = jax.jit(rollout)
    runs = []
    for key in jax.random.split(jax.random.PRNGKey(0), SEEDS):
        state, plan, actions = reset_and_plan(key)
        final, traj = rollout(state, actions)
        runs.append((jax.device_get(final), jax.device_get(traj), jax.device_get(plan)))
    return name, TASKS[name], env, reset_and_plan, runs


def test_the_registry_describes_the_task(task):
    name, spec, env, _, _ = task
    assert isinstance(env, spec.env_class) and isinstance(env, Env)
    assert isinstance(env.config, spec.config_class) and env.config.image_size == IMAGE
    assert env.event_names == spec.event_names and len(set(spec.event_names)) == len(spec.event_names)
    assert spec.demonstrations > 0
    assert set(spec.paper_table_i) == {"dp", "dp_histact", "tfdp_trace", "tfdp"}
    assert set(spec.paper_table_ii) == {"dp", "tfdp_trace", "tfdp"}
    with pytest.raises(ValueError, match="unknown"):
        make_env(name, no_such_option=1)
    with pytest.raises(dataclasses.FrozenInstanceError):
        env.config.max_steps = 1


def test_the_expert_succeeds_and_the_states_stay_finite(task):
    _, _, env, _, runs = task
    finals = [final for final, _, _ in runs]
    successes = [bool(f["success"]) for f in finals]
    assert np.mean(successes) >= 7 / 8, [f["events"][: f["event_count"]] for f in finals]
    for final, traj, _ in runs:
        assert np.all(np.isfinite(final["qpos"])) and np.all(np.isfinite(final["qvel"]))
        assert int(final["metrics"]["physics_nan"]) == 0 and int(final["metrics"]["action_nan"]) == 0
        assert np.all(np.isfinite(traj["ee_pos"]))
        assert traj["global"].dtype == np.uint8 and traj["global"].shape[1:] == (IMAGE, IMAGE, 3)
        # every success ends the episode with the expected sequence: stage = events so far
        if final["success"]:
            assert int(final["stage"]) == int(final["event_count"]) > 0


def test_vmapped_envs_equal_single_env_runs(task):
    _, _, env, reset_and_plan, runs = task
    keys = jax.random.split(jax.random.PRNGKey(0), SEEDS)[:BATCH]
    states, _, actions = jax.vmap(reset_and_plan)(keys)
    run = jax.jit(jax.vmap(lambda s, a: demos.rollout(env, s, a, render=False)[1]))
    traj = jax.device_get(run(states, actions[:, :BATCH_STEPS]))
    for i, (_, single, _) in enumerate(runs[:BATCH]):
        np.testing.assert_allclose(traj["ee_pos"][i], single["ee_pos"][:BATCH_STEPS], atol=1e-4)
        np.testing.assert_array_equal(traj["stage"][i], single["stage"][:BATCH_STEPS])
        np.testing.assert_array_equal(traj["event_count"][i], single["event_count"][:BATCH_STEPS])


def _windows_coincide(ee, images, t1, t2, steps=3):
    """The last ``steps`` observations before t1 and t2: TCP within 5 mm, images within 3 levels."""
    a, b = slice(t1 - steps + 1, t1 + 1), slice(t2 - steps + 1, t2 + 1)
    close = np.abs(ee[a] - ee[b]).max() < 0.005
    return close and np.abs(images[a].astype(int) - images[b].astype(int)).mean() < 3.0


def test_every_demo_repeats_an_observation_window_with_a_different_future(task):
    """MA²: steps t1 < t2 (at least a horizon apart) whose observation windows coincide while
    the TCP positions one horizon later are more than 10 cm apart."""
    _, spec, env, _, runs = task
    horizon = int(round(spec.ambiguity_horizon_s / env.control_dt))
    checked = 0
    for final, traj, plan in runs:
        if not final["success"]:
            continue
        length = int(np.ceil(plan.ends[-1]))
        ee = traj["ee_pos"][:length]
        images = np.concatenate([traj[n][:length] for n in env.camera_names], axis=-1)
        found = any(
            np.abs(ee[t1] - ee[t2]).max() < 0.005
            and np.linalg.norm(ee[t1 + horizon] - ee[t2 + horizon]) > 0.1
            and _windows_coincide(ee, images, t1, t2)
            for t1 in range(2, length - horizon) for t2 in range(t1 + horizon, length - horizon))
        assert found, "no pair of coinciding observation windows with diverging futures"
        checked += 1
    assert checked > 0
