"""The renderer against independent references on a tiny scene of every supported geom type.

The references build each pixel's ray from K⁻¹ and T_cw with NumPy (float64) and intersect it with
the analytic plane and sphere, march it along the signed distance of a capsule and a cylinder
(sphere tracing; normals from the distance's gradient), or cast it with MuJoCo's own ``mjx.ray``;
depth, geom ids, normals (through the shading) and the agreement with ``trace.project`` are so
checked against geometry, not against the renderer's own output."""

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from tfdp_jax.sim.render import RenderOptions, render
from tfdp_jax.trace import Camera, project

SCENE = """
<mujoco>
  <asset><material name="red" rgba="0.9 0.1 0.1 1"/></asset>
  <worldbody>
    <geom name="floor" type="plane" size="1 1 0.1" rgba="0.8 0.8 0.8 1"/>
    <body name="ball" pos="-0.3 0 0.1">
      <freejoint/>
      <geom name="sphere" type="sphere" size="0.1" rgba="0.1 0.8 0.1 1" group="1"/>
    </body>
    <geom name="box" type="box" size="0.08 0.08 0.06" pos="0.3 0 0.06" material="red" group="2"/>
    <geom name="capsule" type="capsule" size="0.05 0.12" pos="0 0.25 0.05" euler="0 90 0"
          material="red" rgba="0.1 0.1 0.9 1" group="4"/>
    <geom name="ellipsoid" type="ellipsoid" size="0.08 0.05 0.06" pos="0.3 0.3 0.06"
          euler="0 0 30" rgba="0.8 0.5 0.1 1" group="2"/>
    <geom name="cylinder" type="cylinder" size="0.06 0.05" pos="-0.3 0.3 0.05"
          rgba="0.5 0.1 0.8 1" group="3"/>
    <body name="blocker" pos="0 -0.93 0.7">
      <geom name="blocker" type="box" size="0.05 0.05 0.05" rgba="1 1 0 1" group="2"/>
    </body>
  </worldbody>
</mujoco>
"""
EYE, TARGET, UP = np.array([0.0, -1.2, 1.0]), np.array([0.0, 0.0, 0.05]), np.array([0.0, 0.0, 1.0])
SIZE = 48
SPHERE_CENTRE, SPHERE_RADIUS = np.array([-0.3, 0.0, 0.1]), 0.1
FLOOR_HALF = 1.0
FLOOR_AND_SPHERE_ONLY = (1, 1, 0, 0, 0, 0)
UNSHADED = RenderOptions(ambient=1.0, diffuse=0.0, background=(0.0, 0.2, 1.0))
LAMBERT = RenderOptions(light_dir=(1.0, 0.0, -2.0), ambient=0.2, diffuse=0.7,
                        geomgroup=FLOOR_AND_SPHERE_ONLY)


@pytest.fixture(scope="module")
def scene():
    m = mujoco.MjModel.from_xml_string(SCENE)
    datas = []
    for ball_xy in ((-0.3, 0.0), (-0.3, 0.15)):
        d = mujoco.MjData(m)
        d.qpos[:2] = ball_xy
        mujoco.mj_forward(m, d)
        datas.append(mjx.put_data(m, d))
    ids = {name: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)
           for name in ("floor", "sphere", "box", "capsule", "ellipsoid", "cylinder", "blocker")}
    blocker_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "blocker")
    camera = Camera.look_at(EYE, TARGET, UP, 60.0, SIZE, SIZE)
    return dict(m=m, mx=mjx.put_model(m), data=datas[0], datas=datas, ids=ids,
                blocker_body=blocker_body, camera=camera)


@pytest.fixture(scope="module")
def rendered(scene):
    """Renders (as NumPy) of the first data and the test camera, one compile per options."""
    jitted = jax.jit(render, static_argnames="options")
    cache = {}

    def get(options=RenderOptions()):
        if options not in cache:
            out = jitted(scene["mx"], scene["data"], scene["camera"], options=options)
            cache[options] = tuple(np.asarray(x) for x in out)
        return cache[options]

    return get


