"""Live-loop benchmark: ``tactar serve`` as a user starts it, under many clients, one hostile.

The server is the real command in its own process with the default simulated rig of a task
(wrist camera and both tactile pads on every arm). Around it, each in its own process so
that none of them can starve another:

* a controller sending ``xr_frame`` at ``uplink_hz`` with the grip held, moving every arm
  slowly on a circle (like an operator, it presses the grip again when the clutch drops);
* ``watchers - 1`` watchers that read everything, and one that never reads a byte;
* a health poller (``/api/health`` at 20 Hz) and a state poller (``/api/state`` at 4 Hz);
* after the main window, a tokenless client flooding pings at ``flood_hz``.

Figures: control-loop deaths and stalls, clutch drops and their reasons (every deadman
hold is spurious: the controller never stops sending), the state rate of every reading
watcher, the server's frame-arrived -> command lag, simulated vs wall time, health
latency, the controller frames lost during the flood, and when the non-reader was dropped.
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import json
import math
import multiprocessing as mp
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tactar.bench._result import BenchResult
from tactar.bench._util import Figure, machine_reference_us, process_cpu_seconds
from tactar.server.protocol import SCHEMA_VERSION as SCHEMA

_TOKEN = "bench-live-token-0"


@dataclass(frozen=True)
class LiveLoad:
    """What the benchmark runs (defaults: the figures of issue 10)."""

    task: str = "wipe"
    seconds: float = 60.0
    watchers: int = 20
    """Watching clients, one of which never reads."""
    uplink_hz: float = 120.0
    flood_hz: float = 10_000.0
    flood_s: float = 10.0
    warmup_s: float = 4.0
    config: str | None = None
    """A ``tactar serve --config`` TOML file for the server (default: none, the defaults)."""


# ----------------------------------------------------------------- client processes


def _hands(arms: list[dict[str, Any]], t: float, grip: bool) -> dict[str, Any]:
    hands = {}
    for k, arm in enumerate(arms):
        w = 0.8 + 0.2 * k
        x0 = 0.0 if len(arms) == 1 else (-0.2 if arm["hand"] == "left" else 0.2)
        hands[arm["hand"]] = {
            "tracked": True,
            "position": [x0 + 0.03 * math.cos(w * t), 1.0 + 0.02 * math.sin(w * t),
                         -0.3 + 0.02 * math.sin(0.5 * w * t)],
            "quaternion_xyzw": [0.0, 0.0, 0.0, 1.0],
            "trigger": 0.2,
            "grip": 1.0 if grip else 0.0,
            "buttons": {"grip": grip},
        }
    return hands


async def _controller(url: str, t0: float, load: dict[str, Any]) -> dict[str, Any]:
    from websockets.asyncio.client import connect

    end = t0 + load["warmup_s"] + load["seconds"] + load["flood_s"]
    main_end = t0 + load["warmup_s"] + load["seconds"]
    stats: dict[str, Any] = {"sent": 0, "drops": [], "rtt_ms": [], "rtt_flood_ms": [],
                             "states": 0, "engaged_states": 0}
    async with connect(url, max_size=2**24, max_queue=None) as ws:
        await ws.send(json.dumps({"type": "hello", "schema": SCHEMA,
                                  "client": "bench-controller"}))
        welcome = json.loads(await ws.recv())
        arms = welcome["arms"]
        engaged = {a["name"]: False for a in arms}
        regrip_until = {"seq": -1}
        seq = 0

        async def reader() -> None:
            async for raw in ws:
                if isinstance(raw, bytes):
                    continue
                msg = json.loads(raw)
                if msg.get("type") != "state":
                    continue
                now = time.monotonic()
                measuring = now >= t0 + load["warmup_s"]
                for name, a in msg["arms"].items():
                    if engaged[name] and not a["engaged"] and measuring:
                        stats["drops"].append({"t_s": round(now - t0, 3), "arm": name,
                                               "fault": a["fault"]})
                    if not a["engaged"] and engaged[name]:
                        regrip_until["seq"] = seq + 6  # let go of the grip, press again
                    engaged[name] = a["engaged"]
                if measuring:
                    stats["states"] += 1
                    stats["engaged_states"] += all(a["engaged"] for a in msg["arms"].values())
                    echo = msg.get("echo")
                    if echo:
                        rtt = time.monotonic_ns() / 1e6 - echo["t_client_ms"]
                        stats["rtt_ms" if now < main_end else "rtt_flood_ms"].append(rtt)

        task = asyncio.create_task(reader())
        period = 1.0 / load["uplink_hz"]
        next_t = time.monotonic()
        while time.monotonic() < end:
            t = time.monotonic() - t0
            grip = seq > 3 and seq > regrip_until["seq"]
            frame = {"type": "xr_frame", "seq": seq, "t_client_ms": time.monotonic_ns() / 1e6,
                     "hands": _hands(arms, t, grip)}
            await ws.send(json.dumps(frame))
            seq += 1
            stats["sent"] += 1
            next_t += period
            delay = next_t - time.monotonic()
            if delay > 0:
                await asyncio.sleep(delay)
            elif delay < -0.1:
                next_t = time.monotonic()
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
    return stats


async def _watchers(url: str, t0: float, load: dict[str, Any], n: int) -> list[int]:
    from websockets.asyncio.client import connect

    start, end = t0 + load["warmup_s"], t0 + load["warmup_s"] + load["seconds"]
    counts = [0] * n

    async def one(i: int) -> None:
        async with connect(url, max_size=2**24, max_queue=64) as ws:
            await ws.send(json.dumps({"type": "hello", "schema": SCHEMA,
                                  "client": f"watcher{i}",
                                      "want_control": False}))
            while (left := end - time.monotonic()) > 0:
                try:
                    raw = await asyncio.wait_for(ws.recv(), timeout=max(0.01, left))
                except TimeoutError:
                    break
                if (isinstance(raw, str) and raw.startswith('{"type":"state"')
                        and start <= time.monotonic() < end):
                    counts[i] += 1

    await asyncio.gather(*(one(i) for i in range(n)))
    return counts


async def _flood(url: str, t0: float, load: dict[str, Any]) -> dict[str, Any]:
    from websockets.asyncio.client import connect
    from websockets.exceptions import ConnectionClosed

    start = t0 + load["warmup_s"] + load["seconds"]
    await asyncio.sleep(max(0.0, start - time.monotonic()))
    end = start + load["flood_s"]
    sent = 0
    period = 1.0 / load["flood_hz"]
    async with connect(url, max_size=2**24, max_queue=16) as ws:  # no token
        await ws.send(json.dumps({"type": "hello", "schema": SCHEMA,
                                  "client": "flooder",
                                  "want_control": False}))
        ping = json.dumps({"type": "ping", "t_client_ms": 1.0})
        pongs = {"n": 0}

        async def drain() -> None:  # it reads: it is hostile, not stuck
            async for raw in ws:
                pongs["n"] += isinstance(raw, str) and raw.startswith('{"type":"pong"')

        reader = asyncio.create_task(drain())
        next_t = time.monotonic()
        closed: dict[str, Any] = {}
        try:
            while time.monotonic() < end:
                for _ in range(50):
                    await ws.send(ping)
                    sent += 1
                next_t += 50 * period
                await asyncio.sleep(max(0.0, next_t - time.monotonic()))
        except ConnectionClosed as exc:  # the server disconnects a client that keeps flooding
            closed = {"closed_after_s": round(time.monotonic() - start, 2),
                      "close_code": exc.rcvd.code if exc.rcvd else None}
        reader.cancel()
    elapsed = min(load["flood_s"], time.monotonic() - start)
    return {"sent": sent, "rate_hz": round(sent / max(elapsed, 1e-3), 1), "pongs": pongs["n"],
            **closed}


def _client_process(role: str, url: str, t0: float, load: dict[str, Any], n: int,
                    conn: Any) -> None:
    try:
        if role == "controller":
            result: Any = asyncio.run(_controller(url, t0, load))
        elif role == "watchers":
            result = asyncio.run(_watchers(url, t0, load, n))
        else:
            result = asyncio.run(_flood(url, t0, load))
        conn.send({"ok": result})
    except Exception as exc:  # reported in the figures, not a traceback in the middle
        conn.send({"error": f"{type(exc).__name__}: {exc}"})


# ---------------------------------------------------------------------- helpers


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _never_reading_client(port: int) -> socket.socket:
    """A WebSocket client that sends hello and then never reads a byte."""
    sock = socket.create_connection(("127.0.0.1", port))
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    key = base64.b64encode(os.urandom(16)).decode()
    sock.sendall(
        f"GET /ws HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
        f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
        "Sec-WebSocket-Version: 13\r\n\r\n".encode()
    )
    buf = b""
    while b"\r\n\r\n" not in buf:
        buf += sock.recv(1)  # the handshake reply only, byte by byte
    payload = json.dumps({"type": "hello", "schema": SCHEMA,
                                  "client": "never-reads",
                          "want_control": False}).encode()
    mask = os.urandom(4)
    masked = bytes(b ^ mask[i % 4] for i, b in enumerate(payload))
    sock.sendall(bytes([0x81, 0x80 | len(payload)]) + mask + masked)
    return sock


def _pct(values: list[float]) -> dict[str, float]:
    if not values:
        return {"n": 0}
    a = np.asarray(values, dtype=np.float64)
    p50, p99 = np.percentile(a, [50, 99])
    return {"n": int(a.size), "p50": round(float(p50), 3), "p99": round(float(p99), 3),
            "max": round(float(a.max()), 3)}


@dataclass
class _Polls:
    health_ms: list[float] = field(default_factory=list)
    health_failures: int = 0
    state_failures: int = 0
    health_ms_flood: list[float] = field(default_factory=list)
    sim: list[tuple[float, int]] = field(default_factory=list)
    states: list[dict[str, Any]] = field(default_factory=list)
    never_reader_seen: bool = False
    never_reader_gone_s: float | None = None


def _poll(base: str, t0: float, load: LiveLoad, polls: _Polls, stop: threading.Event,
          never_reader_since: float) -> None:
    import httpx

    start = t0 + load.warmup_s
    main_end = start + load.seconds
    next_state = time.monotonic()
    with httpx.Client(base_url=base, timeout=5.0) as http:
        while not stop.wait(0.05):
            now = time.monotonic()
            a = time.perf_counter()
            try:
                ok = http.get("/api/health").status_code == 200
            except httpx.HTTPError:
                ok = False
            ms = (time.perf_counter() - a) * 1e3
            if now >= start:
                (polls.health_ms if now < main_end else polls.health_ms_flood).append(ms)
                polls.health_failures += not ok
            if now < next_state:
                continue
            next_state = now + 0.25
            with contextlib.suppress(httpx.HTTPError, ValueError):
                reply = http.get("/api/state")
                if reply.status_code != 200:
                    polls.state_failures += 1
                    continue
                st = reply.json()
                polls.states.append({"t": now, **st})
                arm = next(iter(st["arms"].values()), None)
                if arm is not None and "time_ns" in arm:  # older servers do not say it
                    polls.sim.append((now, int(arm["time_ns"])))
                labels = {c["client"] for c in st["clients"]}
                if "never-reads" in labels:
                    polls.never_reader_seen = True
                elif polls.never_reader_seen and polls.never_reader_gone_s is None:
                    polls.never_reader_gone_s = round(now - never_reader_since, 2)


# ------------------------------------------------------------------------ the run


def run(load: LiveLoad | None = None) -> BenchResult:
    """Run the load against a fresh ``tactar serve``; the figures against their targets."""
    load = load or LiveLoad()
    reference_us = machine_reference_us()
    port = _free_port()
    base = f"http://127.0.0.1:{port}"
    url = f"ws://127.0.0.1:{port}/ws"
    with tempfile.TemporaryDirectory(prefix="tactar-bench-live-") as tmp:
        env = dict(os.environ, XDG_CONFIG_HOME=tmp)
        cmd = [sys.executable, "-m", "tactar", "serve", "--no-tls", "--host", "127.0.0.1",
               "--port", str(port), "--token", _TOKEN, "--task", load.task,
               "--record-dir", str(Path(tmp) / "recordings"), "--no-qr"]
        if load.config is not None:
            cmd += ["--config", str(Path(load.config).resolve())]
        log_path = Path(tmp) / "serve.log"
        with open(log_path, "w") as log_file:
            server = subprocess.Popen(cmd, cwd=tmp, env=env, stdout=log_file,
                                      stderr=subprocess.STDOUT)
            try:
                figures = _drive(server, base, url, load)
            finally:
                server.terminate()
                try:
                    server.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    server.kill()
        figures["server_exit_code"] = server.returncode
        figures["server_log_tail"] = log_path.read_text()[-1500:]
    figures["load"] = asdict(load)
    figures["cpu_count"] = os.cpu_count()
    figures["targets"] = TARGETS
    return _result(figures, load, reference_us)


TARGETS = {
    "control_deaths": 0,
    "spurious_deadman_holds": 0,
    "min_watcher_state_hz": 55.0,
    "frame_to_command_p99_ms": 20.0,
    "sim_time_error_percent": 5.0,
    "health_p99_ms": 50.0,
    "flood_controller_frames_lost": 0,
    "never_reader_dropped_s": 10.0,
}


def _wait_ready(server: subprocess.Popen[bytes], base: str) -> None:
    import httpx

    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        if server.poll() is not None:
            raise RuntimeError(f"tactar serve exited with {server.returncode} before it was ready")
        with contextlib.suppress(httpx.HTTPError):
            if httpx.get(f"{base}/api/health", timeout=2).status_code == 200:
                return
        time.sleep(0.2)
    raise RuntimeError("tactar serve was not ready within 120 s")


def _drive(server: subprocess.Popen[bytes], base: str, url: str,
           load: LiveLoad) -> dict[str, Any]:
    _wait_ready(server, base)
    ctx = mp.get_context("spawn")
    t0 = time.monotonic() + 3.0  # the client processes need a moment to start
    opts = asdict(load)
    procs = []
    for role, target_url, n in (("controller", f"{url}?token={_TOKEN}", 1),
                                ("watchers", url, load.watchers - 1),
                                ("flood", url, 1)):
        parent, child = ctx.Pipe(duplex=False)
        proc = ctx.Process(target=_client_process, args=(role, target_url, t0, opts, n, child),
                           daemon=True)
        proc.start()
        procs.append((role, proc, parent))
    time.sleep(max(0.0, t0 - time.monotonic()))
    never_reader = _never_reading_client(int(base.rsplit(":", 1)[1]))
    never_reader_since = time.monotonic()
    polls = _Polls()
    stop = threading.Event()
    poller = threading.Thread(target=_poll, args=(base, t0, load, polls, stop,
                                                  never_reader_since), daemon=True)
    poller.start()
    time.sleep(max(0.0, t0 + load.warmup_s - time.monotonic()))
    cpu0, wall0 = process_cpu_seconds(server.pid), time.monotonic()
    time.sleep(max(0.0, t0 + load.warmup_s + load.seconds - time.monotonic()))
    cpu1, wall1 = process_cpu_seconds(server.pid), time.monotonic()
    results: dict[str, Any] = {}
    for role, proc, parent in procs:
        timeout = load.flood_s + 60
        results[role] = parent.recv() if parent.poll(timeout) else {"error": "no result"}
        proc.join(timeout=10)
    stop.set()
    poller.join(timeout=10)
    never_reader.close()
    return _figures(results, polls, load, wall1 - wall0, cpu1 - cpu0)


def _figures(results: dict[str, Any], polls: _Polls, load: LiveLoad, wall_s: float,
             cpu_s: float) -> dict[str, Any]:
    errors = {role: r["error"] for role, r in results.items() if "error" in r}
    ctrl = results["controller"].get("ok", {})
    counts = results["watchers"].get("ok", [])
    flood = results["flood"].get("ok", {})
    start = polls.states[0]["t"] if polls.states else 0.0
    main = [s for s in polls.states if s["t"] <= start + load.seconds + 1e-3]
    last = polls.states[-1] if polls.states else {}
    control = last.get("control", {})
    deaths = sum(1 for s in polls.states if not s.get("control", {}).get("alive", True))
    drops = ctrl.get("drops", [])
    main_end_t = load.warmup_s + load.seconds
    drops_main = [d for d in drops if d["t_s"] < main_end_t]
    drops_flood = [d for d in drops if d["t_s"] >= main_end_t]
    deadman = [d for d in drops if d["fault"].startswith("deadman")]
    sim = [p for p in polls.sim if p[0] <= start + load.seconds]
    sim_ratio = float("nan")
    if len(sim) >= 2:
        sim_ratio = (sim[-1][1] - sim[0][1]) * 1e-9 / (sim[-1][0] - sim[0][0])
    controller_client = {}
    before_flood = {}
    for s in polls.states:
        for c in s["clients"]:
            if c["client"] == "bench-controller":
                controller_client = c
                if s in main:
                    before_flood = c
    lost_in_flood = (controller_client.get("uplink_dropped", 0)
                     - before_flood.get("uplink_dropped", 0))
    if "uplink_dropped" not in controller_client and polls.states:  # an older server
        lost_in_flood = polls.states[-1].get("uplink_overflow", 0) - next(
            (s.get("uplink_overflow", 0) for s in reversed(main)), 0)
    flooder: dict[str, Any] = next((c for s in reversed(polls.states) for c in s["clients"]
                    if c["client"] == "flooder"), {})
    rates = [round(c / load.seconds, 1) for c in counts]
    return {
        "client_errors": errors,
        "control_deaths": deaths + control.get("loop_errors", 0) + control.get("tick_errors", 0),
        "control_stalls": control.get("stalls"),
        "longest_stall_s": control.get("longest_stall_s"),
        "clutch_drops": len(drops_main),
        "clutch_drops_in_flood": len(drops_flood),
        "drop_faults": sorted({d["fault"] for d in drops}),
        "spurious_deadman_holds": len(deadman),
        "engaged_fraction": round(ctrl.get("engaged_states", 0) / max(1, ctrl.get("states", 1)), 4),
        "controller_frames_sent": ctrl.get("sent"),
        "frame_to_command_ms": control.get("frame_lag_ms", {}),
        "echo_round_trip_ms": _pct(ctrl.get("rtt_ms", [])),
        "echo_round_trip_in_flood_ms": _pct(ctrl.get("rtt_flood_ms", [])),
        "watcher_state_hz": {"min": min(rates, default=0.0), "max": max(rates, default=0.0),
                             "n": len(rates)},
        "sim_time_per_wall_time": round(sim_ratio, 4),
        "sim_time_error_percent": round(abs(1.0 - sim_ratio) * 100, 2),
        "health_ms": _pct(polls.health_ms),
        "health_in_flood_ms": _pct(polls.health_ms_flood),
        "health_failures": polls.health_failures,
        "state_failures": polls.state_failures,
        "flood": {**flood, "throttled_s": flooder.get("uplink_throttled_s"),
                  "flooder_dropped": flooder.get("uplink_dropped")},
        "flood_controller_frames_lost": lost_in_flood,
        "never_reader_dropped_s": polls.never_reader_gone_s,
        "server_cpu_percent": round(100 * cpu_s / wall_s, 1),
        "server_errors": last.get("errors", {}),
    }


def _figure_table(r: dict[str, Any]) -> list[Figure]:
    """The figures against their targets."""
    never = r["never_reader_dropped_s"]
    return [
        Figure("control-loop deaths", r["control_deaths"], 0, ""),
        Figure("spurious deadman holds", r["spurious_deadman_holds"], 0, ""),
        Figure("state rate of the slowest reading watcher", r["watcher_state_hz"]["min"], 55.0,
               "Hz", higher=True),
        Figure("controller frame arrived -> command, p99",
               r["frame_to_command_ms"].get("p99", float("nan")), 20.0, "ms"),
        Figure("simulated time vs wall time, error", r["sim_time_error_percent"], 5.0, "%"),
        Figure("/api/health p99", r["health_ms"].get("p99", float("nan")), 50.0, "ms"),
        Figure("controller frames lost in the ping flood", r["flood_controller_frames_lost"], 0,
               ""),
        Figure("client that never reads dropped after",
               float("inf") if never is None else never, 10.0, "s"),
    ]


def _result(r: dict[str, Any], load: LiveLoad, reference_us: float) -> BenchResult:
    flood = r["flood"]
    notes = [
        f"clutch drops {r['clutch_drops']} (+{r['clutch_drops_in_flood']} in the flood) "
        f"{r['drop_faults']}; engaged {100 * r['engaged_fraction']:.1f}% of states; "
        f"control stalls {r['control_stalls']}; echo round trip p50/p99 "
        f"{r['echo_round_trip_ms'].get('p50')}/{r['echo_round_trip_ms'].get('p99')} ms; "
        f"flood sent {flood.get('rate_hz')} msg/s"
        + (f" until disconnected (code {flood['close_code']}) after "
           f"{flood['closed_after_s']} s" if "closed_after_s" in flood else "")
        + f"; server CPU {r['server_cpu_percent']:.0f}% of a core"
    ]
    if r["client_errors"]:
        notes.append(f"client errors: {r['client_errors']}")
    return BenchResult(
        title=(
            f"live-loop benchmark: tactar serve --task {load.task} (wrist camera + both pads per "
            f"arm), 1 controller at {load.uplink_hz:g} Hz + {load.watchers} watchers (1 never "
            f"reads) for {load.seconds:g} s, then a {load.flood_hz:g} Hz ping flood for "
            f"{load.flood_s:g} s; {r['cpu_count']} cores"
        ),
        figures=_figure_table(r),
        notes=notes,
        data=r,
        reference_us=reference_us,
    )
