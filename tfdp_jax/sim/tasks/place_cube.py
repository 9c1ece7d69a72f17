"""Task 1 of the paper, "Place cube": centre -> right mark -> centre -> left mark, then back home.

A cube starts on the centre mark; a right mark (``-y``, the robot's right) and a left mark (``+y``)
lie ``mark_spacing`` to either side. Each mark's position is jittered per reset (uniform, up to
``position_noise`` in x and y), so the policy has to look. The cube is grasped physically: the two
finger pads close on it through the ``grip`` action and friction holds it (``objects``).

Events (codes index ``EVENT_NAMES``): once the cube has been lifted (its bottom more than
``lift_height`` above the table), the next time it *rests* - within ``rest_height_tolerance`` of
lying flat on the table, slower than ``rest_speed``, touched by neither finger pad - it registers
the mark whose centre is within ``place_tolerance`` of the cube's centre (xy), or ``dropped`` if
none is; the cube must be lifted again before the next event. A cube whose centre leaves the
workspace box (xy) registers ``knocked_off``, once.

Success iff the events are exactly [right, centre, left] and the TCP then comes within
``home_tolerance`` of home; any other event fails the episode (``dropped`` and ``knocked_off``
say why), as does the time limit. ``stage`` is the number of correct placements so far.

The scripted expert (``expert_plan``) hovers above the cube at the centre twice, before the first
pick and after bringing the cube back, with the same waypoint and the same dwell (at least
n_obs_steps + 2 control steps), the gripper open both times: the observation windows there
coincide while the next motion differs (the cube goes right the first time, left the second) - the
multi-modal action ambiguity the paper studies.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from tfdp_jax.sim import disturbance
from tfdp_jax.sim import env as env_lib
from tfdp_jax.sim import expert, objects

RIGHT, CENTRE, LEFT, DROPPED, KNOCKED_OFF = range(5)
EVENT_NAMES = ("right", "centre", "left", "dropped", "knocked_off")
SEQUENCE = (RIGHT, CENTRE, LEFT)
MARKS = ((RIGHT, "mark_right", "mark_target", -1.0), (CENTRE, "mark_centre", "mark_start", 0.0),
         (LEFT, "mark_left", "mark_target", 1.0))  # event code, body, material, side (y sign)


@dataclasses.dataclass(frozen=True)
class PlaceCubeConfig(env_lib.EnvConfig):
    """The place-cube task's defaults (lengths in m, speeds in m/s, times in control steps)."""

    max_steps: int = 260
    centre: tuple[float, float] = (0.5, 0.0)
    mark_spacing: float = 0.13  # right / left mark from the centre, along y
    position_noise: float = 0.02  # each mark, uniform in x and y
    mark_half: float = 0.035
    cube_half: float = 0.0225
    cube_mass: float = 0.05  # kg
    cube_friction: float = 1.0
    cube_solref: tuple[float, float] = (0.02, 1.0)
    cube_solimp: tuple[float, float, float] = (0.95, 0.99, 0.001)
    # the detector
    lift_height: float = 0.01
    rest_height_tolerance: float = 0.004
    rest_speed: float = 0.02
    place_tolerance: float = 0.025
    # expert
    hover_height: float = 0.10  # TCP above the table, over a cube
    grasp_height: float = 0.012  # TCP above the table while grasping
    place_clearance: float = 0.003  # the cube's bottom above the table when released
    hover_dwell_steps: int = 6  # >= n_obs_steps + 2
    timing_jitter: float = 0.2
    waypoint_jitter: float = 0.005  # grasp points and the end pose (+-)


def place_cube_xml(config: PlaceCubeConfig) -> str:
    """The cube on the centre mark and the three marks, at their nominal positions."""
    cx, cy = config.centre
    marks = [objects.mark_xml(body, config.mark_half, material, (cx, cy + side * config.mark_spacing, 0.0))
             for _, body, material, side in MARKS]
    cube = objects.cube_xml("cube", config.cube_half, config.cube_mass, "cube_red",
                            (cx, cy, config.cube_half), config.cube_friction, config.cube_solref,
                            config.cube_solimp)
    return "".join(marks) + cube