def numpy_rays(camera):
    """Per pixel (v, u): origin (3,), direction d = Rᵀ K⁻¹ [u, v, 1] (H, W, 3), and R, t (float64)."""
    K = np.asarray(camera.K, np.float64)
    T = np.asarray(camera.T_cw, np.float64)
    R, t = T[:3, :3], T[:3, 3]
    v, u = np.mgrid[0:camera.height, 0:camera.width].astype(np.float64)
    pixels = np.stack([u, v, np.ones_like(u)], axis=-1)
    directions = pixels @ np.linalg.inv(K).T @ R
    return -R.T @ t, directions, R, t


def analytic_floor_and_sphere(camera, sphere_centre=SPHERE_CENTRE):
    """Nearest hit of each pixel's ray with the floor rectangle and the sphere (NumPy loops).

    Returns: which (H, W) in {-1: none, 0: floor, 1: sphere}, hit points (H, W, 3), camera-frame
    depth (H, W), and an (H, W) mask of pixels safely away from silhouettes and the floor's edge.
    """
    origin, directions, R, t = numpy_rays(camera)
    H, W = camera.height, camera.width
    which = np.full((H, W), -1)
    points = np.zeros((H, W, 3))
    safe = np.ones((H, W), bool)
    for v in range(H):
        for u in range(W):
            d = directions[v, u]
            hits = []
            if d[2] < 0:
                s = -origin[2] / d[2]
                p = origin + s * d
                edge = FLOOR_HALF - np.max(np.abs(p[:2]))
                safe[v, u] &= abs(edge) > 2e-3
                if edge >= 0:
                    hits.append((s, 0))
            oc = origin - sphere_centre
            closest = oc - (oc @ d) / (d @ d) * d
            safe[v, u] &= abs(np.linalg.norm(closest) - SPHERE_RADIUS) > 2e-3
            disc = (oc @ d) ** 2 - (d @ d) * (oc @ oc - SPHERE_RADIUS ** 2)
            if disc >= 0:
                s = (-(oc @ d) - np.sqrt(disc)) / (d @ d)
                if s > 0:
                    hits.append((s, 1))
            if hits:
                s, which[v, u] = min(hits)
                points[v, u] = origin + s * d
    depth = (points @ R.T + t)[..., 2]
    return which, points, depth, safe


def sphere_trace(sdf, camera, iterations=400):
    """Independent reference by marching each unit-speed pixel ray along a signed distance.

    Returns: hit (H, W) bool, hit points (H, W, 3), camera-frame depth (H, W), and a mask of
    pixels that are safe to compare (a clean hit, or a ray never within 2 mm of the surface).
    """
    origin, directions, R, t = numpy_rays(camera)
    unit = directions / np.linalg.norm(directions, axis=-1, keepdims=True)
    s = np.zeros(unit.shape[:2])
    closest = np.full(unit.shape[:2], np.inf)
    for _ in range(iterations):
        distance = sdf(origin + s[..., None] * unit)
        closest = np.minimum(closest, distance)
        s = np.minimum(s + distance, 5.0)
    points = origin + s[..., None] * unit
    hit = np.abs(sdf(points)) < 1e-7
    return hit, points, (points @ R.T + t)[..., 2], hit | (closest > 2e-3)


def capsule_sdf(p, a=np.array([-0.12, 0.25, 0.05]), b=np.array([0.12, 0.25, 0.05]), r=0.05):
    """Distance to the segment ab minus the radius."""
    h = np.clip(((p - a) @ (b - a)) / ((b - a) @ (b - a)), 0.0, 1.0)
    return np.linalg.norm(p - a - h[..., None] * (b - a), axis=-1) - r


def cylinder_sdf(p, centre=np.array([-0.3, 0.3, 0.05]), r=0.06, h=0.05):
    """The exact distance to a z-axis cylinder: outside part plus inside part of (rho - r, |z| - h)."""
    q = p - centre
    e = np.stack([np.hypot(q[..., 0], q[..., 1]) - r, np.abs(q[..., 2]) - h], axis=-1)
    return np.linalg.norm(np.maximum(e, 0.0), axis=-1) + np.minimum(e.max(axis=-1), 0.0)


