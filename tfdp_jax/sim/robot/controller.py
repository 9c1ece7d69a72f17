"""Cartesian controller: a TCP position target -> FR3 joint targets by damped-least-squares IK.

Each control step refines the previous joint command ``q`` towards the target with ``iterations``
Gauss-Newton steps on the kinematics of ``q`` (not of the measured joints, so the command
converges to the exact inverse kinematics whatever the servo lag):

    e   = [p* - p(q) ;  ½ Σ_k R(q)[:, k] × R*[:, k]]        (6,)  position and orientation error
    J   = [J_p ; J_r](q)                                    (6, 7) TCP Jacobian of the arm joints
    Δq  = Jᵀ (J Jᵀ + λ² I)⁻¹ e  +  (I - J⁺ J) k_null (q_home - q)

with ``R*`` the fixed downward tool orientation and the null-space term holding the elbow near the
ready pose. The total change per control step is clipped to the FR3 velocity limits times the
control period, and the command to the joint limits (less a margin).
"""

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from tfdp_jax.sim.robot import fr3


@dataclasses.dataclass(frozen=True)
class ControllerConfig:
    """Gains of the differential IK."""

    iterations: int = 2
    damping: float = 0.02  # λ of the damped least squares (m)
    nullspace_gain: float = 0.2
    limit_margin: float = 0.02  # rad kept clear of each joint limit


@dataclasses.dataclass(frozen=True)
class ArmIndex:
    """Static indices of the arm in a compiled model (NumPy, resolved once per model)."""

    qpos: np.ndarray  # (7,) qpos addresses of joint1..joint7
    dof: np.ndarray  # (7,) dof addresses
    finger_qpos: np.ndarray  # (2,)
    tcp_site: int
    arm_actuators: np.ndarray  # (7,)
    finger_actuators: np.ndarray  # (2,)

    @classmethod
    def from_model(cls, model: mujoco.MjModel) -> "ArmIndex":
        joint = lambda n: model.joint(n)
        return cls(
            qpos=np.array([joint(n).qposadr[0] for n in fr3.ARM_JOINTS]),
            dof=np.array([joint(n).dofadr[0] for n in fr3.ARM_JOINTS]),
            finger_qpos=np.array([joint(n).qposadr[0] for n in fr3.FINGER_JOINTS]),
            tcp_site=model.site("tcp").id,
            arm_actuators=np.array([model.actuator(f"act_{n}").id for n in fr3.ARM_JOINTS]),
            finger_actuators=np.array([model.actuator(f"act_finger{k}").id for k in (1, 2)]),
        )


def tcp_pose(q: jax.Array):
    """TCP position (3,), rotation (3, 3) and geometric Jacobian (6, 7) at arm joints ``q`` (7,).

    The forward kinematics of the DH chain that ``fr3`` compiles into the MJX model:
    T = Π_i RotX(α_i) TransX(a_i) RotZ(q_i) TransZ(d_i) · TransZ(d_F) RotZ(-π/4) TransZ(TCP_OFFSET),
    and for each hinge i (axis z_i through o_i, the columns of T_1..T_i):
    J_p[:, i] = z_i × (p - o_i),  J_r[:, i] = z_i.
    (Computed here rather than by ``mjx.kinematics`` + ``mjx.jac``, which re-run the whole model's
    body tree: that made one IK iteration cost more than ten physics steps on CPU.)
    """
    def link(T, i):
        ca, sa = np.cos(fr3.DH_ALPHA[i]), np.sin(fr3.DH_ALPHA[i])
        cq, sq = jnp.cos(q[i]), jnp.sin(q[i])
        a, d = fr3.DH_A[i], fr3.DH_D[i]
        step = jnp.array([
            [cq, -sq, 0.0, a],
            [sq * ca, cq * ca, -sa, -sa * d],
            [sq * sa, cq * sa, ca, ca * d],
            [0.0, 0.0, 0.0, 1.0],
        ])
        return T @ step

    frames = []
    T = jnp.eye(4)
    for i in range(7):
        T = link(T, i)
        frames.append(T)
    c, s = np.cos(-np.pi / 4), np.sin(-np.pi / 4)
    tool = np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, fr3.FLANGE_D + fr3.TCP_OFFSET], [0, 0, 0, 1]])
    T = T @ tool
    pos, rot = T[:3, 3], T[:3, :3]
    axes = jnp.stack([F[:3, 2] for F in frames])  # (7, 3)
    origins = jnp.stack([F[:3, 3] for F in frames])
    jac = jnp.concatenate([jnp.cross(axes, pos - origins).T, axes.T], axis=0)
    return pos, rot, jac


def orientation_error(rot: jax.Array, rot_target: jax.Array) -> jax.Array:
    """½ Σ_k rot[:, k] × rot_target[:, k]: the small rotation (3,) taking ``rot`` to ``rot_target``."""
    return 0.5 * jnp.sum(jnp.cross(rot.T, rot_target.T), axis=0)


def ik_command(
    q_command: jax.Array,
    target_pos: jax.Array,
    target_rot: jax.Array,
    q_home: jax.Array,
    control_dt: float,
    config: ControllerConfig = ControllerConfig(),
) -> jax.Array:
    """The next joint command (7,) from the previous one ``q_command`` (7,) and a TCP target (3,)."""
    lower = jnp.asarray(fr3.JOINT_MIN) + config.limit_margin
    upper = jnp.asarray(fr3.JOINT_MAX) - config.limit_margin
    max_delta = jnp.asarray(fr3.VELOCITY_LIMIT) * control_dt

    def refine(q, _):
        pos, rot, jac = tcp_pose(q)
        err = jnp.concatenate([target_pos - pos, orientation_error(rot, target_rot)])
        jjt = jac @ jac.T + config.damping**2 * jnp.eye(6)
        dq = jac.T @ jnp.linalg.solve(jjt, err)
        pinv = jac.T @ jnp.linalg.solve(jjt, jnp.eye(6))
        dq += (jnp.eye(7) - pinv @ jac) @ (config.nullspace_gain * (q_home - q))
        return jnp.clip(q + dq, lower, upper), None

    q, _ = jax.lax.scan(refine, q_command, None, length=config.iterations)
    return jnp.clip(q_command + jnp.clip(q - q_command, -max_delta, max_delta), lower, upper)


def finger_command(grip: jax.Array) -> jax.Array:
    """Finger servo targets (2,) for a gripper command in [0, 1] (0 open, 1 closed)."""
    opening = fr3.FINGER_TRAVEL * (1.0 - jnp.clip(grip, 0.0, 1.0))
    return jnp.stack([opening, opening])
