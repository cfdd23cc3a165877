"""External TCP wrench of a simulated arm from MuJoCo contacts.

The estimate plays the role of the paper's joint-torque-based TCP force/torque: the sum of
every contact force the environment applies to the end effector (hand, fingers and the
object held between both fingers, i.e. the payload), about the TCP, in the TCP frame.
Contacts between the end effector and its payload are internal and left out, so the
payload's weight is compensated as a real arm does after payload identification.
"""

from __future__ import annotations

import mujoco
import numpy as np
from numpy.typing import NDArray

from tactar.geometry import cross3

Array = NDArray[np.float64]


def _contact_bodies(model: mujoco.MjModel, data: mujoco.MjData) -> NDArray[np.int64]:
    """(ncon, 2) body ids of every contact's two geoms."""
    return model.geom_bodyid[data.contact.geom.reshape(-1, 2)]


def held_bodies(
    model: mujoco.MjModel, data: mujoco.MjData, finger_a: int, finger_b: int, arm_bodies: set[int]
) -> set[int]:
    """Bodies in contact with both fingers (the grasped payload) and the bodies attached
    below them, world excluded."""
    if data.ncon == 0:
        return set()
    bodies = _contact_bodies(model, data)
    touch: list[set[int]] = []
    for finger in (finger_a, finger_b):
        rows = bodies[(bodies == finger).any(axis=1)]
        others = set(rows[rows != finger].tolist())
        touch.append({b for b in others if b != 0 and b not in arm_bodies})
    held = touch[0] & touch[1]
    if not held:
        return held
    # a payload's jointed parts (a sponge's pad on its spring) are payload too
    parents = model.body_parentid
    for b in range(1, model.nbody):
        a = int(parents[b])
        while a != 0 and a not in held:
            a = int(parents[a])
        if a != 0:
            held.add(b)
    return held


def contact_wrench(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    ee_bodies: set[int],
    internal_bodies: set[int],
    tcp_pos: Array,
    tcp_R: Array,
) -> Array:
    """(6,) force (N) and torque (N m) on ``ee_bodies`` from everything not in ``internal_bodies``,
    about ``tcp_pos``, expressed in the TCP frame (rotation ``tcp_R``, TCP -> world)."""
    out = np.zeros(6)
    if data.ncon == 0:
        return out
    bodies = _contact_bodies(model, data)
    ee = np.array(sorted(ee_bodies))
    internal = np.array(sorted(internal_bodies | ee_bodies))
    in1 = np.isin(bodies[:, 0], ee)
    in2 = np.isin(bodies[:, 1], ee)
    other = np.where(in1, bodies[:, 1], bodies[:, 0])
    rows = np.flatnonzero((in1 != in2) & ~np.isin(other, internal))
    if rows.size == 0:
        return out
    f6 = np.zeros(6)
    f_world = np.zeros(3)
    t_world = np.zeros(3)
    frames = data.contact.frame.reshape(-1, 3, 3)
    pos = data.contact.pos.reshape(-1, 3)
    for i in rows:
        mujoco.mj_contactForce(model, data, int(i), f6)
        frame = frames[i]  # rows: normal, tangent1, tangent2 (world)
        sign = -1.0 if in1[i] else 1.0  # ee is geom1: it feels the opposite of geom2
        f = sign * (f6[:3] @ frame)
        f_world += f
        t_world += cross3(pos[i] - tcp_pos, f) + sign * (f6[3:] @ frame)
    out[:3] = tcp_R.T @ f_world
    out[3:] = tcp_R.T @ t_world
    return out