class PlaceCubeEnv(env_lib.Env):
    """The place-cube task on the FR3 tabletop (see the module docstring)."""

    event_names = EVENT_NAMES

    def __init__(self, config: PlaceCubeConfig = PlaceCubeConfig()):
        super().__init__(config, place_cube_xml(config))
        m = self.mj_model
        self.cube = objects.Cube.from_model(m, "cube")
        self._pads = tuple(m.geom(f"finger_pad{k}").id for k in (1, 2))
        # mocap rows of the marks, in event-code order (right, centre, left)
        self._mark_mocap = np.array([m.body_mocapid[m.body(body).id] for _, body, _, _ in MARKS])
        self._nominal_marks = np.array(
            [[config.centre[0], config.centre[1] + side * config.mark_spacing] for *_, side in MARKS],
            np.float32)

    # ------------------------------------------------------------------------ randomisation
    def _reset_task(self, rng, data):
        noise = self.config.position_noise
        marks = jnp.asarray(self._nominal_marks) + jax.random.uniform(
            rng, (len(MARKS), 2), minval=-noise, maxval=noise)
        mocap = data.mocap_pos.at[self._mark_mocap, :2].set(marks)
        data = self.cube.placed(data.replace(mocap_pos=mocap), marks[CENTRE])
        info = dict(mark_xy=marks, cube_lifted=jnp.zeros((), bool), cube_off=jnp.zeros((), bool))
        return data, info

    def keep_out(self, state_info):
        """The floor along the marks, right to centre to left, as far as the hand reaches from
        the expert's grasp points (within ``waypoint_jitter`` of each mark): it covers the marks,
        the cube and the way it is carried."""
        marks = state_info["mark_xy"]
        reach = self.hand_reach + np.sqrt(2) * self.config.waypoint_jitter
        return (disturbance.KeepOut.capsule(marks[RIGHT], marks[CENTRE], reach)
                + disturbance.KeepOut.capsule(marks[CENTRE], marks[LEFT], reach))

    # ---------------------------------------------------------------------------- the rules
    def cube_resting(self, state: env_lib.State) -> jax.Array:
        """bool[], the cube lies flat on the table, still, and neither finger pad touches it."""
        cfg = self.config
        height = self.cube.position(state.data)[2] - self.cube.half
        return ((jnp.abs(height) < cfg.rest_height_tolerance)
                & (self.cube.speed(state.data) < cfg.rest_speed)
                & ~self.cube.touched_by(state.data, self._pads))

    def _after_substep(self, state):
        cfg = self.config
        centre = self.cube.position(state.data)
        lifted = state.info["cube_lifted"] | (centre[2] - self.cube.half > cfg.lift_height)
        rests = lifted & self.cube_resting(state)
        near = jnp.linalg.norm(state.info["mark_xy"] - centre[:2], axis=1) < cfg.place_tolerance  # (3,)
        where = jnp.where(jnp.any(near), jnp.argmax(near), DROPPED).astype(jnp.int32)
        state = state.add_event(where, rests)
        low, high = self.action_low[:2], self.action_high[:2]
        off = ~state.info["cube_off"] & jnp.any((centre[:2] < low) | (centre[:2] > high))
        state = state.add_event(jnp.int32(KNOCKED_OFF), off)
        info = dict(state.info, cube_lifted=lifted & ~rests, cube_off=state.info["cube_off"] | off)
        return state.replace(info=info)

    def _evaluate(self, state):
        return self.sequence_then_home(state, SEQUENCE)

    # ------------------------------------------------------------------------------- expert
    def expert_plan(self, state: env_lib.State, rng: jax.Array) -> expert.Plan:
        """The scripted demonstration for this episode (jittered waypoints and timing).

        With ``H_m`` the hover ``hover_height`` above mark ``m``'s grasp point, ``G_m`` the grasp
        pose at ``grasp_height`` and ``P_m`` the release pose ``place_clearance`` higher:
        home -> H_c (open; dwell) -> G_c (close) -> H_c -> H_r -> P_r (open) -> H_r -> G_r (close)
        -> H_r -> H_c -> P_c (open) -> H_c (dwell: the same waypoint and floor as the first)
        -> G_c (close) -> H_c -> H_l -> P_l (open) -> H_l -> home. The grasp point at the centre is
        drawn once, so the cube comes back to where it was picked from.
        """
        cfg = self.config
        k_grasp, k_home, k_time = jax.random.split(rng, 3)
        marks = state.info["mark_xy"]
        jitter = cfg.waypoint_jitter
        grasp_xy = marks + jax.random.uniform(k_grasp, marks.shape, minval=-jitter, maxval=jitter)

        def pose(mark, height, grip):
            return jnp.concatenate([grasp_xy[mark], jnp.array([height, grip])])

        hover = lambda m, g: pose(m, cfg.hover_height, g)
        grasp = lambda m, g: pose(m, cfg.grasp_height, g)
        release = lambda m, g: pose(m, cfg.grasp_height + cfg.place_clearance, g)

        def pick(mark):
            return [(grasp(mark, 0.0), 0.6, False), (grasp(mark, 0.0), 0.2, False),
                    (grasp(mark, 1.0), 0.4, False), (grasp(mark, 1.0), 0.2, False),
                    (hover(mark, 1.0), 0.6, False)]

        def place(mark):
            return [(hover(mark, 1.0), 1.0, False), (release(mark, 1.0), 0.6, False),
                    (release(mark, 1.0), 0.2, False), (release(mark, 0.0), 0.4, False),
                    (hover(mark, 0.0), 0.6, False)]

        home = jnp.append(jnp.asarray(self.home_tcp), 1.0)
        home_end = home + jnp.append(
            jax.random.uniform(k_home, (3,), minval=-jitter, maxval=jitter), 0.0)
        # (waypoint, seconds to reach it from the previous one, the MA² dwell gets the floor)
        script = ([(hover(CENTRE, 0.0), 1.8, False), (hover(CENTRE, 0.0), 0.7, True)]
                  + pick(CENTRE) + place(RIGHT) + [(hover(RIGHT, 0.0), 0.3, False)]
                  + pick(RIGHT) + place(CENTRE) + [(hover(CENTRE, 0.0), 0.7, True)]
                  + pick(CENTRE) + place(LEFT)
                  + [(home_end, 1.8, False), (home_end, 0.5, False)])
        waypoints = jnp.stack([home] + [p for p, _, _ in script])
        steps = jnp.asarray([sec / cfg.control_dt for _, sec, _ in script], jnp.float32)
        floors = jnp.asarray([cfg.hover_dwell_steps if ma2 else 0.0 for _, _, ma2 in script], jnp.float32)
        return expert.jittered_plan(k_time, waypoints, steps, floors, cfg.timing_jitter)
