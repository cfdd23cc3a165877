"""Benchmark of the WebXR page (issue 5) in headless Chromium with IWER.

Figures:
- per-frame JavaScript work: applying the newest server state to 2 sensors x 63 arrows +
  2 TCPs + the HUD (median <= 0.5 ms), measured in the real render loop of an emulated
  `immersive-ar` session fed with synthetic server messages, and once more as a tight
  loop of ``tactar.benchFrame()``;
- heap growth over the run after garbage collection (target: none);
- uplink: `xr_frame` messages per XR frame, sent by the page and received by the real
  server (target: exactly 1), sustained at the frame rate;
- the digital twin of a real simulated scene (the lift task: two arms and the cup): the
  JavaScript it adds per frame (apply of a kind-3 frame, target <= 0.3 ms) and the bytes a
  client receives for it at 60 Hz (target <= 50 KB/s).

Needs Debian's ``chromium`` on PATH, the Python ``playwright`` package and ``npm ci`` in
``web/``. The page is served with cross-origin isolation headers for the work phase so
``performance.now()`` has microsecond resolution.
"""

from __future__ import annotations

import functools
import http.server
import os
import shutil
import tempfile
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from tactar.bench._result import BenchResult
from tactar.bench._util import Figure, machine_reference_us
from tactar.errors import TactarError

WEB_DIR = Path(__file__).resolve().parents[2] / "web"
CHROMIUM_ARGS = (
    "--no-sandbox", "--disable-gpu", "--use-gl=swiftshader", "--enable-unsafe-swiftshader",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--no-first-run",
)
TARGET_WORK_MEDIAN_MS = 0.5
HEAP_GROWTH_TARGET_BYTES_PER_FRAME = 4.0
"""Retained bytes per applied frame after GC; one leaked object per frame is >= 16 bytes."""
HEAP_ROUNDS = 3
TWIN_TASK = "lift"
TARGET_TWIN_MS = 0.3
TARGET_TWIN_KB_S = 50.0
TWIN_HZ = 60.0
HEAP_ROUND_FRAMES = 20_000


class WebBenchUnavailable(TactarError):
    """Chromium, playwright or web/node_modules is missing."""


def _check_ready(web_dir: Path) -> str:
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        raise WebBenchUnavailable("chromium is not on PATH: apt-get install -y chromium")
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError as exc:
        raise WebBenchUnavailable("the playwright package is missing: pip install playwright"
                                  ) from exc
    if not (web_dir / "node_modules" / "three" / "build" / "three.module.js").is_file():
        raise WebBenchUnavailable(f"{web_dir}/node_modules is missing: run `npm ci` in {web_dir}")
    return chromium


class _IsolatedHandler(http.server.SimpleHTTPRequestHandler):
    """Static files with COOP/COEP so the page is cross-origin isolated (precise timers)."""

    def end_headers(self) -> None:
        self.send_header("Cross-Origin-Opener-Policy", "same-origin")
        self.send_header("Cross-Origin-Embedder-Policy", "require-corp")
        self.send_header("Cache-Control", "no-store")
        super().end_headers()

    def log_message(self, format: str, *args: object) -> None:
        pass


@contextmanager
def _static_server(web_dir: Path) -> Iterator[str]:
    handler = functools.partial(_IsolatedHandler, directory=str(web_dir))
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=httpd.serve_forever, name="web-bench-static", daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{httpd.server_address[1]}"
    finally:
        httpd.shutdown()
        httpd.server_close()


def _enter_ar(page, url: str) -> None:
    page.goto(url)
    page.wait_for_function("window.tactar && window.tactar.ready", timeout=30_000)
    page.wait_for_function("!document.getElementById('enter-ar').disabled", timeout=15_000)
    page.click("#enter-ar")
    page.wait_for_function("tactar.session().presenting && tactar.stats().xrFrames > 10",
                           timeout=20_000)


def _heap_after_gc(cdp) -> int:
    for _ in range(2):
        cdp.send("HeapProfiler.collectGarbage")
    return int(cdp.send("Runtime.getHeapUsage")["usedSize"])


_MICRO_JS = """(n) => {
  const out = new Float64Array(n);
  for (let i = 0; i < 200; i++) tactar.benchFrame();
  for (let i = 0; i < n; i++) out[i] = tactar.benchFrame();
  const a = Array.from(out).sort((x, y) => x - y);
  return {median: a[Math.floor(n / 2)], p99: a[Math.floor(0.99 * (n - 1))], max: a[n - 1]};
}"""


