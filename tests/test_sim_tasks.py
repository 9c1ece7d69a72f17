"""The contract every registered task keeps (Playground's loop over ``ALL_ENVS``): ``reset`` and
``step`` under ``jit`` and ``vmap``, finite states, the scripted expert's success, and the MA²
window (an observation window that recurs with a different future in every demonstration).

A task added to ``tfdp_jax.sim.TASKS`` is tested here by itself. The expert's episodes come from
collection's own compiled program (``demos.expert_episodes``, one seed per call as on the CPU), so
the persistent compilation cache shares it with the collections of other tests; vmapped resets
and plans are checked against them, and the vmapped rollout is traced (not compiled: compiling
MJX's step under vmap takes about two minutes per task on the 2-core CI machine).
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
    """(name, spec, env, the expert's (outcome, trajectory, plan) on SEEDS seeds)."""
    name = request.param
    env = make_env(name, image_size=IMAGE)
    runs = []
    for key in jax.random.split(jax.random.PRNGKey(0), SEEDS):
        final, traj, plan, _ = jax.device_get(demos.expert_episodes(env, key[None]))
        runs.append(jax.tree.map(lambda x: x[0], (final, traj, plan)))
    return name, TASKS[name], env, runs


def test_the_registry_describes_the_task(task):
    name, spec, env, _ = task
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
    _, _, env, runs = task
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


def test_vmapped_resets_and_plans_equal_single_env_runs_and_the_rollout_batches(task):
    """BATCH envs reset and planned from the single runs' keys, vmapped in one program, start
    where the single runs start and follow the same plans; the whole rollout traces under vmap
    with a leading batch axis on every output. (Stepping under vmap is compared number for
    number with single episodes by ``test_eval``'s vmapped-against-sequential evaluation.)"""
    _, _, env, runs = task
    keys = jax.random.split(jax.random.PRNGKey(0), SEEDS)[:BATCH]

    def start(rng):
        state, plan = demos.expert_start(env, rng)
        return env.tcp_pos(state), state.stage, plan, demos.plan_actions(plan, BATCH_STEPS)

    tcp, stage, plans, actions = jax.device_get(jax.jit(jax.vmap(start))(keys))
    for i, (_, single, plan) in enumerate(runs[:BATCH]):
        np.testing.assert_allclose(tcp[i], single["ee_pos"][0], atol=1e-5)
        assert int(stage[i]) == 0
        jax.tree.map(lambda a, b: np.testing.assert_allclose(a[i], b, atol=1e-5), plans, plan)
        np.testing.assert_allclose(actions[i], single["action"][:BATCH_STEPS], atol=1e-5)
    traj = jax.eval_shape(jax.vmap(lambda rng, a: demos.rollout(
        env, env.reset(demos.episode_reset_key(rng)), a)[1]), keys, actions)
    assert traj["global"].shape == (BATCH, BATCH_STEPS, IMAGE, IMAGE, 3)
    assert all(leaf.shape[:2] == (BATCH, BATCH_STEPS) for leaf in jax.tree.leaves(traj))


def _windows_coincide(ee, images, t1, t2, steps=3):
    """The last ``steps`` observations before t1 and t2: TCP within 5 mm, images within 3 levels."""
    a, b = slice(t1 - steps + 1, t1 + 1), slice(t2 - steps + 1, t2 + 1)
    close = np.abs(ee[a] - ee[b]).max() < 0.005
    return close and np.abs(images[a].astype(int) - images[b].astype(int)).mean() < 3.0


def test_every_demo_repeats_an_observation_window_with_a_different_future(task):
    """MA²: steps t1 < t2 (at least a horizon apart) whose observation windows coincide while
    the TCP positions one horizon later are more than 10 cm apart."""
    _, spec, env, runs = task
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
