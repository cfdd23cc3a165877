"""REST endpoints: health, observable state, protocol description."""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from typing import Annotated

from fastapi import APIRouter, Depends, Request
from fastapi.responses import JSONResponse

from tactar.server._core import ServerCore
from tactar.server._messages import SCHEMA_VERSION, to_json


def get_core(request: Request) -> ServerCore:
    return request.app.state.core


CoreDep = Annotated[ServerCore, Depends(get_core)]

router = APIRouter(prefix="/api", tags=["api"])


_CONTROL_TIMEOUT_S = 5.0


async def _on_control(core: ServerCore, fn: Callable[[], object]) -> object:
    """Run ``fn`` on the control thread (it owns the robot and the teleop state)."""
    return await asyncio.wait_for(asyncio.wrap_future(core.control.call(fn)), _CONTROL_TIMEOUT_S)


@router.get("/health")
async def health(core: CoreDep) -> JSONResponse:
    """200 once the robot, sensors and streams are running; 503 otherwise."""
    if not core.ready or not core.control.alive:
        return JSONResponse({"status": "not ready", "schema": SCHEMA_VERSION}, status_code=503)
    return JSONResponse({"status": "ok", "schema": SCHEMA_VERSION})


@router.get("/state", response_model=None)
async def state(core: CoreDep) -> dict[str, object] | JSONResponse:
    """Arms (robot world frame, quaternion w,x,y,z), sensors, recording, clients, errors."""
    try:
        return await _on_control(core, core.api_state)  # type: ignore[return-value]
    except (TimeoutError, RuntimeError) as exc:
        return JSONResponse({"error": f"control thread busy: {exc!r}"}, status_code=503)


@router.get("/protocol")
async def protocol(core: CoreDep) -> JSONResponse:
    """The schema version and the client-independent part of ``welcome``."""
    import json

    info: dict[str, object] = await _on_control(core, core.rig_info)  # type: ignore[assignment]
    body = {"schema": SCHEMA_VERSION}
    for key, value in info.items():
        if isinstance(value, list):
            body[key] = [json.loads(to_json(v)) for v in value]
        elif hasattr(value, "model_dump"):
            body[key] = value.model_dump()
        else:
            body[key] = value
    return JSONResponse(body)
