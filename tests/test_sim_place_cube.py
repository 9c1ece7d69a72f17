"""The place-cube task: the detector on hand-set states, physical grasping, the rules, the marks.

The expert's success and the MA² window are checked for every task in ``test_sim_tasks``. Here
scripted (unjittered) action sequences run through the expert episodes' own compiled rollout
(``demos.recorded_rollout``, shared with ``test_sim_tasks`` through the persistent cache).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from mujoco import mjx

from tfdp_jax.sim import demos, expert, make_env
from tfdp_jax.sim.tasks import place_cube

IMAGE = 32
RANDOM_RESETS = 16


@pytest.fixture(scope="module")
def env():
    return make_env("place_cube", image_size=IMAGE)


@pytest.fixture(scope="module")
def reset(env):
    return jax.jit(env.reset)


@pytest.fixture(scope="module")
def start(reset):
    return reset(jax.random.PRNGKey(1))


@pytest.fixture(scope="module")
def rollout(env):
    """(state, actions (max_steps, 4)) -> the final state: ``state`` with the rollout's final
    positions, velocities, events and flags (the rollout returns those, not MJX's whole data)."""
    def run(state, actions):
        final, _ = jax.device_get(demos.recorded_rollout(env, state, actions))
        qpos, qvel = final.pop("qpos"), final.pop("qvel")
        return state.replace(data=state.data.replace(qpos=qpos, qvel=qvel), **final)

    return run


@pytest.fixture(scope="module")
def detect(env):
    """The detector of one substep on a hand-set state (contacts from ``mjx.forward`` first)."""
    def fn(state):
        data = mjx.forward(env.model_of(state.info), state.data)
        return env._after_substep(state.replace(data=data))

    return jax.jit(fn)


def _with_cube(env, state, xyz, velocity=(0.0, 0.0, 0.0), lifted=True):
    """``state`` with the cube upright at ``xyz``, moving at ``velocity``, flagged as lifted."""
    qpos = jnp.asarray(state.data.qpos).at[env.cube.qpos:env.cube.qpos + 7].set(jnp.array([*xyz, 1.0, 0.0, 0.0, 0.0]))
    qvel = jnp.asarray(state.data.qvel).at[env.cube.dof:env.cube.dof + 3].set(jnp.asarray(velocity))
    info = dict(state.info, cube_lifted=jnp.asarray(lifted))
    return state.replace(data=state.data.replace(qpos=qpos, qvel=qvel), info=info)


def _events(state):
    return [place_cube.EVENT_NAMES[c] for c in np.asarray(state.events[: int(state.event_count)])]


H = place_cube.PlaceCubeConfig().cube_half
# (mark the cube is put near, offset (x, y, height of its bottom above the table), speed (m/s),
#  lifted before, the events expected); place_tolerance = 2.5 cm, rest tolerance 4 mm, 2 cm/s.
DETECTOR_CASES = [
    (place_cube.RIGHT, (0.01, -0.01, 0.0), 0.0, True, ["right"]),
    (place_cube.CENTRE, (0.0, 0.02, 0.002), 0.0, True, ["centre"]),
    (place_cube.LEFT, (0.02, 0.02, 0.0), 0.0, True, ["dropped"]),  # 2.8 cm from the mark
    (place_cube.RIGHT, (0.0, 0.065, 0.0), 0.0, True, ["dropped"]),  # half way to the centre
    (place_cube.RIGHT, (0.0, 0.0, 0.0), 0.0, False, []),  # never picked up
    (place_cube.RIGHT, (0.0, 0.0, 0.0), 0.1, True, []),  # still sliding
    (place_cube.RIGHT, (0.0, 0.0, 0.01), 0.0, True, []),  # still in the air
]


@pytest.mark.parametrize("mark, offset, speed, lifted, expected", DETECTOR_CASES)
def test_the_detector_registers_a_resting_cube_at_the_mark_it_lies_on(env, start, detect, mark, offset,
                                                                      speed, lifted, expected):
    mark_xy = np.asarray(start.info["mark_xy"][mark])
    xyz = (mark_xy[0] + offset[0], mark_xy[1] + offset[1], H + offset[2])
    after = detect(_with_cube(env, start, xyz, (speed, 0.0, 0.0), lifted))
    assert _events(after) == expected
    # a registration clears the lift: the same state again registers nothing more
    again = detect(after)
    assert _events(again) == expected


def test_a_cube_out_of_the_workspace_is_knocked_off_once(env, start, detect):
    state = _with_cube(env, start, (0.5, env.action_low[1] - 0.03, H), lifted=False)
    once = detect(state)
    assert _events(once) == ["knocked_off"]
    assert _events(detect(once)) == ["knocked_off"]


def _script(env, points, seconds):
    """Actions (max_steps, 4) through ``points`` (x, y, z, grip) from home, without jitter."""
    home = np.append(env.home_tcp, 1.0)
    waypoints = jnp.asarray(np.stack([home] + list(points)), jnp.float32)
    steps = jnp.asarray(seconds, jnp.float32) / env.control_dt
    plan = expert.jittered_plan(jax.random.PRNGKey(0), waypoints, steps, jnp.zeros_like(steps), 0.0)
    return demos.plan_actions(plan, env.max_steps)


def _pick(env, xy, grip=1.0):
    """Points and durations: above ``xy``, down (open), close to ``grip``, up again."""
    cfg = env.config
    hover, grasp = [*xy, cfg.hover_height], [*xy, cfg.grasp_height]
    return ([[*hover, 0.0], [*grasp, 0.0], [*grasp, grip], [*hover, grip]], [2.0, 0.8, 0.6, 0.8])


def _place(env, xy, grip=1.0):
    """Points and durations: above ``xy`` (gripper at ``grip``), down, open, up again."""
    cfg = env.config
    hover, low = [*xy, cfg.hover_height], [*xy, cfg.grasp_height + cfg.place_clearance]
    return ([[*hover, grip], [*low, grip], [*low, 0.0], [*hover, 0.0]], [1.2, 0.8, 0.5, 0.6])


def _run(env, start, rollout, *moves):
    points, seconds = [], []
    for p, s in moves:
        points += p
        seconds += s
    return rollout(start, _script(env, points, seconds))


def test_a_closed_gripper_carries_the_cube_by_friction_and_an_open_one_does_not(env, start, rollout):
    assert env.mj_model.neq == 0 and env.mj_model.nmocap == 3  # no weld; marks are the only mocap
    marks = np.asarray(start.info["mark_xy"])
    centre, right = marks[place_cube.CENTRE], marks[place_cube.RIGHT]
    for grip in (1.0, 0.0):
        final = _run(env, start, rollout, _pick(env, centre, grip), _place(env, right, grip))
        cube = np.asarray(env.cube.position(final.data))
        if grip:  # lifted more than 1 cm, carried 13 cm and put down: only friction can do that
            assert _events(final) == ["right"]
            assert np.linalg.norm(cube[:2] - right) < 0.01 and abs(cube[2] - H) < 0.003, cube
        else:
            assert _events(final) == []
            np.testing.assert_allclose(cube, [*centre, H], atol=0.003)
        assert bool(final.failed) and int(final.stage) == int(grip)  # the time limit ended it


def test_a_held_cube_resting_on_the_table_is_not_placed_until_released(env, start, rollout, detect):
    centre = np.asarray(start.info["mark_xy"][place_cube.CENTRE])
    points, seconds = _pick(env, centre)
    final = _run(env, start, rollout, (points[:3], seconds[:3]))  # closed on the cube, not lifted
    held = final.replace(info=dict(final.info, cube_lifted=jnp.asarray(True)))
    assert bool(env.cube.touched_by(detect(held).data, env._pads))
    assert _events(detect(held)) == []
    let_go = _with_cube(env, held, (centre[0] + 0.1, centre[1], H))  # the same cube, away from the pads
    assert _events(detect(let_go)) == ["dropped"]


@pytest.mark.parametrize("order, expected", [
    ((place_cube.LEFT,), ["left"]),  # the wrong side first
    ((place_cube.RIGHT, None), ["right", "dropped"]),  # back, but beside the centre mark
])
def test_wrong_placements_fail_the_episode_at_their_stage(env, start, rollout, order, expected):
    marks = np.asarray(start.info["mark_xy"])
    moves, source = [], marks[place_cube.CENTRE]
    for target in order:
        target_xy = marks[target] if target is not None else marks[place_cube.CENTRE] + [0.0, 0.05]
        moves += [_pick(env, source), _place(env, target_xy)]
        source = target_xy
    final = _run(env, start, rollout, *moves)
    assert _events(final) == expected
    assert bool(final.failed) and not bool(final.success)
    assert int(final.stage) == len(expected) - 1


def test_marks_are_randomised_and_the_cube_starts_on_the_centre_mark(env, reset):
    keys = jax.random.split(jax.random.PRNGKey(2), RANDOM_RESETS)
    states = jax.tree.map(lambda *xs: np.stack(xs), *[jax.device_get(reset(k)) for k in keys])
    cfg = env.config
    marks = states.info["mark_xy"]  # (N, 3, 2): right, centre, left
    nominal = np.array([[cfg.centre[0], cfg.centre[1] + s * cfg.mark_spacing] for s in (-1, 0, 1)])
    assert np.all(np.abs(marks - nominal) <= cfg.position_noise + 1e-6)
    assert np.all(np.std(marks, axis=0) > 0.005)
    cube = states.data.qpos[:, env.cube.qpos:env.cube.qpos + 3]
    np.testing.assert_allclose(cube[:, :2], marks[:, place_cube.CENTRE], atol=1e-6)
    np.testing.assert_allclose(cube[:, 2], H, atol=1e-6)
    np.testing.assert_allclose(states.data.mocap_pos[:, env._mark_mocap, :2], marks, atol=1e-6)


def test_the_global_camera_sees_every_mark_and_the_cube():
    big = make_env("place_cube", image_size=96)
    state = jax.jit(big.reset)(jax.random.PRNGKey(1))
    geom_id = np.asarray(jax.jit(lambda s: big.render(s, big.camera(s, "global"))[2])(state))
    seen = set(np.unique(geom_id).tolist())
    for name in ("mark_right", "mark_centre", "mark_left", "cube"):
        assert big.mj_model.geom(name).id in seen, name
