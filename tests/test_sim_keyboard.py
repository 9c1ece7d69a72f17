"""The keyboard task: expert success on 40 seeds, its rules and cameras.

Batching and the two-hover ambiguity are checked for every task in ``test_sim_tasks``. The 40
expert episodes run collection's programs (shared with ``test_sim_tasks`` through the persistent
compilation cache), and so do the tests of the rules: their scripted action sequences go
through the expert episodes' own compiled rollout (``demos.recorded_rollout``), and they read
the TCP path and the events.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tfdp_jax.sim import demos, expert, make_env
from tfdp_jax.sim.robot import fr3
from tfdp_jax.sim.tasks import keyboard
from tfdp_jax.trace import project

SEEDS = 40
IMAGE = 32


@pytest.fixture(scope="module")
def env():
    return make_env("keyboard", image_size=IMAGE)


@pytest.fixture(scope="module")
def reset(env):
    """The env's jitted reset: one traced and compiled program for the file's tests."""
    return jax.jit(env.reset)


@pytest.fixture(scope="module")
def keys():
    return jax.random.split(jax.random.PRNGKey(0), SEEDS)


@pytest.fixture(scope="module")
def single_rollout(env):
    """Any (max_steps, 4) action sequence from a state: collection's own compiled rollout."""
    return lambda state, actions: jax.device_get(demos.recorded_rollout(env, state, actions))


@pytest.fixture(scope="module")
def batch(env, keys):
    """The expert's episodes of the 40 seeds, stacked along a leading episode axis: collection's own
    program (``demos.expert_episodes``), one seed per call as on the CPU."""
    runs = [jax.device_get(demos.expert_episodes(env, k[None]))[:2] for k in keys]
    return jax.tree.map(lambda *xs: np.concatenate(xs), *runs)


def test_expert_succeeds_on_at_least_95_percent_of_40_seeds(batch):
    final, _ = batch
    assert np.mean(final["success"]) >= 0.95, final["events"][~final["success"]]


def test_successful_episodes_pressed_exactly_space_delete_space(env, batch):
    final, traj = batch
    ok = final["success"]
    np.testing.assert_array_equal(final["event_count"][ok], 3)
    np.testing.assert_array_equal(final["events"][ok, :3], np.tile([0, 1, 0], (ok.sum(), 1)))
    assert np.all(final["stage"][ok] == 3)
    # ended within 3 cm of home, with physics and actions clean
    end = traj["ee_pos"][:, -1]
    assert np.all(np.linalg.norm(end[ok] - env.home_tcp, axis=1) < 0.03)
    assert np.all(final["metrics"]["physics_nan"] == 0) and np.all(final["metrics"]["action_nan"] == 0)


def test_keyboard_pose_is_randomised_within_bounds(reset, keys):
    # one compiled reset per key (batched resets are compared with single ones in test_sim_tasks)
    infos = jax.tree.map(lambda *xs: np.stack(xs), *[jax.device_get(reset(k).info) for k in keys])
    xy, yaw = infos["keyboard_xy"], infos["keyboard_yaw"]
    center = np.asarray(keyboard.KeyboardConfig().keyboard_center)
    assert np.all(np.abs(xy - center) <= 0.02 + 1e-6) and np.std(xy[:, 0]) > 0.005
    assert np.all(np.abs(yaw) <= np.deg2rad(5) + 1e-6) and np.std(yaw) > 0.01


def test_projected_tcp_lands_on_a_gripper_pixel(env, reset):
    state = reset(jax.random.PRNGKey(3))
    # the hand and fingers, and the wrist link that covers them seen from straight above
    names = fr3.GRIPPER_GEOMS + ("link7_housing", "link7_shell")
    gripper = {env.mj_model.geom(n).id for n in names}
    render = jax.jit(lambda s, name: env.render(s, env.camera(s, name))[2], static_argnums=1)
    for name in ("global",):  # the side view frames the keyboard, not the home pose
        camera = env.camera(state, name)
        uv, _, valid = project(camera, env.tcp_pos(state)[None])
        u, v = np.round(np.asarray(uv[0])).astype(int)
        geom_id = np.asarray(render(state, name))
        assert valid[0] and 0 <= u < IMAGE and 0 <= v < IMAGE
        assert int(geom_id[v, u]) in gripper, (name, u, v, geom_id[v, u])


def _scripted(env, points, seconds):
    """Actions (max_steps, 4) through ``points`` (grip closed), without jitter."""
    points = jnp.asarray(points, jnp.float32)
    waypoints = jnp.concatenate([points, jnp.ones((points.shape[0], 1))], axis=1)
    steps = jnp.asarray(seconds, jnp.float32) / env.control_dt
    plan = expert.jittered_plan(jax.random.PRNGKey(0), waypoints, steps, jnp.zeros_like(steps), 0.0)
    return demos.plan_actions(plan, env.max_steps)


def _press_script(env, state, key_order):
    centers = np.asarray(env.key_centers(state.info))
    points = [env.home_tcp]
    for key in key_order:
        hover = centers[key] + [0, 0, 0.06]
        press = centers[key] - [0, 0, 0.012]
        points += [hover, hover, press, press, hover]
    points.append(env.home_tcp)
    seconds = [2.0, 0.3, 0.6, 0.3, 0.6] + [1.0, 0.3, 0.6, 0.3, 0.6] * (len(key_order) - 1) + [1.5]
    return _scripted(env, np.stack(points), seconds)


@pytest.mark.parametrize("order, code", [((2,), [2]), ((1, 0), [1, 0]), ((0, 1, 0, 0), [0, 1, 0, 0])])
def test_wrong_presses_fail_the_episode(env, reset, single_rollout, order, code):
    state = reset(jax.random.PRNGKey(5))
    final, _ = single_rollout(state, _press_script(env, state, order))
    assert bool(final["failed"]) and not bool(final["success"])
    np.testing.assert_array_equal(final["events"][: len(code)], code)


def test_nan_and_out_of_box_actions_are_held_clipped_and_counted(env, reset, single_rollout):
    state = reset(jax.random.PRNGKey(6))
    target = np.array([0.45, 0.1, 0.25, 1.0], np.float32)
    actions = np.tile(target, (env.max_steps, 1))
    actions[40:45] = np.nan
    actions[60:63] = [0.45, 0.1, 2.0, 1.0]  # far above the workspace box
    final, traj = single_rollout(state, jnp.asarray(actions))
    assert int(final["metrics"]["action_nan"]) == 5 and int(final["metrics"]["action_clipped"]) == 3
    ee = np.asarray(traj["ee_pos"])
    assert np.abs(ee[45] - target[:3]).max() < 0.005  # the NaN steps held the previous target
    assert ee[63, 2] < env.action_high[2] + 0.01  # the clipped target stayed in the box
    assert np.linalg.norm(ee[-1] - target[:3]) < 0.005  # the controller reached the target
    # no press and the time limit ran out: failed at stage 0
    assert bool(final["failed"]) and int(final["stage"]) == 0 and int(final["event_count"]) == 0
