"""``tactar serve``: the banner, and the real command in a subprocess."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx

from tactar.server import ServeSettings, ensure_certificate, load_settings
from tactar.server._banner import banner, page_urls


def test_banner_gives_both_ways_and_a_qr_code(tmp_path: Path) -> None:
    settings = ServeSettings(port=8443, token="abcdefgh12")
    cert = ensure_certificate(tmp_path / "tls")
    text = banner(settings, "abcdefgh12", cert)
    assert "adb reverse tcp:8443 tcp:8443" in text
    assert "https://localhost:8443/?token=abcdefgh12" in text
    assert "Advanced" in text and "SHA-256" in text
    assert "\u2588" in text or "\u2580" in text or "\u2584" in text  # QR blocks
    for url in page_urls(settings, "abcdefgh12")["lan"]:
        assert url.startswith("https://") and url in text


def test_banner_without_tls(tmp_path: Path) -> None:
    settings = ServeSettings(port=9000, tls=False)
    text = banner(settings, "tok-tok-tok", None, qr=False)
    assert "http://localhost:9000/?token=tok-tok-tok" in text and "adb reverse" in text
    assert "needs HTTPS" in text


def test_settings_file_and_overrides(tmp_path: Path) -> None:
    cfg = tmp_path / "serve.toml"
    cfg.write_text('port = 9100\n[teleop]\nsingle_arm_hand = "left"\n'
                   '[teleop.default_arm]\nmode = "translation"\nscale = 0.8\n')
    s = load_settings(cfg, port=9200, token=None)
    assert s.port == 9200 and s.teleop.single_arm_hand == "left"
    assert s.teleop.for_arm("main").mode.value == "translation"
    assert s.use_sim  # no sensors configured


def test_unsafe_settings_are_refused_with_the_field_named(tmp_path: Path) -> None:
    import pytest

    from tactar.errors import ConfigError

    cfg = tmp_path / "bad.toml"
    cfg.write_text("[teleop]\nmax_speed_m_s = 3.0\n")
    with pytest.raises(ConfigError, match=r"teleop\.max_speed_m_s"):
        load_settings(cfg)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_tactar_serve_runs_and_stops_on_ctrl_c(tmp_path: Path) -> None:
    port = _free_port()
    env = {**os.environ, "XDG_CONFIG_HOME": str(tmp_path / "xdg"), "PYTHONUNBUFFERED": "1"}
    cfg = tmp_path / "serve.toml"
    cfg.write_text(f'calibration_dir = "{tmp_path / "calibration"}"\n'
                   f'record_dir = "{tmp_path / "recordings"}"\nsim_cameras = false\n')
    proc = subprocess.Popen(
        [sys.executable, "-m", "tactar", "serve", "--host", "127.0.0.1", "--port", str(port),
         "--no-tls", "--token", "cli-token-1", "--no-qr", "--config", str(cfg)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
    )
    try:
        assert proc.stdout is not None
        lines = []
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            lines.append(line)
            if "Controls:" in line:
                break
        out = "".join(lines)
        assert f"http://localhost:{port}/?token=cli-token-1" in out, out
        health = httpx.get(f"http://127.0.0.1:{port}/api/health", timeout=10)
        assert health.status_code == 200
        state = httpx.get(f"http://127.0.0.1:{port}/api/state", timeout=10).json()
        assert "main" in state["arms"]
    finally:
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(timeout=30)
        rest = proc.stdout.read() if proc.stdout else ""
    assert rc == 0, rest
    assert "Traceback" not in rest
