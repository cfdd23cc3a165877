"""Small adapters that connect the recorder to the server's parts without changing them.

* :class:`RecordingRobot` wraps a :class:`tactar.robot.Robot`: every target and gripper
  command that goes through it is recorded (what was *sent*, with ``accepted``).
* :class:`StateSampler` polls ``robot.get_state`` for every arm at a fixed rate on its own
  thread and records the states while an episode is open.
* :func:`marker_callback` / :func:`camera_callback` have the signatures of
  ``TactilePipeline.add_callback`` and ``CameraFeed.start(publish)``.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

from tactar.geometry import Transform
from tactar.record._recorder import Recorder
from tactar.robot import ArmState, GripperCommand, Robot, TwinPoses, TwinScene
from tactar.tactile import ArrowField, MarkerFrame


class RecordingRobot(Robot):
    """A robot whose commands are recorded. Everything else is passed through.

    Args:
        robot: the robot to drive.
        recorder: where commands go (no-ops while no episode is open).
        source: ``source`` field of the commands ("teleop", "expert", "policy").
        clock: time of a command, int ns (default: the recorder's clock).
    """

    def __init__(
        self,
        robot: Robot,
        recorder: Recorder,
        *,
        source: str = "teleop",
        clock: Callable[[], int] | None = None,
    ) -> None:
        self.robot = robot
        self.recorder = recorder
        self.source = source
        self._clock = clock

    def with_source(self, source: str) -> RecordingRobot:
        """The same robot and recorder, its commands recorded with another ``source`` (the
        policy's beside the operator's)."""
        return RecordingRobot(self.robot, self.recorder, source=source, clock=self._clock)

    def __getattr__(self, name: str) -> Any:  # SimRobot extras: time_ns, model, step, ...
        return getattr(self.robot, name)

    def _now(self) -> int | None:
        return None if self._clock is None else int(self._clock())

    @property
    def arm_names(self) -> tuple[str, ...]:
        return self.robot.arm_names

    def connect(self) -> None:
        self.robot.connect()

    def close(self) -> None:
        self.robot.close()

    def get_state(self, arm: str) -> ArmState:
        return self.robot.get_state(arm)

    def set_tcp_target(self, arm: str, T_world_target: Transform) -> Transform | None:
        accepted = self.robot.set_tcp_target(arm, T_world_target)
        self.recorder.write_command(
            arm,
            T_world_target,
            None,
            self._now(),
            accepted=accepted is not None,
            source=self.source,
        )
        return accepted

    def set_gripper(self, arm: str, command: GripperCommand) -> None:
        self.robot.set_gripper(arm, command)
        self.recorder.write_command(
            arm,
            None,
            command.width_m,
            self._now(),
            gripper_max_force_n=command.max_force_n,
            source=self.source,
        )

    def hold(self, arm: str) -> None:
        self.robot.hold(arm)
        self.recorder.write_event("hold", {"arm": arm}, time_ns=self._now())

    def joint_state(self, arm: str) -> tuple[tuple[str, ...], Any] | None:
        return self.robot.joint_state(arm)

    def twin_scene(self) -> TwinScene | None:
        return self.robot.twin_scene()

    def twin_poses(self) -> TwinPoses | None:
        return self.robot.twin_poses()


class StateSampler:
    """Records every arm's state at ``rate_hz`` on a background thread (context manager).

    Samples only while an episode is open; ``get_state`` errors are counted, not raised.
    """

    def __init__(self, robot: Robot, recorder: Recorder, *, rate_hz: float = 120.0) -> None:
        if rate_hz <= 0:
            raise ValueError("rate_hz must be > 0")
        self.robot = robot
        self.recorder = recorder
        self.period_s = 1.0 / rate_hz
        self.samples = 0
        self.errors = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> StateSampler:
        if self._thread is None:
            self._stop.clear()
            self._thread = threading.Thread(
                target=self._run, name="tactar-state-sampler", daemon=True
            )
            self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None

    def __enter__(self) -> StateSampler:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def sample_once(self) -> None:
        if not self.recorder.recording:
            return
        for arm in self.robot.arm_names:
            try:
                self.recorder.write_arm_state(arm, self.robot.get_state(arm))
                self.samples += 1
            except Exception:
                self.errors += 1

    def _run(self) -> None:
        next_t = time.monotonic()
        while not self._stop.is_set():
            self.sample_once()
            next_t += self.period_s
            delay = next_t - time.monotonic()
            if delay < -0.1:  # fell far behind: do not burst
                next_t = time.monotonic()
            self._stop.wait(max(0.0, delay))


def marker_callback(
    recorder: Recorder, sensor: str, arrows: Callable[[MarkerFrame], ArrowField] | None = None
) -> Callable[[MarkerFrame], None]:
    """For ``TactilePipeline.add_callback``: records each frame (and its arrows)."""

    def on_frame(frame: MarkerFrame) -> None:
        recorder.write_marker_frame(sensor, frame, None if arrows is None else arrows(frame))

    return on_frame


def camera_callback(recorder: Recorder, camera: str) -> Callable[[int, int, bytes], None]:
    """With the signature of ``CameraFeed`` publishing, ``(time_ns, index, jpeg)``."""

    def on_jpeg(time_ns: int, index: int, jpeg: bytes) -> None:
        recorder.write_image(camera, jpeg=jpeg, time_ns=time_ns)

    return on_jpeg
