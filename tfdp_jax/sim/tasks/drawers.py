"""Task 3 of the paper, "Pick & place cubes from drawers": for drawer 1, then drawer 2: open it,
pick its cube, drop the cube into the bin, close it, return home.

A cabinet (``objects.cabinet_xml``) with two drawers side by side along x, their fronts facing -y,
stands on the robot's left (+y); a bin stands on its right (-y). Each drawer holds one cube
(drawer 1 the red one, nearer the robot in x). The cabinet's and the bin's positions are jittered
per reset (uniform, up to ``position_noise`` in x and y, each on its own), so the policy has to
look. Everything is moved by contact: the finger pads hook the drawer handles and grasp the cubes
by friction (``objects``); there are no welds.

Events (codes index ``EVENT_NAMES``; ``k`` = 0, 1 for drawers 1, 2):
- ``open_k``: drawer ``k``'s opening exceeds ``open_threshold``; ``close_k``: an opened drawer's
  opening falls below ``closed_threshold`` (the drawer must be closed before it can open again);
- ``pick_k``: cube ``k``'s centre rises ``lift_height`` above where it rests in its drawer (once);
- ``binned_k``: a picked cube, touched by neither finger pad, lands inside the bin (its centre
  within the bin's inner square and below the rim, touching the table or a wall), once; its speed
  does not matter: the walls keep it in (MJX leaves some released cubes rocking on the table);
- ``dropped_k``: a picked cube comes to rest elsewhere (slower than ``rest_speed``, touched by
  neither pad, touching the table, a bin wall or its drawer), once.

Success iff the events are exactly ``SEQUENCE`` = [open_1, pick_1, binned_1, close_1, open_2,
pick_2, binned_2, close_2] and then both cubes are in the bin, both drawers closed and the TCP
within ``home_tolerance`` of home. Any other event fails the episode (opening drawer 1 a second
time, drawer 2 first, a cube dropped outside the bin), as does the time limit. ``stage`` (0..8)
is the number of sub-steps done in order, so a table can say where a policy failed.

The scripted expert (``expert_plan``) dwells at home, with the gripper closed, before drawer 1 and
again between the drawers, with the same waypoint and the same dwell (at least n_obs_steps + 2
control steps): the observation windows there nearly coincide (only cube 1 now lies in the bin)
while the next motion differs (drawer 2, not drawer 1 again) - the paper's ambiguity.

With a visual disturbance on, distractors keep clear of the cabinet with its drawers pulled out,
the bin, and the hand's reach around the expert's way between them (``keep_out``).
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from tfdp_jax.sim import disturbance
from tfdp_jax.sim import env as env_lib
from tfdp_jax.sim import expert, objects
from tfdp_jax.sim.robot import fr3

DRAWERS = 2
OPEN, PICK, BINNED, CLOSE, DROPPED = (2 * i for i in range(5))  # code of drawer k's event: base + k
EVENT_NAMES = tuple(f"{name}_{k + 1}" for name in ("open", "pick", "binned", "close", "dropped")
                    for k in range(DRAWERS))
SEQUENCE = tuple(base + k for k in range(DRAWERS) for base in (OPEN, PICK, BINNED, CLOSE))
DRAWER_NAMES = tuple(f"drawer{k + 1}" for k in range(DRAWERS))
CUBE_NAMES = tuple(f"cube{k + 1}" for k in range(DRAWERS))
CUBE_MATERIALS = ("cube_red", "cube_blue")
# Where the expert drops each cube, along x from the bin's centre: a held cube swings about the
# pads' normal (y), so the cubes keep clear of the bin's x walls (more than 2.5 cm) and each other.
BIN_DROP_X = (-0.04, 0.04)
OBJECT_CLEARANCE = 0.02  # m, distractors keep at least this far from the cabinet and the bin


@dataclasses.dataclass(frozen=True)
class DrawersConfig(env_lib.EnvConfig):
    """The drawers task's defaults (lengths in m, speeds in m/s, times in control steps)."""

    max_steps: int = 350
    cabinet_center: tuple[float, float] = (0.5, 0.22)
    bin_center: tuple[float, float] = (0.45, -0.17)
    position_noise: float = 0.02  # the cabinet and the bin, each uniform in x and y
    drawer_travel: float = 0.14  # the slide's range
    drawer_damping: float = 10.0  # N s / m
    cube_half: float = 0.0225
    cube_mass: float = 0.05  # kg
    cube_friction: float = 1.0
    cube_solref: tuple[float, float] = (0.02, 1.0)
    cube_solimp: tuple[float, float, float] = (0.95, 0.99, 0.001)
    # the detector
    open_threshold: float = 0.10
    closed_threshold: float = 0.01
    lift_height: float = 0.02
    rest_speed: float = 0.02
    # expert
    open_travel: float = 0.13  # how far it pulls a drawer
    hover_height: float = 0.16  # TCP above the table between moves
    hook_height: float = 0.095  # TCP above the table while hooking a handle (pads over the bar)
    hook_clearance: float = 0.004  # between the closed pads and the bar before a pull or push
    close_overshoot: float = 0.003  # the push aims this far past closed (the joint limit stops it)
    grasp_height: float = 0.012  # TCP above the drawer floor while grasping a cube
    drop_clearance: float = 0.015  # the cube's bottom above the table when released into the bin
    hover_dwell_steps: int = 6  # >= n_obs_steps + 2
    timing_jitter: float = 0.2
    waypoint_jitter: float = 0.005  # grasp, hook and drop points and the end pose (+-)


