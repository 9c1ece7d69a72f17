"""Franka Research 3 arm and two-finger hand as MJCF, written from Franka's published figures.

Kinematics follow the modified (Craig) Denavit-Hartenberg table of the FR3. Joint ``i`` has
parameters ``(a_i, d_i, alpha_i)`` and angle ``theta_i = q_i``; the frame of link ``i`` in the frame of
link ``i - 1`` is

    T_i = RotX(alpha_i) · TransX(a_i) · RotZ(q_i) · TransZ(d_i),

so body ``link_i`` sits at ``RotX(alpha_i) (a_i, 0, d_i)`` with orientation ``RotX(alpha_i)`` and its
hinge turns about its own z axis through its origin. The flange is ``TransZ(0.107)`` from link 7.
The hand is turned by ``-pi/4`` about the flange's z axis (as Franka's hand); the fingers slide along
the hand's y axis and the tool centre point (``tcp``) lies ``TCP_OFFSET`` below the flange, on the
plane of the fingertips, midway between them.

Collision bits (``contype`` / ``conaffinity``; two geoms touch if either's type meets the other's
affinity). MJX checks every admitted pair at every step, so they are few: arm links and the hand
touch nothing; a frictionless sphere ``fingertip`` just above the tcp (its bottom on the tcp
plane) touches the table (``STATIC_BITS``) and pressable objects (``PRESSABLE_BITS``: keys); the
finger pads touch graspable objects only (``GRASPABLE_BITS``: cubes, which also rest on the table).
"""

import numpy as np

# Modified DH (a, d, alpha) of joints 1..7; theta_i = q_i.
DH_A = (0.0, 0.0, 0.0, 0.0825, -0.0825, 0.0, 0.088)
DH_D = (0.333, 0.0, 0.316, 0.0, 0.384, 0.0, 0.0)
DH_ALPHA = (0.0, -np.pi / 2, np.pi / 2, np.pi / 2, -np.pi / 2, np.pi / 2, np.pi / 2)
FLANGE_D = 0.107

JOINT_MIN = (-2.7437, -1.7837, -2.9007, -3.0421, -2.8065, 0.5445, -3.0159)
JOINT_MAX = (2.7437, 1.7837, 2.9007, -0.1518, 2.8065, 4.5169, 3.0159)
VELOCITY_LIMIT = (2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26)
TORQUE_LIMIT = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)
READY_POSE = (0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4)

ARM_JOINTS = tuple(f"joint{i}" for i in range(1, 8))
FINGER_JOINTS = ("finger_joint1", "finger_joint2")
GRIPPER_GEOMS = ("hand", "finger_pad1", "finger_pad2", "fingertip")

TCP_OFFSET = 0.1034  # flange -> fingertip plane, along the flange z axis (m)
FINGER_TRAVEL = 0.04  # opening of each finger (m)
FINGER_ROOT = 0.0584  # flange -> finger root, along z (m)
# Half extents of a finger pad box (hand frame): 2 cm wide, 1.2 cm thick along the closing axis,
# from the finger root down to the tcp plane. Closed, the two pads fill tcp +- 2 * PAD_HALF[1].
PAD_HALF = (0.01, 0.006, (TCP_OFFSET - FINGER_ROOT) / 2)

# Wrist camera in the hand frame: beside the hand, looking down past the fingertips.
WRIST_CAMERA_POS = (0.065, 0.0, 0.03)
WRIST_CAMERA_TARGET = (0.0, 0.0, 0.25)
WRIST_CAMERA_FOVY = 70.0

STATIC_BITS = 1
TIP_BITS = 2
FINGER_BITS = 4
PRESSABLE_BITS = 8
GRASPABLE_BITS = 16
FINGERTIP_RADIUS = 0.008

# Approximate link masses (kg); inertias follow from the geoms' shapes.
_LINK_MASS = (4.97, 0.65, 3.23, 3.59, 1.23, 1.67, 0.74)
_LINK_RADIUS = (0.06, 0.06, 0.055, 0.055, 0.05, 0.045, 0.04)
# Position servo stiffness (N m / rad) and joint damping (N m s / rad), tuned at a 20 ms step.
_KP = (1500.0, 1500.0, 1200.0, 1200.0, 400.0, 400.0, 200.0)
_DAMPING = (80.0, 80.0, 60.0, 60.0, 15.0, 15.0, 8.0)
_ARMATURE = (0.3, 0.3, 0.3, 0.3, 0.1, 0.1, 0.1)


def _vec(v) -> str:
    return " ".join(f"{float(x):.6g}" for x in v)


def link_offset(i: int) -> np.ndarray:
    """Origin of link ``i`` (0-based joint index) in the frame of its parent: RotX(alpha)(a, 0, d)."""
    a, d, alpha = DH_A[i], DH_D[i], DH_ALPHA[i]
    return np.array([a, -np.sin(alpha) * d, np.cos(alpha) * d])


def look_xyaxes(eye, target, up) -> np.ndarray:
    """MJCF ``xyaxes`` of a camera at ``eye`` looking at ``target`` (MuJoCo cameras look along -z, y up)."""
    forward = np.asarray(target, float) - np.asarray(eye, float)
    forward /= np.linalg.norm(forward)
    x = np.cross(forward, np.asarray(up, float))
    x /= np.linalg.norm(x)
    y = np.cross(x, forward)
    return np.concatenate([x, y])


