"""The WebSocket endpoint: one receive loop and one sender task per client."""

from __future__ import annotations

import asyncio
import contextlib
import logging

from fastapi import APIRouter, WebSocket, WebSocketDisconnect

from tactar.server._core import ServerCore
from tactar.server._hub import Client

log = logging.getLogger("tactar.server")

router = APIRouter(tags=["websocket"])

_FLUSH_BEFORE_CLOSE_S = 1.0


@router.websocket("/ws")
async def websocket_endpoint(websocket: WebSocket, token: str | None = None) -> None:
    """``/ws?token=...``: the session token makes a client eligible to control."""
    core: ServerCore = websocket.app.state.core
    await websocket.accept()
    client = Client(core.hub.new_id(), websocket, has_token=core.token_ok(token))
    core.connect(client)
    sender = asyncio.create_task(client.run_sender(), name=f"tactar-send-{client.id}")
    try:
        while True:
            event = await websocket.receive()
            if event["type"] == "websocket.disconnect":
                break
            if event.get("text") is not None:
                core.handle_text(client, event["text"])
            elif event.get("bytes") is not None:
                core.handle_bytes(client, event["bytes"])
            if client.close_code is not None:
                await _flush(client)
                await websocket.close(code=client.close_code)
                break
    except (WebSocketDisconnect, RuntimeError, OSError) as exc:
        log.debug("client %d receive stopped: %s", client.id, exc)
    finally:
        core.disconnect(client)
        sender.cancel()
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await sender


async def _flush(client: Client) -> None:
    loop = asyncio.get_running_loop()
    deadline = loop.time() + _FLUSH_BEFORE_CLOSE_S
    while client.pending and loop.time() < deadline:
        await asyncio.sleep(0.01)
