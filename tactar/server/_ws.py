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


@router.websocket("/ws")
async def websocket_endpoint(websocket: WebSocket, token: str | None = None) -> None:
    """``/ws?token=...``: the session token makes a client eligible to control."""
    core: ServerCore = websocket.app.state.core
    await websocket.accept()
    client = Client(core.hub.new_id(), websocket, has_token=core.token_ok(token))
    core.open_client(client)
    sender = asyncio.create_task(client.run_sender(), name=f"tactar-send-{client.id}")
    try:
        while True:
            event = await websocket.receive()
            if event["type"] == "websocket.disconnect":
                break
            if event.get("text") is not None:
                core.receive_text(client, event["text"])
            elif event.get("bytes") is not None:
                core.receive_bytes(client, event["bytes"])
    except (WebSocketDisconnect, RuntimeError, OSError) as exc:
        log.debug("client %d receive stopped: %s", client.id, exc)
    finally:
        core.close_client(client)
        sender.cancel()
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await sender