_RENDER_JS = """([mode, n]) => {
  tactar.setTwinMode(mode);
  const v = tactar.app.viewer, out = new Float64Array(n);
  for (let i = 0; i < 50; i++) v.render();
  for (let i = 0; i < n; i++) {
    const t0 = performance.now();
    v.render();
    out[i] = performance.now() - t0;
  }
  const a = Array.from(out).sort((x, y) => x - y);
  return {median: a[Math.floor(n / 2)], p99: a[Math.floor(0.99 * (n - 1))]};
}"""
"""JavaScript time of one three.js render of the scene (the twin drawn or off)."""

_MICRO_JS_NO_TWIN = """(n) => {
  const frames = tactar.benchTwinFrames(null);
  try { return (""" + _MICRO_JS + """)(n); } finally { tactar.benchTwinFrames(frames); }
}"""
"""The same loop with the twin's frames taken out of the feed (the twin stays drawn)."""


def _twin_traffic(task: str = TWIN_TASK, frames: int = 32) -> dict[str, Any] | None:
    """A real task scene's ``scene`` message and ``frames`` kind-3 frames, 1/60 s apart,
    exactly as the server sends them (None without the simulator)."""
    try:
        import tactar.sim as sim
        from tactar.server import protocol as p
        from tactar.sim.tasks import make_task
    except ImportError:
        return None
    import base64

    t = make_task(task, seed=0)
    robot = sim.SimRobot(t.scene())
    t.attach(robot)
    scene_json = p.to_json(p.scene_to_wire(robot.twin_scene()))
    out = []
    for k in range(frames):
        robot.step(1.0 / TWIN_HZ)
        out.append(p.pack_twin(robot.twin_poses(), t_send_ns=k, index=k))
    robot.close()
    frame_bytes = len(out[0])
    ws_header = 2 if frame_bytes < 126 else 4  # server -> client frames are not masked
    return {
        "task": task,
        "scene_json": scene_json,
        "frames_b64": [base64.b64encode(f).decode() for f in out],
        "scene_bytes": len(scene_json.encode()),
        "frame_bytes": frame_bytes,
        "kb_per_s_at_60hz": (frame_bytes + ws_header) * TWIN_HZ / 1000.0,
    }


