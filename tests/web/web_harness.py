"""Harness for the WebXR page tests: the real server on a loopback port, headless Chromium.

The server is the real one (:class:`tactar.server.ServerThread`: uvicorn over a real
socket). Its rig is built from small doubles kept here: a kinematic arm that reaches every
accepted target at once, synthetic tactile feeds (7 x 9 markers) and a synthetic camera.
Browser tests are marked ``browser`` and skip with the reason when Chromium is missing.
"""

from __future__ import annotations

import json
import shutil
import threading
import time
import urllib.request
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tactar.camera import Frame, FrameSource
from tactar.geometry import Transform
from tactar.robot import ArmState, Robot
from tactar.server import (
    ArrowFeed,
    ArrowSample,
    CameraFeed,
    Rig,
    ServerThread,
    ServeSettings,
)
from tactar.tactile._profile import load_profile
from tactar.tactile._types import ArrowField
from tests.conftest import patience

REPO = Path(__file__).resolve().parents[2]
WEB = REPO / "web"
TOKEN = "web-test-token-0123"

CHROMIUM_ARGS = [
    "--no-sandbox", "--disable-gpu", "--use-gl=swiftshader", "--enable-unsafe-swiftshader",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--no-first-run",
]


def chromium_path() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser")


def web_ready_reason() -> str | None:
    """Why the page cannot run here (None when it can)."""
    if chromium_path() is None:
        return "Chromium is not installed (apt-get install -y chromium)"
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "Python playwright is not installed (pip install playwright)"
    if not (WEB / "node_modules" / "three" / "build" / "three.module.js").is_file():
        return "web/node_modules is missing: run `npm ci` in web/"
    return None


# ------------------------------------------------------------------------- doubles


def make_rig(*, arms: tuple[str, ...] = ("main",), sensors_per_arm: int = 2,
             camera: bool = True):
    """A :class:`tactar.server.Rig` of doubles; ``rig.feeds`` are :class:`GridFeed`."""
    robot = KinematicRobot(arms)
    feeds = [GridFeed(f"{arm}/gel{k}", arm, side=1 - 2 * k)
             for arm in arms for k in range(sensors_per_arm)]
    cams = []
    if camera:
        cams.append(CameraFeed(SyntheticCamera(), name="scene", rate_hz=10, jpeg_quality=50))
    return Rig(robot=robot, feeds=feeds, cameras=cams, wrench_profile=load_profile("ft-6axis"))


class KinematicRobot(Robot):
    """Arms that reach every accepted target at once (a double of tactar.robot.Robot)."""

    def __init__(self, arms: tuple[str, ...] = ("main",)) -> None:
        self._names = tuple(arms)
        home = {"main": 0.0, "left": 0.2, "right": -0.2}
        self.tcp = {
            a: Transform(position=np.array([0.45, home.get(a, 0.0), 0.3]),
                         quat_wxyz=np.array([0.0, 1.0, 0.0, 0.0]))
            for a in arms
        }
        self.holding = dict.fromkeys(arms, True)
        self.width = dict.fromkeys(arms, 0.08)

    @property
    def arm_names(self) -> tuple[str, ...]:
        return self._names

    def connect(self) -> None:
        pass

    def close(self) -> None:
        pass

    def get_state(self, arm: str):
        w = np.array([3.0, 0.0, -6.0, 0.0, 0.1, 0.0])
        return ArmState(time_ns=time.monotonic_ns(), T_world_tcp=self.tcp[arm], wrench_tcp=w,
                        gripper_width_m=self.width[arm], holding=self.holding[arm])

    def set_tcp_target(self, arm: str, T_world_target):
        self.tcp[arm] = T_world_target
        self.holding[arm] = False
        return T_world_target

    def set_gripper(self, arm: str, command) -> None:
        self.width[arm] = float(command.width_m)

    def hold(self, arm: str) -> None:
        self.holding[arm] = True


class GridFeed(ArrowFeed):
    """A synthetic optical sensor: 7 x 9 markers on a 20 x 15 mm gel, a swirling field.

    ``paused`` stops publishing (the server then reports the sensor stale).
    """

    kind = "optical"
    rate_hz = 25.0
    marker_count = 63

    def __init__(self, name: str, arm: str, *, side: int = 1) -> None:
        self.name = name
        self.arm = arm
        self.side = side
        self.paused = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.published = 0

    def start(self, publish) -> None:
        self._thread = threading.Thread(target=self._run, args=(publish,), daemon=True)
        self._thread.start()

    def _run(self, publish) -> None:
        rows, cols = 7, 9
        c, r = np.meshgrid(np.arange(cols), np.arange(rows))
        x = (c.ravel() - (cols - 1) / 2) * 0.0022
        z = (r.ravel() - (rows - 1) / 2) * 0.0022 + 0.02
        start = np.stack([x, np.full_like(x, 0.012 * self.side), z], axis=1).astype(np.float32)
        index = 0
        while not self._stop.wait(1.0 / self.rate_hz):
            if self.paused.is_set():
                continue
            ph = index * 0.1
            flow = np.stack([-z + 0.02, np.zeros_like(x), x], axis=1) * 0.15 * np.sin(ph)
            flow[:, 0] += 0.001 * np.cos(ph)
            end = (start + flow).astype(np.float32)
            heat = np.clip(np.linalg.norm(flow, axis=1) / 0.004, 0, 1).astype(np.float32)
            publish(ArrowSample(time.monotonic_ns(), index, ArrowField(start, end, heat), 63))
            index += 1
            self.published += 1

    def reset_reference(self) -> None:
        pass

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)


