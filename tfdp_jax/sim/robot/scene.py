"""The shared tabletop scene: table, lights, materials, the fixed cameras and the FR3, plus task objects.

World frame = robot base frame; the table top is the plane ``z = 0`` and the workspace (about
50 cm wide in y and 25 cm deep in x, as the paper's) lies in front of the robot around ``x = 0.5``.
Cameras: ``global`` looks straight down at the workspace from above (or, tilted by
``global_camera``, at an angle from in front of it), ``side`` looks across it from the robot's
right; ``wrist`` rides on the hand (see ``fr3``).
"""

import mujoco
import numpy as np

from tfdp_jax.sim.robot import fr3

GLOBAL_CAMERA = dict(pos=(0.43, 0.0, 1.1), target=(0.43, 0.0, 0.0), up=(1.0, 0.0, 0.0), fovy=45.0)
SIDE_CAMERA = dict(pos=(0.62, -0.6, 0.42), target=(0.42, 0.0, 0.15), up=(0.0, 0.0, 1.0), fovy=55.0)
CAMERA_NAMES = ("global", "side", "wrist")

_MATERIALS = """
<texture name="grid" type="2d" builtin="checker" rgb1="0.62 0.55 0.45" rgb2="0.58 0.51 0.42" width="64" height="64"/>
<material name="table" texture="grid" texrepeat="8 8" rgba="0.6 0.53 0.44 1"/>
<material name="arm_white" rgba="0.92 0.92 0.9 1"/>
<material name="finger_dark" rgba="0.2 0.2 0.22 1"/>
<material name="plastic_black" rgba="0.12 0.12 0.13 1"/>
<material name="key_grey" rgba="0.78 0.78 0.8 1"/>
<material name="key_blue" rgba="0.2 0.45 0.9 1"/>
<material name="key_red" rgba="0.9 0.25 0.2 1"/>
<material name="cube_red" rgba="0.85 0.15 0.15 1"/>
<material name="mark_start" rgba="0.95 0.8 0.2 1"/>
<material name="mark_target" rgba="0.95 0.95 0.92 1"/>
<material name="cube_blue" rgba="0.15 0.3 0.85 1"/>
<material name="cabinet" rgba="0.82 0.82 0.78 1"/>
<material name="drawer" rgba="0.55 0.42 0.3 1"/>
<material name="drawer_front" rgba="0.7 0.7 0.66 1"/>
<material name="bin" rgba="0.3 0.6 0.35 1"/>
"""


MAX_GLOBAL_TILT_DEG = 75.0


def global_camera(tilt_deg: float = 0.0) -> dict:
    """The global camera tilted by ``tilt_deg`` from straight down.

    It orbits ``GLOBAL_CAMERA``'s target in the x-z plane, away from the robot (towards +x), at the
    same distance d = 1.1 m and with the same field of view:

        pos = target + d · (sin θ, 0, cos θ),   looking at the target.

    Seen straight down (θ = 0) a vertical motion, such as a key press, projects to a point; at θ it
    spans about f · Δz · sin θ / d pixels.

    Raises:
      ValueError: ``tilt_deg`` outside [0, MAX_GLOBAL_TILT_DEG].
    """
    if not 0.0 <= tilt_deg <= MAX_GLOBAL_TILT_DEG:
        raise ValueError(f"global_camera_tilt_deg must be in [0, {MAX_GLOBAL_TILT_DEG:g}] degrees, "
                         f"got {tilt_deg!r}")
    target = np.asarray(GLOBAL_CAMERA["target"], float)
    distance = float(np.linalg.norm(np.asarray(GLOBAL_CAMERA["pos"]) - target))
    theta = np.deg2rad(tilt_deg)
    pos = target + distance * np.array([np.sin(theta), 0.0, np.cos(theta)])
    return dict(GLOBAL_CAMERA, pos=tuple(float(x) for x in pos))


def _camera_xml(name: str, spec: dict) -> str:
    xyaxes = fr3.look_xyaxes(spec["pos"], spec["target"], spec["up"])
    pos = " ".join(f"{x:.6g}" for x in spec["pos"])
    axes = " ".join(f"{x:.6g}" for x in xyaxes)
    return f'<camera name="{name}" pos="{pos}" xyaxes="{axes}" fovy="{spec["fovy"]}"/>'


def scene_xml(objects_xml: str = "", actuators_xml: str = "", timestep: float = 0.02,
              global_camera_spec: dict = GLOBAL_CAMERA) -> str:
    """The MJCF text of table + FR3 + cameras with ``objects_xml`` added to the worldbody.

    Args:
      objects_xml: task bodies (MJCF fragment inside ``<worldbody>``).
      actuators_xml: extra task actuators (MJCF fragment inside ``<actuator>``).
      timestep: physics step (s). Euler integration; joint damping is implicit, so 20 ms is stable.
      global_camera_spec: the global camera (``GLOBAL_CAMERA``, or ``global_camera(tilt)``).
    """
    return f"""
<mujoco model="fr3_tabletop">
  <compiler angle="radian" inertiafromgeom="true" autolimits="true"/>
  <option timestep="{timestep}" integrator="Euler" iterations="4" ls_iterations="6" cone="pyramidal">
    <flag warmstart="disable"/>
  </option>
  <visual><global offwidth="256" offheight="256"/></visual>
  <asset>{_MATERIALS}</asset>
  <worldbody>
    <light name="key_light" pos="0.3 -0.3 1.6" dir="0.15 0.2 -1" directional="true" diffuse="0.8 0.8 0.8"/>
    <geom name="table" type="plane" size="1.0 1.0 0.05" pos="0.3 0 0" material="table"
          contype="{fr3.STATIC_BITS}" conaffinity="0"/>
    {_camera_xml("global", global_camera_spec)}
    {_camera_xml("side", SIDE_CAMERA)}
    {fr3.arm_body_xml()}
    {objects_xml}
  </worldbody>
  <actuator>{fr3.arm_actuator_xml()}{actuators_xml}</actuator>
</mujoco>
"""


def build_model(objects_xml: str = "", actuators_xml: str = "", timestep: float = 0.02,
                global_camera_spec: dict = GLOBAL_CAMERA) -> mujoco.MjModel:
    """Compiles ``scene_xml`` into an ``MjModel``."""
    return mujoco.MjModel.from_xml_string(scene_xml(objects_xml, actuators_xml, timestep, global_camera_spec))


def home_qpos(model: mujoco.MjModel) -> np.ndarray:
    """``qpos0`` with the arm at the FR3 ready pose and the fingers closed."""
    qpos = model.qpos0.copy()
    for name, q in zip(fr3.ARM_JOINTS, fr3.READY_POSE):
        qpos[model.joint(name).qposadr[0]] = q
    return qpos
