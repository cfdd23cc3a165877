"""Running the app: ``serve`` (blocking, with the banner) and ``ServerThread`` (tests, bench)."""

from __future__ import annotations

import asyncio
import contextlib
import gc
import logging
import re
import socket
import threading
import time
from collections.abc import Callable
from types import TracebackType

import uvicorn
from fastapi import FastAPI

from tactar.errors import ConfigError
from tactar.server._app import create_app
from tactar.server._core import ServerCore
from tactar.server._rig import Rig
from tactar.server._settings import ServeSettings
from tactar.server._tls import CertificatePaths, ensure_certificate

log = logging.getLogger("tactar.server")


def _websocket_protocol(client_stall_s: float) -> type | str:
    """uvicorn's WebSocket protocol, made to let go of clients that stopped reading.

    * A client whose socket accepted nothing for ``client_stall_s`` (the transport stayed
      paused above its high-water mark) is aborted: its buffers are freed at once, without
      the close handshake it would never read.
    * On a keepalive ping timeout the connection is aborted too (uvicorn's close would wait
      forever to flush data the peer does not read).
    * A client that stopped reading and then sent its close frame leaves the connection
      half-closed; uvicorn's shutdown then raises ``InvalidState`` out of ``Server.run``.
      Such a connection is dropped at once.
    """
    try:
        from uvicorn.protocols.websockets.websockets_sansio_impl import (
            WebSocketsSansIOProtocol,
        )
        from websockets.exceptions import InvalidState
    except ImportError:  # an older uvicorn: its own implementation
        return "auto"

    class StallSafeProtocol(WebSocketsSansIOProtocol):
        _stall_timer: asyncio.TimerHandle | None = None

        def pause_writing(self) -> None:
            super().pause_writing()
            if self._stall_timer is None:
                self._stall_timer = self.loop.call_later(client_stall_s, self._drop_stalled)

        def resume_writing(self) -> None:
            super().resume_writing()
            self._cancel_stall_timer()

        def _cancel_stall_timer(self) -> None:
            if self._stall_timer is not None:
                self._stall_timer.cancel()
                self._stall_timer = None

        def _drop_stalled(self) -> None:
            self._stall_timer = None
            log.warning("dropping a client that read nothing for %.1f s (%s)",
                        client_stall_s, self.client)
            self.transport.abort()

        def keepalive_timeout(self) -> None:
            super().keepalive_timeout()
            self.transport.abort()

        def connection_lost(self, exc: Exception | None) -> None:
            self._cancel_stall_timer()
            super().connection_lost(exc)

        def shutdown(self) -> None:
            try:
                super().shutdown()
            except InvalidState:
                self.transport.abort()  # what is left unsent is for a client that left

    return StallSafeProtocol


class RedactTokens(logging.Filter):
    """Removes the session token from log lines (uvicorn logs every WebSocket URL)."""

    _PATTERN = re.compile(r"(token=)[^&\s\"']+")

    def filter(self, record: logging.LogRecord) -> bool:
        if record.args:
            record.args = tuple(
                self._PATTERN.sub(r"\1<redacted>", a) if isinstance(a, str) else a
                for a in (record.args if isinstance(record.args, tuple) else (record.args,))
            )
        if isinstance(record.msg, str) and "token=" in record.msg:
            record.msg = self._PATTERN.sub(r"\1<redacted>", record.msg)
        return True


def redact_tokens_in_logs() -> None:
    """Install :class:`RedactTokens` on uvicorn's loggers and their handlers (idempotent)."""
    for name in ("uvicorn", "uvicorn.error", "uvicorn.access", "tactar"):
        logger = logging.getLogger(name)
        if not any(isinstance(f, RedactTokens) for f in logger.filters):
            logger.addFilter(RedactTokens())
        for handler in logger.handlers:
            if not any(isinstance(f, RedactTokens) for f in handler.filters):
                handler.addFilter(RedactTokens())


def _uvicorn_config(app: FastAPI, settings: ServeSettings, cert: CertificatePaths | None,
                    ) -> uvicorn.Config:
    config = _make_uvicorn_config(app, settings, cert)
    redact_tokens_in_logs()  # after uvicorn configured its loggers
    return config


def _make_uvicorn_config(app: FastAPI, settings: ServeSettings, cert: CertificatePaths | None,
                         ) -> uvicorn.Config:
    return uvicorn.Config(
        app,
        host=settings.host,
        port=settings.port,
        log_level=settings.log_level,
        ssl_certfile=str(cert.cert) if cert else None,
        ssl_keyfile=str(cert.key) if cert else None,
        ws=_websocket_protocol(settings.streams.client_stall_s),
        ws_max_size=settings.streams.ws_max_size_bytes,
        ws_per_message_deflate=False,  # compressing JPEGs and float arrays costs, never pays
        ws_ping_interval=5.0,
        ws_ping_timeout=10.0,
        lifespan="on",
        timeout_graceful_shutdown=3,  # a stalled client must not keep the server up
        access_log=False,
    )