class SyntheticCamera(FrameSource):
    """A moving colour gradient, 160 x 120 (a double of tactar.camera.FrameSource)."""

    name = "synthetic"

    def __init__(self) -> None:
        self.index = 0

    def open(self) -> None:
        pass

    def read(self):
        time.sleep(0.05)
        img = np.zeros((120, 160, 3), np.uint8)
        img[:, :, 0] = np.linspace(0, 255, 160, dtype=np.uint8)[None, :]
        img[:, :, 1] = (self.index * 8) % 256
        img[40:80, 60:100, 2] = 255
        self.index += 1
        return Frame(image=img, time_ns=time.monotonic_ns(), index=self.index - 1)

    def close(self) -> None:
        pass


def sim_rig():
    """The server's own simulator rig (``tactar serve --sim``): a MuJoCo Panda arm with its
    simulated tactile pads; no rendered cameras (too slow for CI without a GPU)."""
    from tactar.server import build_rig

    return build_rig(ServeSettings(sim=True, sim_cameras=False))


def sim_available() -> str | None:
    """Why the simulator rig cannot be built here (None when it can)."""
    try:
        from tactar.sim import SimRobot  # noqa: F401
    except Exception as exc:
        return f"tactar.sim is not available: {exc}"
    return None


# ------------------------------------------------------------------------- server


class LiveServer:
    """The real server on a loopback port; ``restart()`` brings it back on the same port."""

    def __init__(self, tmp: Path, *, rig_factory=make_rig, port: int = 0, **settings) -> None:
        self.tmp = tmp
        self.rig_factory = rig_factory
        self.overrides = settings
        self.calibration_dir = tmp / "calibration"
        self.port = port
        self.thread = None
        self.rig = None

    def settings(self):
        return ServeSettings(host="127.0.0.1", port=self.port, tls=False, token=TOKEN,
                             calibration_dir=self.calibration_dir, config_dir=self.tmp / "cfg",
                             web_dir=WEB, log_level="warning", **self.overrides)

    def start(self) -> LiveServer:
        self.rig = self.rig_factory(self.settings()) if self.overrides else self.rig_factory()
        self.thread = ServerThread(self.settings(), rig=self.rig).start()
        self.port = self.thread.port
        return self

    def stop(self) -> None:
        if self.thread is not None:
            self.thread.close()
            self.thread = None

    def restart(self, *, down_s: float = 0.0) -> None:
        self.stop()
        time.sleep(down_s)
        self.start()

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def page_url(self, **params: str) -> str:
        q = {"emulate": "quest3", "token": TOKEN, **params}
        return self.url + "/?" + "&".join(f"{k}={v}" for k, v in q.items())

    def api_state(self) -> dict:
        with urllib.request.urlopen(self.url + "/api/state", timeout=5) as r:
            return json.loads(r.read())


def open_page(pg, url: str, *, enter_ar: bool = True) -> None:
    """Load the page, wait for `window.tactar`, optionally click Enter AR and wait for XR."""
    pg.goto(url)
    pg.wait_for_function("window.tactar && window.tactar.ready", timeout=patience(20_000))
    if enter_ar:
        pg.wait_for_function("!document.getElementById('enter-ar').disabled",
                             timeout=patience(10_000))
        pg.click("#enter-ar")
        pg.wait_for_function("tactar.session().presenting && tactar.stats().xrFrames > 5",
                             timeout=patience(15_000))


def wait_for(pg, expr: str, timeout_ms: int = 10_000, arg=None):
    """Wait until the page expression is truthy; returns its value."""
    handle = pg.wait_for_function(expr, arg=arg, timeout=patience(timeout_ms))
    return handle.json_value()


def move_controller(pg, side: str, delta: tuple[float, float, float], *, steps: int = 40,
                    dt_ms: int = 20) -> None:
    """Move an IWER controller by ``delta`` (local-floor, m) in small steps (no jump guard)."""
    pg.evaluate(
        """async ([side, d, steps, dt]) => {
            const c = tactar.xrDevice.controllers[side];
            const p0 = [c.position.x, c.position.y, c.position.z];
            for (let i = 1; i <= steps; i++) {
                const k = i / steps;
                c.position.set(p0[0] + d[0] * k, p0[1] + d[1] * k, p0[2] + d[2] * k);
                await new Promise((r) => setTimeout(r, dt));
            }
        }""",
        [side, list(delta), steps, dt_ms],
    )


