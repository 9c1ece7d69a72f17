"""Camera constructors and the paper's pinhole projection, against hand-built cases, MuJoCo's own
camera frames, and a NumPy float64 loop over the projection equation."""

import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from tfdp_jax.trace import Camera, gaussian_field, project

H, W = 24, 32


def project_reference(K, T_cw, points):
    """float64 loop: p_c = T_cw [p; 1], [ũ, ṽ, z̃] = K p_c, (u, v) = (ũ/z̃, ṽ/z̃)."""
    K, T_cw = np.asarray(K, np.float64), np.asarray(T_cw, np.float64)
    uv, depth = [], []
    for p in np.asarray(points, np.float64):
        p_c = [sum(T_cw[i, j] * ph for j, ph in enumerate([*p, 1.0])) for i in range(3)]
        h = [sum(K[i, j] * p_c[j] for j in range(3)) for i in range(3)]
        uv.append((h[0] / h[2], h[1] / h[2]))
        depth.append(p_c[2])
    return np.array(uv), np.array(depth)


@pytest.fixture(scope="module")
def camera():
    return Camera.look_at(eye=[1.2, -0.8, 1.0], target=[0.4, 0.1, 0.1], up=[0, 0, 1],
                          fovy_deg=50.0, height=H, width=W)


@pytest.fixture(scope="module")
def project_jit():
    return jax.jit(project)


def test_look_at_matches_hand_built_camera():
    # At x = 1 looking along -x with z up: right = +y, down = -z, forward = -x (world).
    cam = Camera.look_at([1.0, 0.0, 0.5], [0.0, 0.0, 0.5], [0.0, 0.0, 1.0], 60.0, H, W)
    R = np.array([[0, 1, 0], [0, 0, -1], [-1, 0, 0]], np.float64)
    t = -R @ np.array([1.0, 0.0, 0.5])
    f = (H / 2) / math.tan(math.radians(30.0))
    K = np.array([[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1]])
    np.testing.assert_allclose(cam.T_cw[:3, :3], R, atol=1e-6)
    np.testing.assert_allclose(cam.T_cw[:3, 3], t, atol=1e-6)
    np.testing.assert_allclose(cam.T_cw[3], [0, 0, 0, 1])
    np.testing.assert_allclose(cam.K, K, rtol=1e-6)
    assert cam.K.dtype == jnp.float32 and cam.T_cw.dtype == jnp.float32
    assert (cam.height, cam.width) == (H, W)
    # The target is at the principal point; a point 0.1 m to the right (+y) and up (+z).
    uv, depth, valid = project(cam, jnp.array([[0.0, 0.0, 0.5], [0.0, 0.1, 0.6]]))
    np.testing.assert_allclose(uv, [[(W - 1) / 2, (H - 1) / 2],
                                    [(W - 1) / 2 + 0.1 * f, (H - 1) / 2 - 0.1 * f]], atol=1e-4)
    np.testing.assert_allclose(depth, [1.0, 1.0], atol=1e-6)
    assert bool(valid.all())


def test_from_intrinsics_places_the_entries():
    T = np.eye(4, dtype=np.float32)
    T[:3, 3] = [0.1, 0.2, 0.3]
    cam = Camera.from_intrinsics(100.0, 90.0, 15.5, 11.5, T, H, W)
    np.testing.assert_allclose(cam.K, [[100, 0, 15.5], [0, 90, 11.5], [0, 0, 1]])
    np.testing.assert_allclose(cam.T_cw, T)


MJCF = """
<mujoco><worldbody>
  <camera name="fixed" pos="1 0 0.5" xyaxes="0 1 0 0 0 1" fovy="60"/>
  <camera name="tracking" pos="0.8 -0.6 1.2" mode="targetbody" target="box" fovy="45"/>
  <body name="box" pos="0.1 0.2 0.3"><geom size="0.01"/></body>
</worldbody></mujoco>
"""


@pytest.fixture(scope="module")
def mujoco_cameras():
    model = mujoco.MjModel.from_xml_string(MJCF)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return model, data


def test_from_mujoco_matches_hand_built_look_at(mujoco_cameras):
    model, data = mujoco_cameras
    cam = Camera.from_mujoco(data.cam_xpos[0], data.cam_xmat[0], model.cam_fovy[0], H, W)
    ref = Camera.look_at([1.0, 0.0, 0.5], [0.0, 0.0, 0.5], [0.0, 0.0, 1.0], 60.0, H, W)
    np.testing.assert_allclose(cam.T_cw, ref.T_cw, atol=1e-6)
    np.testing.assert_allclose(cam.K, ref.K, rtol=1e-6)


def test_from_mujoco_tracking_camera_centres_its_target(mujoco_cameras):
    model, data = mujoco_cameras
    cam = Camera.from_mujoco(data.cam_xpos[1], data.cam_xmat[1].reshape(3, 3),
                             model.cam_fovy[1], H, W)
    target = data.xpos[model.body("box").id]
    ref = Camera.look_at(data.cam_xpos[1], target, [0.0, 0.0, 1.0], 45.0, H, W)
    np.testing.assert_allclose(cam.T_cw, ref.T_cw, atol=1e-5)
    uv, depth, valid = project(cam, jnp.asarray(target))
    np.testing.assert_allclose(uv, [(W - 1) / 2, (H - 1) / 2], atol=1e-4)
    np.testing.assert_allclose(depth, np.linalg.norm(target - data.cam_xpos[1]), rtol=1e-6)
    # MuJoCo's y axis is up in the image: a point above the target appears at a smaller row.
    uv_above, _, _ = project(cam, jnp.asarray(target + [0.0, 0.0, 0.05]))
    assert uv_above[1] < uv[1]


