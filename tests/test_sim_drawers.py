"""The drawers task: the detector and the rules on hand-set states, what can move a drawer, the
randomisation and what the cameras see.

The expert's success and the MA² window are checked for every task in ``test_sim_tasks``; its
episodes are what physically opens and closes the drawers. Nothing here runs an episode (a
compiled drawers rollout costs minutes on the 2-core CI machine).
"""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx
from mujoco.mjx._src import collision_driver

from tfdp_jax.sim import make_env, objects
from tfdp_jax.sim.tasks import drawers

IMAGE = 32
RANDOM_RESETS = 16
H = drawers.DrawersConfig().cube_half
RESTING = H - 0.0005  # a cube resting on a surface sinks about half a millimetre into it


@pytest.fixture(scope="module")
def env():
    return make_env("drawers", image_size=IMAGE)


@pytest.fixture(scope="module")
def reset(env):
    return jax.jit(env.reset)


@pytest.fixture(scope="module")
def start(reset):
    return reset(jax.random.PRNGKey(1))


@pytest.fixture(scope="module")
def detect(env):
    """The detector of one substep on a hand-set state (contacts from ``mjx.forward`` first)."""
    def fn(state):
        data = mjx.forward(env.model_of(state.info), state.data)
        return env._after_substep(state.replace(data=data))

    return jax.jit(fn)


@pytest.fixture(scope="module")
def evaluate(env):
    return jax.jit(env._evaluate)


def _set(env, state, openings=None, cubes=None, **info):
    """``state`` with the drawers pulled out by ``openings`` (2,), cube k at ``cubes[k]`` = (xyz,
    velocity) (upright), and ``info`` entries replaced."""
    qpos, qvel = jnp.asarray(state.data.qpos), jnp.asarray(state.data.qvel)
    if openings is not None:
        for drawer, q in zip(env.drawers, openings):
            qpos = qpos.at[drawer.qpos].set(q)
    for k, (xyz, velocity) in (cubes or {}).items():
        cube = env.cubes[k]
        qpos = qpos.at[cube.qpos:cube.qpos + 7].set(jnp.array([*xyz, 1.0, 0.0, 0.0, 0.0]))
        qvel = qvel.at[cube.dof:cube.dof + 3].set(jnp.asarray(velocity))
    info = dict(state.info, **{k: jnp.asarray(v) for k, v in info.items()})
    return state.replace(data=state.data.replace(qpos=qpos, qvel=qvel), info=info)


def _events(state):
    return [drawers.EVENT_NAMES[c] for c in np.asarray(state.events[: int(state.event_count)])]


def test_no_welds_and_no_mocap(env):
    assert env.mj_model.neq == 0 and env.mj_model.nmocap == 0


def test_a_drawer_opens_closes_and_may_open_again_only_after_closing(env, start, detect):
    pulled = detect(_set(env, start, openings=(0.12, 0.05)))  # drawer 2 only part way: nothing
    assert _events(pulled) == ["open_1"]
    assert _events(detect(pulled)) == ["open_1"]  # still open: no second event
    shut = detect(_set(env, pulled, openings=(0.005, 0.0)))
    assert _events(shut) == ["open_1", "close_1"]
    half_shut = detect(_set(env, pulled, openings=(0.03, 0.0)))  # not closed yet
    assert _events(half_shut) == ["open_1"]
    again = detect(_set(env, shut, openings=(0.12, 0.0)))
    assert _events(again) == ["open_1", "close_1", "open_1"]


def test_a_cube_is_picked_once_when_lifted_out_of_its_drawer(env, start, detect):
    cube_xy = np.asarray(start.info["cabinet_xy"]) + [objects.DRAWER_X[1], 0.0]
    floor = objects.DRAWER_FLOOR_TOP
    low = detect(_set(env, start, cubes={1: ((*cube_xy, floor + H + 0.01), (0, 0, 0))}))
    assert _events(low) == []  # 1 cm up: lift_height is 2 cm
    lifted = detect(_set(env, start, cubes={1: ((*cube_xy, floor + H + 0.03), (0, 0, 0))}))
    assert _events(lifted) == ["pick_2"]
    assert _events(detect(lifted)) == ["pick_2"]


