"""The digital twin in viser: one frame per body of a :class:`tactar.robot.TwinScene`, one
primitive per element; the moving bodies follow :class:`tactar.robot.TwinPoses` (from the
server's twin stream live, from recorded joints and object poses in playback)."""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

from tactar.robot import TwinElement, TwinPoses, TwinScene

log = logging.getLogger("tactar.preview")


def _color(e: TwinElement) -> tuple[int, int, int]:
    r, g, b = (round(255 * c) for c in e.rgba[:3])
    return (r, g, b)


class TwinView:
    """Draws ``scene`` under ``/twin`` (robot world frame); the floor plane is left to the grid.

    Args:
        server: a ``viser.ViserServer``.
        scene: what to draw.
    """

    def __init__(self, server: Any, scene: TwinScene) -> None:
        self.server = server
        self.scene = scene
        s = server.scene
        nodes = [f"/twin/b{i}_{b.name.replace('/', '_')}" for i, b in enumerate(scene.bodies)]
        self.frames: list[Any] = [
            s.add_frame(node, show_axes=False, position=tuple(b.T_world_body.position),
                        wxyz=tuple(b.T_world_body.quat_wxyz))
            for node, b in zip(nodes, scene.bodies, strict=True)
        ]
        self.handles: list[Any] = [self._add(f"{nodes[e.body]}/e{k}", e)
                                   for k, e in enumerate(scene.elements)]
        self._moving = [self.frames[i] for i in scene.moving]
        self._shown = np.ones(len(scene.elements), dtype=bool)
        self.updates = 0

    def _add(self, node: str, e: TwinElement) -> Any:
        s = self.server.scene
        pose = {"position": tuple(e.T_body_element.position),
                "wxyz": tuple(e.T_body_element.quat_wxyz)}
        a, b, c = e.size
        color = _color(e)
        opacity = e.rgba[3] if e.rgba[3] < 1.0 else None
        if e.shape == "box":
            return s.add_box(node, color=color, dimensions=(2 * a, 2 * b, 2 * c), opacity=opacity,
                             **pose)
        if e.shape in ("sphere", "ellipsoid"):
            scale = (1.0, 1.0, 1.0) if e.shape == "sphere" else (1.0, b / a, c / a)
            return s.add_icosphere(node, radius=a, color=color, scale=scale, opacity=opacity,
                                   **pose)
        if e.shape == "cylinder":
            return s.add_cylinder(node, radius=a, height=2 * b, color=color, opacity=opacity,
                                  **pose)
        if e.shape == "capsule":
            handle = s.add_cylinder(node, radius=a, height=2 * b, color=color, opacity=opacity,
                                    **pose)
            for k, z in enumerate((-b, b)):
                s.add_icosphere(f"{node}/cap{k}", radius=a, color=color, opacity=opacity,
                                position=(0.0, 0.0, z))
            return handle
        if e.shape == "mesh" and e.mesh is not None:
            mesh = self.scene.meshes[e.mesh]
            return s.add_mesh_simple(node, mesh.vertices, mesh.faces, color=color,
                                     opacity=opacity, **pose)
        return None  # the floor plane: the grid stands for it

    def set_poses(self, poses: TwinPoses) -> None:
        """Move the moving bodies; hide the elements that are gone (an erased mark)."""
        for frame, p, q in zip(self._moving, poses.position, poses.quat_wxyz, strict=False):
            frame.position = tuple(float(v) for v in p)
            frame.wxyz = tuple(float(v) for v in q)
        visible = np.asarray(poses.visible, dtype=bool)
        if len(visible) == len(self._shown):
            for k in np.flatnonzero(visible != self._shown):
                if self.handles[k] is not None:
                    self.handles[k].visible = bool(visible[k])
            self._shown = visible.copy()
        self.updates += 1

    def body_position(self, name: str) -> np.ndarray:
        """A body's position as drawn (robot world frame)."""
        for frame, b in zip(self.frames, self.scene.bodies, strict=True):
            if b.name == name:
                return np.asarray(frame.position, dtype=np.float64)
        raise KeyError(name)

    def object_names(self) -> list[str]:
        return [b.name for b in self.scene.bodies if b.role == "object"]

    def frame_camera(self) -> None:
        """Open the view framed on the arms and the task objects (not the floor)."""
        points = np.array([self.body_position(b.name) for b in self.scene.bodies
                           if b.role != "world"])
        if len(points):
            frame_camera(self.server, points)


def frame_camera(server: Any, points: np.ndarray) -> None:
    """Initial camera: the points' bounding box in view, from the robot's front-right, above."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    center = (lo + hi) / 2
    radius = max(0.25, float(np.linalg.norm(hi - lo)) / 2 + 0.1)
    direction = np.array([1.0, -0.55, 0.65])
    direction /= np.linalg.norm(direction)
    cam = server.initial_camera
    cam.look_at = tuple(float(v) for v in center)
    cam.position = tuple(float(v) for v in center + direction * radius / np.sin(np.radians(30)))
    cam.up = (0.0, 0.0, 1.0)


def sim_twin_for(metadata: dict[str, Any], arms: list[str]) -> Any | None:
    """The kinematic twin of a simulated episode (task + seed from its metadata), else None."""
    if metadata.get("source") != "sim" and not metadata.get("simulated"):
        return None
    try:
        import tactar.sim as sim  # sets MUJOCO_GL before mujoco loads
        from tactar.sim.tasks import TASKS, make_task

        name = str(metadata.get("task", ""))
        if name in TASKS:
            scene = make_task(name, variation=str(metadata.get("variation", "none")),
                              seed=int(metadata.get("seed", 0))).scene()
        else:  # teleoperation without a task: the bare arms on their table
            scene = sim.SceneSpec(arms=sim.SINGLE_ARM if arms == ["main"] else sim.BIMANUAL)
        return sim.KinematicTwin(sim.build_model(scene), arms)
    except Exception as exc:  # a task that changed: draw without bodies
        log.info("no simulated scene for this episode (%s); drawing TCP frames only", exc)
        return None
