"""Build hook: the wheel carries the WebXR page, bundled from web/ into ``tactar/_web/``.

Everything else is in pyproject.toml. ``build_py`` (run by ``python -m build`` and
``pip install .``, not by editable installs, which serve the checkout's web/) runs
``npm ci`` in web/ when its node_modules does not match package-lock.json, then
``node web/build.mjs`` (esbuild: three.js and IWER from node_modules into ES module
bundles), which writes ``tactar/_web/``; that folder goes into the wheel as package data.
Without npm the build fails, unless ``tactar/_web/`` was already built.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py
from setuptools.errors import SetupError

ROOT = Path(__file__).resolve().parent
WEB = ROOT / "web"
BUNDLE = ROOT / "tactar" / "_web"
NPM_MISSING = (
    "building tactar bundles its WebXR page (web/ -> tactar/_web/) with npm, and {what} is "
    "not on PATH. Install Node.js 18 or newer (with npm; e.g. `apt-get install nodejs npm`), "
    "or build the bundle beforehand with `cd web && npm ci && npm run build`. "
    "(A wheel without its page would serve nothing.)"
)


def _node_modules_current(web: Path) -> bool:
    """node_modules holds exactly the packages of package-lock.json (npm's hidden lockfile)."""
    try:
        locked = json.loads((web / "package-lock.json").read_text())["packages"]
        installed = json.loads((web / "node_modules" / ".package-lock.json").read_text())
        installed = installed["packages"]
    except (OSError, KeyError, ValueError):
        return False
    for key, meta in locked.items():
        if not key:
            continue
        have = installed.get(key)
        if have is None:
            if not meta.get("optional"):  # another platform's esbuild binary, for one
                return False
        elif have.get("version") != meta.get("version"):
            return False
    return all(key in locked for key in installed)


def _run(cmd: list[str], cwd: Path) -> None:
    print(f"tactar web bundle: {' '.join(cmd)} (in {cwd})", flush=True)
    try:
        subprocess.run(cmd, cwd=cwd, check=True)
    except subprocess.CalledProcessError as exc:
        raise SetupError(
            f"building the WebXR page failed: `{' '.join(cmd)}` in {cwd} exited with "
            f"{exc.returncode} (see its output above)"
        ) from exc


def build_page() -> None:
    """Make ``tactar/_web/`` from web/ (npm ci when needed, then web/build.mjs)."""
    have_bundle = (BUNDLE / "index.html").is_file()
    if not (WEB / "package.json").is_file():
        if have_bundle:
            return
        raise SetupError(f"neither {WEB}/package.json nor a built {BUNDLE} is here")
    npm, node = shutil.which("npm"), shutil.which("node")
    if npm is None or node is None:
        if have_bundle:
            print(f"tactar web bundle: npm is missing; using the existing {BUNDLE}", flush=True)
            return
        raise SetupError(NPM_MISSING.format(what="npm" if npm is None else "node"))
    if not _node_modules_current(WEB):
        _run([npm, "ci", "--no-audit", "--no-fund", "--prefer-offline", "--loglevel=error"], WEB)
    _run([node, str(WEB / "build.mjs"), "--outdir", str(BUNDLE)], WEB)


class BuildPyWithPage(build_py):
    """``build_py`` that bundles the page first, so package data picks it up."""

    def run(self) -> None:
        if self.editable_mode:  # editable installs serve the checkout's web/
            super().run()
            return
        build_page()
        self.__dict__.pop("data_files", None)  # computed before the bundle existed
        super().run()
        built = Path(self.build_lib) / "tactar" / "_web" / "index.html"
        if not built.is_file():
            raise SetupError(f"the bundled page is missing from the build ({built})")


setup(cmdclass={"build_py": BuildPyWithPage})
