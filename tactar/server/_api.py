"""REST endpoints: health, observable state, protocol description."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Request
from fastapi.responses import JSONResponse

from tactar.server._core import ServerCore
from tactar.server._messages import SCHEMA_VERSION, to_json


def get_core(request: Request) -> ServerCore:
    return request.app.state.core


CoreDep = Annotated[ServerCore, Depends(get_core)]

router = APIRouter(prefix="/api", tags=["api"])


@router.get("/health")
async def health(core: CoreDep) -> JSONResponse:
    """200 once the robot, sensors and streams are running and the control loop beats;
    503 with the reason otherwise. Never waits for the control thread."""
    reason = ""
    if not core.ready:
        reason = "starting or stopping"
    elif not core.control.alive:
        reason = "control loop stopped"
    elif core.control.stalled:
        reason = f"control loop stalled for {core.control.stalled_s:.2f} s (arms held)"
    if reason:
        return JSONResponse({"status": "not ready", "reason": reason, "schema": SCHEMA_VERSION},
                            status_code=503)
    return JSONResponse({"status": "ok", "schema": SCHEMA_VERSION})


@router.get("/state")
async def state(core: CoreDep) -> dict[str, object]:
    """Arms (robot world frame, quaternion w,x,y,z), sensors, recording, clients, errors,
    and ``fault`` (non-empty while the control loop is stalled). Never waits for the
    control thread: it is the newest state tick's view."""
    return core.api_state()


@router.get("/protocol")
async def protocol(core: CoreDep) -> JSONResponse:
    """The schema version and the client-independent part of ``welcome``."""
    import json

    info = core.rig_info()
    body = {"schema": SCHEMA_VERSION}
    for key, value in info.items():
        if isinstance(value, list):
            body[key] = [json.loads(to_json(v)) for v in value]
        elif hasattr(value, "model_dump"):
            body[key] = value.model_dump()
        else:
            body[key] = value
    return JSONResponse(body)
