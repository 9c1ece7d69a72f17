"""Task 2 of the paper, "Press keyboard": space -> delete -> space, then back home.

A keyboard lies on the table; each key is a spring-loaded slide joint (travel ``key_travel``,
pre-loaded against its upper stop). A press is registered when a key travels deeper than
``press_threshold``; the key re-arms once it rises above ``release_threshold`` (hysteresis). The
events are the pressed keys' indices (``KEYS`` order: 0 space, 1 delete, 2.. decoys).

Success iff the registered presses are exactly [space, delete, space] and the TCP then comes within
``home_tolerance`` of home; any other press fails the episode, as does the time limit. ``stage`` is
the number of correct presses so far. The keyboard's pose is randomised per reset (about +-2 cm,
+-5 deg), so the policy has to look.

The scripted expert (``expert_plan``) visits the hover pose above the space bar twice with the
same waypoint and the same dwell (at least n_obs_steps + 2 control steps) after each space press:
the observation windows there coincide while the next motion differs (towards delete the first
time, home the second) - the multi-modal action ambiguity the paper studies.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from tfdp_jax.sim import disturbance
from tfdp_jax.sim import env as env_lib
from tfdp_jax.sim import expert
from tfdp_jax.sim.robot import fr3


@dataclasses.dataclass(frozen=True)
class KeyboardConfig(env_lib.EnvConfig):
    """The keyboard task's defaults (lengths in m, angles in degrees, times in control steps)."""

    max_steps: int = 180
    keyboard_center: tuple[float, float] = (0.5, 0.0)
    position_noise: float = 0.02  # uniform in x and y
    yaw_noise_deg: float = 5.0
    key_travel: float = 0.008
    press_threshold: float = 0.005
    release_threshold: float = 0.002
    key_stiffness: float = 200.0  # N/m
    # expert
    hover_height: float = 0.06  # above the key tops
    press_depth: float = 0.025  # TCP target below the resting key top (the key stops at key_travel)
    hover_dwell_steps: int = 6  # >= n_obs_steps + 2
    timing_jitter: float = 0.2
    waypoint_jitter: float = 0.01  # hover/home positions (+-, clipped to each key's margin)
    edge_clearance: float = 0.008  # the jittered press points keep this far inside each key


# name, centre (x, y) in the keyboard frame, half extents (x, y), material.
KEYS = (
    ("space", (-0.04, 0.0), (0.012, 0.06), "key_blue"),
    ("delete", (0.04, -0.115), (0.012, 0.02), "key_red"),
    ("decoy_q", (0.0, -0.105), (0.012, 0.025), "key_grey"),
    ("decoy_w", (0.0, -0.035), (0.012, 0.025), "key_grey"),
    ("decoy_e", (0.0, 0.035), (0.012, 0.025), "key_grey"),
    ("decoy_r", (0.0, 0.105), (0.012, 0.025), "key_grey"),
    ("decoy_a", (0.04, -0.04), (0.012, 0.03), "key_grey"),
    ("decoy_s", (0.04, 0.04), (0.012, 0.03), "key_grey"),
)
SPACE, DELETE = 0, 1
SEQUENCE = (SPACE, DELETE, SPACE)
BASE_HALF = (0.07, 0.16, 0.01)
KEY_HALF_Z = 0.007
KEY_REST_TOP = 2 * BASE_HALF[2] + 0.002 + 2 * KEY_HALF_Z  # resting key top above the table (m)
OBJECT_CLEARANCE = 0.02  # m, distractors keep at least this far from the keyboard