def _work_phase(browser, base: str, duration_s: float, heap_round_frames: int,
                ) -> dict[str, object]:
    page = browser.new_page(viewport={"width": 960, "height": 640})
    try:
        _enter_ar(page, f"{base}/?emulate=quest3&offline=1")
        isolated = page.evaluate("crossOriginIsolated")
        page.evaluate("tactar.benchSetup({arms: ['left', 'right'], markers: 63})")
        cdp = page.context.new_cdp_session(page)
        page.wait_for_timeout(min(1000, 500 + 100 * duration_s))  # warm up: JIT, uploads
        page.evaluate("tactar.resetStats()")
        frames0 = page.evaluate("tactar.stats().xrFrames")
        heap0 = _heap_after_gc(cdp)
        t0 = time.monotonic()
        page.wait_for_timeout(duration_s * 1000)
        stats = page.evaluate("tactar.stats()")
        elapsed = time.monotonic() - t0
        heap1 = _heap_after_gc(cdp)
        frames = stats["xrFrames"] - frames0
        micro = page.evaluate(_MICRO_JS, 2000)
        # retained growth: many applies between two collections, after a warm-up round
        run = "(n) => { for (let i = 0; i < n; i++) tactar.benchFrame(); }"
        page.evaluate(run, heap_round_frames)
        per_frame = []
        for _ in range(HEAP_ROUNDS):
            before = _heap_after_gc(cdp)
            page.evaluate(run, heap_round_frames)
            per_frame.append((_heap_after_gc(cdp) - before) / heap_round_frames)
        per_frame.sort()
        arrows = page.evaluate("tactar.arrowCount()")
        errors = stats["loopErrors"]
        twin = _twin_traffic()
        if twin is not None:
            drawn = page.evaluate("([s, f]) => tactar.benchTwin(s, f)",
                                  [twin.pop("scene_json"), twin.pop("frames_b64")])
            with_twin = page.evaluate(_MICRO_JS, 2000)
            without = page.evaluate(_MICRO_JS_NO_TWIN, 2000)
            render_on = page.evaluate(_RENDER_JS, ["opaque", 1000])
            render_off = page.evaluate(_RENDER_JS, ["off", 1000])
            page.evaluate("tactar.setTwinMode(null)")
            twin.update(drawn=drawn, apply_with_twin_ms=with_twin, apply_without_twin_ms=without,
                        render_with_twin_ms=render_on, render_without_twin_ms=render_off,
                        twin_apply_ms=with_twin["median"] - without["median"],
                        twin_render_ms=render_on["median"] - render_off["median"])
            twin["twin_ms"] = twin["twin_apply_ms"] + twin["twin_render_ms"]
        return {
            "precise_timer": bool(isolated),
            "xr_frames": frames,
            "xr_fps": frames / elapsed,
            "arrows_drawn": arrows,
            "loop_errors": errors,
            "apply_in_loop_ms": stats["apply"],
            "frame_js_in_loop_ms": stats["work"],
            "apply_tight_loop_ms": micro,
            "heap_growth_in_loop_bytes": heap1 - heap0,
            "heap_growth_in_loop_bytes_per_frame": (heap1 - heap0) / max(1, frames),
            "heap_retained_bytes_per_frame": per_frame[len(per_frame) // 2],
            "heap_retained_rounds_bytes_per_frame": per_frame,
            "twin": twin,
        }
    finally:
        page.close()


def _still_rig():
    """One arm that holds where it is (used only when the simulator is unavailable)."""
    import numpy as np

    from tactar.geometry import Transform
    from tactar.robot import ArmState, Robot
    from tactar.server import Rig
    from tactar.tactile import load_profile

    class StillArm(Robot):
        def __init__(self) -> None:
            self.T = Transform(position=np.array([0.45, 0.0, 0.3]),
                               quat_wxyz=np.array([0.0, 1.0, 0.0, 0.0]))

        @property
        def arm_names(self) -> tuple[str, ...]:
            return ("main",)

        def connect(self) -> None: ...
        def close(self) -> None: ...

        def get_state(self, arm: str) -> ArmState:
            return ArmState(time_ns=time.monotonic_ns(), T_world_tcp=self.T)

        def set_tcp_target(self, arm: str, T_world_target: Transform) -> Transform | None:
            return None

        def set_gripper(self, arm: str, command: object) -> None: ...
        def hold(self, arm: str) -> None: ...

    return Rig(robot=StillArm(), wrench_profile=load_profile("ft-6axis"))


def _bench_rig():
    """The simulator's rig (arm + tactile pads, no rendered cameras: they need a GPU to be
    cheap) when it is available, else one still arm."""
    from tactar.server import ServeSettings, build_rig

    try:
        return build_rig(ServeSettings(sim=True, sim_cameras=False)), "sim (no cameras)"
    except (TactarError, ImportError):
        return _still_rig(), "still arm (tactar.sim unavailable)"


def _uplink_phase(browser, duration_s: float) -> dict[str, object]:
    from tactar.server import ServerThread, ServeSettings

    rig, rig_name = _bench_rig()
    with tempfile.TemporaryDirectory() as tmp:
        settings = ServeSettings(host="127.0.0.1", port=0, tls=False, token="web-bench-token",
                                 calibration_dir=Path(tmp) / "calibration",
                                 config_dir=Path(tmp) / "cfg", web_dir=WEB_DIR)
        with ServerThread(settings, rig=rig) as srv:
            page = browser.new_page(viewport={"width": 960, "height": 640})
            try:
                _enter_ar(page, f"{srv.url}/?emulate=quest3&token={srv.token}")
                page.wait_for_function("tactar.connection().role === 'control' && "
                                       "tactar.state() && tactar.state().echo", timeout=15_000)
                page.wait_for_timeout(500)
                read = ("[tactar.stats().xrFrames, tactar.connection().framesSent, "
                        "tactar.state().echo.seq, performance.now()]")
                f0, s0, e0, t0 = page.evaluate(read)
                page.wait_for_timeout(duration_s * 1000)
                f1, s1, e1, t1 = page.evaluate(read)
                hz = page.evaluate("tactar.connection().uplinkHz")
                skipped = page.evaluate("tactar.connection().framesSkipped")
            finally:
                page.close()
    frames = f1 - f0
    dt_s = (t1 - t0) / 1000
    return {
        "rig": rig_name,
        "xr_frames": frames,
        "xr_fps": frames / dt_s,
        "sent_per_frame": (s1 - s0) / max(1, frames),
        "server_received_per_frame": (e1 - e0) / max(1, frames),
        "uplink_hz": hz,
        "frames_not_sent": skipped,
    }


def run(*, duration_s: float = 5.0, uplink: bool = True,
        heap_round_frames: int = HEAP_ROUND_FRAMES, web_dir: Path = WEB_DIR,
        browser=None) -> BenchResult:
    """Measure the WebXR page figures.

    ``duration_s``: length of each measured run (render loop, uplink);
    ``heap_round_frames``: applies between two garbage collections per heap round;
    ``browser``: a Playwright (sync) Chromium browser to reuse; by default one is launched.
    """
    chromium = _check_ready(web_dir)
    reference_us = machine_reference_us()  # before the load: how fast this machine is now
    results: dict[str, Any] = {}

    def measure(b) -> None:
        with _static_server(web_dir) as base:
            results["work"] = _work_phase(b, base, duration_s, heap_round_frames)
        if uplink:
            results["uplink"] = _uplink_phase(b, duration_s)

    if browser is not None:
        measure(browser)
    else:
        from playwright.sync_api import sync_playwright

        with sync_playwright() as p:
            b = p.chromium.launch(executable_path=chromium, args=list(CHROMIUM_ARGS))
            try:
                measure(b)
            finally:
                b.close()
    work = results["work"]

    loop = work["apply_in_loop_ms"]
    figures = [
        Figure("per-frame apply (2x63 arrows + 2 TCPs + HUD), median", loop["median"],
               TARGET_WORK_MEDIAN_MS, "ms"),
        Figure("per-frame JS incl. XR input + uplink, median",
               work["frame_js_in_loop_ms"]["median"], TARGET_WORK_MEDIAN_MS, "ms"),
        Figure("apply, tight loop of benchFrame(), median", work["apply_tight_loop_ms"]["median"],
               TARGET_WORK_MEDIAN_MS, "ms"),
        Figure(f"heap retained per applied frame (GC, {heap_round_frames} frames)",
               work["heap_retained_bytes_per_frame"], HEAP_GROWTH_TARGET_BYTES_PER_FRAME, "B"),
    ]
    twin = work.get("twin")
    if twin is not None:
        figures += [
            Figure(f"twin JS per frame, apply + render ({twin['task']}: "
                   f"{twin['drawn']['bodies']} bodies, {twin['drawn']['elements']} elements), "
                   "median", twin["twin_ms"], TARGET_TWIN_MS, "ms"),
            Figure("twin downlink per client at 60 Hz", twin["kb_per_s_at_60hz"],
                   TARGET_TWIN_KB_S, "KB/s"),
        ]
    notes = [
        f"per-frame apply p99 {loop['p99']:.3f} ms, whole frame JS p99 "
        f"{work['frame_js_in_loop_ms']['p99']:.3f} ms, arrows drawn {work['arrows_drawn']}",
        f"heap after GC over the {work['xr_frames']}-frame render run: "
        f"{work['heap_growth_in_loop_bytes'] / 1024:+.1f} KiB (three.js / IWER / JIT warm-up)",
    ]
    if twin is not None:
        notes.append(
            f"twin: apply median {twin['apply_with_twin_ms']['median']:.3f} ms with its frames, "
            f"{twin['apply_without_twin_ms']['median']:.3f} ms without; three.js render "
            f"{twin['render_with_twin_ms']['median']:.3f} ms drawn, "
            f"{twin['render_without_twin_ms']['median']:.3f} ms off; {twin['frame_bytes']} B "
            f"per frame, scene message {twin['scene_bytes'] / 1024:.1f} KiB once per connection")
    if uplink:
        up = results["uplink"]
        for label, key in (("uplink msgs sent by the page per XR frame", "sent_per_frame"),
                           ("uplink msgs received by the server per XR frame",
                            "server_received_per_frame")):
            figures.append(Figure(label, up[key], 1.0, "msg", within=0.02))
        notes.append(f"uplink sustained at {up['uplink_hz']:.1f} msg/s for {up['xr_fps']:.1f} XR "
                     f"frames/s (rig: {up['rig']})")
    results["cpu_count"] = os.cpu_count()
    return BenchResult(
        title=(
            f"web page benchmark: WebXR page in headless Chromium, {duration_s:g} s per run "
            f"({work['xr_frames']} XR frames at {work['xr_fps']:.0f} fps; timer "
            f"{'precise' if work['precise_timer'] else 'coarse'}); {os.cpu_count()} cores"
        ),
        figures=figures,
        notes=notes,
        data=results,
        reference_us=reference_us,
    )
