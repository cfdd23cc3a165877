"""The page's assets: pinned npm libraries, an import map that resolves, no CDN."""

from __future__ import annotations

import json
import re

import pytest

from tests.web.web_harness import WEB

PINNED = ("three", "iwer", "@iwer/devui")


def import_map() -> dict[str, str]:
    html = (WEB / "index.html").read_text()
    block = re.search(r'<script type="importmap">(.*?)</script>', html, re.S)
    assert block, "index.html has an import map"
    return json.loads(block.group(1))["imports"]


def test_libraries_are_pinned_exactly_by_package_json_and_the_lockfile():
    pkg = json.loads((WEB / "package.json").read_text())
    lock = json.loads((WEB / "package-lock.json").read_text())
    for name in PINNED:
        version = pkg["dependencies"][name]
        assert re.fullmatch(r"\d+\.\d+\.\d+", version), f"{name} pinned exactly, got {version}"
        locked = lock["packages"][f"node_modules/{name}"]
        assert locked["version"] == version
        assert locked["integrity"].startswith("sha512-")


def test_the_import_map_points_into_node_modules():
    imports = import_map()
    assert set(PINNED) <= set(imports)
    for target in imports.values():
        assert target.startswith("./node_modules/"), target
    if not (WEB / "node_modules").is_dir():
        pytest.skip("web/node_modules is missing: run `npm ci` in web/")
    for name, target in imports.items():
        path = WEB / target
        assert path.exists(), f"{name} -> {target} does not exist after npm ci"


def test_nothing_is_loaded_from_another_origin():
    files = [WEB / "index.html", *sorted((WEB / "js").glob("*.js")), *(WEB / "css").glob("*.css")]
    for f in files:
        text = f.read_text()
        for url in re.findall(r"""["'`(]((?:https?:)?//[^"'`)\s]+)""", text):
            pytest.fail(f"{f.relative_to(WEB)} refers to another origin: {url}")


def test_page_contract_elements_exist():
    html = (WEB / "index.html").read_text()
    assert 'id="enter-ar"' in html
    assert 'id="enter-vr"' in html
    api = (WEB / "js" / "api.js").read_text()
    assert "window.tactar = api" in api
    for name in ("xrDevice", "arrowCount:", "benchFrame:"):
        assert name in api


def test_every_module_is_small_and_imported_relatively():
    for f in sorted((WEB / "js").glob("*.js")):
        text = f.read_text()
        assert len(text.splitlines()) < 400, f"{f.name} is too long; split it"
        for spec in re.findall(r'^import .*? from "([^"]+)";', text, re.M):
            known = spec.startswith(("./", "three/addons/")) or spec in import_map()
            assert known, f"{f.name} imports {spec}, which the import map does not provide"
