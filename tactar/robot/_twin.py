"""A robot's digital twin: what its scene looks like (once) and where its bodies are (every tick).

The description is plain data (shapes, sizes, colours, the body each belongs to), so the
headset page and the desktop preview draw the same scene without knowing MuJoCo and
without computing kinematics: the robot says where every moving body is.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from tactar.geometry import Transform

Shape = Literal["plane", "sphere", "capsule", "ellipsoid", "cylinder", "box", "mesh"]
BodyRole = Literal["world", "arm", "object"]


@dataclass(frozen=True)
class TwinMesh:
    """A triangle mesh: (V, 3) float32 vertices (m, in the element's frame), (F, 3) uint32."""

    vertices: NDArray[np.float32]
    faces: NDArray[np.uint32]


@dataclass(frozen=True)
class TwinElement:
    """One drawn shape, fixed on its body.

    Attributes:
        body: index into :attr:`TwinScene.bodies`.
        shape: the primitive; sizes follow MuJoCo: plane (half x, half y, -), sphere (r),
            capsule and cylinder (r, half length along z), ellipsoid (radii), box (half
            extents), mesh (unused).
        size: (3,) as above (m).
        rgba: colour, components 0..1.
        T_body_element: the element's pose on its body.
        mesh: index into :attr:`TwinScene.meshes` for a mesh, else None.
        name: the model's name for it ("" when unnamed).
    """

    body: int
    shape: Shape
    size: tuple[float, float, float]
    rgba: tuple[float, float, float, float]
    T_body_element: Transform
    mesh: int | None = None
    name: str = ""


@dataclass(frozen=True)
class TwinBody:
    """A rigid body.

    Attributes:
        name: the model's body name (``<arm>/link3``, ``cup``, ``world``).
        role: "world" (never moves), "arm" (a link, hand or finger of ``arm``) or "object".
        arm: the arm it belongs to, for role "arm".
        moving: its pose is in every :class:`TwinPoses` (else ``T_world_body`` is final).
        T_world_body: the pose at description time (robot world frame).
    """

    name: str
    role: BodyRole
    arm: str | None
    moving: bool
    T_world_body: Transform


@dataclass(frozen=True)
class TwinScene:
    """Everything needed to draw the scene (sent once per connection)."""

    bodies: tuple[TwinBody, ...]
    elements: tuple[TwinElement, ...]
    meshes: tuple[TwinMesh, ...] = ()

    @property
    def moving(self) -> tuple[int, ...]:
        """Indices of the moving bodies, in the order of :attr:`TwinPoses.position`."""
        return tuple(i for i, b in enumerate(self.bodies) if b.moving)


@dataclass(frozen=True)
class TwinPoses:
    """Where the moving bodies are at ``time_ns`` (robot world frame).

    Attributes:
        time_ns: the robot's clock.
        position: (N, 3) float64, the moving bodies in :attr:`TwinScene.moving` order.
        quat_wxyz: (N, 4) float64.
        visible: (E,) bool per element: False once an element is gone from the scene (an
            erased mark); a drawn element never changes shape, only shows or hides.
    """

    time_ns: int
    position: NDArray[np.float64]
    quat_wxyz: NDArray[np.float64]
    visible: NDArray[np.bool_]
