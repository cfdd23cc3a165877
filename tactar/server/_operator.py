"""A simulated operator: the task's scripted expert teleoperating through the real server.

Demonstrations recorded this way take exactly the path of a person's: the expert's TCP
targets become controller poses in WebXR ``local-floor`` (the inverse of the calibration
mapping, through the clutch latched when the grip is pressed), sent as ``xr_frame``
messages with the grip held over a real WebSocket to a real ``tactar serve``, through the
clutch, the safety filter and the recorder. Each episode is a teleoperation episode in
every respect (``source: teleop``); only its label and score come from the task.

Used by ``tactar record --sim --task T --scripted --through-server``.
"""

from __future__ import annotations

import json
import logging
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tactar.errors import ConfigError
from tactar.geometry import Transform, quat_conjugate, quat_multiply
from tactar.robot import ArmState, GripperCommand, Robot
from tactar.server._messages import SCHEMA_VERSION as SCHEMA
from tactar.server._run import ServerThread
from tactar.server._settings import ServeSettings

log = logging.getLogger("tactar.server")

_TOKEN = "scripted-operator-token"
_REST_XR = np.array([0.0, 1.0, -0.3])
"""Where the operator holds a controller when it presses the grip (local-floor, m)."""


@dataclass(frozen=True)
class OperatorConfig:
    """What :func:`record_through_server` records.

    Attributes:
        task: sim task name.
        episodes: how many; episode ``k`` uses task seed ``seed + k``.
        out_dir: where the server writes the episodes.
        variation: the task's perturbation.
        seconds: wall seconds per episode (default: the task's).
        cameras, tactile: the simulated wrist cameras and pads of the server's rig.
        frame_hz: the operator's XR frame rate (the expert's step rate).
    """

    task: str
    episodes: int = 1
    out_dir: Path = Path("recordings")
    seed: int = 0
    variation: str = "none"
    seconds: float | None = None
    cameras: bool = True
    tactile: bool = True
    frame_hz: float = 62.5


class _Intent(Robot):
    """What the expert wants, as a Robot: targets and gripper widths are kept for the
    operator to turn into controller input; states are read from the simulated arm."""

    def __init__(self, robot: Robot) -> None:
        self._robot = robot
        self.targets: dict[str, Transform | None] = dict.fromkeys(robot.arm_names)
        self.widths: dict[str, float | None] = dict.fromkeys(robot.arm_names)

    @property
    def arm_names(self) -> tuple[str, ...]:
        return self._robot.arm_names

    def connect(self) -> None: ...

    def close(self) -> None: ...

    def get_state(self, arm: str) -> ArmState:
        return self._robot.get_state(arm)

    def set_tcp_target(self, arm: str, T_world_target: Transform) -> Transform | None:
        self.targets[arm] = T_world_target
        return T_world_target

    def set_gripper(self, arm: str, command: GripperCommand) -> None:
        self.widths[arm] = float(command.width_m)

    def hold(self, arm: str) -> None:
        self.targets[arm] = None


