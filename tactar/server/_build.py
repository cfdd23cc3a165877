"""The rig ``tactar serve`` drives, from its settings: the simulator or real sensors."""

from __future__ import annotations

import functools
import logging

from tactar.errors import ConfigError
from tactar.server._rig import ArrowFeed, CameraFeed, Rig, TactileFeed
from tactar.server._settings import ServeSettings
from tactar.server._sim_pads import SimPadFeed, SimPadWorker
from tactar.server._tracking_process import ProcessTactileFeed
from tactar.tactile import load_profile

log = logging.getLogger("tactar.server")


def build_rig(settings: ServeSettings) -> Rig:
    """The simulated arm(s) with their sensors, or the robot with the configured sensors,
    with the episode recorder attached unless ``settings.record`` is off."""
    rig = _sim_rig(settings) if settings.use_sim else _real_rig(settings)
    if settings.record:
        from tactar.server._recording import attach_recorder

        robot = rig.robot
        sim_clock = settings.use_sim and hasattr(robot, "time_ns")
        attach_recorder(
            rig,
            out_dir=settings.record_dir,
            task=settings.task or "teleop",
            clock=(lambda: robot.time_ns) if sim_clock else None,  # type: ignore[attr-defined]
            clock_name="sim" if sim_clock else "monotonic",
            metadata=({"simulated": True, "seed": settings.seed, "variation": settings.variation}
                      if settings.use_sim and settings.task else {"simulated": rig.simulated}),
        )
    return rig


def _camera_feed(source: object, name: str, settings: ServeSettings) -> CameraFeed:
    s = settings.streams
    return CameraFeed(source, name=name, rate_hz=s.camera_hz,  # type: ignore[arg-type]
                      jpeg_quality=s.jpeg_quality, max_width_px=s.camera_max_width_px)


def _sim_rig(settings: ServeSettings) -> Rig:
    import tactar.sim as sim
    from tactar.sim.tasks import make_task

    task = (make_task(settings.task, variation=settings.variation, seed=settings.seed)
            if settings.task else None)
    if task is not None:
        scene = task.scene()
    else:
        scene = sim.SceneSpec(arms=sim.BIMANUAL if settings.bimanual else sim.SINGLE_ARM)
    robot = sim.SimRobot(scene)
    if task is not None:
        task.attach(robot)
    feeds: list[ArrowFeed] = []
    cams: list[CameraFeed] = []
    pads = SimPadWorker() if settings.streams.tracking_process else None
    for arm in robot.arm_names:
        if settings.sim_tactile:
            for k, side in enumerate("ab"):
                sensor = sim.SimTactileSensor(robot, arm, side, seed=k)
                if pads is not None:
                    feeds.append(SimPadFeed(sensor, pads, arm=arm))
                else:
                    feeds.append(TactileFeed(sensor.profile, sensor.source(),
                                             name=sensor.name, arm=arm))
        if settings.sim_cameras:
            name = f"{arm}/wrist"
            cams.append(_camera_feed(sim.SimCamera(robot, name, fps=settings.streams.camera_hz),
                                     name, settings))
    rig = Rig(robot=robot, feeds=feeds, cameras=cams, wrench_profile=load_profile("ft-6axis"),
              task=task, simulated=True)
    rig.on_open.append(robot.start)
    return rig


def _real_rig(settings: ServeSettings) -> Rig:
    import tactar.sim as sim
    from tactar.camera import open_source

    robot = sim.SimRobot(
        sim.SceneSpec(arms=sim.BIMANUAL if settings.bimanual else sim.SINGLE_ARM)
    )
    log.warning("no real arm adapter exists yet: the arm is simulated, the sensors are real")
    for s in settings.sensors:
        if s.arm not in robot.arm_names:
            raise ConfigError(f"sensor {s.name}: arm {s.arm!r} is not one of "
                              f"{', '.join(robot.arm_names)} (set bimanual = true for two)")
    feeds: list[ArrowFeed] = []
    for s in settings.sensors:
        profile = load_profile(s.profile)
        if settings.streams.tracking_process:
            factory = functools.partial(open_source, s.source)
            feeds.append(ProcessTactileFeed(profile, factory, name=s.name, arm=s.arm))
        else:
            feeds.append(TactileFeed(profile, open_source(s.source), name=s.name, arm=s.arm))
    cams = [_camera_feed(open_source(c.source), c.name, settings) for c in settings.cameras]
    rig = Rig(robot=robot, feeds=feeds, cameras=cams, wrench_profile=load_profile("ft-6axis"),
              simulated=True)  # the arm is simulated until a real-arm adapter exists
    rig.on_open.append(robot.start)
    return rig
