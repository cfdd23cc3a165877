"""The wheel carries the page: build it, install it in a fresh venv, serve, load it in Chromium.

``python -m build`` makes the sdist and then the wheel from the sdist (so ``MANIFEST.in``,
``npm ci`` from ``web/package-lock.json`` and ``web/build.mjs`` all take part). The wheel
goes into a new venv (its dependencies come from this venv through a ``.pth`` path line,
which does not run this venv's editable-install hook), and ``tactar serve`` runs from that
venv in an empty working directory: the only page it can find is the one inside the wheel.
Headless Chromium then loads it plainly, with ``?emulate=quest3`` (IWER, Enter AR, uplink),
with the IWER DevUI and with ``?offline=1`` (the benchmark hooks). The wheel is built once
and the server stops when this module is done.
"""

from __future__ import annotations

import importlib.metadata
import importlib.util
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import sysconfig
import time
import urllib.error
import urllib.request
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from tests.web.web_harness import REPO, chromium_path, open_page, wait_for

pytestmark = [pytest.mark.slow, pytest.mark.browser, pytest.mark.timeout(300)]

TOKEN = "wheel-test-token-0123"
BUILD_TIMEOUT_S = 240


def _skip_reason() -> str | None:
    for tool in ("npm", "node"):
        if shutil.which(tool) is None:
            return f"{tool} is not installed (Node.js 18+ with npm): the wheel build needs it"
    if chromium_path() is None:
        return "Chromium is not installed (apt-get install -y chromium)"
    if importlib.util.find_spec("playwright") is None:
        return "Python playwright is not installed (pip install playwright)"
    try:
        importlib.metadata.version("build")  # the distribution (./build/ is a build output)
    except importlib.metadata.PackageNotFoundError:
        return "the Python `build` package is not installed (pip install -e '.[test]')"
    return None


def _run(cmd: list[str], *, timeout: float, what: str, **kw) -> subprocess.CompletedProcess:
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, **kw)
    if proc.returncode != 0:
        out = (proc.stdout + proc.stderr)[-4000:]
        pytest.fail(f"{what} failed (exit {proc.returncode}): {' '.join(cmd)}\n{out}")
    return proc


def _clean_env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV", "PYTHONSTARTUP")}
    env.update(extra)
    return env


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """``python -m build`` of the checkout (sdist, then the wheel from the sdist)."""
    reason = _skip_reason()
    if reason is not None:
        pytest.skip(reason)
    out = tmp_path_factory.mktemp("dist")
    _run([sys.executable, "-m", "build", "--outdir", str(out), str(REPO)],
         timeout=BUILD_TIMEOUT_S, what="python -m build", cwd=out, env=_clean_env())
    wheels = sorted(out.glob("tactar-*.whl"))
    sdists = sorted(out.glob("tactar-*.tar.gz"))
    assert len(wheels) == 1 and len(sdists) == 1, sorted(p.name for p in out.iterdir())
    return wheels[0]


@dataclass
class WheelServer:
    url: str
    venv: Path
    web_dir: Path
    work: Path
    log: Path

    def log_tail(self) -> str:
        return self.log.read_text(errors="replace")[-3000:] if self.log.is_file() else ""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _venv_with_wheel(wheel: Path, root: Path) -> Path:
    """A new venv holding the wheel; the dependencies are this venv's (a .pth path line)."""
    venv = root / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", str(venv)], timeout=60, what="venv")
    py = venv / "bin" / "python"
    site = _run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                timeout=30, what="venv site-packages").stdout.strip()
    ours = dict.fromkeys([sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]])
    # path lines only: this venv's own .pth files (the editable install's hook) do not run
    (Path(site) / "_tactar_test_deps.pth").write_text("".join(f"{p}\n" for p in ours))
    _run([sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps",
          "--no-index", "--no-compile", "--disable-pip-version-check", "-q", str(wheel)],
         timeout=120, what="pip install the wheel", env=_clean_env())
    return venv


