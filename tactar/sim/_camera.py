"""Simulated cameras (wrist, external) as :class:`tactar.camera.FrameSource` objects."""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import NDArray

from tactar.camera import Frame, FrameSource
from tactar.sim._robot import SimRobot

log = logging.getLogger("tactar.sim")


_ORPHANED_RENDERERS: list[mujoco.Renderer] = []
"""Renderers of cameras closed off their render thread: freeing them there fails (EGL)."""


@dataclass(frozen=True)
class _Pose:
    """What a render needs of the simulation state at one instant (copied under the lock)."""

    time_ns: int
    index: int
    qpos: NDArray[np.float64]
    mocap_pos: NDArray[np.float64]
    mocap_quat: NDArray[np.float64]


class SimCamera(FrameSource):
    """Offscreen renders of a MuJoCo camera at ``fps`` simulated frames per second.

    The simulation only *copies* its state (joint positions and mocap poses, a few
    microseconds) when a frame is due; the frame is rendered by whoever reads it, on the
    reader's thread, from that copy and outside the robot lock. So a slow renderer (tens
    of milliseconds on a CPU) never holds up physics or control, frames nobody reads cost
    nothing, and ``time_ns`` is still the simulated capture time. :meth:`read` returns the
    newest frame not returned yet; it waits up to ``timeout_s`` while the robot runs in real
    time, and takes a copy on the spot in synchronous mode.

    The OpenGL context belongs to the thread that first reads: open, read and close a
    camera on one thread. Needs an OpenGL backend: ``MUJOCO_GL=egl`` (GPU or Mesa) or
    ``MUJOCO_GL=osmesa`` headless.

    Args:
        robot: the simulated robot.
        camera: camera name in the scene (``"main/wrist"``, ``"external"``).
        width, height: image size in px.
        fps: simulated frame rate.
        timeout_s: how long :meth:`read` waits for a frame of the running simulation.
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
        self._render_data: mujoco.MjData | None = None
        self._owner: int | None = None  # the thread whose GL context renders
        self._next_ns = 0
        self._pose: _Pose | None = None
        self._returned = -1
        self._count = 0
        self._cond = threading.Condition()
        self._open = False

    @property
    def frame_count(self) -> int:
        """Frames the simulation has captured so far (read or not)."""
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
        self._open = False
        self._robot.remove_tick_callback(self._on_tick)
        if self._renderer is not None:
            if self._owner == threading.get_ident():
                self._renderer.close()
            else:  # its GL context is current on another thread, which alone can free it
                log.debug("camera %s closed off its render thread; its context is kept",
                          self.name)
                _ORPHANED_RENDERERS.append(self._renderer)  # never freed from here
            self._renderer = None

    def read(self) -> Frame | None:
        if not self._open:
            raise RuntimeError(f"camera {self.name} is not open; call open() or use `with`")
        with self._cond:
            if self._pose is None or self._pose.index == self._returned:
                if self._robot.running:
                    self._cond.wait_for(
                        lambda: self._pose is not None and self._pose.index != self._returned,
                        timeout=self._timeout_s,
                    )
                else:
                    with self._robot.lock:
                        self._capture()
            pose = self._pose
            if pose is None or pose.index == self._returned:
                return None
            self._returned = pose.index
        return Frame(image=self._render(pose), time_ns=pose.time_ns, index=pose.index)

    def _on_tick(self, robot: SimRobot) -> None:
        if robot.time_ns < self._next_ns:
            return
        self._next_ns += self._period_ns
        if self._next_ns <= robot.time_ns:  # far behind: skip instead of bursting
            self._next_ns = robot.time_ns + self._period_ns
        with self._cond:
            self._capture()
            self._cond.notify_all()

    def _capture(self) -> None:
        """Copy the state a render needs (call with the robot lock held)."""
        d = self._robot.data
        self._pose = _Pose(self._robot.time_ns, self._count, d.qpos.copy(),
                           d.mocap_pos.copy(), d.mocap_quat.copy())
        self._count += 1

    def _render(self, pose: _Pose) -> NDArray[np.uint8]:
        """Render ``pose`` on this thread, from this camera's own MjData."""
        model = self._robot.model
        if self._renderer is not None and self._owner != threading.get_ident():
            raise RuntimeError(
                f"camera {self.name} renders on the thread that first read it; "
                "read it from one thread (or reopen it)"
            )
        if self._renderer is None:
            h, w = self._size
            try:
                self._renderer = mujoco.Renderer(model, h, w)
            except Exception as exc:  # no usable OpenGL backend
                raise RuntimeError(
                    f"cannot render camera {self.name}: {exc}. Headless, set MUJOCO_GL=egl "
                    "(or MUJOCO_GL=osmesa) before mujoco is first imported"
                ) from exc
            self._owner = threading.get_ident()
            self._render_data = mujoco.MjData(model)
        d = self._render_data
        assert d is not None
        d.qpos[:] = pose.qpos
        d.mocap_pos[:] = pose.mocap_pos
        d.mocap_quat[:] = pose.mocap_quat
        mujoco.mj_kinematics(model, d)
        mujoco.mj_camlight(model, d)
        self._renderer.update_scene(d, self.name)
        rgb = self._renderer.render()
        return np.ascontiguousarray(rgb[:, :, ::-1])
