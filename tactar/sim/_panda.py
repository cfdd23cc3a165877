"""Franka Emika Panda arm + parallel gripper with gel finger pads, as MJCF text.

Kinematics from Franka's published modified-DH table (Craig convention,
``T_{i-1,i} = RotX(alpha) TransX(a) RotZ(theta) TransZ(d)``), joint position / velocity /
torque limits from the Franka datasheet, link masses and centres of mass from the
identified dynamics of Gaz et al. (RA-L 2019). Link shapes are capsules; see
``tactar/sim/README.md``.

Every name is prefixed with the arm name (``main/``, ``left/``, ``right/``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tactar.tactile import load_profile

# (a, d, alpha) per joint, metres / rad (Franka "Robot and interface specifications").
DH_A_D_ALPHA: tuple[tuple[float, float, float], ...] = (
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -math.pi / 2),
    (0.0, 0.316, math.pi / 2),
    (0.0825, 0.0, math.pi / 2),
    (-0.0825, 0.384, -math.pi / 2),
    (0.0, 0.0, math.pi / 2),
    (0.088, 0.0, math.pi / 2),
)
FLANGE_D_M = 0.107
Q_MIN = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
Q_MAX = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
QD_MAX = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])
TAU_MAX = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])
Q_HOME = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 1.9, math.pi / 4])

# Gaz et al. 2019: mass (kg) and centre of mass (m, link frame).
LINK_MASS = (4.970684, 0.646926, 3.228604, 3.587895, 1.225946, 1.666555, 0.735522)
LINK_COM = (
    (0.003875, 0.002081, -0.04762),
    (-0.003141, -0.02872, 0.003495),
    (0.027518, 0.039252, -0.066502),
    (-0.05317, 0.104419, 0.027454),
    (-0.011953, 0.041065, -0.038437),
    (0.060149, -0.014117, -0.010517),
    (0.010517, -0.004252, 0.061597),
)
# Capsule segments (from, to) in each link frame, radius: a coarse outline of the links.
LINK_CAPSULES: tuple[tuple[tuple[float, ...], float], ...] = (
    ((0, 0, -0.20, 0, 0, -0.06), 0.06),
    ((0, 0, -0.05, 0, -0.18, 0), 0.06),
    ((0, 0, -0.14, 0, 0, -0.02), 0.055),
    ((0, 0, 0, -0.0825, 0.08, 0), 0.055),
    ((0, 0, -0.26, 0, 0, -0.05), 0.05),
    ((0, 0, -0.02, 0.08, 0, 0), 0.045),
    ((0, 0, -0.03, 0, 0, 0.06), 0.04),
)
LINK_GEAR_INERTIA = 0.1  # reflected rotor inertia per joint (kg m^2), for a stiff, stable drive
JOINT_KP = (3000.0, 3000.0, 3000.0, 3000.0, 1200.0, 1200.0, 1200.0)
JOINT_DAMPING = 2.0

HAND_MASS = 0.73
FINGER_MASS = 0.015
FINGER_BASE_Z = 0.0584  # flange -> finger base
TCP_Z = 0.1034  # flange -> TCP (centre between the fingertips)
FINGER_MAX_M = 0.04  # travel per finger; opening 0 .. 0.08 m
PAD_THICKNESS_M = 0.004
GRIPPER_KP = 2000.0  # N/m on the opening; the force limit clips it

# Gel pads: finger "a" on the -y side carries a GelSight Mini, finger "b" on +y an MCTac.
PAD_PROFILES = ("gelsight-mini", "mctac-5x5")


@dataclass(frozen=True)
class PadSpec:
    profile: str
    half_x_m: float  # along TCP x (gel image x)
    half_z_m: float  # along TCP z (gel image y)


def pad_specs() -> tuple[PadSpec, PadSpec]:
    out = []
    for name in PAD_PROFILES:
        p = load_profile(name)
        assert p.image is not None and p.markers is not None
        w_m = p.image.width * p.markers.mm_per_px * 1e-3
        h_m = p.image.height * p.markers.mm_per_px * 1e-3
        out.append(PadSpec(profile=name, half_x_m=w_m / 2, half_z_m=h_m / 2))
    return out[0], out[1]


def _f(v: float | tuple[float, ...] | np.ndarray) -> str:
    arr = np.atleast_1d(np.asarray(v, dtype=float))
    return " ".join(f"{x:.10g}" for x in arr)


def _rotx_quat(alpha: float) -> tuple[float, float, float, float]:
    return (math.cos(alpha / 2), math.sin(alpha / 2), 0.0, 0.0)


def _link_bodies(prefix: str) -> tuple[str, str]:
    """Nested link bodies 1..7 (open tags) and their closing tags."""
    open_xml = []
    for i, (a, d, alpha) in enumerate(DH_A_D_ALPHA):
        pos = (a, -math.sin(alpha) * d, math.cos(alpha) * d)
        seg, radius = LINK_CAPSULES[i]
        n = i + 1
        open_xml.append(
            f'<body name="{prefix}link{n}" pos="{_f(pos)}" quat="{_f(_rotx_quat(alpha))}" '
            f'gravcomp="1">'
            f'<inertial pos="{_f(LINK_COM[i])}" mass="{LINK_MASS[i]}" '
            f'diaginertia="{_f(_capsule_inertia(LINK_MASS[i], seg, radius))}"/>'
            f'<joint name="{prefix}joint{n}" range="{Q_MIN[i]} {Q_MAX[i]}" '
            f'armature="{LINK_GEAR_INERTIA}" damping="{JOINT_DAMPING}"/>'
            f'<geom class="arm" fromto="{_f(seg)}" size="{radius}"/>'
        )
    return "".join(open_xml), "</body>" * len(DH_A_D_ALPHA)


def _capsule_inertia(mass: float, seg: tuple[float, ...], radius: float) -> np.ndarray:
    """Principal inertia of a solid rod of the capsule's length (isotropic enough here)."""
    length = float(np.linalg.norm(np.subtract(seg[3:], seg[:3]))) + 2 * radius
    i_long = mass * radius**2 / 2
    i_trans = mass * (3 * radius**2 + length**2) / 12
    return np.array([i_trans, i_trans, max(i_long, i_trans * 0.3)])


