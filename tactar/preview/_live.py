"""Live desktop view of a running ``tactar serve``: a WebSocket watcher (docs/protocol.md)
drawing the digital twin (arms and task objects, posed by the server's twin stream), TCP
frames, tactile and wrench arrows and camera images in viser, with recording buttons (they
need the session token: the preview then asks for control)."""

from __future__ import annotations

import json
import logging
import ssl
import threading
from typing import Any
from urllib.parse import urlsplit, urlunsplit

import numpy as np
from numpy.typing import NDArray
from pydantic import ValidationError

from tactar.geometry import Transform
from tactar.preview._scene import ArmView, base_scene
from tactar.preview._twin import TwinView
from tactar.robot import TwinPoses
from tactar.server import protocol as p

PLAN_RGB = (56, 198, 244)
EXECUTED_RGB = (255, 161, 61)

log = logging.getLogger("tactar.preview")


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
        self.plans: dict[str, int] = {}
        """Arm -> index of the newest policy plan drawn (``tactar serve --policy``)."""
        self.plan_world: dict[str, NDArray[np.float64]] = {}
        """Arm -> (T, 3) the newest plan's TCP positions, robot world frame."""
        self._executed: dict[str, list[NDArray[np.float64]]] = {}
        self.twin: TwinView | None = None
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

    @property
    def twin_updates(self) -> int:
        """Twin frames applied so far."""
        return 0 if self.twin is None else self.twin.updates

    def start(self) -> LivePreview:
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._ws is not None:
            self._ws.close()
        self._thread.join(timeout=3.0)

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
                    ws.send(p.to_json(p.Hello(schema=p.SCHEMA_VERSION, client="tactar-preview",
                                              want_control=bool(self.token))))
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
            self._binary(p.unpack_binary(message))
            return
        try:
            msg = p.downlink_adapter.validate_json(message)
        except ValidationError as exc:  # a newer server's message: say so, keep going
            log.debug("unreadable downlink message: %s", exc)
            return
        if isinstance(msg, p.Welcome):
            self.T_world_xr = p.pose_from_wire(msg.T_xr_world).inverse()
            for arm in msg.arms:
                if arm.name not in self.arms:  # a stand-in gripper unless the twin comes
                    self.arms[arm.name] = ArmView(self.server, arm.name, gripper=not msg.twin)
            self.sensor_arm = {s.name: s.arm for s in msg.sensors}
            self.status.content = f"connected as {msg.role} {msg.reason}"
        elif isinstance(msg, p.StateMsg):
            self.states += 1
            for name, st in msg.arms.items():
                if name in self.arms:
                    T = self.T_world_xr @ p.pose_from_wire(st.T_xr_tcp)
                    self.arms[name].set_tcp(T)
                    if st.driver == "policy" and name in self._executed:
                        self._extend_executed(name, T.position)
            rec = msg.recording
            self.status.content = (
                f"recording: **{rec.state}** (saved {rec.saved}, {rec.elapsed_s:.1f} s)"
            )
        elif isinstance(msg, p.SceneMsg):
            if self.twin is None:
                try:
                    self.twin = TwinView(self.server, p.scene_from_wire(msg))
                except ValueError as exc:
                    log.warning("the server's scene is unreadable (%s); no twin", exc)
                    return
                self.twin.frame_camera()
        elif isinstance(msg, p.PlanMsg):
            self._draw_plan(msg)
        elif isinstance(msg, p.Event) and msg.name == "calibration":
            wire = p.WirePose.model_validate(msg.detail["T_xr_world"])
            self.T_world_xr = p.pose_from_wire(wire).inverse()

    def _draw_plan(self, msg: p.PlanMsg) -> None:
        """The policy's new chunk as a path (cyan) from where its execution goes on; the
        TCP's path since the plan in orange, as in the page."""
        pts = self.T_world_xr.apply(np.asarray(msg.points_xr, np.float64))
        self.plan_world[msg.arm] = pts
        if len(pts) >= 2:
            self.server.scene.add_line_segments(
                f"/plan/{msg.arm}/chunk", np.stack([pts[:-1], pts[1:]], axis=1),
                colors=PLAN_RGB, thickness=0.002)
        if self.plans.get(msg.arm) != msg.index:
            self._executed[msg.arm] = []
        self.plans[msg.arm] = msg.index

    def executed(self, arm: str) -> NDArray[np.float64]:
        """(K, 3) the TCP's path (robot world frame) since the newest plan of ``arm``."""
        return np.asarray(self._executed.get(arm, []), np.float64).reshape(-1, 3)

    def _extend_executed(self, arm: str, position: NDArray[np.float64]) -> None:
        path = self._executed[arm]
        if path and float(np.linalg.norm(path[-1] - position)) < 1e-3:
            return
        path.append(np.array(position, np.float64))
        if len(path) >= 2:
            pts = np.asarray(path[-256:])
            self.server.scene.add_line_segments(
                f"/plan/{arm}/executed", np.stack([pts[:-1], pts[1:]], axis=1),
                colors=EXECUTED_RGB, thickness=0.002)

    def _binary(self, frame: p.BinaryFrame) -> None:
        if frame.kind == p.KIND_TWIN and frame.twin is not None and frame.visible is not None:
            if self.twin is not None:
                t = frame.twin.astype(np.float64)
                self.twin.set_poses(TwinPoses(
                    time_ns=frame.t_capture_ns, position=t[:, :3],
                    quat_wxyz=np.concatenate([t[:, 6:7], t[:, 3:6]], axis=1),
                    visible=frame.visible))
        elif frame.kind == p.KIND_ARROWS and frame.arrows is not None:
            arm = self.sensor_arm.get(frame.name)
            if arm in self.arms:
                a = frame.arrows
                self.arms[arm].set_arrows(frame.name.replace("/", "_"), a[:, :3], a[:, 3:6],
                                          a[:, 6])
        elif frame.kind == p.KIND_JPEG and frame.jpeg is not None:
            import cv2

            img = cv2.imdecode(np.frombuffer(frame.jpeg, np.uint8), cv2.IMREAD_COLOR)
            if img is not None:
                rgb = img[:, :, ::-1]
                if frame.name in self.images:
                    self.images[frame.name].image = rgb
                else:
                    self.images[frame.name] = self.server.gui.add_image(rgb, label=frame.name)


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