# (cube 0's centre relative to the bin's centre (x, y, z above the table), its speed (m/s), picked
#  before, the events expected); the bin's inner half side is 9 cm.
SETTLE_CASES = [
    ((0.03, -0.02, RESTING), 0.0, True, ["binned_1"]),
    ((0.0, objects.BIN_INNER_HALF + 0.035, RESTING), 0.0, True, ["dropped_1"]),  # beside the bin
    ((0.0, 0.0, RESTING + 0.02), 0.0, True, []),  # falling into it, touching nothing
    ((0.0, 0.0, RESTING), 0.1, True, ["binned_1"]),  # sliding, but inside the walls
    ((0.0, objects.BIN_INNER_HALF + 0.035, RESTING), 0.1, True, []),  # sliding beside the bin
    ((0.0, 0.0, RESTING), 0.0, False, []),  # never picked
]


@pytest.mark.parametrize("offset, speed, picked, expected", SETTLE_CASES)
def test_a_picked_cube_lands_in_the_bin_or_comes_to_rest_beside_it(env, start, detect, offset, speed,
                                                               picked, expected):
    xyz = np.asarray([*start.info["bin_xy"], 0.0]) + offset
    state = _set(env, start, cubes={0: (xyz, (speed, 0.0, 0.0))}, cube_picked=[picked, False])
    after = detect(state)
    assert _events(after) == expected
    assert _events(detect(after)) == expected  # a settled cube registers nothing more


def test_a_picked_cube_put_back_in_its_open_drawer_is_dropped(env, start, detect):
    travel = 0.12
    xy = np.asarray(start.info["cabinet_xy"]) + [objects.DRAWER_X[0], -travel]
    state = _set(env, start, openings=(travel, 0.0),
                 cubes={0: ((*xy, objects.DRAWER_FLOOR_TOP + RESTING), (0, 0, 0))},
                 cube_picked=[True, False], drawer_open=[True, False])
    assert _events(detect(state)) == ["dropped_1"]


def _with_events(state, names):
    codes = [drawers.EVENT_NAMES.index(n) for n in names]
    events = jnp.full_like(state.events, -1).at[: len(codes)].set(jnp.asarray(codes, jnp.int32))
    return state.replace(events=events, event_count=jnp.int32(len(codes)))


SEQUENCE = ["open_1", "pick_1", "binned_1", "close_1", "open_2", "pick_2", "binned_2", "close_2"]


def _tidy(env, state, in_bin=(True, True), openings=(0.0, 0.0)):
    """The arm at home (reset), the cubes on the table in the bin (or 20 cm beside it)."""
    bin_xy = np.asarray(state.info["bin_xy"])
    cubes = {k: ((bin_xy[0] + drawers.BIN_DROP_X[k], bin_xy[1] + (0.0 if inside else -0.2), RESTING),
                 (0, 0, 0)) for k, inside in enumerate(in_bin)}
    return _set(env, state, openings=openings, cubes=cubes)


@pytest.mark.parametrize("names, in_bin, openings, expected", [
    (SEQUENCE, (True, True), (0.0, 0.0), (True, False, 8)),
    (SEQUENCE, (True, True), (0.0, 0.05), (False, False, 8)),  # drawer 2 left ajar
    (SEQUENCE, (True, False), (0.0, 0.0), (False, False, 8)),  # cube 2 knocked out of the bin
    (["open_2"], (False, False), (0.0, 0.12), (False, True, 0)),  # the wrong drawer first
    (SEQUENCE[:4] + ["open_1"], (True, False), (0.12, 0.0), (False, True, 4)),  # drawer 1 again
    (["open_1", "pick_1", "dropped_1"], (False, False), (0.12, 0.0), (False, True, 2)),
])
def test_the_rules(env, start, evaluate, names, in_bin, openings, expected):
    success, failed, stage = evaluate(_with_events(_tidy(env, start, in_bin, openings), names))
    assert (bool(success), bool(failed), int(stage)) == expected


def test_success_needs_the_arm_home(env, start, evaluate):
    state = _with_events(_tidy(env, start), SEQUENCE)
    away = state.replace(data=state.data.replace(
        site_xpos=state.data.site_xpos.at[env.arm.tcp_site, 0].add(0.05)))
    assert bool(evaluate(state)[0]) and not bool(evaluate(away)[0])


