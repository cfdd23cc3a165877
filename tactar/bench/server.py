"""Server benchmark: a load generator on loopback against the real server in its own process.

The server runs the simulated arm, ``sensors`` optical tactile sensors fed by synthetic
marker images through the real tracking pipeline (in worker processes, as ``tactar serve``
does for real sensors; ``tracking_process=False`` tracks on threads of the server process),
and ``cameras`` synthetic cameras, all at ``rate_hz``. The load is one controlling client
sending ``xr_frame`` at ``uplink_hz`` (clutch held, moving the arm on a small circle) and
``viewers`` watchers, one of them slow (it reads one message every ``slow_read_s``).

Figures:

* ``arrow_latency_ms``: sensor image captured -> arrow frame received by a client
  (includes marker tracking); ``arrow_transport_ms``: arrow frame packed -> received.
* ``rtt_ms``: round trip of the controller's uplink through the state echo.
* per-stream receive rates of a fast viewer; ``uplink_applied_hz`` (echo sequence rate).
* ``max_pending``: the largest per-client send backlog the server reported while loaded
  (bounded by design), and the slow client's dropped frame count.
* ``server_cpu_percent``: CPU time of the server process per wall time.
"""

from __future__ import annotations

import asyncio
import functools
import json
import logging
import math
import multiprocessing as mp
import os
import struct
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tactar.bench._result import BenchResult, print_result
from tactar.bench._util import Figure, machine_reference_us, process_cpu_seconds
from tactar.camera import Frame, FrameSource
from tactar.server.protocol import SCHEMA_VERSION as SCHEMA

_NS = 1_000_000_000


# ------------------------------------------------------------- synthetic sources


class _Pacer:
    """Sleeps to the next tick of a fixed rate (no drift: ticks are absolute)."""

    def __init__(self, fps: float) -> None:
        self._period_s = 1.0 / fps
        self._next = time.monotonic()

    def restart(self) -> None:
        self._next = time.monotonic()

    def wait(self) -> None:
        self._next += self._period_s
        delay = self._next - time.monotonic()
        if delay > 0:
            time.sleep(delay)


class _SyntheticTactileSource(FrameSource):
    """Marker images of a press-and-release, played forwards and backwards at ``fps``."""

    def __init__(self, profile_name: str, *, fps: float, seed: int) -> None:
        from tactar.tactile.synth import synthetic_sequence

        seq = synthetic_sequence(profile_name, "press", n_frames=30, seed=seed)
        self._images = np.concatenate([seq.images, seq.images[-2:0:-1]])
        self._pacer = _Pacer(fps)
        self._i = 0
        self.name = f"synthetic-{profile_name}"

    def open(self) -> None:
        self._pacer.restart()

    def read(self) -> Frame | None:
        self._pacer.wait()
        image = self._images[self._i % len(self._images)]
        self._i += 1
        return Frame(image=image, time_ns=time.monotonic_ns(), index=self._i)

    def close(self) -> None:
        pass


class _SyntheticCamera(FrameSource):
    """A 640x480 scene with moving shapes at ``fps`` (JPEG sizes like a real wrist camera)."""

    def __init__(self, *, fps: float, seed: int) -> None:
        yy, xx = np.mgrid[0:480, 0:640]
        base = np.stack([xx * 255 / 640, yy * 255 / 480, 128 + 0 * xx], axis=-1)
        self._base = base.astype(np.uint8)
        self._period_s = 1.0 / fps
        self._pacer = _Pacer(fps)
        self._i = 0
        self._seed = seed
        self.name = f"synthetic-camera-{seed}"

    def open(self) -> None:
        self._pacer.restart()

    def read(self) -> Frame | None:
        import cv2

        self._pacer.wait()
        img = self._base.copy()
        t = self._i * self._period_s
        for k in range(5):
            cx = int(320 + 200 * math.cos(t * (k + 1) * 0.7 + self._seed))
            cy = int(240 + 150 * math.sin(t * (k + 2) * 0.5))
            cv2.circle(img, (cx, cy), 30 + 8 * k, (40 * k, 200 - 30 * k, 60), -1)
        self._i += 1
        return Frame(image=img, time_ns=time.monotonic_ns(), index=self._i)

    def close(self) -> None:
        pass


# ------------------------------------------------------------------ server side


def _make_robot() -> Any:
    from tactar.sim import SimRobot

    return SimRobot()


