"""Live desktop view of a running ``tactar serve``: a WebSocket watcher (docs/protocol.md)
drawing TCP frames, tactile and wrench arrows and camera images in viser, with recording
buttons (they need the session token: the preview then asks for control)."""

from __future__ import annotations

import json
import logging
import ssl
import struct
import threading
from typing import Any
from urllib.parse import urlsplit, urlunsplit

import numpy as np

from tactar.geometry import Transform, xyzw_to_wxyz
from tactar.preview._scene import ArmView, base_scene

log = logging.getLogger("tactar.preview")

_HEADER = struct.Struct(
    "<4sBBHqqII"
)  # magic, kind, schema, name_len, t_capture, t_send, index, count


def _pose(wire: dict[str, Any]) -> Transform:
    return Transform(
        position=np.asarray(wire["position"], dtype=np.float64),
        quat_wxyz=xyzw_to_wxyz(np.asarray(wire["quaternion_xyzw"], dtype=np.float64)),
    )


def parse_binary(frame: bytes) -> tuple[int, str, int, bytes | np.ndarray]:
    """(kind, stream name, capture ns, payload): arrows (count, 7) float32 or JPEG bytes."""
    magic, kind, _schema, name_len, t_capture, _t_send, _index, count = _HEADER.unpack_from(frame)
    if magic != b"TACT":
        raise ValueError("not a tactar binary frame")
    name = frame[32 : 32 + name_len].decode()
    start = 32 + (name_len + 3) // 4 * 4
    if kind == 1:
        arrows = np.frombuffer(frame, dtype=np.float32, count=count * 7, offset=start).reshape(
            count, 7
        )
        return kind, name, t_capture, arrows
    return kind, name, t_capture, frame[start : start + count]