def keyboard_xml(config: KeyboardConfig) -> str:
    """The keyboard body (placed at the nominal pose; ``model_of`` moves it per episode)."""
    cx, cy = config.keyboard_center
    preload = 0.5 * config.key_travel
    keys = []
    for name, (x, y), (hx, hy), material in KEYS:
        keys.append(
            f'<body name="key_{name}" pos="{x} {y} {KEY_REST_TOP - KEY_HALF_Z:.4g}">'
            f'<joint name="key_{name}" type="slide" axis="0 0 1" range="{-config.key_travel} 0" '
            f'stiffness="{config.key_stiffness}" springref="{preload}" damping="2" armature="0.1"/>'
            f'<geom name="key_{name}" type="box" size="{hx} {hy} {KEY_HALF_Z}" mass="0.02" '
            f'material="{material}" condim="1" contype="{fr3.PRESSABLE_BITS}" conaffinity="0"/>'
            "</body>"
        )
    hx, hy, hz = BASE_HALF
    return (
        f'<body name="keyboard" pos="{cx} {cy} 0">'
        f'<geom name="keyboard_base" type="box" size="{hx} {hy} {hz}" pos="0 0 {hz}" '
        'material="plastic_black" contype="0" conaffinity="0"/>' + "".join(keys) + "</body>"
    )


def _yaw_rotation(yaw: jax.Array) -> jax.Array:
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    return jnp.array([[c, -s], [s, c]])


