"""Visual disturbances (the paper's Table II): distractors on the table and background clutter.

The paper evaluates its policies, trained on clean scenes, with "additional distractors and
background clutter during execution". ``EnvConfig.disturbance`` picks a level (0: none, the
default; 1 and 2: ``LEVELS``); at a level L > 0 every reset draws, from its own key (the reset key
folded with ``STREAM``, so the task's own randomisation is that of the clean episode of the same
key):

- **Table distractors**: a count n ~ U{lo..hi} (``Level.table_objects``) of the level's slots,
  chosen uniformly at random; slot i has the fixed shape ``SHAPES[i mod 5]`` (box, cylinder,
  sphere, capsule, ellipsoid; upright). Each gets half extents (a, b, c), a ~ U[0.015, 0.04],
  b ~ U[0.015, 0.04] horizontal, c ~ U[0.012, 0.04] the half height (a sphere's radius is c, a
  capsule's radius min(a, c / 2) with half-length c minus it), a yaw ~ U[0, 2π), an rgb ~
  U[0.05, 0.95]³, and rests on the table (its bottom at z = 0) at the first of ``CANDIDATES``
  points ~ U(``TABLE_REGION``) whose footprint (the disc around it that holds the shape) keeps
  clear of every keep-out region and, by ``GAP``, of the distractors placed before it; a slot
  with no clear candidate is left out.
- **Edge clutter**: the same for ``Level.edge_objects`` taller shapes (a, b ~ U[0.02, 0.05],
  c ~ U[0.04, 0.10]) whose candidates ~ U(``EDGE_OUTER`` minus ``EDGE_INNER``): a band along the
  borders of the global camera's view, which the side camera sees behind and before the table.
  Both regions are laid out for the straight-down global camera. Tilted 45 degrees
  (``global_camera_tilt_deg``), the view's centre column spans x from about -0.67 to 0.89 m on
  the table, the band is no longer at the view's borders, and the corners of both regions nearest
  the camera (x about 0.86, |y| about 0.42 and beyond) fall outside the view.
- **Colours**: the table's rgb = its clean colour + U[-s, s]³ (s = ``Level.table_shift``), clipped
  to [0, 1]; a wall behind the table (seen by the side camera where the clean scene shows the
  background) gets an rgb ~ U[0.25, 0.9]³.

Keep-out regions (``KeepOut``) are capsules in the table plane: a disc of radius r swept along a
segment a-b (a disc when a = b). The env always keeps the robot's base clear (``robot_keep_out``)
and asks the task for its own (``Env.keep_out``: its objects and the floor area where the hand
reaches low; by default the whole workspace box).

The scene holds the slots and the wall at every level > 0 (level 0 adds nothing to the scene:
the clean env is exactly the undisturbed one). Distractors are static bodies whose geoms collide
with nothing (contype = conaffinity = 0), so the physics is that of the clean scene; they are
moved, sized and coloured per episode through the episode's MJX model (``apply``: ``body_pos``,
``body_quat``, ``geom_size``, ``geom_rgba``, the table's ``mat_rgba``), and a slot left out has
alpha 0, which the ray-cast renderer skips.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import mjx

STREAM = 0x7AB1E2
"""Folded into the reset key to give the disturbance's key."""

SHAPES = ("box", "cylinder", "sphere", "capsule", "ellipsoid")
CANDIDATES = 32
GAP = 0.01  # m, between two distractors' footprints
TABLE_REGION = ((0.02, -0.42), (0.86, 0.42))  # (x, y) low, high: the table in the global view
EDGE_OUTER = ((-0.02, -0.50), (0.92, 0.50))
EDGE_INNER = ((0.08, -0.40), (0.82, 0.40))
TABLE_SIZES = ((0.015, 0.015, 0.012), (0.04, 0.04, 0.04))  # (a, b, c) low, high
EDGE_SIZES = ((0.02, 0.02, 0.04), (0.05, 0.05, 0.10))
WALL = dict(pos=(0.3, 0.95, 0.6), size=(1.0, 0.01, 0.6))  # a box along the table's far edge
ROBOT_CLEARANCE = 0.15  # m, around the robot's base and the line to the home TCP