class LivePreview:
    """Mirror of the server state in a viser scene.

    Args:
        url: the server origin, e.g. ``https://127.0.0.1:8443`` (self-signed certificates are
            accepted: this is a local desktop view).
        server: a ``viser.ViserServer``.
        token: session token; with it the recording buttons work.
    """

    def __init__(self, url: str, server: Any, *, token: str | None = None) -> None:
        self.url = url
        self.server = server
        self.token = token
        self.arms: dict[str, ArmView] = {}
        self.sensor_arm: dict[str, str] = {}
        self.T_world_xr = Transform()
        self.images: dict[str, Any] = {}
        self.states = 0
        self.bodies: Any = None
        self.joint_updates = 0
        self._ws: Any = None
        self._stop = threading.Event()
        base_scene(server)
        gui = server.gui
        self.status = gui.add_markdown("connecting ...")
        for name in ("start_episode", "stop_episode", "discard_episode"):
            button = gui.add_button(name.replace("_", " "))
            button.on_click(
                lambda _e, n=name: self.send({"type": "command", "name": n, "arm": None})
            )
        self._thread = threading.Thread(target=self._run, name="tactar-preview", daemon=True)
        self._joints_thread = threading.Thread(
            target=self._poll_joints, name="tactar-preview-joints", daemon=True
        )

    def start(self) -> LivePreview:
        self._thread.start()
        self._joints_thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._ws is not None:
            self._ws.close()
        self._thread.join(timeout=3.0)
        self._joints_thread.join(timeout=3.0)

    def _poll_joints(self, rate_hz: float = 20.0) -> None:
        """Robot bodies from the MuJoCo model, posed by the joints in ``GET /api/state``.

        The WebSocket carries TCP poses only; joints come from the REST view (robots that
        expose none are drawn as TCP frames and a gripper).
        """
        import urllib.request

        ctx = None
        if self.url.startswith("https"):
            ctx = ssl.create_default_context()
            ctx.check_hostname = False
            ctx.verify_mode = ssl.CERT_NONE
        url = self.url.rstrip("/") + "/api/state"
        while not self._stop.wait(1.0 / rate_hz):
            try:
                with urllib.request.urlopen(url, timeout=2.0, context=ctx) as reply:
                    arms = json.loads(reply.read())["arms"]
            except Exception:  # server restarting: the WebSocket side reports it
                continue
            joints = {a: st["joints"] for a, st in arms.items() if "joints" in st}
            if not joints:
                continue
            if self.bodies is None:
                self.bodies = _sim_bodies(self.server, sorted(joints))
                if self.bodies is None:
                    return
            for state in joints.values():
                self.bodies.set_joints(state["names"], state["position"])
            self.joint_updates += 1

    def send(self, msg: dict[str, Any]) -> None:
        if self._ws is not None:
            self._ws.send(json.dumps(msg))

    def _ws_url(self) -> str:
        parts = urlsplit(self.url)
        scheme = "wss" if parts.scheme == "https" else "ws"
        query = f"token={self.token}" if self.token else ""
        return urlunsplit((scheme, parts.netloc, "/ws", query, ""))

    def _run(self) -> None:
        from websockets.sync.client import connect

        ctx = None
        if self.url.startswith("https"):
            ctx = ssl.create_default_context()
            ctx.check_hostname = False
            ctx.verify_mode = ssl.CERT_NONE
        while not self._stop.is_set():
            try:
                with connect(self._ws_url(), ssl=ctx, max_size=2 << 20) as ws:
                    self._ws = ws
                    ws.send(
                        json.dumps(
                            {
                                "type": "hello",
                                "schema": 1,
                                "client": "tactar-preview",
                                "want_control": bool(self.token),
                            }
                        )
                    )
                    for message in ws:
                        if self._stop.is_set():
                            return
                        self.handle(message)
            except Exception as exc:
                if self._stop.is_set():
                    return
                self.status.content = f"disconnected ({exc}); retrying ..."
                self._stop.wait(1.0)

    def handle(self, message: str | bytes) -> None:
        """Apply one downlink message (text JSON or binary frame) to the scene."""
        if isinstance(message, bytes):
            kind, name, _t, payload = parse_binary(message)
            if kind == 1 and isinstance(payload, np.ndarray):
                arm = name.split("/")[0] if name.endswith("/wrench") else self.sensor_arm.get(name)
                if arm in self.arms:
                    self.arms[arm].set_arrows(
                        name.replace("/", "_"), payload[:, :3], payload[:, 3:6], payload[:, 6]
                    )
            elif kind == 2:
                import cv2

                img = cv2.imdecode(np.frombuffer(payload, np.uint8), cv2.IMREAD_COLOR)
                if img is not None:
                    rgb = img[:, :, ::-1]
                    if name in self.images:
                        self.images[name].image = rgb
                    else:
                        self.images[name] = self.server.gui.add_image(rgb, label=name)
            return
        msg = json.loads(message)
        if msg.get("type") == "welcome":
            self.T_world_xr = _pose(msg["T_xr_world"]).inverse()
            for arm in msg.get("arms", []):
                if arm["name"] not in self.arms:
                    self.arms[arm["name"]] = ArmView(self.server, arm["name"])
            self.sensor_arm = {s["name"]: s["arm"] for s in msg.get("sensors", [])}
            self.status.content = f"connected as {msg.get('role')} {msg.get('reason', '')}"
        elif msg.get("type") == "state":
            self.states += 1
            for name, st in msg.get("arms", {}).items():
                if name in self.arms:
                    self.arms[name].set_tcp(self.T_world_xr @ _pose(st["T_xr_tcp"]))
            rec = msg.get("recording", {})
            self.status.content = (
                f"recording: **{rec.get('state', '?')}** "
                f"(saved {rec.get('saved', 0)}, {rec.get('elapsed_s', 0):.1f} s)"
            )
        elif msg.get("type") == "event" and msg.get("name") == "calibration":
            self.T_world_xr = _pose(msg["detail"]["T_xr_world"]).inverse()


def _sim_bodies(server: Any, arms: list[str]) -> Any:
    """Bodies of the simulated arms (single "main", or "left"/"right"), or None."""
    try:
        import tactar.sim as sim  # sets MUJOCO_GL before mujoco loads
        from tactar.preview._robot import RobotBodies

        spec = sim.SceneSpec(arms=sim.SINGLE_ARM if arms == ["main"] else sim.BIMANUAL)
        return RobotBodies(server, sim.build_model(spec), arms)
    except Exception:  # not the simulator's arms: keep the TCP-frame view
        log.info("no MuJoCo model for arms %s; drawing TCP frames only", arms)
        return None


def preview_live(
    url: str = "https://127.0.0.1:8443",
    *,
    token: str | None = None,
    port: int = 8080,
    block: bool = True,
) -> LivePreview:
    """Serve a live view of ``url`` at ``http://localhost:<port>``."""
    import time

    import viser

    server = viser.ViserServer(port=port)
    live = LivePreview(url, server, token=token).start()
    if block:
        print(f"live preview of {url} at http://localhost:{port} (Ctrl-C to stop)")
        try:
            while True:
                time.sleep(1.0)
        except KeyboardInterrupt:
            pass
        finally:
            live.close()
            server.stop()
    return live