def set_button(pg, side: str, button: str, value: float) -> None:
    """IWER button: 'squeeze', 'trigger', 'a-button', 'b-button', 'thumbstick', ..."""
    pg.evaluate("([s, b, v]) => tactar.xrDevice.controllers[s].updateButtonValue(b, v)",
                [side, button, value])


def set_axes(pg, side: str, x: float, y: float) -> None:
    pg.evaluate("([s, x, y]) => tactar.xrDevice.controllers[s].updateAxes('thumbstick', x, y)",
                [side, x, y])


def frames_later(pg, n: int = 5, timeout_ms: int = 5_000) -> None:
    """Wait until the page has run ``n`` more XR frames."""
    start = pg.evaluate("tactar.stats().xrFrames")
    pg.wait_for_function(f"tactar.stats().xrFrames >= {start + n}",
                         timeout=patience(timeout_ms))


def tcp_world(srv: LiveServer, arm: str = "main") -> np.ndarray:
    """The arm's TCP position in the robot world frame, as ``/api/state`` reports it."""
    return np.asarray(srv.api_state()["arms"][arm]["tcp"]["position"])


def settled(read: Callable[[], np.ndarray], *, tol_m: float = 2e-4,
            timeout_s: float = 6.0, period_s: float = 0.2) -> np.ndarray:
    """Poll ``read`` until two readings ``period_s`` apart agree within ``tol_m``."""
    deadline = time.monotonic() + patience(timeout_s)
    prev = read()
    while time.monotonic() < deadline:
        time.sleep(period_s)
        cur = read()
        if np.linalg.norm(cur - prev) < tol_m:
            return cur
        prev = cur
    return prev


def frame_period_p90_ms(pg, frames: int = 30) -> float:
    """The page's XR frame period (p90 over ``frames`` frames): how often its uplink goes."""
    return float(pg.evaluate(
        """(n) => new Promise((done) => {
            const session = tactar.app.xr.session;
            const gaps = [];
            let last = performance.now();
            const loop = () => {
                const t = performance.now();
                gaps.push(t - last);
                last = t;
                if (gaps.length < n) { session.requestAnimationFrame(loop); return; }
                gaps.sort((a, b) => a - b);
                done(gaps[Math.floor(0.9 * (gaps.length - 1))]);
            };
            session.requestAnimationFrame(loop);
        })""", frames))


def skip_unless_the_page_keeps_up_with_the_deadman(pg, *, limit_ms: float = 150.0) -> None:
    """Skip a clutch check where the machine draws the page too slowly to drive an arm.

    The page sends the controllers once per XR frame. Software WebGL on a slow machine
    draws the simulated world's twin at 4-7 frames per second: then the 200 ms deadman
    drops the clutch between frames, as it must (a headset that slow must not drive a
    robot), and there is no clutch to check.
    """
    period = frame_period_p90_ms(pg)
    if period > limit_ms:
        pytest.skip(f"the page draws at {1000 / period:.1f} frames/s here (p90 frame "
                    f"{period:.0f} ms > {limit_ms:g} ms): the 200 ms deadman holds the arm "
                    "between frames, as it must, so the clutch cannot be checked on this "
                    "machine")


@dataclass
class GripMove:
    """One grip-move-release of :func:`grip_move_release`: the try that counted."""

    tcp_before: np.ndarray
    tcp_after: np.ndarray
    fault: str
    snapshot: Any  # what ``snapshot`` read just before that try's grip
    tries: int


def grip_move_release(pg, srv: LiveServer, *, arm: str, hand: str,
                      move_xr: tuple[float, float, float],
                      snapshot: Callable[[], Any] | None = None,
                      while_engaged: Callable[[], object] | None = None,
                      tries: int = 5) -> GripMove:
    """Hold the grip, move the controller by ``move_xr`` (local-floor, m), let go.

    The TCP is read from ``/api/state`` once it settles, before the release. When the
    server's fault says the deadman fired (``no uplink``: the headless browser stalled past
    200 ms on a starved CPU, and the server released the clutch as it must), that part of
    the move is lost and the whole grip-move-release is redone, up to ``tries`` times.
    """

    tried = 0
    while True:
        tried += 1
        before = snapshot() if snapshot is not None else None
        p0 = settled(lambda: tcp_world(srv, arm))
        set_button(pg, hand, "squeeze", 1.0)
        wait_for(pg, f"tactar.state().arms[{arm!r}].engaged === true")
        if while_engaged is not None:
            while_engaged()
        move_controller(pg, hand, move_xr)
        p1 = settled(lambda: tcp_world(srv, arm))
        fault = str(srv.api_state()["arms"][arm]["fault"] or "")
        set_button(pg, hand, "squeeze", 0.0)
        wait_for(pg, f"tactar.state().arms[{arm!r}].engaged === false")
        if "no uplink" not in fault or tried >= tries:
            return GripMove(tcp_before=p0, tcp_after=p1, fault=fault, snapshot=before,
                            tries=tried)
        time.sleep(0.5)  # let what stalled the browser pass