@pytest.fixture(scope="module")
def wheel_server(wheel, tmp_path_factory) -> Iterator[WheelServer]:
    """``tactar serve`` from a fresh venv holding only the wheel, in an empty directory."""
    root = tmp_path_factory.mktemp("wheel-venv")
    venv = _venv_with_wheel(wheel, root)
    work = root / "work"
    work.mkdir()
    env = _clean_env(XDG_CONFIG_HOME=str(work / "config"))
    # the installed package, not the checkout (nor this venv's editable install)
    probe = _run([str(venv / "bin" / "python"), "-c",
                  "import json, tactar; from tactar.server import ServeSettings; "
                  "print(json.dumps([tactar.__file__, str(ServeSettings().resolved_web_dir())]))"],
                 timeout=60, what="import tactar from the wheel", cwd=work, env=env)
    module, web_dir = json.loads(probe.stdout.strip().splitlines()[-1])
    assert Path(module).resolve().is_relative_to(venv.resolve()), module
    assert Path(web_dir).resolve().is_relative_to(venv.resolve()), web_dir
    assert Path(web_dir).name == "_web" and (Path(web_dir) / "index.html").is_file()

    (work / "serve.toml").write_text("sim_cameras = false\n")  # no MuJoCo rendering on CI
    port = _free_port()
    log = work / "serve.log"
    cmd = [str(venv / "bin" / "tactar"), "serve", "--no-tls", "--host", "127.0.0.1",
           "--port", str(port), "--token", TOKEN, "--no-qr", "--no-record",
           "--config", "serve.toml"]
    with log.open("wb") as out:
        proc = subprocess.Popen(cmd, cwd=work, env=env, stdout=out, stderr=subprocess.STDOUT,
                                start_new_session=True)
    srv = WheelServer(url=f"http://127.0.0.1:{port}", venv=venv, web_dir=Path(web_dir),
                      work=work, log=log)
    try:
        deadline = time.monotonic() + 60
        while True:
            if proc.poll() is not None:
                pytest.fail(f"tactar serve exited with {proc.returncode}:\n{srv.log_tail()}")
            try:
                with urllib.request.urlopen(srv.url + "/", timeout=2) as r:
                    if r.status == 200:
                        break
            except (urllib.error.URLError, OSError):
                pass
            if time.monotonic() > deadline:
                pytest.fail(f"tactar serve did not answer in 60 s:\n{srv.log_tail()}")
            time.sleep(0.2)
        yield srv
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=5)


def _get(url: str) -> tuple[int, bytes]:
    try:
        with urllib.request.urlopen(url, timeout=5) as r:
            return r.status, r.read()
    except urllib.error.HTTPError as exc:
        return exc.code, b""


def _watch_requests(pg, origin: str) -> dict[str, list[str]]:
    seen: dict[str, list[str]] = {"urls": [], "bad": []}
    pg.on("request", lambda r: seen["urls"].append(r.url))
    pg.on("requestfailed", lambda r: seen["bad"].append(f"failed: {r.url} {r.failure}"))
    pg.on("response", lambda r: r.status >= 400 and seen["bad"].append(f"{r.status}: {r.url}"))
    return seen


def _check_clean(pg, seen: dict[str, list[str]], origin: str, srv: WheelServer) -> None:
    assert pg.errors == [], (pg.errors, srv.log_tail())
    assert seen["bad"] == [], seen["bad"]
    foreign = [u for u in seen["urls"] if not u.startswith((origin, "data:", "blob:"))]
    assert foreign == [], f"requests to another origin: {foreign}"
    assert not [u for u in seen["urls"] if "node_modules" in u]
    assert pg.evaluate("tactar.stats().loopErrors") == 0