def sdf_normal(sdf, points, eps=1e-5):
    """Unit gradient of the distance by central differences."""
    grad = np.stack([sdf(points + eps * e) - sdf(points - eps * e) for e in np.eye(3)], axis=-1)
    return grad / np.linalg.norm(grad, axis=-1, keepdims=True)


def to_uint8(colour):
    return np.round(np.clip(colour, 0.0, 1.0) * 255.0)


def test_depth_and_ids_match_analytic_floor_and_sphere(scene, rendered):
    _, depth, geom_id = rendered(LAMBERT)
    which, _, expected_depth, safe = analytic_floor_and_sphere(scene["camera"])
    expected_id = np.select([which == 0, which == 1],
                            [scene["ids"]["floor"], scene["ids"]["sphere"]], -1)
    assert {0, 1, -1} <= set(np.unique(which[safe]))  # the view holds floor, sphere and sky
    np.testing.assert_array_equal(geom_id[safe], expected_id[safe])
    hit = safe & (which >= 0)
    np.testing.assert_allclose(depth[hit], expected_depth[hit], rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(depth[safe & (which < 0)], RenderOptions().max_depth)


def test_projected_points_land_on_their_geoms(scene, rendered):
    _, depth, geom_id = rendered()
    camera, ids = scene["camera"], scene["ids"]
    towards_eye = (EYE - SPHERE_CENTRE) / np.linalg.norm(EYE - SPHERE_CENTRE)
    points = {"sphere": SPHERE_CENTRE + SPHERE_RADIUS * towards_eye,
              "box": np.array([0.3, 0.0, 0.12]),
              "capsule": np.array([0.0, 0.25, 0.1]),
              "ellipsoid": np.array([0.3, 0.3, 0.12]),
              "cylinder": np.array([-0.3, 0.3, 0.1]),
              "blocker": np.array([0.0, -0.93, 0.7])}
    for name, point in points.items():
        uv, point_depth, valid = (np.asarray(x) for x in project(camera, point))
        u, v = np.round(uv).astype(int)
        assert valid and 0 <= u < SIZE and 0 <= v < SIZE, name
        assert geom_id[v, u] == ids[name], name
    # The sphere's point nearest the camera: depth is stationary there, so the pixel agrees.
    uv, point_depth, _ = project(camera, points["sphere"])
    u, v = np.round(np.asarray(uv)).astype(int)
    np.testing.assert_allclose(depth[v, u], point_depth, atol=2e-3)
    # The cylinder's top disc (z = 0.1, r = 0.06) against the pixel ray's analytic crossing.
    uv, _, _ = project(camera, points["cylinder"])
    u, v = np.round(np.asarray(uv)).astype(int)
    origin, directions, R, t = numpy_rays(camera)
    d = directions[v, u]
    hit = origin + (0.1 - origin[2]) / d[2] * d
    assert np.hypot(*(hit[:2] - points["cylinder"][:2])) < 0.05
    np.testing.assert_allclose(depth[v, u], (R @ hit + t)[2], rtol=1e-5)


def test_floor_points_project_to_the_pixel_that_draws_them(scene, rendered):
    """Analytic floor hits of a few pixel centres project back onto exactly those pixels."""
    _, depth, geom_id = rendered(LAMBERT)
    which, points, _, safe = analytic_floor_and_sphere(scene["camera"])
    rows, cols = np.nonzero(safe & (which == 0))
    pick = np.linspace(0, rows.size - 1, 7).astype(int)
    uv, point_depth, valid = project(scene["camera"], points[rows[pick], cols[pick]])
    assert np.all(np.asarray(valid))
    np.testing.assert_allclose(np.asarray(uv), np.stack([cols[pick], rows[pick]], -1), atol=1e-3)
    np.testing.assert_allclose(depth[rows[pick], cols[pick]], point_depth, rtol=1e-5)
    assert np.all(geom_id[rows[pick], cols[pick]] == scene["ids"]["floor"])


def test_lambert_shading_of_floor_and_sphere(scene, rendered):
    rgb, _, _ = rendered(LAMBERT)
    which, points, _, safe = analytic_floor_and_sphere(scene["camera"])
    to_light = -np.array(LAMBERT.light_dir) / np.linalg.norm(LAMBERT.light_dir)
    floor = safe & (which == 0)
    expected_floor = to_uint8(0.8 * (LAMBERT.ambient + LAMBERT.diffuse * to_light[2]))
    assert floor.sum() > 100
    np.testing.assert_array_equal(rgb[floor], np.full((floor.sum(), 3), expected_floor))

    sphere = safe & (which == 1)
    normals = (points[sphere] - SPHERE_CENTRE) / SPHERE_RADIUS
    shade = LAMBERT.ambient + LAMBERT.diffuse * np.maximum(normals @ to_light, 0.0)
    expected = to_uint8(np.array([0.1, 0.8, 0.1]) * shade[:, None])
    assert sphere.sum() > 20 and np.ptp(expected[:, 1]) > 50  # both lit and shaded sides in view
    np.testing.assert_allclose(rgb[sphere], expected, atol=1)


@pytest.mark.parametrize("name, sdf, group, eye, target, rgb", [
    ("capsule", capsule_sdf, 4, (0.3, 0.02, 0.3), (0.05, 0.25, 0.05), (0.1, 0.1, 0.9)),
    ("cylinder", cylinder_sdf, 3, (-0.15, 0.05, 0.3), (-0.3, 0.3, 0.05), (0.5, 0.1, 0.8)),
])
def test_capsule_and_cylinder_match_sphere_tracing(scene, name, sdf, group, eye, target, rgb):
    """Silhouette, depth and Lambert shading (normal from the SDF's gradient) of a close-up."""
    camera = Camera.look_at(np.array(eye), np.array(target), UP, 60.0, SIZE, SIZE)
    options = dataclasses.replace(LAMBERT, geomgroup=tuple(int(g == group) for g in range(6)))
    out = jax.jit(render, static_argnames="options")(scene["mx"], scene["data"], camera,
                                                      options=options)
    colour, depth, geom_id = (np.asarray(x) for x in out)
    hit, points, expected_depth, safe = sphere_trace(sdf, camera)
    assert hit[safe].sum() > 150 and (~hit[safe]).sum() > 100
    np.testing.assert_array_equal(geom_id[safe] == scene["ids"][name], hit[safe])
    np.testing.assert_allclose(depth[hit], expected_depth[hit], rtol=1e-4)

    normals = sdf_normal(sdf, points[hit])
    toward_camera = numpy_rays(camera)[0] - points[hit]
    normals *= np.sign(np.sum(normals * toward_camera, axis=-1, keepdims=True))
    to_light = -np.array(options.light_dir) / np.linalg.norm(options.light_dir)
    shade = options.ambient + options.diffuse * np.maximum(normals @ to_light, 0.0)
    expected = to_uint8(np.array(rgb) * shade[:, None])
    off_by = np.abs(colour[hit].astype(int) - expected).max(axis=-1)
    assert np.mean(off_by <= 1) > 0.98  # the cylinder's rims have no unique normal


def test_colours_follow_mujocos_material_rule(scene, rendered):
    """Material rgba unless the geom sets its own; plain rgba without material; background."""
    options = UNSHADED
    rgb, _, geom_id = rendered(options)
    expected = {"floor": (0.8, 0.8, 0.8), "box": (0.9, 0.1, 0.1), "capsule": (0.1, 0.1, 0.9),
                "sphere": (0.1, 0.8, 0.1)}
    for name, colour in expected.items():
        mask = geom_id == scene["ids"][name]
        assert mask.any(), name
        np.testing.assert_array_equal(rgb[mask], np.broadcast_to(to_uint8(np.array(colour)),
                                                                 (mask.sum(), 3)), name)
    assert (geom_id == -1).any()
    np.testing.assert_array_equal(rgb[geom_id == -1][0], to_uint8(np.array(options.background)))


def test_geomgroup_and_bodyexclude_hide_geoms(scene, rendered):
    ids = scene["ids"]
    _, _, shown = rendered()
    _, depth, hidden = rendered(RenderOptions(geomgroup=(1, 0, 1, 1, 1, 1),
                                              bodyexclude=(scene["blocker_body"],)))
    for name in ("sphere", "blocker"):
        assert (shown == ids[name]).any() and not (hidden == ids[name]).any(), name
    for name in ("box", "capsule"):
        assert (hidden == ids[name]).any(), name
    # Behind the blocker there is floor, at the floor's analytic depth.
    which, _, floor_depth, safe = analytic_floor_and_sphere(scene["camera"])
    behind = (shown == ids["blocker"]) & safe & (which == 0)
    assert behind.sum() > 5
    assert np.all(hidden[behind] == ids["floor"])
    np.testing.assert_allclose(depth[behind], floor_depth[behind], rtol=1e-5)


@pytest.fixture(scope="module")
def batched(scene):
    return jax.jit(jax.vmap(render, in_axes=(None, 0, 0)))


def test_vmap_over_data_and_cameras_equals_single_renders(scene, rendered, batched):
    other_camera = Camera.look_at(np.array([0.9, -0.9, 0.8]), TARGET, UP, 50.0, SIZE, SIZE)
    datas = jax.tree.map(lambda *x: jnp.stack(x), *scene["datas"])
    cameras = jax.tree.map(lambda *x: jnp.stack(x), scene["camera"], other_camera)
    outs = [np.asarray(x) for x in batched(scene["mx"], datas, cameras)]
    single = jax.jit(render)
    for i, (data, camera) in enumerate(zip(scene["datas"], (scene["camera"], other_camera))):
        for batch_out, single_out in zip(outs, single(scene["mx"], data, camera)):
            np.testing.assert_array_equal(batch_out[i], np.asarray(single_out))
    np.testing.assert_array_equal(outs[0][0], rendered()[0])
    assert not np.array_equal(outs[2][0], outs[2][1])


def test_vmap_over_randomised_colours(scene, rendered):
    """A model batched over geom_rgba (visual disturbances) renders each env in its colours."""
    flat = UNSHADED
    axes = jax.tree.map(lambda _: None, scene["mx"]).replace(geom_rgba=0)
    floor = scene["ids"]["floor"]
    rgba = np.stack([scene["m"].geom_rgba] * 2)
    rgba[1, floor] = (0.2, 0.4, 0.6, 1.0)
    models = scene["mx"].replace(geom_rgba=jnp.asarray(rgba))
    colours = jax.jit(jax.vmap(lambda m: render(m, scene["data"], scene["camera"], flat)[0],
                               in_axes=(axes,)))(models)
    colours = np.asarray(colours)
    np.testing.assert_array_equal(colours[0], rendered(flat)[0])
    on_floor = rendered(flat)[2] == floor
    np.testing.assert_array_equal(colours[1][on_floor][0], to_uint8(np.array([0.2, 0.4, 0.6])))
    np.testing.assert_array_equal(colours[1][~on_floor], colours[0][~on_floor])


def test_degenerate_views_stay_finite(scene, batched):
    """A camera inside the sphere sees its inner wall; one facing the sky sees nothing."""
    inside = Camera.look_at(SPHERE_CENTRE, SPHERE_CENTRE + [0.0, 1.0, 0.0], UP, 60.0, SIZE, SIZE)
    sky = Camera.look_at(np.array([0.0, 0.0, 1.5]), np.array([0.0, 0.2, 3.0]), UP, 60.0, SIZE, SIZE)
    datas = jax.tree.map(lambda x: jnp.stack([x, x]), scene["data"])
    cameras = jax.tree.map(lambda *x: jnp.stack(x), inside, sky)
    rgb, depth, geom_id = (np.asarray(x) for x in batched(scene["mx"], datas, cameras))
    assert np.all(np.isfinite(depth))
    assert np.all(geom_id[0] == scene["ids"]["sphere"])
    assert np.all((depth[0] > 0) & (depth[0] <= SPHERE_RADIUS + 1e-5))
    assert np.all(geom_id[1] == -1) and np.all(depth[1] == RenderOptions().max_depth)
    assert rgb.dtype == np.uint8 and np.all(rgb[1] == to_uint8(np.array(RenderOptions().background)))


def test_axis_parallel_rays_hit_flat_tops_exactly(scene, batched):
    """Straight down through the centre of an odd-sized image: d = (0, 0, -1) exactly."""
    cameras = [Camera.look_at(np.array([x, y, 1.0]), np.array([x, y, 0.0]), (0.0, 1.0, 0.0),
                              30.0, 9, 9) for x, y in ((0.3, 0.0), (-0.3, 0.3))]
    datas = jax.tree.map(lambda x: jnp.stack([x, x]), scene["data"])
    cameras = jax.tree.map(lambda *x: jnp.stack(x), *cameras)
    rgb, depth, geom_id = (np.asarray(x) for x in batched(scene["mx"], datas, cameras))
    assert np.all(np.isfinite(depth))
    assert geom_id[0, 4, 4] == scene["ids"]["box"] and geom_id[1, 4, 4] == scene["ids"]["cylinder"]
    np.testing.assert_allclose(depth[:, 4, 4], [1.0 - 0.12, 1.0 - 0.1], rtol=1e-6)


def test_agrees_with_mjx_ray(scene, rendered):
    """MuJoCo's own ray caster (which skips cylinders: hidden here) finds the same hits."""
    groups = (1, 1, 1, 0, 1, 1)
    _, depth, geom_id = rendered(RenderOptions(geomgroup=groups))
    origin, directions, _, _ = numpy_rays(scene["camera"])
    cast = jax.jit(jax.vmap(lambda vec: mjx.ray(scene["mx"], scene["data"],
                                                 jnp.asarray(origin, jnp.float32), vec, groups)))
    dist, ids = (np.asarray(x) for x in cast(jnp.asarray(directions.reshape(-1, 3), jnp.float32)))
    ids, dist = ids.reshape(SIZE, SIZE), dist.reshape(SIZE, SIZE)
    assert set(scene["ids"].values()) - {scene["ids"]["cylinder"]} <= set(np.unique(ids))
    assert np.mean(ids == geom_id) > 0.995  # float32 ties at silhouettes may differ
    same = (ids == geom_id) & (ids >= 0)
    np.testing.assert_allclose(depth[same], dist[same], rtol=1e-4)


def test_model_without_material_renders_geom_colours(scene):
    plain = mujoco.MjModel.from_xml_string(
        '<mujoco><worldbody><geom type="sphere" size="0.3" rgba="0 1 0 1"/></worldbody></mujoco>')
    d = mujoco.MjData(plain)
    mujoco.mj_forward(plain, d)
    camera = Camera.look_at(np.array([0.0, -2.0, 0.0]), np.zeros(3), UP, 40.0, 8, 8)
    options = RenderOptions(ambient=1.0, diffuse=0.0)
    rgb, _, geom_id = jax.jit(render, static_argnames="options")(
        mjx.put_model(plain), mjx.put_data(plain, d), camera, options=options)
    assert np.all(np.asarray(geom_id)[3:5, 3:5] == 0)
    np.testing.assert_array_equal(np.asarray(rgb)[4, 4], [0, 255, 0])


def test_bad_arguments_raise(scene):
    mesh = mujoco.MjModel.from_xml_string(
        '<mujoco><asset><mesh name="tetra" vertex="0 0 0 1 0 0 0 1 0 0 0 1"/></asset>'
        '<worldbody><geom type="mesh" mesh="tetra"/></worldbody></mujoco>')
    d = mujoco.MjData(mesh)
    mujoco.mj_forward(mesh, d)
    with pytest.raises(ValueError, match="mesh"):
        render(mjx.put_model(mesh), mjx.put_data(mesh, d), scene["camera"])
    bad_camera = Camera(K=jnp.eye(2), T_cw=jnp.eye(4), height=8, width=8)
    with pytest.raises(ValueError, match="camera.K"):
        render(scene["mx"], scene["data"], bad_camera)
    with pytest.raises(ValueError, match="geomgroup"):
        RenderOptions(geomgroup=(1, 0))
    with pytest.raises(ValueError, match="light_dir"):
        RenderOptions(light_dir=(0.0, 0.0, 0.0))
