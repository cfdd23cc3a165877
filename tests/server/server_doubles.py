"""Test doubles for the server tests: an arrow feed and a camera the test drives."""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from pathlib import Path

import httpx
import numpy as np

from tactar.camera import Frame, FrameSource
from tactar.server import ArrowFeed, ArrowSample, ServeSettings
from tactar.server import protocol as p
from tactar.server.protocol import BinaryFrame, unpack_binary
from tactar.tactile._types import ArrowField
from tests.conftest import patience

TOKEN = "test-token-0123"


class ManualFeed(ArrowFeed):
    """An optical sensor whose frames the test emits with :meth:`emit`."""

    def __init__(self, name: str = "main_gel", arm: str = "main", markers: int = 63) -> None:
        self.name = name
        self.arm = arm
        self.rate_hz = 30.0
        self.marker_count = markers
        self.resets = 0
        self.closed = False
        self._publish: Callable[[ArrowSample], None] | None = None
        self._index = 0

    def start(self, publish: Callable[[ArrowSample], None]) -> None:
        self._publish = publish

    def emit(self, *, time_ns: int | None = None) -> int:
        """Publish one frame of arrows; returns its capture time."""
        assert self._publish is not None, "feed not started"
        t = time.monotonic_ns() if time_ns is None else time_ns
        n = self.marker_count
        start = np.zeros((n, 3), np.float32)
        start[:, 0] = np.linspace(-0.01, 0.01, n)
        end = start + np.float32(0.001)
        self._index += 1
        field = ArrowField(start, end, np.full(n, 0.5, np.float32))
        self._publish(ArrowSample(t, self._index, field, n))
        return t

    def reset_reference(self) -> None:
        self.resets += 1

    def close(self) -> None:
        self.closed = True


class PatternCamera(FrameSource):
    """A live camera of noise images at ``fps`` (so JPEGs are not tiny)."""

    def __init__(self, name: str = "wrist", *, fps: float = 30.0,
                 size: tuple[int, int] = (240, 320)) -> None:
        self.name = name
        self._period = 1.0 / fps
        self._size = size
        self._index = 0
        self._rng = np.random.default_rng(0)
        self._stop = threading.Event()

    def open(self) -> None:
        self._stop.clear()

    def read(self) -> Frame | None:
        if self._stop.wait(self._period):
            return None
        self._index += 1
        image = self._rng.integers(0, 255, (*self._size, 3), dtype=np.uint8)
        return Frame(image=image, time_ns=time.monotonic_ns(), index=self._index)

    def close(self) -> None:
        self._stop.set()


def make_settings(tmp_path: Path, **overrides: object) -> ServeSettings:
    web = tmp_path / "web"
    web.mkdir(exist_ok=True)
    (web / "index.html").write_text("<!doctype html><title>tactar test page</title>")
    (web / "app.js").write_text("console.log('tactar');")
    data: dict[str, object] = {
        "host": "127.0.0.1",
        "port": 0,
        "tls": False,
        "token": TOKEN,
        "web_dir": web,
        "calibration_dir": tmp_path / "calibration",
        "record_dir": tmp_path / "recordings",
        "config_dir": tmp_path / "config",
    }
    data.update(overrides)
    return ServeSettings.model_validate(data)


HTTP = httpx.Client(timeout=10)
"""One client for every test's HTTP reads: a fresh ``httpx.get`` builds a TLS context each
time (100-170 ms on a slow machine), long enough for a test that reads the state between
controller frames to go silent past the 200 ms deadman."""


def server_state(url: str) -> dict:
    """``GET /api/state`` of the server at ``url`` (a ServerThread's ``.url``)."""
    r = HTTP.get(f"{url}/api/state")
    assert r.status_code == 200, r.text
    return r.json()


def arm_state(url: str, arm: str = "main") -> dict:
    """One arm's entry of ``/api/state``."""
    return server_state(url)["arms"][arm]


def tcp_position(url: str, arm: str = "main") -> np.ndarray:
    """The arm's measured TCP position (m, robot world frame) from ``/api/state``."""
    return np.asarray(arm_state(url, arm)["tcp"]["position"], dtype=np.float64)


def hello(**kw: object) -> str:
    return json.dumps({"type": "hello", "schema": p.SCHEMA_VERSION, "client": "pytest", **kw})


def xr_frame(seq: int, *, dx: float = 0.0, grip: bool = False, trigger: float = 0.0,
             tracked: bool = True, buttons: dict[str, bool] | None = None,
             hand: str = "right") -> str:
    b = {"grip": grip, **(buttons or {})}
    return json.dumps({
        "type": "xr_frame",
        "seq": seq,
        "t_client_ms": seq * 8.0,
        "hands": {hand: {
            "tracked": tracked,
            "position": [0.2 + dx, 1.0, -0.3],
            "quaternion_xyzw": [0.0, 0.0, 0.0, 1.0],
            "trigger": trigger,
            "grip": 1.0 if grip else 0.0,
            "buttons": b,
            "thumbstick": [0.0, 0.0],
        }},
    })


class WsClient:
    """A blocking WebSocket client that sorts what arrives by type."""

    def __init__(self, url: str, **kw: object) -> None:
        from websockets.sync.client import connect

        # buffer everything: a test that does not read for a while must not stall the link
        options: dict[str, object] = {"open_timeout": 10, "max_queue": None, "max_size": None}
        self.ws = connect(url, **{**options, **kw})

    def send(self, payload: str | bytes) -> None:
        self.ws.send(payload)

    def drain(self) -> int:
        """Drop what has arrived so far (the next message is a fresh one); returns how many."""
        n = 0
        while True:
            try:
                self.ws.recv(timeout=0)
            except TimeoutError:
                return n
            n += 1

    def next_json(self, kind: str, *, timeout_s: float = 10.0,
                  where: Callable[[dict], bool] | None = None) -> dict:
        """The next JSON message of ``type == kind`` (and ``where``), skipping others."""
        deadline = time.monotonic() + patience(timeout_s)
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"no {kind!r} message within {timeout_s} s")
            raw = self.ws.recv(timeout=left)
            if isinstance(raw, str):
                msg = json.loads(raw)
                if msg.get("type") == kind and (where is None or where(msg)):
                    return msg

    def next_binary(self, *, timeout_s: float = 10.0, name: str | None = None) -> BinaryFrame:

        deadline = time.monotonic() + patience(timeout_s)
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError("no binary frame")
            raw = self.ws.recv(timeout=left)
            if isinstance(raw, bytes):
                frame = unpack_binary(raw)
                if name is None or frame.name == name:
                    return frame

    def close(self) -> None:
        self.ws.close()

    def __enter__(self) -> WsClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def wait_for(predicate: Callable[[], object], *, timeout_s: float = 10.0) -> object:
    """Poll until ``predicate()`` is truthy (not a timing assertion: a generous bound)."""
    deadline = time.monotonic() + patience(timeout_s)
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.01)
    raise TimeoutError("condition not reached")
