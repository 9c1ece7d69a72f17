"""Objects the tasks share: a graspable cube, flat marks, a cabinet of drawers and a bin.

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
A cube may also rest on containers: ``cube_xml``'s ``supports`` adds their collision bits.

A mark is a thin visual square on a mocap body: it collides with nothing, and a task moves it per
episode through ``data.mocap_pos``.

A cabinet (``cabinet_xml``) stands on the table with ``len(DRAWER_X)`` drawers side by side along
x, their fronts facing -y. The cabinet's frame has its origin on the table at the centre of its
footprint (``CABINET_HALF``); its shell is drawn but collides with nothing. Drawer ``k`` is a body
at ``(DRAWER_X[k], 0, 0)`` on a slide joint along -y: ``q = 0`` is closed (its front flush with
the cabinet's, at ``y = FRONT_Y - PANEL_HALF``), ``q = d`` pulled ``d`` towards -y,
within ``[0, travel]`` (joint limits) and damped. Its floor (top at ``DRAWER_FLOOR_TOP``) and
walls collide only with cubes that list its bits (``DRAWER_BITS[k]``), so that MJX checks no pair
that cannot touch. Its handle is a bar along x on top of the front panel (centre at
``(0, FRONT_Y, HANDLE_Z)`` in the drawer's frame, half extents ``HANDLE_HALF``), above the cabinet
top (``CABINET_TOP``): a top-down hand with closed fingers reaches behind or in front of it and
the finger pads (which collide with ``GRASPABLE_BITS``, as the bar does) pull or push it along the
slide axis by their normal force, and the fingers' own joint limits hold them: no friction is
needed to move a drawer. ``cabinet_footprint`` is the table area it covers, drawers pulled out.

A bin (``bin_xml``) is four walls on the table (inner half side ``BIN_INNER_HALF``, outer
``BIN_OUTER_HALF``, height ``BIN_WALL_HEIGHT``) around a patch of table that is its floor; the
walls collide with cubes (``BIN_BITS``) only.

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

# Collision bits of the containers (beside the robot's in ``fr3``): a cube lists the ones it rests on.
BIN_BITS = 32
DRAWER_BITS = (64, 128)

# The cabinet (m, in the cabinet's frame; see the module docstring).
CABINET_HALF = (0.145, 0.075)  # footprint half extents (x, y)
CABINET_TOP = 0.085  # the top panel's upper face
PANEL_HALF = 0.005  # half thickness of the cabinet's and the drawers' panels
DRAWER_X = (-0.07, 0.07)  # drawer centres along x
DRAWER_HALF = (0.06, 0.065)  # a drawer's floor (x, y) half extents
DRAWER_FLOOR_TOP = 0.02
DRAWER_WALL_TOP = 0.07
FRONT_Y = -0.07  # the front panel's mid-plane
FRONT_HALF = (0.065, 0.04)  # front panel half extents (x, z); it spans z = 0.01 .. 0.09
HANDLE_Z = 0.11
HANDLE_HALF = (0.035, 0.006, 0.006)

BIN_INNER_HALF = 0.09
BIN_OUTER_HALF = BIN_INNER_HALF + PANEL_HALF  # the walls' outer faces (they are PANEL_HALF thick)
BIN_WALL_HEIGHT = 0.06


def _vec(v) -> str:
    return " ".join(f"{float(x):.6g}" for x in v)


def cube_xml(name: str, half: float, mass: float, material: str, pos, friction: float,
             solref: tuple[float, float], solimp: tuple[float, float, float],
             supports: int = 0) -> str:
    """A free cube body ``name`` (geom ``name`` too) of half side ``half`` resting at ``pos``; it
    collides with the table and with the containers whose bits are in ``supports``."""
    return (
        f'<body name="{name}" pos="{_vec(pos)}"><freejoint name="{name}"/>'
        f'<geom name="{name}" type="box" size="{half} {half} {half}" mass="{mass}" '
        f'material="{material}" friction="{friction} 0.005 0.0001" condim="3" '
        f'solref="{_vec(solref)}" solimp="{_vec(solimp)}" '
        f'contype="{fr3.GRASPABLE_BITS}" conaffinity="{fr3.STATIC_BITS | supports}"/></body>'
    )


def mark_xml(name: str, half: float, material: str, pos) -> str:
    """A mocap body ``name`` with a square ``2 half`` wide lying on the table (no collision)."""
    return (
        f'<body name="{name}" mocap="true" pos="{_vec(pos)}">'
        f'<geom name="{name}" type="box" size="{half} {half} {MARK_HALF_THICKNESS}" '
        f'pos="0 0 {MARK_HALF_THICKNESS}" material="{material}" contype="0" conaffinity="0"/></body>'
    )


def _box(name: str, pos, half, material: str, contype: int = 0, conaffinity: int = 0,
         mass: float = 0.05) -> str:
    return (f'<geom name="{name}" type="box" pos="{_vec(pos)}" size="{_vec(half)}" mass="{mass}" '
            f'material="{material}" contype="{contype}" conaffinity="{conaffinity}"/>')


def drawer_xml(name: str, k: int, travel: float, damping: float) -> str:
    """Drawer ``k`` of a cabinet (body and slide joint ``name``; geoms ``name``_floor, _handle, ...)."""
    hx, hy = DRAWER_HALF
    t = PANEL_HALF
    wall_z = (DRAWER_FLOOR_TOP + DRAWER_WALL_TOP) / 2
    wall_h = (DRAWER_WALL_TOP - DRAWER_FLOOR_TOP) / 2
    bits = DRAWER_BITS[k]
    front_top = FRONT_HALF[1] * 2 + 0.01
    post_h = (HANDLE_Z - HANDLE_HALF[2] - front_top) / 2
    geoms = [
        _box(f"{name}_floor", (0, 0, DRAWER_FLOOR_TOP - t), (hx, hy, t), "drawer", bits, mass=0.3),
        _box(f"{name}_side_a", (-(hx - t), 0, wall_z), (t, hy, wall_h), "drawer", bits),
        _box(f"{name}_side_b", (hx - t, 0, wall_z), (t, hy, wall_h), "drawer", bits),
        _box(f"{name}_back", (0, hy - t, wall_z), (hx - 2 * t, t, wall_h), "drawer", bits),
        _box(f"{name}_front", (0, FRONT_Y, front_top / 2 + 0.005), (FRONT_HALF[0], t, FRONT_HALF[1]),
             "drawer_front", bits),
        *(_box(f"{name}_post_{side}", (sx * (HANDLE_HALF[0] - 0.005), FRONT_Y, front_top + post_h),
               (0.004, 0.004, post_h), "plastic_black", mass=0.01) for side, sx in (("a", -1), ("b", 1))),
        _box(f"{name}_handle", (0, FRONT_Y, HANDLE_Z), HANDLE_HALF, "plastic_black", fr3.GRASPABLE_BITS,
             mass=0.02),
    ]
    return (f'<body name="{name}" pos="{DRAWER_X[k]:.6g} 0 0">'
            f'<joint name="{name}" type="slide" axis="0 -1 0" range="0 {travel:.6g}" '
            f'damping="{damping:.6g}" armature="0.05"/>' + "".join(geoms) + "</body>")


def cabinet_xml(name: str, pos, drawer_names: tuple[str, ...], travel: float, damping: float) -> str:
    """A static cabinet body ``name`` at ``pos`` holding ``drawer_xml`` drawers ``drawer_names``."""
    cx, cy = CABINET_HALF
    t = PANEL_HALF
    side_h = (CABINET_TOP - 2 * t) / 2
    shell = [
        _box(f"{name}_top", (0, 0, CABINET_TOP - t), (cx, cy, t), "cabinet"),
        _box(f"{name}_side_a", (-(cx - t), 0, side_h), (t, cy, side_h), "cabinet"),
        _box(f"{name}_side_b", (cx - t, 0, side_h), (t, cy, side_h), "cabinet"),
        _box(f"{name}_divider", (0, 0, side_h), (t, cy, side_h), "cabinet"),
    ]
    drawers = [drawer_xml(d, k, travel, damping) for k, d in enumerate(drawer_names)]
    return f'<body name="{name}" pos="{_vec(pos)}">' + "".join(shell + drawers) + "</body>"


def cabinet_footprint(travel: float) -> tuple[tuple[float, float], tuple[float, float]]:
    """``(centre, half extents)``, (x, y) in the cabinet's frame, of the rectangle that the cabinet
    covers on the table with its drawers anywhere in ``[0, travel]``: the shell's footprint
    (``CABINET_HALF``, which holds the closed drawers), stretched towards -y to the handles' front
    face when the drawers are pulled out by ``travel``."""
    front, back = FRONT_Y - HANDLE_HALF[1] - travel, CABINET_HALF[1]
    return (0.0, (front + back) / 2), (CABINET_HALF[0], (back - front) / 2)


def bin_xml(name: str, pos) -> str:
    """A static bin body ``name`` at ``pos``: four walls around ``BIN_INNER_HALF``, on the table."""
    a, t, h = BIN_INNER_HALF, PANEL_HALF / 2, BIN_WALL_HEIGHT / 2
    walls = [
        _box(f"{name}_wall_{i}", (sx * (a + t), sy * (a + t), h),
             (t if sx else a + 2 * t, t if sy else a + 2 * t, h), "bin", BIN_BITS)
        for i, (sx, sy) in enumerate(((1, 0), (-1, 0), (0, 1), (0, -1)))
    ]
    return f'<body name="{name}" pos="{_vec(pos)}">' + "".join(walls) + "</body>"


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


@dataclasses.dataclass(frozen=True)
class Drawer:
    """Where a drawer lives in a compiled model (static indices, resolved once).

    Attributes:
      qpos: address of its slide joint's qpos (the opening, m); geoms: ids of its floor and walls.
      handle: the handle bar's geom id.
    """

    qpos: int
    geoms: tuple[int, ...]
    handle: int

    @classmethod
    def from_model(cls, model: mujoco.MjModel, name: str) -> "Drawer":
        geoms = tuple(model.geom(f"{name}_{part}").id for part in ("floor", "side_a", "side_b", "back", "front"))
        return cls(qpos=int(model.joint(name).qposadr[0]), geoms=geoms, handle=int(model.geom(f"{name}_handle").id))

    def opening(self, data: mjx.Data) -> jax.Array:
        """float32[], how far the drawer is pulled out (m; 0 closed)."""
        return data.qpos[self.qpos]
