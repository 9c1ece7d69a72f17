"""Objects the tasks share: a graspable cube and flat marks on the table (drawers and a bin later).

A cube is a box of half side ``h`` on a free joint. Its collision bits (``fr3``) let it rest on the
table and be squeezed by the two finger pads, and nothing else: the fingertip sphere and the arm
pass through it. It is held by friction alone: with pad force ``N`` per finger and friction
coefficient ``mu`` (MuJoCo takes the larger of the two geoms'), it stays in the hand while
``2 mu N > m g``. The contact's ``solref`` = (time constant, damping ratio) and ``solimp`` set
how soft it is (MuJoCo clamps the time constant to at least two physics steps). Soft friction lets
a held cube creep down between the pads, whatever its mass and the grip force: in the place-cube
scene at the 20 ms step it stays in the hand for several seconds, more than the expert's carries
(about 3 s) but not for ever. A larger ``opt.impratio`` (stiffer friction) stopped the creep in
MuJoCo but made MJX squirt an off-centre cube out of the closing fingers, so it stays at 1.

A mark is a thin visual square on a mocap body: it collides with nothing, and a task moves it per
episode through ``data.mocap_pos``.

The free joint's 7 qpos are ``(x, y, z, qw, qx, qy, qz)`` and its 6 dofs ``(v, ω)``, linear first.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
from mujoco import mjx

from tfdp_jax.sim.robot import fr3

MARK_HALF_THICKNESS = 0.0005


def _vec(v) -> str:
    return " ".join(f"{float(x):.6g}" for x in v)


def cube_xml(name: str, half: float, mass: float, material: str, pos, friction: float,
             solref: tuple[float, float], solimp: tuple[float, float, float]) -> str:
    """A free cube body ``name`` (geom ``name`` too) of half side ``half`` resting at ``pos``."""
    return (
        f'<body name="{name}" pos="{_vec(pos)}"><freejoint name="{name}"/>'
        f'<geom name="{name}" type="box" size="{half} {half} {half}" mass="{mass}" '
        f'material="{material}" friction="{friction} 0.005 0.0001" condim="3" '
        f'solref="{_vec(solref)}" solimp="{_vec(solimp)}" '
        f'contype="{fr3.GRASPABLE_BITS}" conaffinity="{fr3.STATIC_BITS}"/></body>'
    )


def mark_xml(name: str, half: float, material: str, pos) -> str:
    """A mocap body ``name`` with a square ``2 half`` wide lying on the table (no collision)."""
    return (
        f'<body name="{name}" mocap="true" pos="{_vec(pos)}">'
        f'<geom name="{name}" type="box" size="{half} {half} {MARK_HALF_THICKNESS}" '
        f'pos="0 0 {MARK_HALF_THICKNESS}" material="{material}" contype="0" conaffinity="0"/></body>'
    )


@dataclasses.dataclass(frozen=True)
class Cube:
    """Where a free cube lives in a compiled model (static indices, resolved once).

    Attributes:
      qpos: address of the free joint's first qpos; dof: of its first dof; geom: the box's id.
      half: the half side (m).
    """

    qpos: int
    dof: int
    geom: int
    half: float

    @classmethod
    def from_model(cls, model: mujoco.MjModel, name: str) -> "Cube":
        joint = model.joint(name)
        geom = model.geom(name)
        return cls(qpos=int(joint.qposadr[0]), dof=int(joint.dofadr[0]), geom=int(geom.id),
                   half=float(geom.size[0]))

    def position(self, data: mjx.Data) -> jax.Array:
        """float32[3], the cube's centre (world)."""
        return data.qpos[self.qpos:self.qpos + 3]

    def speed(self, data: mjx.Data) -> jax.Array:
        """float32[], the speed of the cube's centre (m/s)."""
        return jnp.linalg.norm(data.qvel[self.dof:self.dof + 3])

    def placed(self, data: mjx.Data, xy: jax.Array) -> mjx.Data:
        """``data`` with the cube upright and at rest on the table at ``xy`` (2,)."""
        pose = jnp.concatenate([xy, jnp.array([self.half, 1.0, 0.0, 0.0, 0.0], xy.dtype)])
        return data.replace(qpos=data.qpos.at[self.qpos:self.qpos + 7].set(pose),
                            qvel=data.qvel.at[self.dof:self.dof + 6].set(0.0))

    def touched_by(self, data: mjx.Data, geoms: tuple[int, ...]) -> jax.Array:
        """bool[], some contact between the cube and one of ``geoms`` is penetrating (dist < 0)."""
        # MJX keeps the contacts in its backend's part of Data (``_impl``) since it has several
        # backends; older releases had them on Data itself.
        contact = getattr(data, "_impl", data).contact
        pair = contact.geom
        mine = (pair[:, 0] == self.geom) | (pair[:, 1] == self.geom)
        other = jnp.isin(pair[:, 0], jnp.asarray(geoms)) | jnp.isin(pair[:, 1], jnp.asarray(geoms))
        return jnp.any(mine & other & (contact.dist < 0))
