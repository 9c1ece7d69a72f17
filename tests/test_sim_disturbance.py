"""The visual disturbance (``EnvConfig.disturbance``, the paper's Table II) against what it must
keep: per-seed determinism, distractors clear of the task's objects, of the robot's base and of the
expert's hand, the physics of the clean scene, and the clean scene itself when it is off.

The geometry is checked from what MuJoCo computes (geom poses and sizes of the episode's model),
against the task objects' own geoms (a drawer's over the whole range of its slide) and the FR3
hand's geoms, for every task; scenes are reset-only (no physics step) except for one disturbed
keyboard episode of the expert. A disturbed drawers episode (350 steps) is not run here: its
rollout takes over a minute to compile on the 2-core CI machine, and its distractors collide with
nothing (``test_the_task_is_the_clean_episodes_and_only_the_disturbance_is_new``), so its physics
is the clean scene's, whose expert ``test_sim_tasks`` runs.
"""

import types

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from tfdp_jax.sim import compiling, demos, disturbance, make_env
from tfdp_jax.sim.robot import scene
from tfdp_jax.sim.tasks import drawers, keyboard, place_cube

IMAGE = 32
LEVEL = 2  # the most cluttered level
GEOMETRY_SEEDS = 32
KEEP_OUT_SEEDS = 8  # of GEOMETRY_SEEDS, whose keep-out is checked on a grid
GRID = 0.01  # m
CLEARANCE = 0.02  # m, what every distractor keeps from a task object (keyboard, drawers: OBJECT_CLEARANCE)
SCENE_XML = {"keyboard": keyboard.keyboard_xml, "place_cube": place_cube.place_cube_xml,
             "drawers": drawers.drawers_xml}
# the task's objects: the geoms whose names start with these (the drawers' cubes lie on their floors)
TASK_GEOMS = {"keyboard": ("keyboard_base",), "place_cube": ("cube", "mark_right", "mark_centre", "mark_left"),
              "drawers": ("cabinet_", "drawer", "bin_")}


def _half_height_and_radius(geom_type, size):
    """Half height and footprint radius of an upright MuJoCo geom (MuJoCo's size conventions)."""
    if geom_type == mujoco.mjtGeom.mjGEOM_BOX:
        return size[2], np.hypot(size[0], size[1])
    if geom_type == mujoco.mjtGeom.mjGEOM_SPHERE:
        return size[0], size[0]
    if geom_type == mujoco.mjtGeom.mjGEOM_CAPSULE:
        return size[0] + size[1], size[0]
    if geom_type == mujoco.mjtGeom.mjGEOM_CYLINDER:
        return size[1], size[0]
    if geom_type == mujoco.mjtGeom.mjGEOM_ELLIPSOID:
        return size[2], max(size[0], size[1])
    raise AssertionError(f"unexpected distractor geom type {geom_type}")


def _distance_to_rectangle(points, centre, xmat, half):
    """Distance in the table plane from each of ``points`` (..., 2) to a box's footprint (0 inside)."""
    local = (points - centre) @ xmat[:2, :2]  # the box frame's (x, y) of each point
    return np.linalg.norm(np.maximum(np.abs(local) - half[:2], 0.0), axis=-1)


def _footprint(m, data, i, g):
    """(centre (2,), xmat (3, 3), half extents (2,)) of box geom ``g``'s footprint in seed ``i``:
    where it is at reset or, on a slide joint (a drawer's), the rectangle it sweeps over the
    joint's whole range."""
    assert m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX
    centre, xmat, half = data.geom_xpos[i, g, :2], data.geom_xmat[i, g], m.geom_size[g, :2]
    body = m.geom_bodyid[g]
    for j in range(m.body_jntadr[body], m.body_jntadr[body] + m.body_jntnum[body]):
        if m.jnt_type[j] != mujoco.mjtJoint.mjJNT_SLIDE:
            continue
        axis = data.xaxis[i, j]
        low, high = m.jnt_range[j] - data.qpos[i, m.jnt_qposadr[j]]
        along = np.abs(xmat[:, :2].T @ axis)  # the axis in the box's frame (x, y)
        assert along.min() < 1e-6, "the slide runs along an edge of the box"
        centre = centre + axis[:2] * (low + high) / 2
        half = half + along * (high - low) / 2
    return centre, xmat, half


