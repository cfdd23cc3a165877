"""Live recording inside the server: the recorder (:mod:`tactar.record`) on a rig.

A/B on the controller (or the page's commands) start, stop and discard episodes; while an
episode is open the recorder receives the arm states (``StateSampler``), every command
the teleoperator sends (``RecordingRobot``), the tracked markers of every tactile sensor,
every camera JPEG and the controller poses. Nothing here blocks a stream: the recorder's
writes return at once and drop (counted) when its writer falls behind.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any, Protocol, cast

from tactar.server._rig import Rig, at_sim_rate
from tactar.tactile import MarkerFrame, SensorProfile
from tactar.teleop import HandSample

_BUTTON_ORDER = ("trigger", "grip", "thumbstick", "primary", "secondary")


class _TrackedFeed(Protocol):
    """An arrow feed that hands out its tracked frames (TactileFeed, SimPadFeed, ...)."""

    name: str
    arm: str
    profile: SensorProfile

    def add_frame_callback(self, callback: Callable[[MarkerFrame], None]) -> None: ...


def attach_recorder(
    rig: Rig,
    *,
    out_dir: str | os.PathLike[str],
    task: str = "teleop",
    clock: Callable[[], int] | None = None,
    clock_name: str = "monotonic",
    state_hz: float = 120.0,
    metadata: dict[str, object] | None = None,
) -> object:
    """Record ``rig`` into ``out_dir`` (one MCAP file per episode); returns the recorder.

    ``clock`` must be the clock of the rig's timestamps: ``time.monotonic_ns`` for real
    sensors, the simulator's ``time_ns`` in simulation.
    """
    import time

    from tactar.record import (
        Recorder,
        RecorderConfig,
        RecordingRobot,
        SensorInfo,
        StateSampler,
        camera_callback,
        marker_callback,
    )

    tactile = [cast(_TrackedFeed, f) for f in rig.feeds if hasattr(f, "add_frame_callback")]
    sensors = {f.name: SensorInfo(profile=f.profile.name, arm=f.arm) for f in tactile}
    config = RecorderConfig(out_dir=os.fspath(out_dir), task=task, sensors=sensors,  # type: ignore[arg-type]
                            cameras=[c.name for c in rig.cameras],
                            metadata={"source": "teleop", **(metadata or {})})
    recorder = Recorder(config, clock=clock or time.monotonic_ns, clock_name=clock_name)
    robot = rig.robot
    sampler = StateSampler(robot, recorder, rate_hz=state_hz)
    rig.robot = RecordingRobot(robot, recorder, source="teleop", clock=clock)
    for feed in tactile:
        feed.add_frame_callback(marker_callback(recorder, feed.name))
    for cam in rig.cameras:
        cam.listeners.append(camera_callback(recorder, cam.name))

    def on_controller(hand: str, sample: HandSample, engaged: bool) -> None:
        if sample.T_world_ctrl is None:
            return
        recorder.write_controller(
            hand, sample.T_world_ctrl, trigger=sample.trigger, squeeze=sample.grip,
            buttons=[b in sample.buttons for b in _BUTTON_ORDER], engaged=engaged,
        )

    rig.controller_listener = on_controller
    if rig.task is not None and hasattr(robot, "add_tick_callback"):
        _record_objects(robot, rig.task, recorder)
    rig.recorder = recorder  # type: ignore[assignment]
    rig.on_open.extend([recorder.open, sampler.start])
    rig.on_close[:0] = [sampler.close, recorder.close]
    return recorder


def _record_objects(robot: Any, task: Any, recorder: Any, rate_hz: float = 30.0) -> None:
    """A simulated task's object poses at ``rate_hz`` while an episode is open, taken on the
    simulation thread (a consistent state; the recorder's write only queues)."""

    def record(sim: Any) -> None:
        for name, T in task.object_poses().items():
            recorder.write_object_pose(name, T, sim.time_ns)

    at_sim_rate(robot, rate_hz, record, when=lambda: recorder.recording)