def listen_socket(settings: ServeSettings) -> socket.socket:
    """The bound listening socket, with a bounded kernel send buffer.

    Accepted connections inherit ``SO_SNDBUF`` (Linux): a slow client then backs up into
    the server's one-per-stream slots, where stale frames are dropped, instead of seconds
    of stale frames queued in the kernel.
    """
    family = socket.AF_INET6 if ":" in settings.host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, settings.streams.socket_send_buffer_bytes)
    try:
        sock.bind((settings.host, settings.port))
    except OSError as exc:
        sock.close()
        raise ConfigError(
            f"cannot listen on {settings.host}:{settings.port} ({exc.strerror}); "
            "choose another --port or stop the other server"
        ) from exc
    sock.set_inheritable(True)
    return sock


def serve(settings: ServeSettings, *, rig: Rig | None = None,
          on_ready: Callable[[str, CertificatePaths | None], None] | None = None) -> None:
    """Run until Ctrl-C. ``on_ready(token, cert)`` is called once the server listens."""
    cert = ensure_certificate(settings.resolved_config_dir() / "tls") if settings.tls else None
    app = create_app(settings, rig=rig)
    server = uvicorn.Server(_uvicorn_config(app, settings, cert))
    original_startup = server.startup

    async def startup(sockets: list[socket.socket] | None = None) -> None:
        await original_startup(sockets=sockets)
        if server.started:
            freeze_startup_heap()
            if on_ready is not None:
                on_ready(app.state.token, cert)

    server.startup = startup  # type: ignore[method-assign]
    sock = listen_socket(settings)
    try:
        with contextlib.suppress(KeyboardInterrupt):  # uvicorn re-raises Ctrl-C after shutdown
            server.run(sockets=[sock])
    finally:
        sock.close()
        _close_core(app)


def freeze_startup_heap() -> None:
    """Keep what start-up made (modules, the MuJoCo model, a policy) out of the garbage
    collector's sight: a full collection walks every object with every thread stopped, tens
    of ms on a slow machine (hundreds in a big process), which the 200 ms deadman and the
    fast loop feel. What the running server allocates is collected as before."""
    gc.collect()
    gc.freeze()


def _close_core(app: FastAPI) -> None:
    """The rig is closed even when uvicorn's shutdown fails before the lifespan's."""
    core = getattr(app.state, "core", None)
    if core is not None:
        core.close_sync()


class ServerThread:
    """The real server on a loopback port in a background thread.

    ``settings.port = 0`` picks a free port (read ``port`` afterwards). Use it as a
    context manager; ``url``, ``ws_url``, ``token`` and ``core`` tell how to reach it.
    """

    def __init__(self, settings: ServeSettings, *, rig: Rig | None = None,
                 startup_timeout_s: float = 30.0) -> None:
        self.settings = settings
        self.cert = (
            ensure_certificate(settings.resolved_config_dir() / "tls") if settings.tls else None
        )
        self.app = create_app(settings, rig=rig)
        self.token: str = self.app.state.token
        self._sock = listen_socket(settings)
        self.port: int = self._sock.getsockname()[1]
        self._server = uvicorn.Server(_uvicorn_config(self.app, settings, self.cert))
        # older uvicorn installs signal handlers (main thread only); newer ones skip them
        # off the main thread and have no such method
        self._server.install_signal_handlers = lambda: None  # type: ignore[attr-defined]
        self._thread = threading.Thread(target=self._run, name="tactar-server", daemon=True)
        self._timeout_s = startup_timeout_s
        self.error: BaseException | None = None

    def _run(self) -> None:
        try:
            self._server.run(sockets=[self._sock])
        except BaseException as exc:  # surfaced by start()
            self.error = exc
        finally:
            _close_core(self.app)

    @property
    def scheme(self) -> str:
        return "https" if self.cert else "http"

    @property
    def url(self) -> str:
        return f"{self.scheme}://{self.settings.host}:{self.port}"

    @property
    def ws_url(self) -> str:
        ws = "wss" if self.cert else "ws"
        return f"{ws}://{self.settings.host}:{self.port}/ws"

    @property
    def core(self) -> ServerCore:
        """The running server's state (set by the lifespan)."""
        return self.app.state.core

    def start(self) -> ServerThread:
        self._thread.start()
        deadline = time.monotonic() + self._timeout_s
        while not self._server.started:
            if self.error is not None or not self._thread.is_alive():
                raise RuntimeError(f"server failed to start: {self.error!r}")
            if time.monotonic() > deadline:
                self.close()
                raise TimeoutError("server did not start in time")
            time.sleep(0.01)
        return self

    def close(self) -> None:
        self._server.should_exit = True
        if self._thread.is_alive():
            self._thread.join(timeout=10.0)
        self._sock.close()

    def __enter__(self) -> ServerThread:
        return self.start()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()
