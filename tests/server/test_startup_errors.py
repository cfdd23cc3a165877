"""Start-up errors and config bounds (issue 10): one line naming the key, exit 2, nothing
listening. Before, the rig was built inside the ASGI lifespan and errors escaped as
tracebacks (exit 3), and unbounded values started a server that failed every tick."""

from __future__ import annotations

import socket
import subprocess
from pathlib import Path

import pytest

from tactar.errors import ConfigError
from tactar.server import load_settings
from tests.conftest import tactar_command


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _serve(tmp_path: Path, *args: str) -> subprocess.CompletedProcess[str]:
    port = _free_port()
    cmd = [*tactar_command(), "serve", "--no-tls", "--host", "127.0.0.1", "--port", str(port),
           "--no-qr", "--record-dir", str(tmp_path / "rec"), *args]
    p = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=120)
    with socket.socket() as s:  # it never listened (or stopped): the port is free
        s.bind(("127.0.0.1", port))
    return p


def _one_error_line(p: subprocess.CompletedProcess[str]) -> str:
    assert p.returncode == 2, p.stdout + p.stderr
    assert "Traceback" not in p.stderr, p.stderr
    errors = [line for line in p.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1, p.stderr
    return errors[0]


@pytest.mark.parametrize(("setup", "args", "expected"), [
    (None, ["--task", "teleport"], "unknown task 'teleport'"),
    ('[[sensors]]\nname = "s"\nprofile = "no-such-sensor"\nsource = "0"\n', [],
     "unknown sensor 'no-such-sensor'"),
    ("[teleop]\nxr_origin_in_world_m = [nan, 0.0, 0.0]\n", [], "xr_origin_in_world_m"),
    ("[teleop.default_arm.orientation]\ncenter_quat_wxyz = [0.0, 0.0, 0.0, 0.0]\n", [],
     "unit quaternion"),
])
def test_bad_start_up_input_is_one_line(tmp_path: Path, setup: str | None, args: list[str],
                                        expected: str) -> None:
    if setup is not None:
        (tmp_path / "serve.toml").write_text(setup)
        args = [*args, "--config", str(tmp_path / "serve.toml")]
    assert expected in _one_error_line(_serve(tmp_path, *args))


def test_a_corrupt_calibration_file_is_one_line(tmp_path: Path) -> None:
    (tmp_path / "calibration").mkdir()
    (tmp_path / "calibration" / "xr_world.json").write_text("{not json")
    line = _one_error_line(_serve(tmp_path))
    assert "xr_world.json" in line and "delete it" in line


def test_a_calibration_file_far_away_is_refused(tmp_path: Path) -> None:
    (tmp_path / "calibration").mkdir()
    (tmp_path / "calibration" / "xr_world.json").write_text(
        '{"schema": 1, "T_xr_world": {"position": [1.7e308, 0, 0], '
        '"quaternion_wxyz": [1, 0, 0, 0]}}')
    assert "5 m" in _one_error_line(_serve(tmp_path))


@pytest.mark.parametrize(("data", "key"), [
    ({"streams": {"sensor_stale_s": 1e308}}, "streams.sensor_stale_s"),
    ({"streams": {"socket_send_buffer_bytes": 1e12}}, "streams.socket_send_buffer_bytes"),
    ({"streams": {"state_hz": float("nan")}}, "streams.state_hz"),
    ({"teleop": {"default_arm": {"workspace": {"min_m": [float("nan"), 0, 0]}}}},
     "teleop.default_arm.workspace.min_m"),
    ({"teleop": {"default_arm": {"gripper_max_width_m": float("inf")}}},
     "teleop.default_arm.gripper_max_width_m"),
    ({"teleop": {"default_arm": {"gripper_force_n": 1e9}}}, "teleop.default_arm.gripper_force_n"),
    ({"teleop": {"xr_origin_in_world_m": [100.0, 0.0, 0.0]}}, "teleop.xr_origin_in_world_m"),
    ({"streams": {"client_stall_s": 0.0}}, "streams.client_stall_s"),
])
def test_config_values_are_bounded(data: dict, key: str) -> None:
    with pytest.raises(ConfigError) as info:
        load_settings(**data)
    message = str(info.value)
    assert key in message and "\n" not in message


def test_a_unit_quaternion_in_the_config_is_normalised() -> None:
    s = load_settings(teleop={"default_arm": {"orientation": {
        "center_quat_wxyz": [0.0, 1.001, 0.0, 0.0]}}})
    q = s.teleop.default_arm.orientation.center_quat_wxyz
    assert abs(sum(x * x for x in q) - 1.0) < 1e-12
