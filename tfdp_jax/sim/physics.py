"""``physics_step``: ``mjx.step`` for our models, with a kinematics pass that batches well on CPU.

On XLA:CPU, ``mjx.kinematics`` under ``jax.vmap`` cost ~100 ms per call for the FR3 scene (two
envs; 0.1 ms for every other stage of the step), which made batched rollouts ~200x slower per env
than single ones. ``kinematics`` below computes the same quantities for trees of hinge and slide
joints (no free / ball joints, no mocap bodies: what our scenes use), one body at a time in
topological order:

    p_b = p_parent + R(q_parent) body_pos_b,   q_b = q_parent ⊗ body_quat_b,
    per joint j of b:  anchor_j = p_b + R(q_b) jnt_pos_j,   axis_j = R(q_b) jnt_axis_j,
      hinge: q_b ← q_b ⊗ quat(jnt_axis_j, θ_j - θ0_j),  p_b ← anchor_j - R(q_b) jnt_pos_j,
      slide: p_b ← p_b + axis_j (θ_j - θ0_j),

then the inertial, geom and site frames by ``local_to_global``. ``physics_step`` is
``mjx.forward`` followed by the Euler integrator, stage by stage as MJX composes it, with this
kinematics in place of ``mjx.kinematics``.
"""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx
from mujoco.mjx._src import math as mjx_math
from mujoco.mjx._src import support


def check_supported(model: mujoco.MjModel) -> None:
    """Raises ValueError unless every joint is a hinge or slide and no body is mocap."""
    bad = [model.joint(j).name for j in range(model.njnt)
           if int(model.jnt_type[j]) not in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))]
    if bad or model.nmocap:
        raise ValueError(f"physics.kinematics supports hinge/slide joints and no mocap; got joints {bad}, "
                         f"{model.nmocap} mocap bodies")


def kinematics(m: mjx.Model, d: mjx.Data) -> mjx.Data:
    """Body, joint, geom and site frames from ``qpos`` (see the module docstring)."""
    parent = np.asarray(m.body_parentid)
    jnt_adr, jnt_num = np.asarray(m.body_jntadr), np.asarray(m.body_jntnum)
    jnt_type, qpos_adr = np.asarray(m.jnt_type), np.asarray(m.jnt_qposadr)
    xpos = [jnp.zeros(3)]
    xquat = [jnp.array([1.0, 0.0, 0.0, 0.0])]
    anchors, axes = [None] * m.njnt, [None] * m.njnt
    for b in range(1, m.nbody):
        pos = xpos[parent[b]] + mjx_math.rotate(m.body_pos[b], xquat[parent[b]])
        quat = mjx_math.quat_mul(xquat[parent[b]], m.body_quat[b])
        for j in range(jnt_adr[b], jnt_adr[b] + jnt_num[b]):
            anchor = pos + mjx_math.rotate(m.jnt_pos[j], quat)
            axis = mjx_math.rotate(m.jnt_axis[j], quat)
            angle = d.qpos[qpos_adr[j]] - m.qpos0[qpos_adr[j]]
            if int(jnt_type[j]) == int(mujoco.mjtJoint.mjJNT_HINGE):
                quat = mjx_math.quat_mul(quat, mjx_math.axis_angle_to_quat(m.jnt_axis[j], angle))
                pos = anchor - mjx_math.rotate(m.jnt_pos[j], quat)
            else:
                pos = pos + axis * angle
            anchors[j], axes[j] = anchor, axis
        xpos.append(pos)
        xquat.append(quat)
    xpos, xquat = jnp.stack(xpos), jnp.stack(xquat)
    xmat = jax.vmap(mjx_math.quat_to_mat)(xquat)
    to_global = jax.vmap(support.local_to_global)
    xipos, ximat = to_global(xpos, xquat, m.body_ipos, m.body_iquat)
    geom_xpos, geom_xmat = to_global(xpos[m.geom_bodyid], xquat[m.geom_bodyid], m.geom_pos, m.geom_quat)
    site_xpos, site_xmat = to_global(xpos[m.site_bodyid], xquat[m.site_bodyid], m.site_pos, m.site_quat)
    return d.replace(
        xanchor=jnp.stack(anchors) if m.njnt else jnp.zeros((0, 3)),
        xaxis=jnp.stack(axes) if m.njnt else jnp.zeros((0, 3)),
        xpos=xpos, xquat=xquat, xmat=xmat, xipos=xipos, ximat=ximat,
        geom_xpos=geom_xpos, geom_xmat=geom_xmat, site_xpos=site_xpos, site_xmat=site_xmat,
    )


def fwd_position(m: mjx.Model, d: mjx.Data) -> mjx.Data:
    """``mjx.fwd_position`` with ``kinematics`` above (our models have no tendons)."""
    d = mjx.com_pos(m, kinematics(m, d))
    d = mjx.camlight(m, d)
    d = mjx.factor_m(m, mjx.crb(m, d))
    d = mjx.make_constraint(m, mjx.collision(m, d))
    return mjx.transmission(m, d)


def physics_step(m: mjx.Model, d: mjx.Data) -> mjx.Data:
    """One Euler step of the forward dynamics, as ``mjx.step`` (Euler integrator) computes it."""
    d = fwd_position(m, d)
    d = mjx.fwd_velocity(m, d)
    d = mjx.fwd_acceleration(m, mjx.fwd_actuation(m, d))
    d = mjx.solve(m, d)
    return mjx.euler(m, d)
