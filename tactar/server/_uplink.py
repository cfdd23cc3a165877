"""What each uplink message does (docs/protocol.md, "Uplink"); runs on the control thread.

Every text frame is validated against the protocol's models; a bad one gets an error
reply (rate-limited per code) and, from the controller, holds the arms. Controller frames
go to the :class:`tactar.teleop.Teleoperator`; commands start episodes, hand control
over or reset the tactile reference; calibration messages move the AR frame.
"""

from __future__ import annotations

import logging
import time
from typing import TYPE_CHECKING

import numpy as np
from pydantic import ValidationError

from tactar.geometry import vector_norm
from tactar.server import _messages as m
from tactar.server._hub import Client
from tactar.teleop import (
    Action,
    HandSample,
    XRCalibration,
    check_calibration,
    default_calibration,
    delete_calibration,
    save_calibration,
)

if TYPE_CHECKING:
    from tactar.server._core import ServerCore

log = logging.getLogger("tactar.server")

_INVALID_TYPES = {
    "value_error", "finite_number", "greater_than_equal", "less_than_equal", "greater_than",
    "less_than",
}


def classify_validation_error(exc: ValidationError) -> tuple[m.ErrorCode, str]:
    """An error code and a one-line message for a message that failed validation."""
    errors = exc.errors(include_url=False)
    first = errors[0]
    kind = first["type"]
    where = ".".join(str(x) for x in first["loc"])
    if kind == "json_invalid":
        return "malformed", f"not valid JSON: {first['msg']}"
    if kind == "union_tag_invalid":
        return "unknown_type", f"unknown message type; known: {', '.join(m.UPLINK_TYPES)}"
    if kind in ("union_tag_not_found", "model_attributes_type", "model_type"):
        return "malformed", "a message must be a JSON object with a 'type' field"
    for e in errors:
        if e["type"] in _INVALID_TYPES or (e["type"] == "float_type" and e["input"] is None):
            loc = ".".join(str(x) for x in e["loc"])
            return "invalid_value", f"{loc}: {e['msg']} (NaN or out of range)"
    return "malformed", f"{where}: {first['msg']}"


