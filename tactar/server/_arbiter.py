"""Who controls the robot: at most one client, with the token, handed over safely.

Runs on the control thread. A client with the token becomes the controller on hello when
nobody controls; another token holder takes over with ``take_control`` only while the
controller's clutch is released; the controller gone (or handing over) releases every
clutch and holds the arms.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from tactar.server._hub import Client

if TYPE_CHECKING:
    from tactar.server._core import ServerCore


class ControlArbiter:
    """The controller and the control thread's view of the connections."""

    def __init__(self, core: ServerCore) -> None:
        self._core = core
        self.controller_id: int | None = None
        self.clients: dict[int, Client] = {}

    @property
    def controller(self) -> Client | None:
        return self.clients.get(self.controller_id) if self.controller_id else None

    def is_controller(self, client: Client) -> bool:
        return client.id == self.controller_id

    def connect(self, client: Client) -> None:
        self.clients[client.id] = client

    def disconnect(self, client: Client) -> None:
        self.clients.pop(client.id, None)
        if self.controller_id == client.id:
            self.controller_id = None
            self._core.teleop.release_all("client gone")
            self._core.downlink.event("control", {"controller_id": None})

    def role_on_hello(self, client: Client, want_control: bool) -> str:
        """Make ``client`` the controller if it may be; the reason it only watches, or ""."""
        if not want_control:
            return "watching by request"
        if not client.has_token:
            return "no valid token in the URL: watch only"
        if self.controller_id is not None and self.controller_id != client.id:
            return f"client {self.controller_id} controls; send take_control to take over"
        self.set_controller(client)
        return ""

    def take_control(self, client: Client) -> str:
        """Hand control to ``client``; why not, or "" when granted (or already held)."""
        if not client.has_token:
            return "no valid token: watch only"
        if self.controller_id == client.id:
            return ""
        if self.controller_id is not None and self._core.teleop.any_engaged:
            return "the controller's clutch is held"
        self.set_controller(client)
        return ""

    def release_control(self, client: Client) -> None:
        self.set_controller(None)
        client.role = "watch"

    def set_controller(self, client: Client | None) -> None:
        old = self.controller
        if old is not None and old is not client:
            old.role = "watch"
        if client is not None:
            client.role = "control"
            client.last_seq = None
        self._core.teleop.release_all("control handed over")
        self.controller_id = client.id if client is not None else None
        self._core.downlink.event("control", {"controller_id": self.controller_id})

    def last_uplink_ns(self) -> int | None:
        """When the controller's newest message arrived (stamped on the loop, so a message
        still waiting for the control thread counts: the deadman measures the link)."""
        controller = self.controller
        return None if controller is None else controller.last_received_ns
