"""Sensor profiles: everything sensor-specific lives in a TOML file, not in code.

Built-in profiles ship in ``tactar/tactile/profiles``; a user adds a sensor by writing a
TOML file and passing its path (``--sensor my_sensor.toml``) or dropping it into
``<config dir>/tactar/sensors/``.
"""

from __future__ import annotations

import os
import tomllib
from pathlib import Path
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from tactar.errors import ConfigError
from tactar.geometry import Transform

_BUILTIN_DIR = Path(__file__).with_name("profiles")


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class ImageSpec(_Strict):
    width: int = Field(gt=0, description="working image width in px")
    height: int = Field(gt=0, description="working image height in px")
    crop: tuple[float, float, float, float] = Field(
        default=(0.0, 0.0, 1.0, 1.0),
        description="crop of the camera image as fractions [left, top, right, bottom]",
    )

    @field_validator("crop")
    @classmethod
    def _crop_ordered(cls, v: tuple[float, float, float, float]) -> tuple[float, ...]:
        left, top, right, bottom = v
        if not (0.0 <= left < right <= 1.0 and 0.0 <= top < bottom <= 1.0):
            raise ValueError("crop must satisfy 0 <= left < right <= 1 and 0 <= top < bottom <= 1")
        return v


class MarkerSpec(_Strict):
    rows: int = Field(gt=0)
    cols: int = Field(gt=0)
    pitch_px: float = Field(gt=0, description="expected marker spacing in the working image")
    radius_px: float = Field(gt=0, description="expected marker radius in the working image")
    mm_per_px: float = Field(gt=0, description="gel surface scale")

    @property
    def count(self) -> int:
        return self.rows * self.cols


class MountSpec(_Strict):
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quaternion_wxyz: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    finger_axis: tuple[float, float, float] | None = Field(
        default=None, description="for a sensor on a gripper finger: the unit direction "
        "(TCP frame) it moves in as the gripper opens; None: fixed to the TCP")
    nominal_opening_m: float = Field(
        default=0.0, ge=0.0, description="gripper opening at which `position` holds")

    @field_validator("finger_axis")
    @classmethod
    def _unit_axis(cls, v: tuple[float, float, float] | None) -> tuple[float, float, float] | None:
        if v is not None and not abs(float(np.linalg.norm(v)) - 1.0) < 1e-3:
            raise ValueError("finger_axis must be a unit vector")
        return v

    @property
    def T_tcp_sensor(self) -> Transform:
        """Pose of the sensor frame in the TCP frame (gel: x right, y down, z out of the gel)
        at the nominal opening."""
        return Transform(position=np.array(self.position), quat_wxyz=np.array(self.quaternion_wxyz))

    def finger_offset_m(self, opening_m: float) -> NDArray[np.float64] | None:
        """How far (TCP frame) a finger-mounted sensor is from ``position`` at ``opening_m``
        (each finger moves half the opening change); None for a sensor fixed to the TCP."""
        if self.finger_axis is None:
            return None
        axis = np.asarray(self.finger_axis, dtype=np.float64)
        return axis * (0.5 * (float(opening_m) - self.nominal_opening_m))


class DisplaySpec(_Strict):
    arrow_scale: float = Field(default=3.0, gt=0, description="s in end = D0 + s * V")
    z_offset_m: float = Field(default=0.001, description="constant lift of arrows off the gel")
    divergence_gain: float = Field(
        default=2.0, description="o_z per unit local dilation (normal load shows as -z)"
    )
    max_length_m: float = Field(
        default=0.01, gt=0, description="length mapped to the hottest colour"
    )


class ForceSpec(_Strict):
    force_scale_m_per_n: float = Field(default=0.005, gt=0)
    torque_scale_m_per_nm: float = Field(default=0.05, gt=0)
    max_length_m: float = Field(default=0.15, gt=0)


class SensorProfile(_Strict):
    """One tactile or force sensor model."""

    name: str
    kind: Literal["optical", "force"]
    fps: float = Field(gt=0)
    image: ImageSpec | None = None
    markers: MarkerSpec | None = None
    mount: MountSpec = MountSpec()
    display: DisplaySpec = DisplaySpec()
    force: ForceSpec | None = None

    @model_validator(mode="after")
    def _sections_match_kind(self) -> SensorProfile:
        if self.kind == "optical" and (self.image is None or self.markers is None):
            raise ValueError("an optical sensor needs [image] and [markers] sections")
        if self.kind == "force" and self.force is None:
            object.__setattr__(self, "force", ForceSpec())
        return self

    @property
    def image_shape(self) -> tuple[int, int]:
        """(height, width) of the working image."""
        assert self.image is not None
        return self.image.height, self.image.width


def user_sensor_dir() -> Path:
    base = os.environ.get("XDG_CONFIG_HOME") or str(Path.home() / ".config")
    return Path(base) / "tactar" / "sensors"


def builtin_profile_names() -> list[str]:
    return sorted(p.stem for p in _BUILTIN_DIR.glob("*.toml"))


def available_profiles() -> dict[str, Path]:
    """Profile name -> file, user profiles overriding built-in ones of the same name."""
    found = {p.stem: p for p in sorted(_BUILTIN_DIR.glob("*.toml"))}
    user_dir = user_sensor_dir()
    if user_dir.is_dir():
        found.update({p.stem: p for p in sorted(user_dir.glob("*.toml"))})
    return found


def load_profile(name_or_path: str | os.PathLike[str]) -> SensorProfile:
    """A profile by name (``gelsight-mini``) or by path to a TOML file."""
    text = str(name_or_path)
    path = Path(text)
    if not (text.endswith(".toml") or path.is_file()):
        profiles = available_profiles()
        if text not in profiles:
            raise ConfigError(
                f"unknown sensor {text!r}; known: {', '.join(sorted(profiles))} "
                f"(or pass the path of a .toml profile)"
            )
        path = profiles[text]
    if not path.is_file():
        raise ConfigError(f"sensor profile {path} does not exist")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"sensor profile {path} is not valid TOML: {exc}") from exc
    try:
        return SensorProfile.model_validate(data)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(x) for x in first["loc"]) or "(top level)"
        raise ConfigError(f"sensor profile {path}: {where}: {first['msg']}") from exc
