"""Simulated gel pads: contacts -> marker field -> images, through the real tracker."""

from __future__ import annotations

import numpy as np
import pytest

from tactar.geometry import Transform
from tactar.robot import GripperCommand
from tactar.sim import SceneSpec, SimRobot, SimTactileSensor
from tactar.tactile import MarkerTracker, load_profile

BOX = (
    '<body name="box" pos="0.46 0 0.40"><freejoint/>'
    '<geom class="object" type="box" size="0.015 0.012 0.02" mass="0.05"/></body>'
    '<geom type="box" size="0.008 0.008 0.19" pos="0.46 0 0.19" contype="1" conaffinity="3"/>'
)  # a 3 x 2.4 x 4 cm box on a thin stand, between the open fingers


SMALL = (
    '<body name="box" pos="0.46 0 0.40"><freejoint/>'
    '<geom class="object" type="box" size="0.004 0.012 0.004" mass="0.01"/></body>'
    '<geom type="box" size="0.003 0.003 0.198" pos="0.46 0 0.198" contype="1" conaffinity="3"/>'
)  # an 8 x 24 x 8 mm bar at the pads' centre


def _grasped(force_n: float = 20.0, obj: str = BOX) -> tuple[SimRobot, list[SimTactileSensor]]:
    robot = SimRobot(SceneSpec(worldbody=obj))
    robot.reset(tcp={"main": Transform(position=[0.46, 0, 0.40], quat_wxyz=[0, 1, 0, 0])})
    robot.connect()
    sensors = [SimTactileSensor(robot, "main", side) for side in "ab"]
    for s in sensors:
        s.attach()
    robot.set_gripper("main", GripperCommand(width_m=0.0, max_force_n=force_n))
    robot.step(0.8)
    return robot, sensors


def test_pads_are_the_papers_cross_sensor_pair_at_their_frame_rates() -> None:
    robot, (a, b) = _grasped()
    assert a.profile.name == "gelsight-mini" and b.profile.name == "mctac-5x5"
    n0 = (a.frame_count, b.frame_count)
    robot.step(1.0)
    assert a.frame_count - n0[0] == pytest.approx(a.profile.fps, abs=1)
    assert b.frame_count - n0[1] == pytest.approx(b.profile.fps, abs=1)
    img = a.latest.image
    assert img.shape == (240, 320, 3) and img.dtype == np.uint8


def test_grasp_dilates_the_field_with_the_grasp_force() -> None:
    """A small (8 x 8 mm) object in the middle of the pads pushes the markers outwards."""
    _, sensors = _grasped(force_n=20.0, obj=SMALL)
    for s in sensors:
        sample = s.sample()
        assert sample.normal_force_n == pytest.approx(20.0, rel=0.1)
        centre = np.mean([c.center_mm for c in sample.contacts], axis=0)
        assert np.all(np.abs(centre) < 1.5)  # the object sits at the gel centre (mm)
        d = sample.reference_px - s.model.to_pixel(centre)
        radial = np.sum(d * sample.flow_px, axis=1) / np.linalg.norm(d, axis=1)
        assert np.all(radial > -0.05) and radial.max() > 3.0  # outwards (px), never inwards
        under = np.all(np.abs(s.model.to_gel_mm(sample.reference_px)) < 4.0, axis=1)
        assert under.any() and np.abs(sample.flow_px[under]).max() < 0.5  # under the bar


def test_pulling_the_object_shears_both_gels_the_way_the_object_moves() -> None:
    robot, (a, b) = _grasped(force_n=20.0)
    before = [s.sample().flow_px.mean(axis=0) for s in (a, b)]
    box = robot.model.body("box").id
    robot.data.xfrc_applied[box, 2] = 6.0  # push it into the hand: -z_tcp = world up
    robot.step(0.3)
    after = [s.sample().flow_px.mean(axis=0) for s in (a, b)]
    # pad a: gel y = -z_tcp (image down = towards the hand); pad b: gel y = +z_tcp
    assert after[0][1] - before[0][1] > 1.0
    assert after[1][1] - before[1][1] < -1.0
    # the shear is mostly along gel y
    for s_after, s_before in zip(after, before, strict=True):
        delta = s_after - s_before
        assert abs(delta[0]) < 0.3 * abs(delta[1])


def test_sim_images_go_through_the_real_tracker() -> None:
    robot = SimRobot(SceneSpec(worldbody=BOX))
    robot.reset(tcp={"main": Transform(position=[0.46, 0, 0.40], quat_wxyz=[0, 1, 0, 0])})
    robot.connect()
    sensor = SimTactileSensor(robot, "main", "b")  # MCTac 5x5
    tracker = MarkerTracker(load_profile("mctac-5x5"))
    errors = []
    with sensor.source() as source:
        first = source.read()  # unloaded reference
        tracker.update(first.image, time_ns=first.time_ns)
        robot.set_gripper("main", GripperCommand(width_m=0.0, max_force_n=20.0))
        box = robot.model.body("box").id
        for k in range(40):
            if k == 20:
                robot.data.xfrc_applied[box, 2] = 6.0
            robot.step(seconds=1.0 / 30.0)
            frame = source.read()
            tracked = tracker.update(frame.image, time_ns=frame.time_ns)
            truth = sensor.latest.flow_px
            errors.append(np.abs(tracked.flow_px - truth).max())
    assert sensor.latest.normal_force_n > 10.0
    assert np.max(np.abs(sensor.latest.flow_px)) > 3.0  # something to track
    assert np.median(errors) < 0.5 and max(errors) < 1.5
