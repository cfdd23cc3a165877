"""Typed settings of ``tactar serve``, from a TOML file and/or command-line options."""

from __future__ import annotations

import os
import secrets
import tomllib
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from tactar.errors import ConfigError
from tactar.teleop import TeleopSettings


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class SensorConfig(_Strict):
    """A real tactile sensor: a profile and an image source."""

    name: str = Field(min_length=1, max_length=64)
    profile: str = Field(description="profile name (gelsight-mini) or path to a .toml")
    source: str = Field(description="camera index, device path or video file")
    arm: str = "main"


class CameraConfig(_Strict):
    """A real camera streamed to the page."""

    name: str = Field(min_length=1, max_length=64)
    source: str


_MIB = 1024 * 1024


class StreamSettings(_Strict):
    state_hz: float = Field(default=60.0, ge=10.0, le=240.0)
    camera_hz: float = Field(default=15.0, gt=0.0, le=60.0)
    jpeg_quality: int = Field(default=60, ge=5, le=95)
    camera_max_width_px: int = Field(default=640, ge=32, le=4096)
    sensor_stale_s: float = Field(default=0.5, ge=0.05, le=60.0,
                                  description="no frame for this long")
    max_message_bytes: int = Field(default=16 * 1024, ge=1024, le=_MIB)
    ws_max_size_bytes: int = Field(default=_MIB, ge=16 * 1024, le=64 * _MIB)
    error_repeat_s: float = Field(default=1.0, ge=0.0, le=60.0)
    tracking_process: bool = Field(
        default=True,
        description="track tactile sensors in worker processes (no GIL wait): one per real "
        "sensor, one for all simulated pads",
    )
    socket_send_buffer_bytes: int = Field(
        default=256 * 1024, ge=16 * 1024, le=64 * _MIB,
        description="kernel send buffer per connection",
    )
    uplink_max_hz: float = Field(
        default=1000.0, ge=50.0, le=100_000.0,
        description="messages a second a client with the token may send; a faster one is "
        "slowed down by TCP (its messages wait in its own socket)",
    )
    watcher_uplink_max_hz: float = Field(
        default=50.0, ge=5.0, le=100_000.0,
        description="the same for a client without the token (it only says hello and pings)",
    )
    uplink_burst: int = Field(default=200, ge=10, le=100_000,
                              description="messages a client may send at once")
    uplink_flood_s: float = Field(
        default=5.0, ge=0.5, le=3600.0,
        description="a client made to wait this long in all for its budget is flooding: "
        "it is disconnected (code 1008)",
    )
    uplink_queue: int = Field(
        default=256, ge=16, le=65_536,
        description="messages of one client waiting for the control thread; beyond: dropped",
    )
    control_stall_s: float = Field(
        default=0.5, ge=0.05, le=5.0,
        description="the watchdog holds the arms when the control loop is silent this long",
    )
    client_stall_s: float = Field(
        default=5.0, ge=0.5, le=60.0,
        description="a client whose socket accepts nothing for this long is dropped",
    )