def test_from_mujoco_is_jittable_with_traced_pose(mujoco_cameras):
    model, data = mujoco_cameras
    make = jax.jit(lambda pos, xmat: Camera.from_mujoco(pos, xmat, 60.0, H, W))
    cam = make(jnp.asarray(data.cam_xpos[0]), jnp.asarray(data.cam_xmat[0]))
    ref = Camera.from_mujoco(data.cam_xpos[0], data.cam_xmat[0], 60.0, H, W)
    np.testing.assert_allclose(cam.T_cw, ref.T_cw, atol=1e-6)
    assert (cam.height, cam.width) == (H, W)


def test_project_matches_loop_reference(camera, project_jit):
    rng = np.random.default_rng(0)
    points = rng.uniform([-0.5, -0.5, 0.0], [1.0, 1.0, 1.0], size=(2, 5, 3)).astype(np.float32)
    uv, depth, valid = project_jit(camera, points)
    assert uv.shape == (2, 5, 2) and depth.shape == (2, 5) and valid.shape == (2, 5)
    ref_uv, ref_depth = project_reference(camera.K, camera.T_cw, points.reshape(-1, 3))
    np.testing.assert_allclose(uv.reshape(-1, 2), ref_uv, rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(depth.reshape(-1), ref_depth, rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(valid.reshape(-1), ref_depth > 1e-6)


def test_points_behind_the_camera_are_invalid_and_finite(camera, project_jit):
    eye = np.array([1.2, -0.8, 1.0])
    forward = np.array([0.4, 0.1, 0.1]) - eye
    points = np.stack([eye - 0.5 * forward, eye, eye + 0.5 * forward]).astype(np.float32)
    uv, depth, valid = project_jit(camera, points)
    np.testing.assert_array_equal(valid, [False, False, True])
    assert depth[0] < 0 and abs(depth[1]) < 1e-5
    assert bool(jnp.isfinite(uv).all())


def test_project_vmaps_over_cameras(camera):
    other = Camera.look_at([0.0, 1.5, 0.8], [0.3, 0.0, 0.2], [0, 0, 1], 70.0, H, W)
    cams = jax.tree.map(lambda a, b: jnp.stack([a, b]), camera, other)
    points = jnp.array([[0.2, 0.1, 0.3], [0.5, -0.2, 0.1]])
    uv, _, _ = jax.vmap(project, in_axes=(0, None))(cams, points)
    for i, cam in enumerate((camera, other)):
        ref_uv, _ = project_reference(cam.K, cam.T_cw, points)
        np.testing.assert_allclose(uv[i], ref_uv, rtol=1e-5, atol=1e-4)


def test_grad_through_project_and_field_is_finite(camera):
    eye = np.array([1.2, -0.8, 1.0])
    points = jnp.array([[0.4, 0.1, 0.1], [0.5, 0.0, 0.2], eye + [0.3, -0.2, 0.0],
                        [0.3, 0.2, 0.15]], jnp.float32)

    def loss(points_w, T_cw):
        uv, _, valid = project(camera.replace(T_cw=T_cw), points_w)
        return jnp.sum(gaussian_field(uv, valid, H, W, 2.0) ** 2)

    g_points, g_pose = jax.grad(loss, argnums=(0, 1))(points, camera.T_cw)
    assert bool(jnp.isfinite(g_points).all()) and bool(jnp.isfinite(g_pose).all())
    assert float(jnp.abs(g_points[0]).sum()) > 0  # the visible points do move the field
    # Check one directional derivative against a central difference.
    direction = jnp.zeros_like(points).at[1, 0].set(1.0)
    eps = 1e-3
    numeric = (loss(points + eps * direction, camera.T_cw)
               - loss(points - eps * direction, camera.T_cw)) / (2 * eps)
    np.testing.assert_allclose(g_points[1, 0], numeric, rtol=2e-2)


def test_bad_inputs_raise_value_errors(camera):
    with pytest.raises(ValueError, match=r"points_w.*\[\.\.\., 3\]"):
        project(camera, jnp.zeros((4, 2)))
    with pytest.raises(ValueError, match=r"camera\.K.*\(3, 3\)"):
        project(camera.replace(K=jnp.eye(4)), jnp.zeros((4, 3)))
    with pytest.raises(ValueError, match=r"camera\.T_cw.*\(4, 4\)"):
        project(camera.replace(T_cw=jnp.eye(3)), jnp.zeros((4, 3)))
    with pytest.raises(ValueError, match=r"T_cw.*\(4, 4\)"):
        Camera.from_intrinsics(10.0, 10.0, 5.0, 5.0, np.eye(3), H, W)
    with pytest.raises(ValueError, match=r"xmat.*\(3, 3\)"):
        Camera.from_mujoco(np.zeros(3), np.eye(2), 45.0, H, W)
    with pytest.raises(ValueError, match=r"eye.*\(3,\)"):
        Camera.look_at([0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0], 45.0, H, W)
    with pytest.raises(ValueError, match="height and width"):
        Camera.look_at([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0], 45.0, 0, W)
