"""The FastAPI application: page, REST API and WebSocket on one origin."""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI
from fastapi.responses import HTMLResponse, RedirectResponse
from fastapi.staticfiles import StaticFiles

from tactar.server import _api, _ws
from tactar.server._core import ServerCore
from tactar.server._rig import Rig
from tactar.server._settings import ServeSettings, session_token

_PLACEHOLDER = """<!doctype html><meta charset="utf-8"><title>tactar</title>
<p>tactar server is running, but the web client (<code>web/index.html</code>) is missing.
See <a href="/api/state">/api/state</a>.</p>"""


def create_app(settings: ServeSettings, *, rig: Rig | None = None) -> FastAPI:
    """The app. ``rig`` defaults to the one the settings describe.

    Everything that can be wrong with the settings (an unknown task or sensor profile, a
    corrupt calibration file) fails here, as a :class:`tactar.errors.ConfigError`, before
    anything listens. The lifespan opens the rig, starts the feeds and the state stream,
    and closes everything on shutdown. ``app.state.token`` is the session token.
    """
    token = session_token(settings)
    if rig is None:
        from tactar.server._build import build_rig

        rig = build_rig(settings)
    core = ServerCore(settings, rig, token=token)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        await core.start()
        try:
            yield
        finally:
            await core.stop()

    app = FastAPI(title="tactar teleoperation server", lifespan=lifespan, docs_url="/api/docs",
                  redoc_url=None, openapi_url="/api/openapi.json")
    app.state.settings = settings
    app.state.token = token
    app.state.core = core
    app.include_router(_api.router)
    app.include_router(_ws.router)

    @app.get("/docs", include_in_schema=False)
    async def docs() -> RedirectResponse:
        return RedirectResponse("/api/docs")

    web_dir = settings.resolved_web_dir()
    if not (web_dir / "index.html").is_file():

        @app.get("/", include_in_schema=False)
        async def placeholder() -> HTMLResponse:
            return HTMLResponse(_PLACEHOLDER)

    if web_dir.is_dir():
        app.mount("/", StaticFiles(directory=web_dir, html=True), name="web")
    return app