def drawers_xml(config: DrawersConfig) -> str:
    """The cabinet with its drawers, the cubes inside them and the bin, at their nominal poses."""
    cx, cy = config.cabinet_center
    cabinet = objects.cabinet_xml("cabinet", (cx, cy, 0.0), DRAWER_NAMES, config.drawer_travel,
                                  config.drawer_damping)
    cubes = [objects.cube_xml(name, config.cube_half, config.cube_mass, material,
                              (cx + objects.DRAWER_X[k], cy, objects.DRAWER_FLOOR_TOP + config.cube_half),
                              config.cube_friction, config.cube_solref, config.cube_solimp,
                              supports=objects.BIN_BITS | objects.DRAWER_BITS[k])
             for k, (name, material) in enumerate(zip(CUBE_NAMES, CUBE_MATERIALS))]
    return cabinet + "".join(cubes) + objects.bin_xml("bin", (*config.bin_center, 0.0))


def _halves(centre: jax.Array, half) -> disturbance.KeepOut:
    """The rectangle of half extents ``half`` (x, y) about ``centre`` (2,), ``OBJECT_CLEARANCE``
    around it, as the two capsules of its halves either side of x = ``centre[0]`` (one capsule
    covers a square poorly)."""
    quarter = half[0] / 2
    left, right = (disturbance.KeepOut.box(centre + jnp.array([side * quarter, 0.0]), (quarter, half[1]),
                                           margin=OBJECT_CLEARANCE) for side in (-1.0, 1.0))
    return left + right