def _finger(prefix: str, side: str, sign: int, pad: PadSpec) -> str:
    """One finger on the ``sign`` side of the TCP y axis; its joint opens along sign*y."""
    mount_quat = _rotx_quat(sign * math.pi / 2)  # gel z points at the other finger
    finger_len = 0.054
    pad_z = TCP_Z - FINGER_BASE_Z  # pad centre at the TCP height
    return (
        f'<body name="{prefix}finger_{side}" pos="0 0 {FINGER_BASE_Z}" gravcomp="1">'
        f'<inertial pos="0 {sign * 0.01} {finger_len / 2}" mass="{FINGER_MASS}" '
        f'diaginertia="3e-6 3e-6 1.5e-6"/>'
        f'<joint name="{prefix}finger_{side}" type="slide" axis="0 {sign} 0" '
        f'range="0 {FINGER_MAX_M}" armature="0.05" damping="5"/>'
        f'<geom class="finger" type="box" size="0.011 0.006 {finger_len / 2}" '
        f'pos="0 {sign * (PAD_THICKNESS_M + 0.006)} {finger_len / 2}"/>'
        f'<geom name="{prefix}pad_{side}" class="pad" type="box" '
        f'size="{pad.half_x_m:.5f} {PAD_THICKNESS_M / 2} {pad.half_z_m:.5f}" '
        f'pos="0 {sign * PAD_THICKNESS_M / 2} {pad_z}"/>'
        f'<site name="{prefix}gel_{side}" pos="0 0 {pad_z}" quat="{_f(mount_quat)}" '
        f'size="0.002" rgba="1 0 0 1"/>'
        f"</body>"
    )