class ServeSettings(_Strict):
    """Everything ``tactar serve`` needs. Paths are relative to the working directory."""

    host: str = Field(default="0.0.0.0", min_length=1, max_length=255)
    port: int = Field(default=8443, ge=0, le=65535)
    tls: bool = True
    token: str | None = Field(default=None, description="None: the stored (or a new) token")
    sim: bool | None = Field(default=None, description="None: sim when no sensors configured")
    bimanual: bool = False
    task: str | None = Field(default=None, description="sim task name (tactar.sim tasks)")
    seed: int = Field(default=0, ge=0, le=2**31 - 1,
                      description="seed of the sim task (object placement, perturbations)")
    variation: Literal["none", "before-contact", "after-contact"] = Field(
        default="none", description="the sim task's test-time perturbation")
    policy: Path | None = Field(
        default=None, description="a trained policy (RUN folder or its policy.pt) that drives "
        "the arms; the operator takes an arm over by squeezing its grip")
    policy_max_force_n: float | None = Field(
        default=60.0, gt=0.0, le=1000.0,
        description="the policy stops and the arms hold above this TCP contact force (N)")
    policy_realtime_priority: int = Field(
        default=10, ge=0, le=99,
        description="SCHED_FIFO priority of the policy's fast loop (0: the normal scheduler); "
        "without the right to it (CAP_SYS_NICE, an rtprio limit) it runs normally, with a "
        "warning")
    sim_tactile: bool = Field(default=True, description="simulated tactile pads (sim only)")
    sim_cameras: bool = Field(default=True, description="simulated wrist cameras (sim only)")
    web_dir: Path | None = Field(
        default=None,
        description="None: the checkout's web/ once `npm ci` ran there, else the page bundled "
        "into the installed package (tactar/_web)",
    )
    calibration_dir: Path = Path("calibration")
    record: bool = Field(default=True, description="record episodes (A starts / stops)")
    record_dir: Path = Path("recordings")
    config_dir: Path | None = Field(default=None, description="None: $XDG_CONFIG_HOME/tactar")
    log_level: Literal["critical", "error", "warning", "info", "debug"] = "warning"
    allowed_origins: list[str] = Field(
        default_factory=list,
        description="browser origins besides the page's own that may open the WebSocket "
        "(e.g. https://my-dashboard:8000); '*' allows any",
    )
    sensors: list[SensorConfig] = Field(default_factory=list)
    cameras: list[CameraConfig] = Field(default_factory=list)
    streams: StreamSettings = StreamSettings()
    teleop: TeleopSettings = TeleopSettings()

    @field_validator("token")
    @classmethod
    def _token_strong(cls, v: str | None) -> str | None:
        if v is not None and len(v) < 8:
            raise ValueError("token must be at least 8 characters (leave it out for a random one)")
        return v

    @property
    def use_sim(self) -> bool:
        return self.sim if self.sim is not None else not self.sensors

    def resolved_config_dir(self) -> Path:
        if self.config_dir is not None:
            return self.config_dir
        base = os.environ.get("XDG_CONFIG_HOME") or str(Path.home() / ".config")
        return Path(base) / "tactar"

    def resolved_web_dir(self) -> Path:
        """The page to serve, first found of: ``web_dir``; the checkout's ``web/`` when
        ``npm ci`` ran there (development: the sources as they are, import map into
        node_modules); the page bundled into the installed package (``tactar/_web``, made by
        ``web/build.mjs`` when the wheel is built); else the checkout's ``web/`` as it is
        (without node_modules: the page says to run ``npm ci``)."""
        if self.web_dir is not None:
            return self.web_dir
        repo_web = Path(__file__).resolve().parents[2] / "web"
        if (repo_web / "index.html").is_file() and (repo_web / "node_modules").is_dir():
            return repo_web
        from importlib.resources import files

        bundled = Path(str(files("tactar") / "_web"))
        if (bundled / "index.html").is_file():
            return bundled
        return repo_web if repo_web.is_dir() else Path("web")


def load_settings(path: str | os.PathLike[str] | None = None, **overrides: object) -> ServeSettings:
    """Settings from a TOML file (optional) with keyword overrides (None ones are ignored)."""
    data: dict[str, object] = {}
    if path is not None:
        p = Path(path)
        if not p.is_file():
            raise ConfigError(f"config file {p} does not exist")
        try:
            data = tomllib.loads(p.read_text())
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"config file {p} is not valid TOML: {exc}") from exc
    data.update({k: v for k, v in overrides.items() if v is not None})
    try:
        return ServeSettings.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(f"serve settings: {describe_validation_error(exc)}") from exc


def describe_validation_error(exc: ValidationError) -> str:
    """``key.path: what is wrong (allowed range)`` for the first error, on one line."""
    first = exc.errors(include_url=False)[0]
    where = ".".join(str(x) for x in first["loc"]) or "(top level)"
    message = first["msg"]
    ctx = first.get("ctx") or {}
    if first["type"] == "finite_number":
        message = "must be a finite number (no NaN or infinity)"
    bounds = [f"{op} {ctx[k]}" for k, op in (("ge", ">="), ("gt", ">"), ("le", "<="),
                                             ("lt", "<")) if k in ctx]
    if bounds and not any(b in message for b in ("greater", "less")):
        message += f" (allowed: {' and '.join(bounds)})"
    got = first.get("input")
    if not isinstance(got, dict | list) and got is not None:
        message += f"; got {got!r}"
    return f"{where}: {message}"


def session_token(settings: ServeSettings) -> str:
    """The token of ``settings``, else the one stored in the config dir (made on first run)."""
    if settings.token is not None:
        return settings.token
    path = settings.resolved_config_dir() / "token"
    if path.is_file():
        token = path.read_text().strip()
        if len(token) >= 8:
            return token
    path.parent.mkdir(parents=True, exist_ok=True)
    token = secrets.token_urlsafe(12)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(token + "\n")
    return token