def _reset_and_plan(env):
    """The jitted reset of ``env``, with the expert's actions and the episode's model."""
    @jax.jit
    def reset_and_plan(key):
        state = env.reset(key)
        plan = env.expert_plan(state, jax.random.fold_in(key, 1))
        return state, demos.plan_actions(plan, env.max_steps), env.episode_model(state.info)

    return reset_and_plan


@pytest.fixture(scope="module", params=sorted(SCENE_XML))
def scenes(request):
    """(task, disturbed env, clean env, disturbed resets, clean resets, expert actions, models) of
    GEOMETRY_SEEDS seeds, and the reset of the first seed by a second, separately built disturbed
    env."""
    task = request.param
    env, twin, clean = (make_env(task, image_size=IMAGE, disturbance=level) for level in (LEVEL, LEVEL, 0))
    keys = jax.random.split(jax.random.PRNGKey(7), GEOMETRY_SEEDS)
    # one compiled single-env program looped over seeds (MJX under vmap compiles slower on CPU)
    reset_and_plan = _reset_and_plan(env)
    stack = lambda runs: jax.tree.map(lambda *x: np.stack(x), *runs)
    states, actions, models = stack([jax.device_get(reset_and_plan(k)) for k in keys])
    # the twin's program is the same XLA program: the persistent compilation cache serves it
    twin_first = jax.device_get(_reset_and_plan(twin)(keys[0]))
    # the clean env's task randomisation (what its reset starts from, before the kinematics)
    home = mjx.put_data(clean.mj_model, clean._home_data)
    clean_reset = jax.jit(lambda key: clean._reset_task(key, home))
    clean_states = stack([jax.device_get(clean_reset(k)) for k in keys])
    return task, env, clean, states, clean_states, actions, models, twin_first


def _task_geoms(m, task):
    return [g for g in range(m.ngeom) if m.geom(g).name.startswith(TASK_GEOMS[task])]


def _distractors(env, state, model, i):
    """[(xy, bottom z, top z, footprint radius)] of the visible distractors of seed ``i``."""
    m = env.mj_model
    out = []
    for g in range(m.ngeom):
        if not m.geom(g).name.startswith(("distractor_", "clutter_")) or m.geom(g).name == "clutter_wall":
            continue
        if model.geom_rgba[i, g, 3] == 0:
            continue
        xmat = state.data.geom_xmat[i, g]
        np.testing.assert_allclose(xmat[:, 2], [0, 0, 1], atol=1e-5)  # upright
        half, radius = _half_height_and_radius(m.geom_type[g], model.geom_size[i, g])
        z = state.data.geom_xpos[i, g, 2]
        out.append((state.data.geom_xpos[i, g, :2], z - half, z + half, radius))
    return out


def test_distractors_stand_on_the_table_clear_of_the_task_the_robot_and_each_other(scenes):
    task, env, _, states, _, _, models, _ = scenes
    m = env.mj_model
    level = disturbance.LEVELS[LEVEL]
    task_geoms = _task_geoms(m, task)
    counts = []
    for i in range(GEOMETRY_SEEDS):
        found = _distractors(env, states, models, i)
        counts.append(len(found))
        footprints = [_footprint(m, states.data, i, g) for g in task_geoms]
        for k, (xy, bottom, _, radius) in enumerate(found):
            assert abs(bottom) < 1e-5, "rests on the table"
            assert np.linalg.norm(xy) >= radius + 0.14, "clear of the robot's base (link0)"
            for g, footprint in zip(task_geoms, footprints):
                gap = _distance_to_rectangle(xy, *footprint) - radius
                assert gap >= CLEARANCE - 1e-5, (i, m.geom(g).name, gap)
            for other_xy, _, _, other_radius in found[:k]:
                assert np.linalg.norm(xy - other_xy) >= radius + other_radius, "no two overlap"
    # most slots find room: at least the level's minimum of table distractors on average
    assert np.mean(counts) >= level.table_objects[0], counts
    assert max(counts) <= level.table_objects[1] + level.edge_objects[1]