def test_only_the_finger_pads_touch_a_handle_and_nothing_drives_a_drawer(env):
    """A drawer's slide has no actuator, and the only collision pairs MJX checks with a handle
    are the two finger pads: whatever opens or closes a drawer (as the expert does in
    ``test_sim_tasks``) is the pads' contact with its handle. A cube touches only the table, the
    pads, the bin's walls and its own drawer."""
    m = env.mj_model
    name = lambda g: m.geom(g).name
    pairs = {frozenset((name(a), name(b))) for a, b, _ in collision_driver.geom_pairs(m)}
    for drawer in ("drawer1", "drawer2"):
        touching = {next(iter(p - {f"{drawer}_handle"})) for p in pairs if f"{drawer}_handle" in p}
        assert touching == {"finger_pad1", "finger_pad2"}, touching
        joint = m.joint(drawer)
        assert joint.type[0] == mujoco.mjtJoint.mjJNT_SLIDE and joint.damping[0] > 0
        assert joint.id not in set(m.actuator_trnid[:, 0][m.actuator_trntype == mujoco.mjtTrn.mjTRN_JOINT])
    for k, (cube, drawer) in enumerate((("cube1", "drawer1"), ("cube2", "drawer2"))):
        touching = {next(iter(p - {cube})) for p in pairs if cube in p}
        own = {f"{drawer}_{part}" for part in ("floor", "side_a", "side_b", "back", "front")}
        bin_walls = {f"bin_wall_{i}" for i in range(4)}
        assert touching == {"table", "finger_pad1", "finger_pad2"} | bin_walls | own, touching


def test_the_cabinet_and_bin_are_randomised_and_the_cubes_start_in_their_drawers(env, reset):
    keys = jax.random.split(jax.random.PRNGKey(2), RANDOM_RESETS)
    states = jax.tree.map(lambda *xs: np.stack(xs), *[jax.device_get(reset(k)) for k in keys])
    cfg = env.config
    for name, nominal in (("cabinet_xy", cfg.cabinet_center), ("bin_xy", cfg.bin_center)):
        xy = states.info[name]
        assert np.all(np.abs(xy - np.asarray(nominal)) <= cfg.position_noise + 1e-6), name
        assert np.all(np.std(xy, axis=0) > 0.005), name
    cabinet = states.info["cabinet_xy"]
    for k in range(drawers.DRAWERS):
        cube = env.cubes[k]
        centre = states.data.qpos[:, cube.qpos:cube.qpos + 3]
        np.testing.assert_allclose(centre[:, :2], cabinet + [objects.DRAWER_X[k], 0.0], atol=1e-6)
        np.testing.assert_allclose(centre[:, 2], objects.DRAWER_FLOOR_TOP + H, atol=1e-6)
        # the handle where the cabinet's pose puts it (the model is moved per episode)
        handle = states.data.geom_xpos[:, env.drawers[k].handle]
        np.testing.assert_allclose(handle[:, :2], cabinet + [objects.DRAWER_X[k], objects.FRONT_Y], atol=1e-5)
        np.testing.assert_allclose(handle[:, 2], objects.HANDLE_Z, atol=1e-6)
    bin_wall = states.data.geom_xpos[:, env.mj_model.geom("bin_wall_0").id]
    np.testing.assert_allclose(bin_wall[:, :2], states.info["bin_xy"] + [objects.BIN_INNER_HALF + 0.0025, 0.0],
                               atol=1e-5)


def test_the_cameras_see_the_cabinet_the_handles_and_the_bin():
    big = make_env("drawers", image_size=64)
    state = jax.jit(big.reset)(jax.random.PRNGKey(1))
    ids = jax.jit(lambda s: [big.render(s, big.camera(s, n))[2] for n in ("global", "side")])(state)
    seen_global, seen_side = (set(np.unique(np.asarray(i)).tolist()) for i in ids)
    m = big.mj_model
    for name in ("cabinet_top", "drawer1_handle", "drawer2_handle"):
        assert m.geom(name).id in seen_global, name
    for name in ("drawer1_front", "drawer2_front", "drawer1_handle", "drawer2_handle"):
        assert m.geom(name).id in seen_side, name
    # the bin's walls are 5 mm thick: from above, at 1.4 cm a pixel, some fall between pixel centres
    walls = {m.geom(f"bin_wall_{i}").id for i in range(4)}
    assert len(walls & seen_global) >= 2 and len(walls & seen_side) >= 3
    # the closed drawers hide their cubes from above
    assert m.geom("cube1").id not in seen_global and m.geom("cube2").id not in seen_global