class ScriptedOperator:
    """Drives one server's arms from ``expert`` (a task expert generator over an
    :class:`_Intent`) through the WebSocket, like a person in the headset."""

    def __init__(self, server: ServerThread, *, frame_hz: float = 62.5) -> None:
        from websockets.sync.client import connect

        self.server = server
        core = server.core
        self.robot = core.robot
        self.settings = core.settings
        self.calibration = core.calibration
        self.hands = {a: core.teleop.hand_of(a) for a in self.robot.arm_names}
        self.period_s = 1.0 / frame_hz
        self._seq = 0
        self._latch: dict[str, tuple[Transform, Transform] | None] = dict.fromkeys(self.hands)
        self._ws = connect(f"{server.ws_url}?token={server.token}", max_queue=None,
                           open_timeout=10)
        self._send({"type": "hello", "schema": SCHEMA,
                                  "client": "tactar scripted operator"})
        welcome = self._next("welcome")
        if welcome["role"] != "control":
            raise RuntimeError(f"the operator could not take control: {welcome['reason']}")

    # ---------------------------------------------------------------- messages

    def _send(self, msg: dict[str, Any]) -> None:
        self._ws.send(json.dumps(msg))

    def _next(self, kind: str, where: Callable[[dict[str, Any]], bool] | None = None,
              timeout_s: float = 30.0) -> dict[str, Any]:
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            raw = self._ws.recv(timeout=left)
            if isinstance(raw, str):
                msg = json.loads(raw)
                if msg.get("type") == kind and (where is None or where(msg)):
                    return msg
        raise TimeoutError(f"no {kind} message from the server within {timeout_s} s")

    def command(self, name: str) -> None:
        self._send({"type": "command", "name": name, "arm": None})

    def wait_recording(self, state: str) -> dict[str, Any]:
        return self._next("event", lambda m: m["name"] == "recording"
                          and m["detail"]["state"] == state)["detail"]

    # ------------------------------------------------------------------- frames

    def _rest(self) -> Transform:
        """The controller pose (robot world) the operator grips at."""
        return self.calibration.controller_in_world(_REST_XR, np.array([0.0, 0.0, 0.0, 1.0]))

    def _controller_for(self, arm: str, target: Transform) -> Transform:
        """The controller pose that the clutch latched at (ctrl0, tcp0) maps to ``target``:
        ``p = tcp0 + s (c - c0)``, ``q = (q_c q_c0^-1) q_tcp0``, solved for the controller."""
        latch = self._latch[arm]
        assert latch is not None
        ctrl0, tcp0 = latch
        scale = self.settings.teleop.for_arm(arm).scale
        position = ctrl0.position + (target.position - tcp0.position) / scale
        q_rel = quat_multiply(target.quat_wxyz, quat_conjugate(tcp0.quat_wxyz))
        return Transform(position=position, quat_wxyz=quat_multiply(q_rel, ctrl0.quat_wxyz))

    def frame(self, intent: _Intent | None) -> None:
        """One XR frame: every arm the expert has a target for is gripped and moved."""
        hands: dict[str, Any] = {}
        for arm, hand in self.hands.items():
            target = None if intent is None else intent.targets.get(arm)
            width = None if intent is None else intent.widths.get(arm)
            grip = target is not None
            if target is None:
                self._latch[arm] = None
                ctrl = self._rest()
            elif self._latch[arm] is None:  # pressing the grip, at the rest pose: the
                ctrl = self._rest()  # server's clutch latches this pose and the arm's TCP
                self._latch[arm] = (ctrl, self.robot.get_state(arm).T_world_tcp)
            else:
                ctrl = self._controller_for(arm, target)
            position, quat_xyzw = self.calibration.controller_in_xr(ctrl)
            max_width = self.settings.teleop.for_arm(arm).gripper_max_width_m
            trigger = 0.0 if width is None else float(np.clip(1.0 - width / max_width, 0, 1))
            hands[hand] = {
                "tracked": True, "position": position.tolist(),
                "quaternion_xyzw": quat_xyzw.tolist(), "trigger": trigger,
                "grip": 1.0 if grip else 0.0, "buttons": {"grip": grip},
            }
        self._send({"type": "xr_frame", "seq": self._seq, "t_client_ms": time.monotonic() * 1e3,
                    "hands": hands})
        self._seq += 1

    def idle(self, seconds: float) -> None:
        """Frames with the grips released (the arms hold) for ``seconds``."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.frame(None)
            time.sleep(self.period_s)

    def drive(self, expert: Iterator[None], intent: _Intent, seconds: float) -> None:
        """Advance ``expert`` once per frame for ``seconds`` (or until it is done)."""
        next_t = time.monotonic()
        end = next_t + seconds
        while time.monotonic() < end:
            try:
                next(expert)
            except StopIteration:
                break
            self.frame(intent)
            next_t += self.period_s
            delay = next_t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            elif delay < -0.2:  # fell behind: do not rush the expert
                next_t = time.monotonic()

    def close(self) -> None:
        self._ws.close()


def record_through_server(config: OperatorConfig,
                          on_episode: Callable[[Path, float], None] | None = None,
                          ) -> list[Path]:
    """Record ``config.episodes`` teleoperated episodes of the scripted expert, each on a
    fresh ``tactar serve`` (the task seeded ``seed + k``); returns the files, labelled with
    the task's score."""
    from tactar.record import relabel_recording
    from tactar.server._build import build_rig

    out_dir = Path(config.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []
    with tempfile.TemporaryDirectory(prefix="tactar-operator-") as tmp:
        for k in range(config.episodes):
            settings = ServeSettings(
                host="127.0.0.1", port=0, tls=False, token=_TOKEN, sim=True, task=config.task,
                seed=config.seed + k, variation=config.variation,  # type: ignore[arg-type]
                sim_cameras=config.cameras, sim_tactile=config.tactile, record_dir=out_dir,
                calibration_dir=Path(tmp) / "calibration", config_dir=Path(tmp) / "config",
            )
            rig = build_rig(settings)
            if rig.task is None:
                raise ConfigError(f"task {config.task!r} has no scripted expert")
            before = set(out_dir.glob("*.mcap"))
            with ServerThread(settings, rig=rig) as server:
                operator = ScriptedOperator(server, frame_hz=config.frame_hz)
                try:
                    operator.idle(0.3)
                    operator.command("start_episode")
                    operator.wait_recording("recording")
                    intent = _Intent(server.core.robot)
                    seconds = config.seconds or rig.task.default_seconds
                    operator.drive(rig.task.expert(intent), intent, seconds)
                    operator.idle(0.3)
                    operator.command("stop_episode")
                    operator.wait_recording("idle")
                    score = float(rig.task.score())
                finally:
                    operator.close()
            new = sorted(set(out_dir.glob("*.mcap")) - before)
            if len(new) != 1:
                raise RuntimeError(f"episode {k}: expected one new episode file, found {new}")
            label = "success" if score >= 0.8 else "failure"
            path = relabel_recording(new[0], label, score=score,
                                     notes=f"scripted operator through the server, seed "
                                           f"{config.seed + k}")
            paths.append(path)
            if on_episode is not None:
                on_episode(path, score)
    return paths