def _rotx_quat(alpha: float) -> np.ndarray:
    return np.array([np.cos(alpha / 2), np.sin(alpha / 2), 0.0, 0.0])


def _link_geoms(i: int) -> str:
    """A joint housing (capsule on the hinge axis) and a capsule to the next frame's origin."""
    r = _LINK_RADIUS[i]
    nxt = link_offset(i + 1) if i < 6 else np.array([0.0, 0.0, FLANGE_D])
    geoms = [
        f'<geom name="link{i + 1}_housing" type="capsule" size="{r:.4g} {r * 0.6:.4g}" '
        f'mass="{_LINK_MASS[i] * 0.5:.4g}" material="arm_white" contype="0" conaffinity="0"/>'
    ]
    if np.linalg.norm(nxt) > 1e-6:
        geoms.append(
            f'<geom name="link{i + 1}_shell" type="capsule" fromto="0 0 0 {_vec(nxt)}" '
            f'size="{r * 0.85:.4g}" mass="{_LINK_MASS[i] * 0.5:.4g}" material="arm_white" '
            'contype="0" conaffinity="0"/>'
        )
    else:
        geoms[0] = geoms[0].replace(f'mass="{_LINK_MASS[i] * 0.5:.4g}"', f'mass="{_LINK_MASS[i]:.4g}"')
    return "\n".join(geoms)


def _hand() -> str:
    """The hand, its two fingers, the flange and tcp sites, and the wrist camera."""
    pad_half = np.array(PAD_HALF)
    pad_z = FINGER_ROOT + pad_half[2]
    bits = f'contype="{FINGER_BITS}" conaffinity="{GRASPABLE_BITS}"'
    fingers = []
    for k, sign in ((1, 1.0), (2, -1.0)):
        fingers.append(
            f'<body name="finger{k}" gravcomp="1">'
            f'<joint name="finger_joint{k}" type="slide" axis="0 {sign:g} 0" range="0 {FINGER_TRAVEL}" '
            'damping="5" armature="0.01"/>'
            f'<geom name="finger_pad{k}" type="box" size="{_vec(pad_half)}" '
            f'pos="0 {sign * pad_half[1]:.4g} {pad_z:.4g}" mass="0.05" material="finger_dark" '
            f'friction="1.5 0.01 0.001" {bits}/>'
            "</body>"
        )
    return (
        f'<site name="flange" pos="0 0 {FLANGE_D}" size="0.005"/>'
        f'<body name="hand" pos="0 0 {FLANGE_D}" quat="{_vec([np.cos(-np.pi / 8), 0, 0, np.sin(-np.pi / 8)])}" '
        'gravcomp="1">'
        f'<geom name="hand" type="box" size="0.025 0.09 {FINGER_ROOT / 2:.4g}" pos="0 0 {FINGER_ROOT / 2:.4g}" '
        'mass="0.73" material="arm_white" contype="0" conaffinity="0"/>'
        f'<site name="tcp" pos="0 0 {TCP_OFFSET}" size="0.004"/>'
        f'<geom name="fingertip" type="sphere" size="{FINGERTIP_RADIUS}" pos="0 0 {TCP_OFFSET - FINGERTIP_RADIUS:.4g}" '
        f'mass="0.001" rgba="0 0 0 0" condim="1" contype="{TIP_BITS}" '
        f'conaffinity="{STATIC_BITS | PRESSABLE_BITS}"/>'
        f'<camera name="wrist" pos="{_vec(WRIST_CAMERA_POS)}" xyaxes="{_vec(look_xyaxes(WRIST_CAMERA_POS, WRIST_CAMERA_TARGET, (1, 0, 0)))}" '
        f'fovy="{WRIST_CAMERA_FOVY}"/>'
        + "".join(fingers)
        + "</body>"
    )


def arm_body_xml() -> str:
    """The arm's kinematic chain (bodies link1..link7, hand, fingers) for inclusion in worldbody."""
    xml = _hand()
    for i in reversed(range(7)):
        lo, hi = JOINT_MIN[i], JOINT_MAX[i]
        xml = (
            f'<body name="link{i + 1}" pos="{_vec(link_offset(i))}" quat="{_vec(_rotx_quat(DH_ALPHA[i]))}" '
            'gravcomp="1">'
            f'<joint name="joint{i + 1}" type="hinge" axis="0 0 1" range="{lo} {hi}" '
            f'damping="{_DAMPING[i]}" armature="{_ARMATURE[i]}"/>'
            + _link_geoms(i)
            + xml
            + "</body>"
        )
    base = (
        '<geom name="link0" type="box" size="0.09 0.09 0.05" pos="-0.02 0 0.05" material="arm_white" '
        'contype="0" conaffinity="0"/>'
    )
    return base + xml


def arm_actuator_xml() -> str:
    """Position servos on the seven joints (force-limited to the FR3 torques) and the two fingers."""
    servos = [
        f'<position name="act_joint{i + 1}" joint="joint{i + 1}" kp="{_KP[i]}" '
        f'ctrlrange="{JOINT_MIN[i]} {JOINT_MAX[i]}" forcerange="{-TORQUE_LIMIT[i]} {TORQUE_LIMIT[i]}"/>'
        for i in range(7)
    ]
    servos += [
        f'<position name="act_finger{k}" joint="finger_joint{k}" kp="200" ctrlrange="0 {FINGER_TRAVEL}" '
        'forcerange="-70 70"/>'
        for k in (1, 2)
    ]
    return "".join(servos)