def _server_process(conn: Any, opts: dict[str, Any]) -> None:
    import sys

    if opts.get("switch_interval_s"):
        sys.setswitchinterval(opts["switch_interval_s"])
    logging.getLogger("tactar").setLevel(logging.ERROR)  # the figures say what happened
    from tactar.server import (
        CameraFeed,
        ProcessTactileFeed,
        Rig,
        ServerThread,
        ServeSettings,
        TactileFeed,
    )
    from tactar.tactile import load_profile

    robot = _make_robot()
    rate = float(opts["rate_hz"])
    feeds: list[Any] = []
    for i in range(opts["sensors"]):
        profile = load_profile("gelsight-mini").model_copy(update={"fps": rate})
        if opts["tracking_process"]:
            factory = functools.partial(_SyntheticTactileSource, "gelsight-mini", fps=rate, seed=i)
            feeds.append(ProcessTactileFeed(profile, factory, name=f"gel{i}", arm="main"))
        else:
            source = _SyntheticTactileSource("gelsight-mini", fps=rate, seed=i)
            feeds.append(TactileFeed(profile, source, name=f"gel{i}", arm="main"))
    cams = [
        CameraFeed(_SyntheticCamera(fps=rate, seed=i), name=f"cam{i}", rate_hz=rate,
                   jpeg_quality=opts["jpeg_quality"])
        for i in range(opts["cameras"])
    ]
    rig = Rig(robot=robot, feeds=feeds, cameras=cams, wrench_profile=load_profile("ft-6axis"))
    rig.on_open.append(robot.start)
    settings = ServeSettings(host="127.0.0.1", port=0, tls=False, token="bench-token-000",
                             calibration_dir=opts["calibration_dir"],
                             config_dir=opts["calibration_dir"], sim=True)
    with ServerThread(settings, rig=rig) as srv:
        conn.send({"port": srv.port, "token": srv.token, "pid": os.getpid()})
        conn.recv()  # until told to stop


# ------------------------------------------------------------------- load side


@dataclass
class _Stats:
    arrow_total_ns: list[int] = field(default_factory=list)
    arrow_transport_ns: list[int] = field(default_factory=list)
    rtt_ms: list[float] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)
    echo_seqs: list[int] = field(default_factory=list)

    def count(self, key: str) -> None:
        self.counts[key] = self.counts.get(key, 0) + 1


_HEADER = struct.Struct("<4sBBHqqII")


def _on_message(raw: str | bytes, stats: _Stats, measuring: bool,
                arm: dict[str, Any] | None = None) -> None:
    """Cheap on purpose: the load generator shares the machine with the server."""
    now = time.monotonic_ns()
    if isinstance(raw, bytes):
        if not measuring:
            return
        _, kind, _, name_len, t_capture, t_send, _, _ = _HEADER.unpack_from(raw)
        if kind == 1:
            if raw[32:32 + name_len].endswith(b"/wrench"):
                stats.count("wrench")
            else:
                stats.count("arrows")
                stats.arrow_total_ns.append(now - t_capture)
                stats.arrow_transport_ns.append(now - t_send)
        else:
            stats.count("camera")
        return
    if arm is None:  # a viewer: count by type without parsing
        if measuring:
            stats.count(raw[9:raw.index('"', 9)] if raw.startswith('{"type":"') else "?")
        return
    msg = json.loads(raw)
    if msg.get("type") == "state":
        main = msg["arms"]["main"]
        if arm["engaged"] and not main["engaged"] and measuring:
            arm["trips"] = arm.get("trips", 0) + 1
            arm.setdefault("faults", []).append(main["fault"])
        arm["engaged"] = main["engaged"]
    if not measuring:
        return
    stats.count(msg.get("type", "?"))
    if msg.get("type") == "state" and msg.get("echo"):
        stats.rtt_ms.append(time.monotonic_ns() / 1e6 - msg["echo"]["t_client_ms"])
        stats.echo_seqs.append(msg["echo"]["seq"])


def _pct(values: list[float] | list[int], scale: float = 1.0) -> dict[str, float]:
    if not values:
        return {"n": 0}
    a = np.asarray(values, dtype=np.float64) * scale
    return {
        "n": int(a.size),
        "p50": round(float(np.percentile(a, 50)), 3),
        "p90": round(float(np.percentile(a, 90)), 3),
        "p99": round(float(np.percentile(a, 99)), 3),
        "max": round(float(a.max()), 3),
    }