def arm_body_xml(
    prefix: str,
    base_pos: tuple[float, float, float],
    base_yaw_rad: float,
    *,
    contype: int = 2,
    conaffinity: int = 1,
) -> str:
    """Worldbody fragment: base, 7 links, flange, hand, two fingers with pads, TCP site.

    ``contype`` / ``conaffinity`` go on every geom of the arm: one bit per arm, so arms
    collide with the world (bit 0) and with each other, but not with themselves.
    """
    pad_a, pad_b = pad_specs()
    links_open, links_close = _link_bodies(prefix)
    yaw_quat = (math.cos(base_yaw_rad / 2), 0.0, 0.0, math.sin(base_yaw_rad / 2))
    hand_quat = (math.cos(-math.pi / 8), 0.0, 0.0, math.sin(-math.pi / 8))  # -45 deg about z
    xml = (
        f'<body name="{prefix}base" pos="{_f(base_pos)}" quat="{_f(yaw_quat)}">'
        f'<geom class="arm" type="cylinder" size="0.07 0.07" pos="0 0 0.07"/>'
        f"{links_open}"
        f'<body name="{prefix}hand" pos="0 0 {FLANGE_D_M}" quat="{_f(hand_quat)}" gravcomp="1">'
        f'<inertial pos="0 0 0.03" mass="{HAND_MASS}" diaginertia="0.0025 0.0005 0.0025"/>'
        f'<geom class="arm" type="cylinder" size="0.04 0.01" pos="0 0 0.01"/>'
        f'<geom class="arm" type="box" size="0.02 0.09 0.02" pos="0 0 0.037"/>'
        f'<site name="{prefix}tcp" pos="0 0 {TCP_Z}" size="0.004" rgba="0 1 0 1"/>'
        f'<site name="{prefix}ft" pos="0 0 0" size="0.004"/>'
        f'<camera name="{prefix}wrist" pos="0.07 0 0.02" xyaxes="0 -1 0 -0.98 0 -0.2" fovy="70"/>'
        f"{_finger(prefix, 'a', -1, pad_a)}{_finger(prefix, 'b', 1, pad_b)}"
        f"</body>{links_close}</body>"
    )
    return xml.replace("<geom ", f'<geom contype="{contype}" conaffinity="{conaffinity}" ')


def arm_actuator_xml(prefix: str) -> str:
    joints = "".join(
        f'<position name="{prefix}joint{i + 1}" joint="{prefix}joint{i + 1}" kp="{JOINT_KP[i]}" '
        f'dampratio="1" ctrlrange="{Q_MIN[i]} {Q_MAX[i]}" forcerange="{-TAU_MAX[i]} {TAU_MAX[i]}"/>'
        for i in range(7)
    )
    gripper = (
        f'<position name="{prefix}gripper" tendon="{prefix}width" kp="{GRIPPER_KP}" kv="60" '
        f'ctrlrange="0 {2 * FINGER_MAX_M}" forcerange="-25 25"/>'
    )
    return joints + gripper


def arm_tendon_xml(prefix: str) -> str:
    return (
        f'<fixed name="{prefix}width"><joint joint="{prefix}finger_a" coef="1"/>'
        f'<joint joint="{prefix}finger_b" coef="1"/></fixed>'
    )


def arm_equality_xml(prefix: str) -> str:
    return (
        f'<joint joint1="{prefix}finger_a" joint2="{prefix}finger_b" polycoef="0 1 0 0 0" '
        f'solref="0.005 1"/>'
    )


def arm_contact_xml(prefix: str) -> str:
    pairs = [("base", "link1"), ("hand", "finger_a"), ("hand", "finger_b")]
    pairs += [(f"link{i}", f"link{i + 1}") for i in range(1, 7)]
    pairs += [("link7", "hand"), ("link6", "hand"), ("finger_a", "finger_b")]
    return "".join(f'<exclude body1="{prefix}{a}" body2="{prefix}{b}"/>' for a, b in pairs)


def arm_sensor_xml(prefix: str) -> str:
    return (
        f'<force name="{prefix}ft_force" site="{prefix}ft"/>'
        f'<torque name="{prefix}ft_torque" site="{prefix}ft"/>'
    )
