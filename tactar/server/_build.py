"""The rig ``tactar serve`` drives, from its settings: the simulator or real sensors."""

from __future__ import annotations

import logging
from types import ModuleType

from tactar.errors import ConfigError
from tactar.server._rig import CameraFeed, Rig, TactileFeed
from tactar.server._settings import ServeSettings
from tactar.tactile._profile import load_profile

log = logging.getLogger("tactar.server")


def build_rig(settings: ServeSettings) -> Rig:
    """The simulated arm(s) with their sensors, or the robot with the configured sensors."""
    if settings.use_sim:
        return _sim_rig(settings)
    return _real_rig(settings)


def _sim_module() -> ModuleType:
    try:
        import tactar.sim as sim
    except ImportError as exc:
        raise ConfigError(f"the simulator is not available ({exc})") from exc
    if not hasattr(sim, "SimRobot"):
        raise ConfigError("tactar.sim does not provide SimRobot yet; cannot run --sim")
    return sim


def _sim_rig(settings: ServeSettings) -> Rig:
    sim = _sim_module()
    factory = getattr(sim, "make_server_rig", None)
    if factory is not None:
        parts = factory(bimanual=settings.bimanual, task=settings.task)
    else:
        parts = {"robot": sim.SimRobot()}
    robot = parts["robot"]
    feeds = [
        TactileFeed(profile, source, name=name, arm=arm, realtime=False)
        for name, arm, profile, source in parts.get("tactile", [])
    ]
    cams = [
        CameraFeed(source, name=name, rate_hz=settings.streams.camera_hz,
                   jpeg_quality=settings.streams.jpeg_quality,
                   max_width_px=settings.streams.camera_max_width_px)
        for name, source in parts.get("cameras", [])
    ]
    rig = Rig(robot=robot, feeds=feeds, cameras=cams, wrench_profile=load_profile("ft-6axis"))
    if hasattr(robot, "start"):
        rig.on_open.append(robot.start)
    return rig


def _real_rig(settings: ServeSettings) -> Rig:
    from tactar.camera import open_source

    sim = _sim_module()
    robot = sim.SimRobot()
    log.warning("no real arm adapter is configured: the arm is simulated, sensors are real")
    feeds = [
        TactileFeed(load_profile(s.profile), open_source(s.source), name=s.name, arm=s.arm)
        for s in settings.sensors
    ]
    cams = [
        CameraFeed(open_source(c.source), name=c.name, rate_hz=settings.streams.camera_hz,
                   jpeg_quality=settings.streams.jpeg_quality,
                   max_width_px=settings.streams.camera_max_width_px)
        for c in settings.cameras
    ]
    for feed in feeds:
        if feed.arm not in robot.arm_names:
            raise ConfigError(f"sensor {feed.name}: arm {feed.arm!r} is not one of "
                              f"{', '.join(robot.arm_names)}")
    rig = Rig(robot=robot, feeds=feeds, cameras=cams, wrench_profile=load_profile("ft-6axis"))
    if hasattr(robot, "start"):
        rig.on_open.append(robot.start)
    return rig