class DrawersEnv(env_lib.Env):
    """The drawers task on the FR3 tabletop (see the module docstring)."""

    event_names = EVENT_NAMES

    def __init__(self, config: DrawersConfig = DrawersConfig()):
        super().__init__(config, drawers_xml(config))
        m = self.mj_model
        self.drawers = tuple(objects.Drawer.from_model(m, n) for n in DRAWER_NAMES)
        self.cubes = tuple(objects.Cube.from_model(m, n) for n in CUBE_NAMES)
        self._pads = tuple(m.geom(f"finger_pad{k}").id for k in (1, 2))
        bin_walls = tuple(m.geom(f"bin_wall_{i}").id for i in range(4))
        self._supports = tuple((m.geom("table").id,) + bin_walls + d.geoms for d in self.drawers)
        self._cabinet_body = m.body("cabinet").id
        self._bin_body = m.body("bin").id
        self._drawer_x = np.asarray(objects.DRAWER_X, np.float32)

    # ------------------------------------------------------------------------ randomisation
    def _reset_task(self, rng, data):
        cfg = self.config
        noise = cfg.position_noise
        nominal = jnp.asarray([cfg.cabinet_center, cfg.bin_center], jnp.float32)
        cabinet_xy, bin_xy = nominal + jax.random.uniform(rng, (2, 2), minval=-noise, maxval=noise)
        for k, cube in enumerate(self.cubes):
            xy = cabinet_xy + jnp.array([self._drawer_x[k], 0.0])
            data = cube.placed(data, xy)
            data = data.replace(qpos=data.qpos.at[cube.qpos + 2].add(objects.DRAWER_FLOOR_TOP))
        info = dict(cabinet_xy=cabinet_xy, bin_xy=bin_xy,
                    drawer_open=jnp.zeros((DRAWERS,), bool), cube_picked=jnp.zeros((DRAWERS,), bool),
                    cube_settled=jnp.zeros((DRAWERS,), bool))
        return data, info

    def model_of(self, state_info):
        m = self.mjx_model
        pos = m.body_pos.at[self._cabinet_body, :2].set(state_info["cabinet_xy"])
        return m.replace(body_pos=pos.at[self._bin_body, :2].set(state_info["bin_xy"]))

    def keep_out(self, state_info):
        """The cabinet, its drawers anywhere in their travel, and the bin (``_halves``) and, for
        each drawer, the hand's reach around the expert's way: along the handle from closed to
        pulled ``open_travel`` (its hooks lie up to ``hook`` behind or in front of the bar), from
        the cube's grasp point to its drop point in the bin, and from there back to the open
        handle. Every waypoint of ``expert_plan`` lies within 2 ``waypoint_jitter`` of its nominal
        x and y (the hooks' x jitter is twice the others')."""
        cfg = self.config
        cabinet, bin_xy = state_info["cabinet_xy"], state_info["bin_xy"]
        centre, half = objects.cabinet_footprint(cfg.drawer_travel)
        keep = _halves(cabinet + jnp.asarray(centre), half) + _halves(bin_xy, (objects.BIN_OUTER_HALF,) * 2)
        reach = self.hand_reach + np.sqrt(2) * 2 * cfg.waypoint_jitter
        hook = objects.HANDLE_HALF[1] + 2 * fr3.PAD_HALF[1] + cfg.hook_clearance
        for k in range(DRAWERS):
            closed = cabinet + jnp.array([self._drawer_x[k], objects.FRONT_Y])
            opened = closed - jnp.array([0.0, cfg.open_travel])
            grasp = cabinet + jnp.array([self._drawer_x[k], -cfg.open_travel])
            drop = bin_xy + jnp.array([BIN_DROP_X[k], 0.0])
            keep = (keep + disturbance.KeepOut.capsule(closed, opened, reach + hook)
                    + disturbance.KeepOut.capsule(grasp, drop, reach)
                    + disturbance.KeepOut.capsule(drop, opened, reach + hook))
        return keep

    # ---------------------------------------------------------------------------- the rules
    def openings(self, state: env_lib.State) -> jax.Array:
        """float32[2], how far each drawer is pulled out (m)."""
        return jnp.stack([d.opening(state.data) for d in self.drawers])

    def cubes_in_bin(self, state: env_lib.State) -> jax.Array:
        """bool[2], each cube's centre lies inside the bin's walls, below their top."""
        centres = jnp.stack([c.position(state.data) for c in self.cubes])  # (2, 3)
        inside = jnp.all(jnp.abs(centres[:, :2] - state.info["bin_xy"]) < objects.BIN_INNER_HALF, axis=1)
        return inside & (centres[:, 2] < objects.BIN_WALL_HEIGHT)

    def cubes_landed(self, state: env_lib.State) -> jax.Array:
        """bool[2], each cube is free of both finger pads and touches what it may rest on."""
        return jnp.stack([~cube.touched_by(state.data, self._pads) & cube.touched_by(state.data, supports)
                          for cube, supports in zip(self.cubes, self._supports)])

    def cube_speeds(self, state: env_lib.State) -> jax.Array:
        """float32[2], the speed of each cube's centre (m/s)."""
        return jnp.stack([cube.speed(state.data) for cube in self.cubes])

    def _after_substep(self, state):
        cfg, info = self.config, state.info
        q = self.openings(state)
        opened = ~info["drawer_open"] & (q > cfg.open_threshold)
        closed = info["drawer_open"] & (q < cfg.closed_threshold)
        heights = jnp.stack([c.position(state.data)[2] for c in self.cubes])
        lifted = heights > objects.DRAWER_FLOOR_TOP + cfg.cube_half + cfg.lift_height
        picked = ~info["cube_picked"] & lifted
        landed = (info["cube_picked"] | picked) & ~info["cube_settled"] & self.cubes_landed(state)
        in_bin = self.cubes_in_bin(state)
        binned = landed & in_bin
        dropped = landed & ~in_bin & (self.cube_speeds(state) < cfg.rest_speed)
        settles = binned | dropped
        for base, when in ((OPEN, opened), (PICK, picked), (BINNED, binned), (CLOSE, closed),
                           (DROPPED, dropped)):
            for k in range(DRAWERS):
                state = state.add_event(jnp.int32(base + k), when[k])
        info = dict(state.info, drawer_open=(info["drawer_open"] | opened) & ~closed,
                    cube_picked=info["cube_picked"] | picked, cube_settled=info["cube_settled"] | settles)
        return state.replace(info=info)

    def _evaluate(self, state):
        success, wrong, stage = self.sequence_then_home(state, SEQUENCE)
        tidy = jnp.all(self.cubes_in_bin(state)) & jnp.all(self.openings(state) < self.config.closed_threshold)
        return success & tidy, wrong, stage

    # ------------------------------------------------------------------------------- expert
    def expert_plan(self, state: env_lib.State, rng: jax.Array) -> expert.Plan:
        """The scripted demonstration for this episode (jittered waypoints and timing).

        With the gripper closed, the two pads fill ``tcp_y +- w`` (``w = 2 fr3.PAD_HALF[1]``). For
        drawer ``k`` with its handle's centre at ``y = b`` (closed) and half thickness ``h``:
        home (dwell) -> above the slot behind the handle (``b + h + w + clearance``) -> down to
        ``hook_height`` -> pull to ``b - open_travel + h + w`` (the pads' face on the handle's back)
        -> off the handle and up -> above the cube (open) -> down, close, up -> above its drop
        point in the bin (a pause: the cube swings in the hand) -> down, open, up -> above the slot in front of the open handle (closed)
        -> down -> push to ``b - h - w + close_overshoot`` -> off and up -> home (dwell: the same
        waypoint and floor as the first). The script is the same for both drawers; it ends at a
        jittered home.
        """
        cfg = self.config
        keys = jax.random.split(rng, 3)
        jitter = cfg.waypoint_jitter
        cabinet, bin_xy = state.info["cabinet_xy"], state.info["bin_xy"]
        # per drawer: (x of hook, dy of hook, x, y of grasp, x, y of drop) jitter
        noise = jax.random.uniform(keys[0], (DRAWERS, 6), minval=-jitter, maxval=jitter)
        w, h = 2 * fr3.PAD_HALF[1], objects.HANDLE_HALF[1]
        c = cfg.hook_clearance
        home = jnp.append(jnp.asarray(self.home_tcp), 1.0)
        point = lambda x, y, z, grip: jnp.stack([x, y, jnp.asarray(z, jnp.float32), jnp.asarray(grip, jnp.float32)])

        def drawer(k):
            n = noise[k]
            x = cabinet[0] + self._drawer_x[k] + 2 * n[0]  # along the 7 cm handle: +- 1 cm
            b = cabinet[1] + objects.FRONT_Y
            behind, pulled = b + h + w + c + 0.5 * n[1], b - cfg.open_travel + h + w
            in_front, pushed = b - cfg.open_travel - h - w - c - 0.5 * n[1], b - h - w + cfg.close_overshoot
            gx, gy = cabinet[0] + self._drawer_x[k] + n[2], cabinet[1] - cfg.open_travel + n[3]
            grasp_z = objects.DRAWER_FLOOR_TOP + cfg.grasp_height
            dx, dy = bin_xy[0] + BIN_DROP_X[k] + n[4], bin_xy[1] + n[5]
            drop_z = cfg.grasp_height + cfg.drop_clearance  # the cube hangs grasp_height below the TCP
            hover, hook = cfg.hover_height, cfg.hook_height
            return [  # (waypoint, seconds from the previous one, the MA² dwell gets the floor)
                (point(x, behind, hover, 1.0), 1.5, False), (point(x, behind, hook, 1.0), 0.6, False),
                (point(x, pulled, hook, 1.0), 1.2, False), (point(x, pulled + c, hook, 1.0), 0.2, False),
                (point(x, pulled + c, hover, 1.0), 0.5, False),
                (point(gx, gy, hover, 0.0), 0.6, False), (point(gx, gy, grasp_z, 0.0), 0.6, False),
                (point(gx, gy, grasp_z, 0.0), 0.2, False), (point(gx, gy, grasp_z, 1.0), 0.4, False),
                (point(gx, gy, grasp_z, 1.0), 0.2, False), (point(gx, gy, hover, 1.0), 0.6, False),
                (point(dx, dy, hover, 1.0), 1.2, False), (point(dx, dy, hover, 1.0), 0.3, False),
                (point(dx, dy, drop_z, 1.0), 0.8, False),
                (point(dx, dy, drop_z, 1.0), 0.2, False), (point(dx, dy, drop_z, 0.0), 0.3, False),
                (point(dx, dy, hover, 0.0), 0.4, False),
                (point(x, in_front, hover, 1.0), 1.0, False), (point(x, in_front, hook, 1.0), 0.6, False),
                (point(x, pushed, hook, 1.0), 1.2, False), (point(x, pushed - c, hook, 1.0), 0.2, False),
                (point(x, pushed - c, hover, 1.0), 0.4, False),
            ]

        home_end = home + jnp.append(jax.random.uniform(keys[1], (3,), minval=-jitter, maxval=jitter), 0.0)
        script = ([(home, 0.7, True)] + drawer(0) + [(home, 1.5, False), (home, 0.7, True)]
                  + drawer(1) + [(home_end, 1.5, False), (home_end, 0.5, False)])
        waypoints = jnp.stack([home] + [p for p, _, _ in script])
        steps = jnp.asarray([sec / cfg.control_dt for _, sec, _ in script], jnp.float32)
        floors = jnp.asarray([cfg.hover_dwell_steps if ma2 else 0.0 for _, _, ma2 in script], jnp.float32)
        return expert.jittered_plan(keys[2], waypoints, steps, floors, cfg.timing_jitter)