def _hand_parts(env):
    """[(bottom above the TCP, reach in the table plane)] of the FR3 hand's and finger pads'
    geoms, read from the model at home."""
    m, home, tcp = env.mj_model, env._home_data, env.home_tcp
    parts = []
    for name in ("hand", "finger_pad1", "finger_pad2"):
        g = m.geom(name).id
        parts.append((home.geom_xpos[g, 2] - tcp[2] - m.geom_size[g, 2],
                      np.linalg.norm(home.geom_xpos[g, :2] - tcp[:2]) + np.hypot(*m.geom_size[g, :2])))
    return parts


def test_the_expert_hand_never_reaches_a_distractor(scenes):
    """Every expert target, with the FR3 hand and fingers around it, misses every distractor's
    footprint below the distractor's top."""
    _, env, _, states, _, actions, models, _ = scenes
    parts = _hand_parts(env)
    for i in range(GEOMETRY_SEEDS):
        targets = actions[i, :, :3]
        for xy, _, top, radius in _distractors(env, states, models, i):
            distance = np.linalg.norm(targets[:, :2] - xy, axis=1)
            for bottom, reach in parts:
                low = targets[:, 2] + bottom < top
                assert np.all(distance[low] >= radius + reach), (i, xy, distance[low].min())


def _largest_distractor(points):
    """(top, footprint radius), float[P] each, of the largest distractor that may stand at each
    point (P, 2): a table distractor in ``TABLE_REGION``, edge clutter in the band ``EDGE_OUTER``
    minus ``EDGE_INNER``, each at its largest half extents (a, b, c) (a shape's top is 2c, its
    footprint radius at most hypot(a, b), a box's); 0 where none may stand."""
    inside = lambda region: np.all((points >= region[0]) & (points <= region[1]), axis=-1)
    top, radius = np.zeros(len(points)), np.zeros(len(points))
    for where, (_, (a, b, c)) in ((inside(disturbance.TABLE_REGION), disturbance.TABLE_SIZES),
                                  (inside(disturbance.EDGE_OUTER) & ~inside(disturbance.EDGE_INNER),
                                   disturbance.EDGE_SIZES)):
        top = np.where(where, np.maximum(top, 2 * c), top)
        radius = np.where(where, np.maximum(radius, np.hypot(a, b)), radius)
    return top, radius


def test_the_keep_out_leaves_room_only_clear_of_the_task_and_the_expert_hand(scenes):
    """On a grid over the table, a footprint as large as the keep-out (the robot's and the
    task's) lets stand at a point, and as a distractor there may have, keeps CLEARANCE from every
    task object (a drawer over all of its travel) and clear of the robot's base, and misses the
    hand and the pads around every expert target where they come below the tallest distractor
    that may stand there: what the distractors drawn above show on a few seeds, everywhere."""
    task, env, _, states, _, actions, _, _ = scenes
    m = env.mj_model
    (x0, y0), (x1, y1) = disturbance.EDGE_OUTER
    points = np.stack(np.meshgrid(np.arange(x0, x1, GRID), np.arange(y0, y1, GRID)), -1).reshape(-1, 2)
    top, largest = _largest_distractor(points)
    clearance = jax.jit(lambda info: (disturbance.robot_keep_out(env.home_tcp) + env.keep_out(info))
                        .clearance(jnp.asarray(points, jnp.float32)).min(axis=1))
    parts, task_geoms = _hand_parts(env), _task_geoms(m, task)
    for i in range(KEEP_OUT_SEEDS):
        room = np.asarray(clearance(jax.tree.map(lambda x: x[i], states.info)), np.float64)
        free = (room >= 0) & (top > 0)
        p, r, tall = points[free], np.minimum(room, largest)[free], top[free]
        assert np.all(np.linalg.norm(p, axis=1) >= r + 0.14), "clear of the robot's base (link0)"
        for g in task_geoms:
            gap = _distance_to_rectangle(p, *_footprint(m, states.data, i, g)) - r
            assert gap.min() >= CLEARANCE - 1e-5, (i, m.geom(g).name, p[np.argmin(gap)], gap.min())
        targets = actions[i, :, :3]
        distance = np.linalg.norm(p[:, None] - targets[None, :, :2], axis=-1)  # (P, T)
        for bottom, reach in parts:
            low = targets[None, :, 2] + bottom < tall[:, None]
            miss = np.where(low, distance - r[:, None] - reach, np.inf).min(axis=1)
            assert miss.min() >= -1e-5, (i, p[np.argmin(miss)], miss.min())


