"""Per-client send slots: the newest message of each stream replaces an unsent one.

Each client has a bounded queue of replies (welcome, errors, pongs, events) and one slot
per stream (``state``, each sensor, each camera). One sender task per client drains
replies first, then the fast streams (state, arrows), then at most one bulk frame (camera)
before looking at the fast streams again. A slow client therefore sees drops, never a
growing queue, and a camera frame never waits in front of a tactile frame.
"""

from __future__ import annotations

import asyncio
import collections
import logging
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Literal

from starlette.websockets import WebSocket, WebSocketDisconnect

log = logging.getLogger("tactar.server")

Payload = str | bytes
Role = Literal["control", "watch"]
_REPLY_LIMIT = 64


@dataclass
class ClientStats:
    sent: int = 0
    dropped: int = 0
    replies_dropped: int = 0
    uplink_dropped: int = 0
    """Messages from this client dropped because its control-thread lane was full."""
    errors: Counter[str] = field(default_factory=Counter)


class UplinkBudget:
    """A token bucket on a client's uplink: ``rate_hz`` messages a second, ``burst`` at once.

    The receive loop waits for a token before it reads the next message, so a client that
    sends faster is slowed down by TCP itself (its socket fills) and costs the server
    nothing beyond the budget; a well-behaved client never waits.
    """

    def __init__(self, rate_hz: float, burst: int) -> None:
        self.rate_hz = float(rate_hz)
        self.burst = float(burst)
        self._tokens = self.burst
        self._t = time.monotonic()
        self.throttled_s = 0.0
        """Total time this client was made to wait."""

    def delay_s(self) -> float:
        """Take a token; the seconds to wait before it is there (0: read now)."""
        now = time.monotonic()
        self._tokens = min(self.burst, self._tokens + (now - self._t) * self.rate_hz)
        self._t = now
        self._tokens -= 1.0
        if self._tokens >= 0.0:
            return 0.0
        wait = -self._tokens / self.rate_hz
        self.throttled_s += wait
        return wait


class Client:
    """One WebSocket connection and its send slots. Only touch it from the event loop."""

    def __init__(self, client_id: int, websocket: WebSocket, *, has_token: bool,
                 uplink: UplinkBudget | None = None) -> None:
        self.id = client_id
        self.ws = websocket
        self.has_token = has_token
        self.uplink = uplink or UplinkBudget(rate_hz=1000.0, burst=200)
        self.last_received_ns: int | None = None
        """Monotonic time the last message from this client arrived (the deadman's clock)."""
        self.role: Role = "watch"
        self.greeted = False
        """Loop side: the welcome is queued, streams may flow."""
        self.hello_ok = False
        """Control-thread side: a valid hello was handled."""
        self.label = ""
        self.last_seq: int | None = None
        self.close_code: int | None = None
        """Set when the connection must be closed after the pending replies."""
        self.stats = ClientStats()
        self.last_error_sent: dict[str, float] = {}
        self._replies: collections.deque[Payload] = collections.deque()
        self._fast: dict[str, Payload] = {}
        self._bulk: dict[str, Payload] = {}
        self._wake = asyncio.Event()
        self._closed = False

    # --------------------------------------------------------------- producers

    def reply(self, payload: Payload) -> None:
        if len(self._replies) >= _REPLY_LIMIT:
            self._replies.popleft()
            self.stats.replies_dropped += 1
        self._replies.append(payload)
        self._wake.set()

    def offer(self, key: str, payload: Payload, *, bulk: bool = False) -> None:
        """Put the newest message of stream ``key``; an unsent older one is dropped."""
        if not self.greeted:
            return
        slots = self._bulk if bulk else self._fast
        if key in slots:
            self.stats.dropped += 1
        slots[key] = payload
        self._wake.set()

    @property
    def pending(self) -> int:
        """Messages waiting (bounded by replies + one per stream)."""
        return len(self._replies) + len(self._fast) + len(self._bulk)

    # ------------------------------------------------------------------ sender

    def _next(self) -> Payload | None:
        if self._replies:
            return self._replies.popleft()
        for slots in (self._fast, self._bulk):
            if slots:
                key = next(iter(slots))
                return slots.pop(key)
        return None

    async def run_sender(self) -> None:
        """Send until the socket closes; returns quietly on a disconnect."""
        try:
            while not self._closed:
                await self._wake.wait()
                self._wake.clear()
                while (payload := self._next()) is not None:
                    if isinstance(payload, bytes):
                        await self.ws.send_bytes(payload)
                    else:
                        await self.ws.send_text(payload)
                    self.stats.sent += 1
        except (WebSocketDisconnect, RuntimeError, OSError) as exc:
            log.debug("client %d sender stopped: %s", self.id, exc)
        except Exception as exc:  # websockets' ConnectionClosed and friends
            log.debug("client %d sender stopped: %r", self.id, exc)

    def stop(self) -> None:
        self._closed = True
        self._wake.set()


class Hub:
    """All connected clients."""

    def __init__(self) -> None:
        self.clients: dict[int, Client] = {}
        self._next_id = 1

    def new_id(self) -> int:
        cid = self._next_id
        self._next_id += 1
        return cid

    def add(self, client: Client) -> None:
        self.clients[client.id] = client

    def remove(self, client: Client) -> None:
        client.stop()
        self.clients.pop(client.id, None)

    def broadcast(self, key: str, payload: Payload, bulk: bool = False) -> None:
        for c in list(self.clients.values()):
            c.offer(key, payload, bulk=bulk)

    def broadcast_reply(self, payload: Payload) -> None:
        for c in list(self.clients.values()):
            if c.greeted:
                c.reply(payload)