async def _load(port: int, token: str, pid: int, opts: dict[str, Any]) -> dict[str, Any]:
    import httpx
    from websockets.asyncio.client import connect

    base = f"ws://127.0.0.1:{port}/ws"
    duration = float(opts["duration_s"])
    warmup = float(opts["warmup_s"])
    t0 = time.monotonic()
    measuring = {"on": False}
    stop = asyncio.Event()
    fast = [_Stats() for _ in range(opts["viewers"])]
    ctrl_stats = _Stats()
    slow_received = {"n": 0}

    arm: dict[str, Any] = {"engaged": False}

    async def reader(ws: Any, stats: _Stats, slow: bool = False,
                     track: dict[str, Any] | None = None) -> None:
        try:
            while not stop.is_set():
                raw = await ws.recv()
                if slow:
                    slow_received["n"] += 1
                    await asyncio.sleep(opts["slow_read_s"])
                else:
                    _on_message(raw, stats, measuring["on"], track)
        except Exception:
            pass

    async def viewer(i: int) -> None:
        slow = i == opts["viewers"] - 1 and opts["slow_viewer"]
        async with connect(base, max_queue=4 if slow else 256, max_size=2**22) as ws:
            await ws.send(json.dumps({"type": "hello", "schema": SCHEMA,
                                  "client": f"viewer{i}",
                                      "want_control": False}))
            await reader(ws, fast[i], slow)

    async def controller() -> None:
        async with connect(f"{base}?token={token}", max_size=2**22) as ws:
            await ws.send(json.dumps({"type": "hello", "schema": SCHEMA,
                                  "client": "bench"}))
            task = asyncio.create_task(reader(ws, ctrl_stats, track=arm))
            period = 1.0 / opts["uplink_hz"]
            seq = 0
            released_at = -100
            next_t = time.monotonic()
            while not stop.is_set():
                t = time.monotonic() - t0
                if seq > 60 and not arm["engaged"] and seq - released_at > 60:
                    released_at = seq  # like an operator: let go of the grip, press again
                grip = seq > 2 and seq != released_at
                pos = [0.02 * math.cos(t), 1.0 + 0.02 * math.sin(t), -0.3]
                frame = {"type": "xr_frame", "seq": seq, "t_client_ms": time.monotonic_ns() / 1e6,
                         "hands": {"right": {"tracked": True, "position": pos,
                                             "quaternion_xyzw": [0, 0, 0, 1], "trigger": 0.2,
                                             "grip": 1.0 if grip else 0.0,
                                             "buttons": {"grip": grip}}}}
                await ws.send(json.dumps(frame))
                seq += 1
                next_t += period
                await asyncio.sleep(max(0.0, next_t - time.monotonic()))
            task.cancel()

    pending_max = {"fast": 0, "slow": 0}
    slow_dropped = {"n": 0}
    engaged_seen = {"n": 0, "of": 0}

    async def monitor() -> None:
        async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{port}", timeout=5) as http:
            while not stop.is_set():
                await asyncio.sleep(0.25)
                if not measuring["on"]:
                    continue
                state = (await http.get("/api/state")).json()
                engaged_seen["of"] += 1
                engaged_seen["n"] += int(state["arms"]["main"]["engaged"])
                for c in state["clients"]:
                    key = "slow" if c["client"] == f"viewer{opts['viewers'] - 1}" and \
                        opts["slow_viewer"] else "fast"
                    pending_max[key] = max(pending_max[key], c["pending"])
                    if key == "slow":
                        slow_dropped["n"] = c["dropped"]

    tasks = [asyncio.create_task(viewer(i)) for i in range(opts["viewers"])]
    tasks += [asyncio.create_task(controller()), asyncio.create_task(monitor())]
    await asyncio.sleep(warmup)
    measuring["on"] = True
    cpu0, wall0, own0 = process_cpu_seconds(pid), time.monotonic(), time.process_time()
    await asyncio.sleep(duration)
    measuring["on"] = False
    cpu1, wall1, own1 = process_cpu_seconds(pid), time.monotonic(), time.process_time()
    stop.set()
    await asyncio.sleep(0.3)
    for t in tasks:
        t.cancel()
    await asyncio.gather(*tasks, return_exceptions=True)

    n_fast = opts["viewers"] - (1 if opts["slow_viewer"] else 0)
    everyone = [*fast[:n_fast], ctrl_stats]
    total = [v for s in everyone for v in s.arrow_total_ns]
    transport = [v for s in everyone for v in s.arrow_transport_ns]
    wall = wall1 - wall0
    v0 = fast[0].counts

    def rate(key: str) -> float:
        return round(v0.get(key, 0) / wall, 1)

    seqs = ctrl_stats.echo_seqs
    return {
        "arrow_latency_ms": _pct(total, 1e-6),
        "arrow_transport_ms": _pct(transport, 1e-6),
        "rtt_ms": _pct(ctrl_stats.rtt_ms),
        "viewer_rates_hz": {"state": rate("state"), "arrows_all_sensors": rate("arrows"),
                            "camera_all": rate("camera"), "wrench": rate("wrench")},
        "uplink_applied_hz": round((seqs[-1] - seqs[0]) / wall, 1) if len(seqs) > 1 else 0.0,
        "engaged_fraction": round(engaged_seen["n"] / max(1, engaged_seen["of"]), 3),
        "clutch_trips": arm.get("trips", 0),
        "clutch_trip_faults": sorted(set(arm.get("faults", []))),
        "max_pending": pending_max,
        "slow_client_dropped": slow_dropped["n"],
        "slow_client_received": slow_received["n"],
        "server_cpu_percent": round(100 * (cpu1 - cpu0) / wall, 1),
        "load_generator_cpu_percent": round(100 * (own1 - own0) / wall, 1),
        "measured_s": round(wall, 2),
    }