def test_the_task_is_the_clean_episodes_and_only_the_disturbance_is_new(scenes):
    """Same key, same task scene and physics state at reset; the clean env has no distractors."""
    task, env, clean, states, (clean_data, clean_info), _, _, _ = scenes
    assert set(states.info) == set(clean_info) | {"q_command", "target", "disturbance"}
    for name, value in clean_info.items():
        np.testing.assert_array_equal(states.info[name], value)
    for field in ("qpos", "qvel", "mocap_pos"):
        np.testing.assert_array_equal(getattr(states.data, field), getattr(clean_data, field))
    ngeom = clean.mj_model.ngeom
    contype, conaffinity = env.mj_model.geom_contype, env.mj_model.geom_conaffinity
    assert not np.any(contype[ngeom:]) and not np.any(conaffinity[ngeom:]), "distractors collide"
    # level 0 compiles exactly the scene of the task's objects, as before the option existed
    before = scene.build_model(SCENE_XML[task](clean.config), timestep=clean.config.timestep)
    for field in ("geom_type", "geom_size", "geom_rgba", "geom_contype", "body_pos", "mat_rgba"):
        np.testing.assert_array_equal(getattr(clean.mj_model, field), getattr(before, field))
    names = [clean.mj_model.geom(g).name for g in range(clean.mj_model.ngeom)]
    # the scene's own geoms keep their ids; the disturbance's come after them
    assert [env.mj_model.geom(g).name for g in range(clean.mj_model.ngeom)] == names
    with pytest.raises(ValueError, match="disturbance"):
        make_env(task, disturbance=max(disturbance.LEVELS) + 1)


def test_the_same_key_draws_the_same_disturbance_in_another_env(scenes):
    """A second env built alike places, sizes and colours the first seed's distractors alike."""
    _, _, _, states, _, _, models, (twin_state, _, twin_model) = scenes
    for name, value in twin_state.info["disturbance"].items():
        np.testing.assert_array_equal(value, states.info["disturbance"][name][0])
    np.testing.assert_array_equal(twin_state.data.geom_xpos, states.data.geom_xpos[0])
    np.testing.assert_array_equal(twin_model.geom_rgba, models.geom_rgba[0])


def test_placements_differ_between_seeds(scenes):
    _, env, _, states, _, _, models, _ = scenes
    m = env.mj_model
    slots = [g for g in range(m.ngeom) if m.geom(g).name.startswith("distractor_")]
    positions = np.asarray(states.data.geom_xpos)[:, slots]
    for i in range(1, GEOMETRY_SEEDS):
        assert np.abs(positions[i] - positions[0]).max() > 0.01
    wall, table = m.geom("clutter_wall").id, m.geom("table").matid[0]
    assert len({tuple(models.geom_rgba[i, wall]) for i in range(GEOMETRY_SEEDS)}) == GEOMETRY_SEEDS
    assert len({tuple(models.mat_rgba[i, table]) for i in range(GEOMETRY_SEEDS)}) == GEOMETRY_SEEDS


@pytest.fixture(scope="module")
def keyboard_views():
    """Renders of seed 0 and 1 (all cameras, with geom ids) by two separately built disturbed
    keyboard envs and a clean one."""
    def views(env):
        def look(key):
            state = env.reset(key)
            return [env.render(state, env.camera(state, n)) for n in env.camera_names]
        look = jax.jit(look)  # one trace for both keys
        return jax.device_get(look(jax.random.PRNGKey(0))), jax.device_get(look(jax.random.PRNGKey(1)))

    first, second = (make_env("keyboard", image_size=IMAGE, disturbance=LEVEL) for _ in range(2))
    clean = make_env("keyboard", image_size=IMAGE)
    return first, views(first), views(second), views(clean)


def test_the_same_key_renders_the_same_disturbed_images_other_keys_other_ones(keyboard_views):
    _, (a0, a1), (b0, _), _ = keyboard_views
    for (rgb, depth, ids), (rgb_b, depth_b, ids_b) in zip(a0, b0):
        np.testing.assert_array_equal(rgb, rgb_b)
        np.testing.assert_array_equal(ids, ids_b)
    assert any(np.any(x[0] != y[0]) for x, y in zip(a0, a1))


