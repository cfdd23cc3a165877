"""The simulated scene as a digital twin (:class:`tactar.robot.TwinScene`): every visible geom
and every task site (a mark on the vase) with the body it hangs on, and a sampler that
reads the moving bodies' poses after a physics step."""

from __future__ import annotations

from collections.abc import Sequence

import mujoco
import numpy as np
from numpy.typing import NDArray

from tactar.geometry import Transform
from tactar.robot import BodyRole, Shape, TwinBody, TwinElement, TwinMesh, TwinPoses, TwinScene

_SHAPES: dict[int, Shape] = {
    int(mujoco.mjtGeom.mjGEOM_PLANE): "plane",
    int(mujoco.mjtGeom.mjGEOM_SPHERE): "sphere",
    int(mujoco.mjtGeom.mjGEOM_CAPSULE): "capsule",
    int(mujoco.mjtGeom.mjGEOM_ELLIPSOID): "ellipsoid",
    int(mujoco.mjtGeom.mjGEOM_CYLINDER): "cylinder",
    int(mujoco.mjtGeom.mjGEOM_BOX): "box",
    int(mujoco.mjtGeom.mjGEOM_MESH): "mesh",
}
VISIBLE_GROUPS = 3
"""Geom and site groups 0-2 are the ones MuJoCo's viewer shows by default."""


def _pose(pos: NDArray[np.float64], quat: NDArray[np.float64]) -> Transform:
    return Transform(position=np.array(pos, dtype=np.float64),
                     quat_wxyz=np.array(quat, dtype=np.float64))


def _rgba(values: NDArray[np.floating]) -> tuple[float, float, float, float]:
    r, g, b, a = (float(v) for v in np.clip(values, 0.0, 1.0))
    return (r, g, b, a)


