"""What both previews draw in viser: per arm a TCP frame, a simple gripper, the commanded
target, the wrench arrow and the tactile arrows (children of the TCP frame), plus camera
images in the side panel. Robot world frame, z-up (docs/conventions.md)."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from tactar.geometry import Transform
from tactar.tactile.field import heat_rgb

FORCE_M_PER_N = 0.005


def heat_colors(heat: NDArray[np.floating]) -> NDArray[np.uint8]:
    """(N,) in [0, 1] -> (N, 3) RGB uint8: the arrows' one colour map."""
    return np.round(heat_rgb(heat) * 255).astype(np.uint8)


class ArmView:
    """Scene nodes of one arm."""

    def __init__(self, server: Any, arm: str, *, gripper: bool = True) -> None:
        self.server = server
        self.arm = arm
        s = server.scene
        self.tcp = s.add_frame(f"/world/{arm}_tcp", axes_length=0.06, axes_radius=0.003)
        for i, y in enumerate((-0.02, 0.02) if gripper else ()):
            s.add_box(
                f"/world/{arm}_tcp/finger{i}",
                dimensions=(0.018, 0.008, 0.04),
                position=(0.0, y, -0.02),
                color=(90, 90, 100),
            )
        if gripper:  # a stand-in when the robot model's bodies are not drawn
            s.add_box(
                f"/world/{arm}_tcp/hand",
                dimensions=(0.04, 0.07, 0.02),
                position=(0.0, 0.0, -0.05),
                color=(220, 220, 225),
            )
        self.target = s.add_frame(
            f"/world/{arm}_target", axes_length=0.03, axes_radius=0.0015, visible=False
        )
        self._wrench: Any = None
        self._arrows: dict[str, Any] = {}
        self._trail: Any = None

    def set_tcp(self, T_world_tcp: Transform) -> None:
        self.tcp.position = tuple(T_world_tcp.position)
        self.tcp.wxyz = tuple(T_world_tcp.quat_wxyz)

    def set_target(self, T_world_target: Transform | None) -> None:
        if T_world_target is None:
            self.target.visible = False
            return
        self.target.visible = True
        self.target.position = tuple(T_world_target.position)
        self.target.wxyz = tuple(T_world_target.quat_wxyz)

    def set_wrench(self, wrench_tcp: NDArray[np.floating]) -> None:
        f = np.asarray(wrench_tcp, dtype=np.float64)[:3] * FORCE_M_PER_N
        points = np.array([[[0.0, 0.0, 0.0], f]], dtype=np.float32)
        if self._wrench is not None:
            self._wrench.remove()
        self._wrench = self.server.scene.add_arrows(
            f"/world/{self.arm}_tcp/wrench",
            points,
            (250, 120, 20),
            shaft_radius=0.002,
            head_radius=0.005,
            head_length=0.01,
        )

    def set_arrows(
        self,
        sensor: str,
        start: NDArray[np.floating],
        end: NDArray[np.floating],
        heat: NDArray[np.floating],
    ) -> None:
        """Tactile arrows of ``sensor`` (tails/heads (N, 3) in the TCP frame, m)."""
        points = np.stack([np.asarray(start), np.asarray(end)], axis=1).astype(np.float32)
        old = self._arrows.pop(sensor, None)
        if old is not None:
            old.remove()
        self._arrows[sensor] = self.server.scene.add_arrows(
            f"/world/{self.arm}_tcp/{sensor}",
            points,
            heat_colors(heat),
            shaft_radius=0.0003,
            head_radius=0.0007,
            head_length=0.0012,
        )

    def set_trail(self, positions: NDArray[np.floating]) -> None:
        p = np.asarray(positions, dtype=np.float32)
        if len(p) < 2:
            return
        segments = np.stack([p[:-1], p[1:]], axis=1)
        if self._trail is not None:
            self._trail.remove()
        self._trail = self.server.scene.add_line_segments(
            f"/world/{self.arm}_trail", segments, (120, 160, 255), thickness=0.002
        )

    @property
    def arrow_sensors(self) -> list[str]:
        return sorted(self._arrows)


def base_scene(server: Any) -> None:
    server.scene.set_up_direction("+z")
    server.scene.add_grid("/grid", width=1.5, height=1.5, cell_size=0.1)
    server.scene.add_frame("/world", axes_length=0.15, axes_radius=0.004)
