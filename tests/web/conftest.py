"""Fixtures of the WebXR page tests (the harness is in web_harness.py)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.conftest import patience
from tests.web.web_harness import (
    CHROMIUM_ARGS,
    LiveServer,
    chromium_path,
    sim_available,
    sim_rig,
    web_ready_reason,
)


@pytest.fixture
def live_server(tmp_path: Path) -> Iterator[LiveServer]:
    srv = LiveServer(tmp_path).start()
    try:
        yield srv
    finally:
        srv.stop()


@pytest.fixture
def sim_server(tmp_path: Path) -> Iterator[LiveServer]:
    """The real server driving the MuJoCo simulator."""
    reason = sim_available()
    if reason is not None:
        pytest.skip(reason)
    srv = LiveServer(tmp_path, rig_factory=sim_rig).start()
    try:
        yield srv
    finally:
        srv.stop()


# ------------------------------------------------------------------------- browser


@pytest.fixture(scope="session")
def browser():
    reason = web_ready_reason()
    if reason is not None:
        pytest.skip(reason)
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=chromium_path(), args=CHROMIUM_ARGS)
        try:
            yield b
        finally:
            b.close()


@pytest.fixture
def page(browser):
    """A fresh page; console errors and page errors are collected in ``page.errors``."""
    ctx = browser.new_context(viewport={"width": 480, "height": 320})
    ctx.set_default_timeout(patience(30_000))  # playwright's own default, for this machine
    pg = ctx.new_page()
    pg.errors = []
    pg.on("pageerror", lambda e: pg.errors.append(f"pageerror: {e}"))
    pg.on("console", lambda m: m.type == "error" and pg.errors.append(f"console: {m.text}"))
    try:
        yield pg
    finally:
        ctx.close()


