"""Scene assembly: table, lights, cameras, one or two Panda arms and a task's objects."""

from __future__ import annotations

from dataclasses import dataclass

import mujoco

from tactar.sim import _panda

PHYSICS_DT_S = 0.002  # 500 Hz


@dataclass(frozen=True)
class ArmMount:
    """Where an arm stands: base position (m, world) and yaw about +z (rad)."""

    name: str
    base_pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    base_yaw_rad: float = 0.0


SINGLE_ARM = (ArmMount("main"),)
BIMANUAL = (ArmMount("left", (0.0, 0.32, 0.0)), ArmMount("right", (0.0, -0.32, 0.0)))


@dataclass(frozen=True)
class SceneSpec:
    """Everything a scene needs; tasks add MJCF fragments for their objects.

    Attributes:
        arms: the arms and their mounts.
        worldbody: MJCF inside ``<worldbody>`` (objects, mocap holders).
        equality: MJCF inside ``<equality>`` (welds of objects to holders).
        contact: MJCF inside ``<contact>``.
        sensor: MJCF inside ``<sensor>``.
        external_camera: add the front camera of the bimanual setup.
        noslip_iterations: MuJoCo's no-slip solver passes (removes the slow creep of soft
            contacts under a sustained load, e.g. a long clamp; costs time). 0 = off.
    """

    arms: tuple[ArmMount, ...] = SINGLE_ARM
    worldbody: str = ""
    equality: str = ""
    contact: str = ""
    sensor: str = ""
    external_camera: bool = False
    noslip_iterations: int = 0


_DEFAULTS = """
<default>
  <geom solref="0.004 1" solimp="0.95 0.99 0.001" condim="3" friction="0.8 0.01 0.001"/>
  <default class="arm">
    <geom type="capsule" contype="2" conaffinity="1" rgba="0.92 0.92 0.95 1" density="0"/>
  </default>
  <default class="finger">
    <geom contype="2" conaffinity="1" rgba="0.25 0.25 0.28 1" density="0" friction="1 0.01 0.001"/>
  </default>
  <default class="pad">
    <geom contype="2" conaffinity="1" rgba="0.75 0.8 0.85 1" density="0" condim="4"
      friction="1.2 0.02 0.002" solref="0.01 1" solimp="0.9 0.98 0.002"/>
  </default>
  <default class="object">
    <geom contype="1" conaffinity="7" condim="4" friction="1 0.02 0.002"/>
  </default>
</default>
"""


def scene_xml(spec: SceneSpec) -> str:
    """The complete MJCF document of a scene."""
    bits = [2 << i for i in range(len(spec.arms))]  # bit 0 is the world and the objects
    worldbody = "".join(
        _panda.arm_body_xml(
            f"{m.name}/",
            m.base_pos,
            m.base_yaw_rad,
            contype=bits[i],
            conaffinity=1 | (sum(bits) - bits[i]),
        )
        for i, m in enumerate(spec.arms)
    )
    actuator = "".join(_panda.arm_actuator_xml(f"{m.name}/") for m in spec.arms)
    tendon = "".join(_panda.arm_tendon_xml(f"{m.name}/") for m in spec.arms)
    equality = "".join(_panda.arm_equality_xml(f"{m.name}/") for m in spec.arms)
    contact = "".join(_panda.arm_contact_xml(f"{m.name}/") for m in spec.arms)
    sensor = "".join(_panda.arm_sensor_xml(f"{m.name}/") for m in spec.arms)
    noslip = f' noslip_iterations="{spec.noslip_iterations}"' if spec.noslip_iterations else ""
    camera = (
        '<camera name="external" pos="1.45 0 0.55" xyaxes="0 1 0 -0.35 0 0.94" fovy="55"/>'
        if spec.external_camera
        else ""
    )
    return f"""<mujoco model="tactar_scene">
<compiler angle="radian" autolimits="true"/>
<option timestep="{PHYSICS_DT_S}" integrator="implicitfast" cone="elliptic" impratio="5"{noslip}/>
<visual><global offwidth="640" offheight="480"/><quality shadowsize="0"/></visual>
<asset>
  <texture name="grid" type="2d" builtin="checker" width="128" height="128"
    rgb1="0.35 0.37 0.4" rgb2="0.3 0.32 0.35"/>
  <material name="grid" texture="grid" texrepeat="6 6"/>
  <material name="table" rgba="0.55 0.42 0.3 1"/>
</asset>
{_DEFAULTS}
<worldbody>
  <light pos="0.4 0 2.0" dir="0 0 -1" directional="true" diffuse="0.7 0.7 0.7"/>
  <light pos="1.2 0.8 1.2" dir="-0.6 -0.5 -0.6" diffuse="0.3 0.3 0.3"/>
  <geom name="floor" type="plane" size="3 3 0.1" pos="0 0 -0.75" material="grid"
    contype="1" conaffinity="7"/>
  <geom name="table" type="box" size="0.55 0.75 0.02" pos="0.35 0 -0.02" material="table"
    contype="1" conaffinity="7"/>
  {camera}
  {worldbody}
  {spec.worldbody}
</worldbody>
<tendon>{tendon}</tendon>
<equality>{equality}{spec.equality}</equality>
<contact>{contact}{spec.contact}</contact>
<actuator>{actuator}</actuator>
<sensor>{sensor}{spec.sensor}</sensor>
</mujoco>
"""


def build_model(spec: SceneSpec) -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_string(scene_xml(spec))