def test_the_wheel_holds_the_bundled_page_and_the_sdist_its_sources(wheel):
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        info = json.loads(z.read("tactar/_web/bundle.json"))
        html = z.read("tactar/_web/index.html").decode()
    for name in ("index.html", "js/main.js", "css/tactar.css", "THIRD_PARTY_LICENSES.txt"):
        assert f"tactar/_web/{name}" in names, name
    assert not [n for n in names if "node_modules" in n]
    assert "importmap" not in html and 'src="./js/main.js"' in html
    lock = json.loads((REPO / "web" / "package-lock.json").read_text())["packages"]
    for pkg in ("three", "iwer", "@iwer/devui"):
        assert info["packages"][pkg] == lock[f"node_modules/{pkg}"]["version"], pkg
    assert {"js/main.js", "js/emulate.js", "js/api.js", "js/bench.js"} <= set(info["sources"])

    import tarfile

    (sdist,) = wheel.parent.glob("tactar-*.tar.gz")
    with tarfile.open(sdist) as t:
        members = {m.name.split("/", 1)[1] for m in t.getmembers() if "/" in m.name}
    for name in ("setup.py", "MANIFEST.in", "web/package.json", "web/package-lock.json",
                 "web/build.mjs", "web/index.html", "web/js/main.js", "web/css/tactar.css"):
        assert name in members, name
    assert not [m for m in members if "node_modules" in m or m.startswith("tactar/_web")]


def test_the_server_from_the_wheel_serves_the_bundle_not_a_checkout(wheel_server):
    status, body = _get(wheel_server.url + "/")
    assert status == 200 and body == (wheel_server.web_dir / "index.html").read_bytes()
    assert b"importmap" not in body
    assert _get(wheel_server.url + "/js/main.js")[0] == 200
    assert _get(wheel_server.url + "/node_modules/three/build/three.module.js")[0] == 404


def test_the_page_from_the_wheel_connects_and_shows_the_hud(page, wheel_server):
    seen = _watch_requests(page, wheel_server.url)
    page.goto(f"{wheel_server.url}/?token={TOKEN}")
    wait_for(page, "window.tactar && window.tactar.ready", 20_000)
    welcome = wait_for(page, "tactar.welcome()", 15_000)
    assert welcome["role"] == "control" and welcome["arms"], welcome
    wait_for(page, "document.getElementById('hud-conn').dataset.state === 'open'")
    wait_for(page, "tactar.state() !== null && tactar.connection().rttMs > 0", 15_000)
    assert page.evaluate("tactar.xrDevice") is None
    assert page.locator("#fatal").is_hidden()
    _check_clean(page, seen, wheel_server.url, wheel_server)


def test_the_page_from_the_wheel_emulates_a_quest3_and_streams(page, wheel_server):
    seen = _watch_requests(page, wheel_server.url)
    open_page(page, f"{wheel_server.url}/?emulate=quest3&token={TOKEN}")  # IWER + Enter AR
    assert page.evaluate("tactar.xrDevice !== null")
    assert wait_for(page, "tactar.welcome()")["role"] == "control"
    wait_for(page, "tactar.connection().framesSent > 10", 15_000)
    assert page.evaluate("tactar.session().mode") == "immersive-ar"
    assert any("/js/chunks/iwer" in u for u in seen["urls"]), seen["urls"]
    _check_clean(page, seen, wheel_server.url, wheel_server)


def test_the_iwer_devui_and_the_benchmark_hooks_load_from_the_bundle(page, wheel_server):
    seen = _watch_requests(page, wheel_server.url)
    page.goto(f"{wheel_server.url}/?emulate=quest3&devui=1&offline=1")
    wait_for(page, "window.tactar && window.tactar.ready", 20_000)
    assert any("iwer-devui" in u for u in seen["urls"]), seen["urls"]
    assert page.evaluate("tactar.connection().status") == "offline"
    setup = page.evaluate("tactar.benchSetup({})")
    assert setup["sensors"] > 0
    ms = page.evaluate("[1, 2, 3].map(() => tactar.benchFrame())")
    assert all(m >= 0 for m in ms)
    wait_for(page, "tactar.arrowCount() > 0")
    page.evaluate("tactar.benchStop()")
    _check_clean(page, seen, wheel_server.url, wheel_server)
