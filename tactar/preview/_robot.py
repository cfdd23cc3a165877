"""Robot bodies drawn from the MuJoCo model: one viser primitive per geom, body poses by
forward kinematics from recorded joint positions."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

_BOX, _SPHERE, _CAPSULE, _CYLINDER = 6, 2, 3, 5  # mjtGeom values used by the arm models


class RobotBodies:
    """The bodies of the arms (names starting with ``<arm>/``) of a MuJoCo model.

    Args:
        server: a ``viser.ViserServer``.
        model: ``mujoco.MjModel`` of the scene (``tactar.sim.build_model``).
        arms: arm name prefixes to draw.
    """

    def __init__(self, server: Any, model: Any, arms: Sequence[str]) -> None:
        import mujoco

        self.model = model
        self.data = mujoco.MjData(model)
        self._mujoco = mujoco
        self.frames: dict[int, Any] = {}
        prefixes = tuple(f"{a}/" for a in arms)
        for b in range(model.nbody):
            name = model.body(b).name
            if not name.startswith(prefixes):
                continue
            frame = server.scene.add_frame(f"/bodies/{name}", show_axes=False)
            self.frames[b] = frame
            for g in np.flatnonzero(model.geom_bodyid == b):
                self._add_geom(server, f"/bodies/{name}/g{g}", int(g))
        mujoco.mj_kinematics(model, self.data)
        self._apply()

    def _add_geom(self, server: Any, node: str, g: int) -> None:
        m = self.model
        kind, size = int(m.geom_type[g]), m.geom_size[g]
        rgba = m.geom_rgba[g]
        color = tuple(int(c) for c in np.clip(rgba[:3] * 255, 0, 255))
        pose = {"position": tuple(m.geom_pos[g]), "wxyz": tuple(m.geom_quat[g])}
        s = server.scene
        if kind == _BOX:
            s.add_box(node, color=color, dimensions=tuple(2 * size), **pose)
        elif kind == _CYLINDER:
            s.add_cylinder(
                node, radius=float(size[0]), height=float(2 * size[1]), color=color, **pose
            )
        elif kind == _CAPSULE:
            s.add_cylinder(
                node, radius=float(size[0]), height=float(2 * size[1]), color=color, **pose
            )
            for k, z in enumerate((-size[1], size[1])):
                s.add_icosphere(
                    f"{node}/cap{k}",
                    radius=float(size[0]),
                    color=color,
                    position=(0.0, 0.0, float(z)),
                )
        elif kind == _SPHERE:
            s.add_icosphere(node, radius=float(size[0]), color=color, **pose)

    def set_joints(self, names: Sequence[str], position: Sequence[float]) -> None:
        """Set named joint positions and move the bodies."""
        for name, value in zip(names, position, strict=True):
            self.data.qpos[self.model.joint(name).qposadr[0]] = value
        self._mujoco.mj_kinematics(self.model, self.data)
        self._apply()

    def body_position(self, name: str) -> np.ndarray:
        return self.data.xpos[self.model.body(name).id].copy()

    def _apply(self) -> None:
        for b, frame in self.frames.items():
            frame.position = tuple(self.data.xpos[b])
            frame.wxyz = tuple(self.data.xquat[b])


def sim_model_for(metadata: dict[str, Any]) -> Any | None:
    """The MuJoCo model of a simulated episode (task + seed from its metadata), else None."""
    if metadata.get("source") != "sim":
        return None
    try:
        import tactar.sim  # noqa: F401  - MUJOCO_GL before mujoco loads
        from tactar.sim import build_model
        from tactar.sim.tasks import make_task

        task = make_task(
            str(metadata["task"]),
            variation=str(metadata.get("variation", "none")),
            seed=int(metadata.get("seed", 0)),
        )
        return build_model(task.scene())
    except Exception:  # a task that changed or is unknown: draw without bodies
        return None