class KeyboardEnv(env_lib.Env):
    """The press-keyboard task on the FR3 tabletop (see the module docstring)."""

    event_names = tuple(k[0] for k in KEYS)  # the pressed key's index is the event code

    def __init__(self, config: KeyboardConfig = KeyboardConfig()):
        super().__init__(config, keyboard_xml(config))
        m = self.mj_model
        self._keyboard_body = m.body("keyboard").id
        self._key_qpos = np.array([m.joint(f"key_{n}").qposadr[0] for n in self.event_names])
        self.key_offsets = np.array([k[1] for k in KEYS], np.float32)  # (K, 2), keyboard frame
        self.key_half = np.array([k[2] for k in KEYS], np.float32)  # (K, 2)

    # ------------------------------------------------------------------------ randomisation
    def _reset_task(self, rng, data):
        cfg = self.config
        k_pos, k_yaw = jax.random.split(rng)
        noise = cfg.position_noise
        center = jnp.asarray(cfg.keyboard_center, jnp.float32) + jax.random.uniform(
            k_pos, (2,), minval=-noise, maxval=noise)
        yaw = jnp.deg2rad(cfg.yaw_noise_deg) * jax.random.uniform(k_yaw, (), minval=-1.0, maxval=1.0)
        info = dict(
            keyboard_xy=center,
            keyboard_yaw=yaw,
            key_down=jnp.zeros((len(KEYS),), bool),
        )
        return data, info

    def model_of(self, state_info):
        yaw = state_info["keyboard_yaw"]
        pos = jnp.concatenate([state_info["keyboard_xy"], jnp.zeros((1,))])
        quat = jnp.stack([jnp.cos(yaw / 2), 0.0, 0.0, jnp.sin(yaw / 2)])
        m = self.mjx_model
        return m.replace(body_pos=m.body_pos.at[self._keyboard_body].set(pos),
                         body_quat=m.body_quat.at[self._keyboard_body].set(quat))

    def keep_out(self, state_info):
        """The keyboard (``OBJECT_CLEARANCE`` around it) and, around the space bar and delete, the
        hand's reach beyond the expert's press points (which lie within ``waypoint_jitter`` of
        the key's centre in x and y)."""
        keys = self.key_centers(state_info)[:, :2]
        reach = self.hand_reach + np.sqrt(2) * self.config.waypoint_jitter
        board = disturbance.KeepOut.box(state_info["keyboard_xy"], BASE_HALF[:2],
                                        state_info["keyboard_yaw"], OBJECT_CLEARANCE)
        for key in (SPACE, DELETE):
            board = board + disturbance.KeepOut.capsule(keys[key], keys[key], reach)
        return board

    def key_centers(self, state_info) -> jax.Array:
        """float32[K, 3], world position of each key's resting top centre."""
        xy = state_info["keyboard_xy"] + self.key_offsets @ _yaw_rotation(state_info["keyboard_yaw"]).T
        return jnp.concatenate([xy, jnp.full((len(KEYS), 1), KEY_REST_TOP, jnp.float32)], axis=1)

    # ---------------------------------------------------------------------------- the rules
    def key_travel(self, state: env_lib.State) -> jax.Array:
        """float32[K], how far each key is pushed down (m, >= 0)."""
        return -state.data.qpos[self._key_qpos]

    def _after_substep(self, state):
        cfg = self.config
        travel = self.key_travel(state)
        was_down = state.info["key_down"]
        pressed = (travel > cfg.press_threshold) & ~was_down
        down = jnp.where(pressed, True, jnp.where(travel < cfg.release_threshold, False, was_down))
        for key in range(len(KEYS)):
            state = state.add_event(jnp.int32(key), pressed[key])
        return state.replace(info=dict(state.info, key_down=down))

    def _evaluate(self, state):
        return self.sequence_then_home(state, SEQUENCE)

    # ------------------------------------------------------------------------------- expert
    def expert_plan(self, state: env_lib.State, rng: jax.Array) -> expert.Plan:
        """The scripted demonstration for this episode (jittered waypoints and timing).

        Waypoints: home -> H_space -> P_space -> H_space (dwell) -> H_delete -> P_delete -> H_delete
        -> H_space -> P_space -> H_space (dwell, the same waypoint and floor as the first) -> home.
        ``H`` hovers ``hover_height`` above the key top (with a short settling dwell before each
        press), ``P`` pushes ``press_depth`` below it and holds.
        """
        cfg = self.config
        k_space, k_del, k_home, k_time = jax.random.split(rng, 4)
        rot = _yaw_rotation(state.info["keyboard_yaw"])
        keys = self.key_centers(state.info)
        jitter = cfg.waypoint_jitter

        def hover(key_rng, key):
            # jitter within the key, edge_clearance inside its edges
            margin = jnp.clip(jnp.asarray(self.key_half[key]) - cfg.edge_clearance, 0.0, jitter)
            local = jax.random.uniform(key_rng, (3,), minval=-1.0, maxval=1.0)
            offset_xy = rot @ (local[:2] * margin)
            return keys[key] + jnp.concatenate([offset_xy, jnp.array([cfg.hover_height]) + local[2] * jitter * 0.5])

        h_space, h_del = hover(k_space, SPACE), hover(k_del, DELETE)
        press = lambda h: h.at[2].set(KEY_REST_TOP - cfg.press_depth)
        home = jnp.asarray(self.home_tcp)
        home_end = home + jax.random.uniform(k_home, (3,), minval=-jitter, maxval=jitter) * jnp.array([1.0, 1.0, 0.5])
        # (waypoint, seconds to reach it from the previous one); the dwells after the two space
        # presses (marked True) get the hover floor of ``hover_dwell_steps``.
        script = [
            (h_space, 2.0, False), (h_space, 0.3, False), (press(h_space), 0.5, False),
            (press(h_space), 0.3, False), (h_space, 0.5, False), (h_space, 0.7, True),
            (h_del, 1.0, False), (h_del, 0.3, False), (press(h_del), 0.5, False),
            (press(h_del), 0.3, False), (h_del, 0.5, False),
            (h_space, 1.0, False), (h_space, 0.3, False), (press(h_space), 0.5, False),
            (press(h_space), 0.3, False), (h_space, 0.5, False), (h_space, 0.7, True),
            (home_end, 2.0, False), (home_end, 0.5, False),
        ]
        points = jnp.stack([home] + [p for p, _, _ in script])
        waypoints = jnp.concatenate([points, jnp.ones((points.shape[0], 1))], axis=1)
        steps = jnp.asarray([sec / cfg.control_dt for _, sec, _ in script], jnp.float32)
        floors = jnp.asarray([cfg.hover_dwell_steps if ma2 else 0.0 for _, _, ma2 in script], jnp.float32)
        return expert.jittered_plan(k_time, waypoints, steps, floors, cfg.timing_jitter)
