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

Array = NDArray[np.float64]


def held_bodies(
    model: mujoco.MjModel, data: mujoco.MjData, finger_a: int, finger_b: int, arm_bodies: set[int]
) -> set[int]:
    """Bodies in contact with both fingers (the grasped payload), world excluded."""
    touch_a: set[int] = set()
    touch_b: set[int] = set()
    for i in range(data.ncon):
        c = data.contact[i]
        b1 = int(model.geom_bodyid[c.geom1])
        b2 = int(model.geom_bodyid[c.geom2])
        for me, other in ((b1, b2), (b2, b1)):
            if other in arm_bodies or other == 0:
                continue
            if me == finger_a:
                touch_a.add(other)
            elif me == finger_b:
                touch_b.add(other)
    return touch_a & touch_b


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
    f_world = np.zeros(3)
    t_world = np.zeros(3)
    f6 = np.zeros(6)
    for i in range(data.ncon):
        c = data.contact[i]
        b1 = int(model.geom_bodyid[c.geom1])
        b2 = int(model.geom_bodyid[c.geom2])
        in1, in2 = b1 in ee_bodies, b2 in ee_bodies
        if in1 == in2:
            continue
        other = b2 if in1 else b1
        if other in internal_bodies:
            continue
        mujoco.mj_contactForce(model, data, i, f6)
        frame = c.frame.reshape(3, 3)  # rows: normal, tangent1, tangent2 (world)
        force_on_2 = frame.T @ f6[:3]
        torque_on_2 = frame.T @ f6[3:]
        sign = -1.0 if in1 else 1.0  # ee is geom1: it feels the opposite of geom2
        f = sign * force_on_2
        f_world += f
        t_world += np.cross(c.pos - tcp_pos, f) + sign * torque_on_2
    return np.concatenate([tcp_R.T @ f_world, tcp_R.T @ t_world])