@dataclasses.dataclass(frozen=True)
class Level:
    """One disturbance level.

    Attributes:
      table_objects: (lo, hi), the number of table distractors is drawn from lo..hi.
      edge_objects: (lo, hi), the same for the edge clutter.
      table_shift: the largest change of each rgb channel of the table's colour.
    """

    table_objects: tuple[int, int]
    edge_objects: tuple[int, int]
    table_shift: float


LEVELS = {1: Level(table_objects=(2, 4), edge_objects=(2, 3), table_shift=0.06),
          2: Level(table_objects=(5, 8), edge_objects=(4, 6), table_shift=0.15)}
"""The disturbance levels above 0 (none)."""


@struct.dataclass
class KeepOut:
    """Capsules in the table plane that distractors keep clear of (world xy, metres).

    Attributes:
      start, end: float32[n, 2], each capsule's segment; radius: float32[n].
    """

    start: jax.Array
    end: jax.Array
    radius: jax.Array

    @classmethod
    def capsule(cls, start, end, radius) -> "KeepOut":
        """One capsule (a disc where ``start`` = ``end``)."""
        return cls(jnp.reshape(jnp.asarray(start, jnp.float32), (1, 2)),
                   jnp.reshape(jnp.asarray(end, jnp.float32), (1, 2)),
                   jnp.reshape(jnp.asarray(radius, jnp.float32), (1,)))

    @classmethod
    def box(cls, centre, half, yaw=0.0, margin=0.0) -> "KeepOut":
        """The capsule that covers a rectangle of half extents ``half`` = (hx, hy), turned by
        ``yaw`` about its ``centre``, plus ``margin``: the segment spans the long axis end to end,
        the radius is the short half extent (each corner lies on an end cap)."""
        hx, hy = float(half[0]), float(half[1])
        along = (0.0, hy) if hy >= hx else (hx, 0.0)
        c, s = jnp.cos(yaw), jnp.sin(yaw)
        axis = jnp.stack([c * along[0] - s * along[1], s * along[0] + c * along[1]])
        centre = jnp.asarray(centre, jnp.float32)
        return cls.capsule(centre - axis, centre + axis, min(hx, hy) + margin)

    def __add__(self, other: "KeepOut") -> "KeepOut":
        return KeepOut(*(jnp.concatenate([a, b]) for a, b in
                         zip((self.start, self.end, self.radius), (other.start, other.end, other.radius))))

    def clearance(self, points: jax.Array) -> jax.Array:
        """float32[P, n]: distance from each point (P, 2) to each capsule (negative inside)."""
        a, ab = self.start[None], (self.end - self.start)[None]
        t = jnp.sum((points[:, None] - a) * ab, -1) / jnp.maximum(jnp.sum(ab * ab, -1), 1e-12)
        nearest = a + jnp.clip(t, 0.0, 1.0)[..., None] * ab
        return jnp.linalg.norm(points[:, None] - nearest, axis=-1) - self.radius[None]


def robot_keep_out(home_tcp) -> KeepOut:
    """The robot's base (the world origin) and the floor under the arm's way to the home TCP."""
    return KeepOut.capsule((0.0, 0.0), np.asarray(home_tcp)[:2], ROBOT_CLEARANCE)


def _slots(level: Level) -> tuple[tuple[str, str], ...]:
    """(body name, shape) of every slot: the table distractors, then the edge clutter."""
    table = [(f"distractor_{i}", SHAPES[i % len(SHAPES)]) for i in range(level.table_objects[1])]
    edge = [(f"clutter_{i}", SHAPES[(i + 1) % len(SHAPES)]) for i in range(level.edge_objects[1])]
    return tuple(table + edge)


def scene_xml(level: int) -> str:
    """The MJCF fragment (inside ``<worldbody>``) of a level's slots and the wall; '' for 0.

    Every slot is a static body 1 m below the table with an invisible (alpha 0) geom that
    collides with nothing; ``apply`` places, sizes and colours it per episode. Each geom has a
    body of its own, so the scene's geoms keep their ids (MuJoCo numbers the world's own geoms
    first).
    """
    if level == 0:
        return ""
    bodies = [f'<body name="{name}" pos="0 0 -1"><geom name="{name}" type="{shape}" '
              f'size="0.01 0.01 0.01" rgba="0 0 0 0" contype="0" conaffinity="0"/></body>'
              for name, shape in _slots(LEVELS[level])]
    pos, size = (" ".join(str(v) for v in WALL[k]) for k in ("pos", "size"))
    wall = (f'<body name="clutter_wall" pos="{pos}"><geom name="clutter_wall" type="box" '
            f'size="{size}" rgba="0 0 0 0" contype="0" conaffinity="0"/></body>')
    return "".join(bodies) + wall