class TwinSampler:
    """Describes a model once and samples its moving bodies and element visibility."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData,
                 arms: Sequence[str]) -> None:
        self.model = model
        prefixes = {a: f"{a}/" for a in arms}
        elements: list[tuple[str, int]] = []  # ("geom" | "site", id)
        for g in range(model.ngeom):
            if model.geom_group[g] < VISIBLE_GROUPS and int(model.geom_type[g]) in _SHAPES:
                elements.append(("geom", g))
        for s in range(model.nsite):
            body = model.body(int(model.site_bodyid[s])).name
            # the arms' sites are frames of sensors and the TCP, not things to see
            if model.site_group[s] < VISIBLE_GROUPS and not any(
                    body.startswith(p) for p in prefixes.values()):
                elements.append(("site", s))
        body_ids = sorted({int((model.geom_bodyid if kind == "geom" else model.site_bodyid)[i])
                           for kind, i in elements})
        index = {b: k for k, b in enumerate(body_ids)}
        bodies = []
        for b in body_ids:
            name = model.body(b).name or ("world" if b == 0 else f"body{b}")
            arm = next((a for a, p in prefixes.items() if name.startswith(p)), None)
            role: BodyRole = "world" if b == 0 else "arm" if arm is not None else "object"
            moving = b != 0 and (model.body_weldid[b] != 0 or model.body_mocapid[b] >= 0)
            bodies.append(TwinBody(name=name, role=role, arm=arm, moving=bool(moving),
                                   T_world_body=_pose(data.xpos[b], data.xquat[b])))
        meshes: list[TwinMesh] = []
        mesh_index: dict[int, int] = {}
        out: list[TwinElement] = []
        for kind, i in elements:
            if kind == "geom":
                shape = _SHAPES[int(model.geom_type[i])]
                mesh = None
                if shape == "mesh":
                    mesh = mesh_index.setdefault(int(model.geom_dataid[i]), len(meshes))
                    if mesh == len(meshes):
                        meshes.append(self._mesh(int(model.geom_dataid[i])))
                mat = int(model.geom_matid[i])
                rgba = model.mat_rgba[mat] if mat >= 0 else model.geom_rgba[i]
                out.append(TwinElement(
                    body=index[int(model.geom_bodyid[i])], shape=shape,
                    size=tuple(float(v) for v in model.geom_size[i]),  # type: ignore[arg-type]
                    rgba=_rgba(rgba), T_body_element=_pose(model.geom_pos[i], model.geom_quat[i]),
                    mesh=mesh, name=model.geom(i).name))
            else:
                out.append(TwinElement(
                    body=index[int(model.site_bodyid[i])],
                    shape=_SHAPES.get(int(model.site_type[i]), "sphere"),
                    size=tuple(float(v) for v in model.site_size[i]),  # type: ignore[arg-type]
                    rgba=_rgba(model.site_rgba[i]),
                    T_body_element=_pose(model.site_pos[i], model.site_quat[i]),
                    name=model.site(i).name))
        self.scene = TwinScene(bodies=tuple(bodies), elements=tuple(out), meshes=tuple(meshes))
        self._moving = np.array([body_ids[k] for k in self.scene.moving], dtype=np.intp)
        self._geoms = np.array([i for kind, i in elements if kind == "geom"], dtype=np.intp)
        self._sites = np.array([i for kind, i in elements if kind == "site"], dtype=np.intp)
        self._geom_mat = model.geom_matid[self._geoms]

    def _mesh(self, mesh_id: int) -> TwinMesh:
        m = self.model
        v0, nv = int(m.mesh_vertadr[mesh_id]), int(m.mesh_vertnum[mesh_id])
        f0, nf = int(m.mesh_faceadr[mesh_id]), int(m.mesh_facenum[mesh_id])
        return TwinMesh(vertices=m.mesh_vert[v0:v0 + nv].astype(np.float32),
                        faces=m.mesh_face[f0:f0 + nf].astype(np.uint32))

    def sample(self, data: mujoco.MjData, time_ns: int) -> TwinPoses:
        """The poses after the last step (call where the physics is not running)."""
        m = self.model
        alpha_geom = m.geom_rgba[self._geoms, 3]
        if m.nmat:
            alpha_geom = np.where(self._geom_mat >= 0, m.mat_rgba[self._geom_mat, 3], alpha_geom)
        visible = np.concatenate([alpha_geom > 0.0, m.site_rgba[self._sites, 3] > 0.0])
        return TwinPoses(time_ns=time_ns, position=data.xpos[self._moving].copy(),
                         quat_wxyz=data.xquat[self._moving].copy(), visible=visible)


class KinematicTwin:
    """The twin of a recorded simulated episode: bodies posed from recorded joints and
    object poses by forward kinematics (no physics), for playback."""

    def __init__(self, model: mujoco.MjModel, arms: Sequence[str]) -> None:
        self.model = model
        self.data = mujoco.MjData(model)
        mujoco.mj_kinematics(model, self.data)
        self.sampler = TwinSampler(model, self.data, arms)
        self._free: dict[str, int] = {}  # object body -> qpos address of its free joint
        self._mocap: dict[str, int] = {}
        for b in range(model.nbody):
            name = model.body(b).name
            if model.body_mocapid[b] >= 0:
                self._mocap[name] = int(model.body_mocapid[b])
            elif model.body_jntnum[b] == 1:
                j = int(model.body_jntadr[b])
                if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE:
                    self._free[name] = int(model.jnt_qposadr[j])

    @property
    def scene(self) -> TwinScene:
        return self.sampler.scene

    def pose(self, joints: dict[str, tuple[Sequence[str], NDArray[np.floating]]],
             objects: dict[str, Transform], time_ns: int = 0) -> TwinPoses:
        """Body poses for named joint positions (per arm) and object poses (world frame)."""
        m, d = self.model, self.data
        for names, position in joints.values():
            for name, value in zip(names, position, strict=True):
                d.qpos[m.joint(name).qposadr[0]] = value
        for name, T in objects.items():
            if name in self._free:
                a = self._free[name]
                d.qpos[a:a + 3] = T.position
                d.qpos[a + 3:a + 7] = T.quat_wxyz
            elif name in self._mocap:
                d.mocap_pos[self._mocap[name]] = T.position
                d.mocap_quat[self._mocap[name]] = T.quat_wxyz
        mujoco.mj_kinematics(m, d)
        return self.sampler.sample(d, time_ns)
