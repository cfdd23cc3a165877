"""REST endpoints: health, observable state, protocol description, the twin (typed; OpenAPI at
``/api/docs``). None of them waits for the control thread."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, HTTPException, Request
from fastapi.responses import JSONResponse

from tactar.server._core import ServerCore
from tactar.server._messages import RigInfo, SceneMsg
from tactar.server._rest import ApiState, Health


def get_core(request: Request) -> ServerCore:
    return request.app.state.core


CoreDep = Annotated[ServerCore, Depends(get_core)]

router = APIRouter(prefix="/api", tags=["api"])


@router.get("/health", response_model=Health, responses={503: {"model": Health}})
async def health(core: CoreDep) -> JSONResponse:
    """200 once the robot, sensors and streams are running and the control loop beats;
    503 with the reason while starting, stopping or stalled."""
    h = core.health()
    return JSONResponse(h.model_dump(by_alias=True), status_code=200 if h.status == "ok" else 503)


@router.get("/state", response_model=ApiState)
async def state(core: CoreDep) -> ApiState:
    """Arms (robot world frame, quaternion w,x,y,z), sensors, recording, clients, errors,
    the control loop, and ``fault`` (non-empty while the watchdog holds the arms). The
    newest state tick's view."""
    return core.api_state()


@router.get("/protocol", response_model=RigInfo, response_model_by_alias=True)
async def protocol(core: CoreDep) -> RigInfo:
    """The schema version and the client-independent part of ``welcome``."""
    return core.rig_info()


@router.get("/scene", response_model=SceneMsg, responses={404: {"description": "no twin"}})
async def scene(core: CoreDep) -> SceneMsg:
    """The digital twin's description (the ``scene`` message); 404 when the robot has no
    model to show. Body poses stream over the WebSocket (kind-3 frames)."""
    if core.downlink.scene is None:
        raise HTTPException(status_code=404, detail="this robot has no twin")
    return core.downlink.scene