def _shape_geometry(shape: str, abc: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(MuJoCo geom size (3,), footprint radius) of an upright ``shape`` of half extents
    (a, b, c), c the half height."""
    a, b, c = abc[0], abc[1], abc[2]
    zero = jnp.zeros(())
    if shape == "box":
        return jnp.stack([a, b, c]), jnp.hypot(a, b)
    if shape == "cylinder":
        return jnp.stack([a, c, zero]), a
    if shape == "sphere":
        return jnp.stack([c, zero, zero]), c
    if shape == "capsule":
        radius = jnp.minimum(a, c / 2)
        return jnp.stack([radius, c - radius, zero]), radius
    if shape == "ellipsoid":
        return jnp.stack([a, b, c]), jnp.maximum(a, b)
    raise ValueError(f"shape must be one of {SHAPES}, got {shape!r}")


@dataclasses.dataclass(frozen=True)
class Distractors:
    """Where one level's slots live in a compiled model (static ids, resolved once).

    Attributes:
      level: the ``Level``; shapes: each slot's shape; edge: bool per slot (edge clutter).
      bodies, geoms: int arrays, each slot's body and geom id; wall: the wall's geom id.
      table_material: the table's material id; table_rgba: its clean rgba.
    """

    level: Level
    shapes: tuple[str, ...]
    edge: np.ndarray
    bodies: np.ndarray
    geoms: np.ndarray
    wall: int
    table_material: int
    table_rgba: np.ndarray

    @classmethod
    def from_model(cls, model: mujoco.MjModel, level: int) -> "Distractors":
        """The slots of ``level`` (> 0) in ``model``, built with ``scene_xml(level)``."""
        slots = _slots(LEVELS[level])
        table_material = int(model.geom("table").matid[0])
        return cls(level=LEVELS[level], shapes=tuple(shape for _, shape in slots),
                   edge=np.array([name.startswith("clutter") for name, _ in slots]),
                   bodies=np.array([model.body(name).id for name, _ in slots]),
                   geoms=np.array([model.geom(name).id for name, _ in slots]),
                   wall=int(model.geom("clutter_wall").id), table_material=table_material,
                   table_rgba=model.mat_rgba[table_material].astype(np.float32))

    def draw(self, rng: jax.Array, keep_out: KeepOut) -> dict:
        """One episode's disturbance (the module docstring's distributions), clear of ``keep_out``.

        Returns:
          dict of float32 arrays: ``body_pos`` (S, 3), ``body_quat`` (S, 4), ``geom_size`` (S, 3),
          ``geom_rgba`` (S, 4; alpha 0 for a slot left out) of the S slots, ``wall_rgba`` (4,),
          ``table_rgba`` (4,).
        """
        level, n = self.level, len(self.shapes)
        k_table, k_edge, k_size, k_yaw, k_rgb, k_place, k_colours = jax.random.split(rng, 7)
        chosen = jnp.zeros((n,), bool)
        for key, group, (lo, hi) in ((k_table, ~self.edge, level.table_objects),
                                     (k_edge, self.edge, level.edge_objects)):
            k_count, k_order = jax.random.split(key)
            count = jax.random.randint(k_count, (), lo, hi + 1)
            ids = np.flatnonzero(group)
            rank = jnp.argsort(jnp.argsort(jax.random.uniform(k_order, (len(ids),))))
            chosen = chosen.at[ids].set(rank < count)  # a uniformly random subset of ``count``
        low = np.where(self.edge[:, None], EDGE_SIZES[0], TABLE_SIZES[0])
        high = np.where(self.edge[:, None], EDGE_SIZES[1], TABLE_SIZES[1])
        abc = jax.random.uniform(k_size, (n, 3), minval=jnp.asarray(low), maxval=jnp.asarray(high))
        yaw = jax.random.uniform(k_yaw, (n,), maxval=2 * math.pi)
        rgb = jax.random.uniform(k_rgb, (n, 3), minval=0.05, maxval=0.95)

        xy, radii, used, sizes = [], [], [], []
        for i, (shape, key) in enumerate(zip(self.shapes, jax.random.split(k_place, n))):
            size, radius = _shape_geometry(shape, abc[i])
            points = _edge_points(key) if self.edge[i] else _uniform_in(key, CANDIDATES, *TABLE_REGION)
            clear = jnp.all(keep_out.clearance(points) >= radius, axis=1)
            for other_xy, other_radius, other_used in zip(xy, radii, used):
                gap = jnp.linalg.norm(points - other_xy, axis=-1) - other_radius
                clear &= (gap >= radius + GAP) | ~other_used
            xy.append(points[jnp.argmax(clear)])  # the first clear candidate
            radii.append(radius), sizes.append(size)
            used.append(chosen[i] & jnp.any(clear))
        used = jnp.stack(used)
        k_shift, k_wall = jax.random.split(k_colours)
        shift = jax.random.uniform(k_shift, (3,), minval=-level.table_shift, maxval=level.table_shift)
        table_rgb = jnp.clip(jnp.asarray(self.table_rgba[:3]) + shift, 0.0, 1.0)
        return dict(
            body_pos=jnp.concatenate([jnp.stack(xy), abc[:, 2:]], axis=1),  # resting on the table
            body_quat=jnp.stack([jnp.cos(yaw / 2), jnp.zeros(n), jnp.zeros(n), jnp.sin(yaw / 2)], axis=1),
            geom_size=jnp.stack(sizes),
            geom_rgba=jnp.concatenate([rgb, used[:, None].astype(jnp.float32)], axis=1),
            wall_rgba=jnp.append(jax.random.uniform(k_wall, (3,), minval=0.25, maxval=0.9), 1.0),
            table_rgba=jnp.append(table_rgb, self.table_rgba[3]),
        )

    def apply(self, model: mjx.Model, drawn: dict) -> mjx.Model:
        """``model`` with the slots, the wall and the table as ``drawn`` (``draw``'s dict)."""
        return model.replace(
            body_pos=model.body_pos.at[self.bodies].set(drawn["body_pos"]),
            body_quat=model.body_quat.at[self.bodies].set(drawn["body_quat"]),
            geom_size=model.geom_size.at[self.geoms].set(drawn["geom_size"]),
            geom_rgba=model.geom_rgba.at[self.geoms].set(drawn["geom_rgba"])
                                     .at[self.wall].set(drawn["wall_rgba"]),
            mat_rgba=model.mat_rgba.at[self.table_material].set(drawn["table_rgba"]),
        )


def _uniform_in(rng, count, low, high):
    """float32[count, 2], uniform in the rectangle ``low``-``high``."""
    return jax.random.uniform(rng, (count, 2), minval=jnp.asarray(low), maxval=jnp.asarray(high))


def _edge_points(rng: jax.Array) -> jax.Array:
    """float32[CANDIDATES, 2], uniform in the band ``EDGE_OUTER`` minus ``EDGE_INNER``: one of its
    four strips (chosen with probability proportional to its area), then a point of it."""
    (ox0, oy0), (ox1, oy1) = EDGE_OUTER
    (ix0, iy0), (ix1, iy1) = EDGE_INNER
    strips = np.array([[(ox0, oy0), (ox1, iy0)], [(ox0, iy1), (ox1, oy1)],  # the two sides (y)
                       [(ox0, iy0), (ix0, iy1)], [(ix1, iy0), (ox1, iy1)]], np.float32)  # back, front
    area = np.prod(strips[:, 1] - strips[:, 0], axis=1)
    k_strip, k_point = jax.random.split(rng)
    which = jax.random.choice(k_strip, 4, (CANDIDATES,), p=jnp.asarray(area / area.sum()))
    low, high = jnp.asarray(strips[:, 0])[which], jnp.asarray(strips[:, 1])[which]
    return low + jax.random.uniform(k_point, (CANDIDATES, 2)) * (high - low)