def run(
    *,
    duration_s: float = 8.0,
    warmup_s: float = 2.0,
    viewers: int = 10,
    sensors: int = 2,
    cameras: int = 2,
    rate_hz: float = 30.0,
    uplink_hz: float = 120.0,
    jpeg_quality: int = 60,
    slow_viewer: bool = True,
    slow_read_s: float = 0.1,
    switch_interval_s: float | None = None,
    tracking_process: bool = True,
) -> BenchResult:
    """Run the load; the figures (see the module docstring) against their targets."""
    import tempfile

    with tempfile.TemporaryDirectory(prefix="tactar-bench-") as tmp:
        opts = dict(duration_s=duration_s, warmup_s=warmup_s, viewers=viewers, sensors=sensors,
                    cameras=cameras, rate_hz=rate_hz, uplink_hz=uplink_hz,
                    jpeg_quality=jpeg_quality, slow_viewer=slow_viewer,
                    slow_read_s=slow_read_s, switch_interval_s=switch_interval_s,
                    tracking_process=tracking_process,
                    calibration_dir=tmp)
        reference_us = machine_reference_us()  # before the load: how fast this machine is now
        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe()
        proc = ctx.Process(target=_server_process, args=(child, opts), daemon=False)
        proc.start()
        try:
            if not parent.poll(120):
                raise RuntimeError("benchmark server did not start")
            info = parent.recv()
            r = asyncio.run(_load(info["port"], info["token"], info["pid"], opts))
        finally:
            if proc.is_alive():
                parent.send("stop")
            proc.join(timeout=20)
            if proc.is_alive():
                proc.terminate()
    lat = r["arrow_latency_ms"]
    r["targets"] = {
        "arrow_latency_p50_ms": 3.0,
        "arrow_latency_p99_ms": 10.0,
        "p50_ratio": round(lat.get("p50", float("nan")) / 3.0, 3),
        "p99_ratio": round(lat.get("p99", float("nan")) / 10.0, 3),
    }
    r["load"] = {k: v for k, v in opts.items() if k != "calibration_dir"}
    r["cpu_count"] = os.cpu_count()
    r["loadavg_1min"] = round(os.getloadavg()[0], 2)  # other work on the machine
    rates, nan = r["viewer_rates_hz"], float("nan")
    figures = [
        Figure("sensor frame captured -> arrows received, p50", lat.get("p50", nan), 3.0, "ms"),
        Figure("sensor frame captured -> arrows received, p99", lat.get("p99", nan), 10.0, "ms"),
        Figure("uplink applied", r["uplink_applied_hz"], 119.0, "Hz", higher=True),
        Figure("fast viewer state rate", rates["state"], 59.0, "Hz", higher=True),
        Figure("largest send backlog of a fast client", r["max_pending"]["fast"], 2, "msgs"),
    ]
    notes = [
        f"transport only (packed -> received) p50 "
        f"{r['arrow_transport_ms'].get('p50', nan):.2f} ms; round trip p50 "
        f"{r['rtt_ms'].get('p50', nan):.2f} ms; slow client: {r['slow_client_dropped']} frames "
        f"dropped, backlog {r['max_pending']['slow']}; server CPU "
        f"{r['server_cpu_percent']:.0f}% of a core"
    ]
    slow = "1 slow" if slow_viewer else "none slow"
    return BenchResult(
        title=(
            f"server benchmark: 1 controller at {uplink_hz:g} Hz + {viewers} viewers ({slow}), "
            f"{sensors} tactile sensors and {cameras} cameras at {rate_hz:g} Hz, simulated arm; "
            f"{r['cpu_count']} cores, load average {r['loadavg_1min']}"
        ),
        figures=figures,
        notes=notes,
        data=r,
        reference_us=reference_us,
    )


if __name__ == "__main__":
    print_result(run(), as_json=True)