class Uplink:
    """Handles the messages of every client (control thread)."""

    def __init__(self, core: ServerCore) -> None:
        self._core = core
        self.echo: tuple[int, float, int] | None = None
        """The controller's newest applied frame: seq, t_client_ms, arrival (ns)."""

    # ------------------------------------------------------------------ replies

    def error(self, client: Client, code: m.ErrorCode, message: str,
              seq: int | None = None) -> None:
        """Count the error; reply at most once per ``error_repeat_s`` and code."""
        core = self._core
        core.errors[code] += 1
        client.stats.errors[code] += 1
        now = time.monotonic()
        if now - client.last_error_sent.get(code, -1e9) < core.settings.streams.error_repeat_s:
            return
        client.last_error_sent[code] = now
        self.reply(client, m.ErrorMsg(code=code, message=message, seq=seq))

    def reply(self, client: Client, msg: m._Msg) -> None:
        self._core.to_loop(client.reply, m.to_json(msg))

    # -------------------------------------------------------------------- entry

    def handle_text(self, client: Client, text: str, received_ns: int | None = None) -> None:
        """One text frame from ``client`` that arrived at ``received_ns``; never raises."""
        core = self._core
        if received_ns is None:
            received_ns = time.monotonic_ns()
        core.after_stall_if_any()
        limit = core.settings.streams.max_message_bytes
        if len(text) > limit or len(text.encode("utf-8")) > limit:
            self.error(client, "too_large", f"message larger than {limit} bytes")
            return
        try:
            msg = m.uplink_adapter.validate_json(text)
        except ValidationError as exc:
            code, message = classify_validation_error(exc)
            self.error(client, code, message)
            if core.arbiter.is_controller(client) and exc.errors()[0]["loc"][:1] == (
                    "xr_frame",):
                core.teleop.release_all(f"invalid frame: {message}")
            return
        try:
            self._dispatch(client, msg, received_ns)
        except Exception as exc:  # a bug must not take the server down
            log.exception("handling %s from client %d failed", msg.type, client.id)
            core.teleop.release_all("server error")
            self.error(client, "malformed", f"could not handle the message: {exc}")

    def handle_bytes(self, client: Client, data: bytes) -> None:
        self.error(client, "binary_unsupported",
                   f"binary uplink is not part of schema {m.SCHEMA_VERSION}; send JSON text")

    def _dispatch(self, client: Client, msg: object, received_ns: int) -> None:
        if isinstance(msg, m.Hello):
            self._hello(client, msg)
            return
        if not client.hello_ok:
            self.error(client, "hello_required", "send hello first")
            return
        if isinstance(msg, m.XRFrame):
            self._xr_frame(client, msg, received_ns)
        elif isinstance(msg, m.Ping):
            self.reply(client, m.Pong(t_client_ms=msg.t_client_ms,
                                      t_server_ns=time.monotonic_ns()))
        elif isinstance(msg, m.Command):
            self._command(client, msg)
        elif isinstance(msg, m.CalibrationMsg):
            self._calibration(client, msg)

    # ----------------------------------------------------------------- messages

    def _hello(self, client: Client, msg: m.Hello) -> None:
        core = self._core
        if msg.schema_ != m.SCHEMA_VERSION:
            self.error(client, "schema_mismatch",
                       f"client speaks schema {msg.schema_}, server {m.SCHEMA_VERSION}; "
                       "reload the page")
            client.close_code = 4001
            core.to_loop(core.schedule_close, client, 4001)
            return
        client.label = msg.client
        client.hello_ok = True
        reason = core.arbiter.role_on_hello(client, msg.want_control)
        welcome = m.to_json(core.downlink.welcome(client, reason))
        scene = core.downlink.scene_json

        def greet() -> None:  # on the loop: the welcome goes out before any stream
            client.reply(welcome)
            if scene is not None:  # the twin's description, before its first poses
                client.reply(scene)
            client.greeted = True
            twin = core.downlink.last_twin
            if scene is not None and twin is not None:  # where the bodies are now (a still
                client.offer(m.TWIN_STREAM, twin, bulk=True)  # scene sends no new frame)

        core.to_loop(greet)

    def _xr_frame(self, client: Client, msg: m.XRFrame, received_ns: int) -> None:
        core = self._core
        if not core.arbiter.is_controller(client):
            self.error(client, "not_controller", "watchers cannot drive the robot", msg.seq)
            return
        if client.last_seq is not None and msg.seq <= client.last_seq:
            return  # stale or duplicated frame
        client.last_seq = msg.seq
        try:
            hands: dict[str, HandSample] = {
                name: self._hand_sample(h) for name, h in msg.hands.items()
            }
        except ValueError as exc:
            self.error(client, "invalid_value", f"bad controller pose: {exc}", msg.seq)
            core.teleop.release_all("invalid controller pose")
            return
        self.echo = (msg.seq, msg.t_client_ms, received_ns)
        core.teleop.update(hands, received_ns)  # deadman and speed limit see arrival times
        core.frame_lag_ns.append(time.monotonic_ns() - received_ns)
        listener = core.rig.controller_listener
        if listener is not None:
            for name, sample in hands.items():
                if sample.tracked:
                    arm = next((a for a in core.robot.arm_names
                                if core.teleop.hand_of(a) == name), None)
                    engaged = arm is not None and core.teleop.status(arm).engaged
                    listener(name, sample, engaged)

    def _hand_sample(self, hand: m.Hand) -> HandSample:
        buttons = frozenset(k for k, v in hand.buttons.model_dump().items() if v)
        if not hand.tracked or hand.position is None or hand.quaternion_xyzw is None:
            return HandSample(False, None, hand.trigger, hand.grip, buttons)
        q = np.asarray(hand.quaternion_xyzw, dtype=np.float64)
        if vector_norm(q) < 1e-6:
            raise ValueError("zero quaternion")
        T = self._core.calibration.controller_in_world(hand.position, q)
        return HandSample(True, T, hand.trigger, hand.grip, buttons)

    def _command(self, client: Client, msg: m.Command) -> None:
        arbiter = self._core.arbiter
        if msg.name == "take_control":
            refused = arbiter.take_control(client)
            if refused:
                self.error(client, "control_denied", refused)
            return
        if not arbiter.is_controller(client):
            self.error(client, "not_controller", f"{msg.name} needs the controlling client")
            return
        if msg.name == "release_control":
            arbiter.release_control(client)
        elif msg.name == "reset_tactile":
            self.on_action("reset_tactile", msg.arm)
        else:
            self._core.episodes(msg.name)

    def _calibration(self, client: Client, msg: m.CalibrationMsg) -> None:
        core = self._core
        if not core.arbiter.is_controller(client):
            self.error(client, "not_controller", "only the controlling client calibrates")
            return
        if core.teleop.any_engaged:
            core.teleop.release_all("calibration changed")
        if msg.action == "reset":
            delete_calibration(core.settings.calibration_dir)
            core.calibration = default_calibration(core.settings.teleop.xr_origin_in_world_m)
        else:
            if msg.T_xr_world is None:
                self.error(client, "malformed", "calibration set needs T_xr_world")
                return
            try:
                check_calibration(msg.T_xr_world.position, msg.T_xr_world.quaternion_xyzw)
                calibration = XRCalibration(m.pose_from_wire(msg.T_xr_world), is_default=False)
            except ValueError as exc:
                self.error(client, "invalid_value", f"T_xr_world: {exc}")
                return
            core.calibration = calibration
            save_calibration(core.settings.calibration_dir, core.calibration)
        core.downlink.event("calibration", {"T_xr_world": m.pose_to_wire(
            core.calibration.T_xr_world).model_dump()})

    # ------------------------------------------------------------------ buttons

    def on_action(self, action: Action, arm: str | None) -> None:
        """A button edge from the teleoperator (A/B/thumbstick) or the page."""
        core = self._core
        if action == "toggle_episode":
            recording = core.rig.recorder.status().get("state") == "recording"
            core.episodes("stop_episode" if recording else "start_episode")
        elif action == "discard_episode" and core.policy is not None:
            core.policy.toggle("the operator pressed B")  # with a policy: stop / resume
        elif action == "discard_episode":
            core.episodes("discard_episode")
        elif action == "reset_tactile":
            names = [f.name for f in core.rig.feeds
                     if f.kind == "optical" and (arm is None or f.arm == arm)]
            for feed in core.rig.feeds:
                if feed.name in names:
                    feed.reset_reference()
            core.downlink.event("tactile_reset", {"sensors": names})
