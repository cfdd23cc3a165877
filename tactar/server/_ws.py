"""The WebSocket endpoint: one receive loop and one sender task per client."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from urllib.parse import urlsplit

from fastapi import APIRouter, WebSocket, WebSocketDisconnect

from tactar.server._core import ServerCore
from tactar.server._hub import Client, UplinkBudget

log = logging.getLogger("tactar.server")

router = APIRouter(tags=["websocket"])


def origin_allowed(origin: str | None, host: str | None, allowed: list[str]) -> bool:
    """Browsers always send ``Origin``: only the page's own origin (same host and port as
    the request) and the configured ones may connect. Non-browser clients (scripts, the
    preview) send none and are let in; they cannot be driven by another site's page."""
    if origin is None:
        return True
    if origin in allowed or "*" in allowed:
        return True
    parts = urlsplit(origin)
    return bool(parts.netloc) and host is not None and parts.netloc.lower() == host.lower()


@router.websocket("/ws")
async def websocket_endpoint(websocket: WebSocket, token: str | None = None) -> None:
    """``/ws?token=...``: the session token makes a client eligible to control."""
    core: ServerCore = websocket.app.state.core
    origin = websocket.headers.get("origin")
    if not origin_allowed(origin, websocket.headers.get("host"), core.settings.allowed_origins):
        log.warning("refused a WebSocket from foreign origin %r (add it to allowed_origins "
                    "in the config to let it in)", origin)
        await websocket.close(code=1008)  # before accept: the handshake gets HTTP 403
        return
    await websocket.accept()
    s = core.settings.streams
    has_token = core.token_ok(token)
    rate_hz = s.uplink_max_hz if has_token else s.watcher_uplink_max_hz
    client = Client(core.hub.new_id(), websocket, has_token=has_token,
                    uplink=UplinkBudget(rate_hz, s.uplink_burst))
    core.open_client(client)
    sender = asyncio.create_task(client.run_sender(), name=f"tactar-send-{client.id}")
    try:
        while True:
            delay = client.uplink.delay_s()
            if delay > 0:  # over its budget: read later (TCP slows the sender down)
                if client.uplink.throttled_s > s.uplink_flood_s:
                    log.warning("client %d (%s) floods its uplink: disconnected", client.id,
                                client.label or "no hello")
                    await websocket.close(code=1008, reason="uplink flood")
                    break
                await asyncio.sleep(delay)
            event = await websocket.receive()
            if event["type"] == "websocket.disconnect":
                break
            client.last_received_ns = time.monotonic_ns()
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