def test_disturbed_views_add_clutter_and_leave_the_task_as_it_was(keyboard_views):
    """Where the disturbed render sees a geom of the clean scene other than the table, it sees
    it as the clean render does; the keyboard stays in full view of the global camera."""
    env, (views, _), _, (clean_views, _) = keyboard_views
    m = env.mj_model
    table = m.geom("table").id
    keyboard = [m.geom(n).id for n in ["keyboard_base"] + [f"key_{k}" for k in env.event_names]]
    new = np.arange(m.ngeom) >= make_env("keyboard", image_size=IMAGE).mj_model.ngeom
    seen_new = 0
    for (rgb, _, ids), (clean_rgb, _, clean_ids) in zip(views, clean_views):
        scene = (ids >= 0) & (ids != table) & ~new[np.maximum(ids, 0)]
        np.testing.assert_array_equal(rgb[scene], clean_rgb[scene])
        np.testing.assert_array_equal(ids[scene], clean_ids[scene])
        seen_new += int(np.sum(new[np.maximum(ids, 0)] & (ids >= 0)))
        on_table = (ids == table) & (clean_ids == table)
        assert np.all(np.any(rgb[on_table] != clean_rgb[on_table], axis=-1)), "the table's colour changed"
    global_ids, global_clean = views[0][2], clean_views[0][2]
    keyboard_pixels = np.isin(global_clean, keyboard)
    assert keyboard_pixels.sum() > 20
    np.testing.assert_array_equal(global_ids[keyboard_pixels], global_clean[keyboard_pixels])
    assert seen_new > 0, "the distractors are in view"


def test_the_expert_succeeds_in_a_disturbed_scene_with_distractors_on_the_keys():
    """One disturbed keyboard episode of the expert, with two more distractors standing on the
    space bar and the delete key, where the fingertip presses: pressing through them, it
    succeeds (distractors touch nothing)."""
    # the plan of this seed ends at step 125 of the task's 180: the episode is cut at 140
    env = make_env("keyboard", image_size=IMAGE, disturbance=LEVEL, max_steps=140)
    k_reset, k_plan = jax.random.split(jax.random.PRNGKey(3))

    @compiling.jit
    def episode(k_reset, k_plan):
        state = env.reset(k_reset)
        drawn = dict(state.info["disturbance"])
        keys = env.key_centers(state.info)
        on_keys = keys[:2].at[:, 2].add(drawn["body_pos"][:2, 2])  # resting on the key tops
        drawn["body_pos"] = drawn["body_pos"].at[:2].set(on_keys)
        drawn["geom_rgba"] = drawn["geom_rgba"].at[:2, 3].set(1.0)
        state = state.replace(info=dict(state.info, disturbance=drawn))
        plan = env.expert_plan(state, k_plan)
        final, _ = demos.rollout(env, state, demos.plan_actions(plan, env.max_steps), render=False)
        return demos.outcome(final)

    final = jax.device_get(episode(k_reset, k_plan))
    assert bool(final["success"]), final["events"][: final["event_count"]]
    assert int(final["metrics"]["physics_nan"]) == 0


def test_evaluate_takes_the_level_and_records_it():
    from experiments.evaluate import PolicyEvaluator, build_parser
    from tfdp_jax.eval import summary
    from tfdp_jax.eval.rollout import Rollouts

    parser = build_parser()
    assert parser.parse_args(["--checkpoint", "run"]).disturbance == 0
    assert parser.parse_args(["--checkpoint", "run", "--disturbance", "2"]).disturbance == 2
    policy = types.SimpleNamespace(config=types.SimpleNamespace(image_size=16))
    evaluator = PolicyEvaluator(policy, [0], task="keyboard", disturbance=1)
    assert evaluator.env.config.disturbance == 1 and evaluator.env.distractors is not None
    one = np.zeros(1, np.int32)
    rollouts = Rollouts(
        seeds=one, success=one.astype(bool), failed=~one.astype(bool), stage=one,
        events=np.full((1, 16), -1, np.int32), event_count=one, steps=one,
        tcp_path=np.zeros((1, 1, 3)), actions=np.zeros((1, 1, 4)),
        metrics=dict(action_nan=one, action_clipped=one, physics_nan=one), camera=None, frames=None,
        compile_seconds=0.0, run_seconds=0.0)
    results = summary(rollouts, evaluator.env, task="keyboard", variant="dp", sampler="ddim")
    assert results["disturbance"] == 1
