"""Simulated cameras (wrist, external) as :class:`tactar.camera.FrameSource` objects."""

from __future__ import annotations

import logging
import threading

import mujoco
import numpy as np

from tactar.camera import Frame, FrameSource
from tactar.sim._robot import SimRobot

log = logging.getLogger("tactar.sim")


class SimCamera(FrameSource):
    """Offscreen renders of a MuJoCo camera at ``fps`` simulated frames per second.

    Frames are rendered by whoever advances the simulation (``step()`` or the real-time
    thread), so their ``time_ns`` is the simulated capture time. :meth:`read` returns the
    newest frame not returned yet; it waits up to ``timeout_s`` while the robot runs in real
    time, and renders on the spot in synchronous mode. An OpenGL context belongs to the
    thread that created it: open cameras before :meth:`SimRobot.start` (they then render on
    the real-time thread and are freed there when it stops). Needs an OpenGL backend:
    ``MUJOCO_GL=egl`` (GPU or Mesa) or ``MUJOCO_GL=osmesa`` headless.

    Args:
        robot: the simulated robot.
        camera: camera name in the scene (``"main/wrist"``, ``"external"``).
        width, height: image size in px.
        fps: simulated frame rate.
    """

    def __init__(
        self,
        robot: SimRobot,
        camera: str,
        *,
        width: int = 320,
        height: int = 240,
        fps: float = 10.0,
        timeout_s: float = 1.0,
    ) -> None:
        try:
            robot.model.camera(camera)
        except KeyError:
            names = [robot.model.camera(i).name for i in range(robot.model.ncam)]
            raise KeyError(f"no camera {camera!r} in the scene; cameras: {names}") from None
        self.name = camera
        self._robot = robot
        self._size = (height, width)
        self._period_ns = round(1e9 / fps)
        self._timeout_s = timeout_s
        self._renderer: mujoco.Renderer | None = None
        self._owner = threading.get_ident()  # the thread whose GL context renders
        self._release_requested = False
        self._thread_warned = False
        self._next_ns = 0
        self._latest: Frame | None = None
        self._returned = -1
        self._count = 0
        self._cond = threading.Condition()
        self._open = False

    @property
    def frame_count(self) -> int:
        return self._count

    def open(self) -> None:
        if self._open:
            return
        self._open = True
        self._next_ns = self._robot.time_ns
        self._robot.add_tick_callback(self._on_tick)

    def close(self) -> None:
        if not self._open:
            return
        if self._renderer is not None and self._owner != threading.get_ident():
            # the GL context is bound to the real-time thread: free it there
            with self._cond:
                self._release_requested = True
                self._cond.wait_for(lambda: self._renderer is None, timeout=2.0)
        self._open = False
        self._robot.remove_tick_callback(self._on_tick)
        self._release()

    def _release(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def read(self) -> Frame | None:
        if not self._open:
            raise RuntimeError(f"camera {self.name} is not open; call open() or use `with`")
        with self._cond:
            if self._latest is None or self._latest.index == self._returned:
                if self._robot.running:
                    self._cond.wait_for(
                        lambda: self._latest is not None and self._latest.index != self._returned,
                        timeout=self._timeout_s,
                    )
                else:
                    with self._robot.lock:
                        self._render_now()
            frame = self._latest
            if frame is not None:
                self._returned = frame.index
            return frame

    def _on_tick(self, robot: SimRobot) -> None:
        if self._release_requested:
            with self._cond:
                self._release()
                self._release_requested = False
                self._cond.notify_all()
            return
        if robot.time_ns >= self._next_ns:
            self._next_ns += self._period_ns
            if self._next_ns <= robot.time_ns:  # far behind: skip instead of bursting
                self._next_ns = robot.time_ns + self._period_ns
            with self._cond:
                self._render_now()
                self._cond.notify_all()

    def _render_now(self) -> None:
        if self._renderer is not None and self._owner != threading.get_ident():
            if not self._thread_warned:  # its GL context is bound to another thread
                self._thread_warned = True
                log.error(
                    "camera %s was first rendered on another thread and cannot render on "
                    "this one; open cameras before SimRobot.start() or reopen them",
                    self.name,
                )
            return
        if self._renderer is None:
            h, w = self._size
            try:
                self._renderer = mujoco.Renderer(self._robot.model, h, w)
                self._owner = threading.get_ident()
                if self._robot.running and threading.current_thread().name == "tactar-sim":
                    self._robot.add_thread_exit_callback(self._release)
            except Exception as exc:  # no usable OpenGL backend
                raise RuntimeError(
                    f"cannot render camera {self.name}: {exc}. Headless, set MUJOCO_GL=egl "
                    "(or MUJOCO_GL=osmesa) before mujoco is first imported"
                ) from exc
        self._renderer.update_scene(self._robot.data, self.name)
        rgb = self._renderer.render()
        bgr = np.ascontiguousarray(rgb[:, :, ::-1])
        self._latest = Frame(image=bgr, time_ns=self._robot.time_ns, index=self._count)
        self._count += 1
