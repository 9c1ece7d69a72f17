"""The FR3 model against Franka's published kinematics and limits (independent NumPy DH)."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from tfdp_jax.sim.robot import controller, fr3, scene

# Franka's published modified-DH table and limits, typed in again here (not imported).
A = [0, 0, 0, 0.0825, -0.0825, 0, 0.088]
D = [0.333, 0, 0.316, 0, 0.384, 0, 0]
ALPHA = [0, -np.pi / 2, np.pi / 2, np.pi / 2, -np.pi / 2, np.pi / 2, np.pi / 2]
Q_MIN = [-2.7437, -1.7837, -2.9007, -3.0421, -2.8065, 0.5445, -3.0159]
Q_MAX = [2.7437, 1.7837, 2.9007, -0.1518, 2.8065, 4.5169, 3.0159]
TORQUE = [87, 87, 87, 87, 12, 12, 12]


def craig_dh_flange(q):
    """Flange pose by T = Π RotX(α) TransX(a) RotZ(q) TransZ(d) · TransZ(0.107), in NumPy."""
    T = np.eye(4)
    for a, d, alpha, qi in zip(A, D, ALPHA, q):
        rx = np.array([[1, 0, 0, 0], [0, np.cos(alpha), -np.sin(alpha), 0],
                       [0, np.sin(alpha), np.cos(alpha), 0], [0, 0, 0, 1]])
        tx = np.eye(4)
        tx[0, 3] = a
        rz = np.array([[np.cos(qi), -np.sin(qi), 0, 0], [np.sin(qi), np.cos(qi), 0, 0],
                       [0, 0, 1, 0], [0, 0, 0, 1]])
        tz = np.eye(4)
        tz[2, 3] = d
        T = T @ rx @ tx @ rz @ tz
    flange = np.eye(4)
    flange[2, 3] = 0.107
    return T @ flange


@pytest.fixture(scope="module")
def model():
    return scene.build_model()


@pytest.fixture(scope="module")
def random_configs():
    return np.random.default_rng(0).uniform(Q_MIN, Q_MAX, size=(100, 7))


def test_mjx_flange_matches_dh_at_100_configurations(model, random_configs):
    mx = mjx.put_model(model)
    data = mjx.make_data(mx)
    qadr = [model.joint(f"joint{i}").qposadr[0] for i in range(1, 8)]
    site = model.site("flange").id

    @jax.jit
    @jax.vmap
    def flange(q):
        d = mjx.kinematics(mx, data.replace(qpos=data.qpos.at[np.array(qadr)].set(q)))
        return d.site_xpos[site], d.site_xmat[site]

    pos, rot = jax.device_get(flange(jnp.asarray(random_configs, jnp.float32)))
    expected = np.stack([craig_dh_flange(q) for q in random_configs])
    assert np.abs(pos - expected[:, :3, 3]).max() < 1e-3
    assert np.abs(rot - expected[:, :3, :3]).max() < 1e-3


def test_ready_pose_flange_is_franka_published_position(model):
    # The FR3 / Panda ready pose puts the flange at (0.307, 0, 0.590) m.
    d = mujoco.MjData(model)
    d.qpos[:] = scene.home_qpos(model)
    mujoco.mj_kinematics(model, d)
    np.testing.assert_allclose(d.site("flange").xpos, [0.3069, 0.0, 0.5903], atol=1e-3)


def test_joint_ranges_velocity_and_torque_limits_are_fr3(model):
    ranges = np.array([model.joint(f"joint{i}").range for i in range(1, 8)])
    np.testing.assert_allclose(ranges[:, 0], Q_MIN)
    np.testing.assert_allclose(ranges[:, 1], Q_MAX)
    force = np.array([model.actuator(f"act_joint{i}").forcerange for i in range(1, 8)])
    np.testing.assert_allclose(force[:, 1], TORQUE)
    np.testing.assert_allclose(fr3.VELOCITY_LIMIT, [2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26])
    assert all(model.joint(f"joint{i}").limited[0] for i in range(1, 8))


def test_model_has_material_and_named_parts(model):
    assert model.nmat >= 1
    for name in ("flange", "tcp"):
        model.site(name)
    for name in ("finger_joint1", "finger_joint2"):
        model.joint(name)
    for name in ("global", "side", "wrist"):
        model.camera(name)


def test_tcp_pose_and_jacobian_match_numpy_dh(random_configs):
    tool = np.eye(4)
    c, s = np.cos(-np.pi / 4), np.sin(-np.pi / 4)
    tool[:2, :2] = [[c, -s], [s, c]]
    tool[2, 3] = 0.1034
    pose = jax.jit(controller.tcp_pose)
    for q in random_configs[:5]:
        pos, rot, jac = jax.device_get(pose(jnp.asarray(q, jnp.float32)))
        T = craig_dh_flange(q) @ tool
        np.testing.assert_allclose(pos, T[:3, 3], atol=1e-5)
        np.testing.assert_allclose(rot, T[:3, :3], atol=1e-5)
        eps = 1e-5
        numeric = np.stack([(craig_dh_flange(q + eps * np.eye(7)[i]) @ tool)[:3, 3] - T[:3, 3]
                            for i in range(7)], axis=1) / eps
        np.testing.assert_allclose(jac[:3], numeric, atol=1e-3)


def test_ik_reaches_target_with_downward_tool():
    home = controller.tcp_pose(jnp.asarray(fr3.READY_POSE, jnp.float32))
    target_rot = home[1]
    q = jnp.asarray(fr3.READY_POSE, jnp.float32)
    target = jnp.array([0.55, -0.12, 0.08])
    step = jax.jit(lambda q: controller.ik_command(q, target, target_rot, jnp.asarray(fr3.READY_POSE), 0.1))
    for _ in range(30):
        q = step(q)
    T = craig_dh_flange(np.asarray(q, np.float64))
    tcp = T[:3, 3] + T[:3, 2] * 0.1034
    assert np.linalg.norm(tcp - np.asarray(target)) < 1e-3
    assert T[2, 2] < -0.999  # tool z axis points straight down
    assert np.all(np.asarray(q) >= np.array(Q_MIN)) and np.all(np.asarray(q) <= np.array(Q_MAX))
