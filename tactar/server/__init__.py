"""The teleoperation server: the WebXR page, a REST API and the WebSocket on one origin.

``create_app(settings, rig=...)`` builds the FastAPI app (its lifespan owns the robot,
sensors and cameras); ``serve(settings)`` runs it with uvicorn; ``ServerThread`` runs it
on a loopback port in a thread. The wire protocol is docs/protocol.md; its messages are
in :mod:`tactar.server.protocol`.
"""

from tactar.server import protocol, rest
from tactar.server._app import create_app
from tactar.server._banner import banner
from tactar.server._build import build_rig
from tactar.server._core import ServerCore
from tactar.server._operator import OperatorConfig, ScriptedOperator, record_through_server
from tactar.server._recording import attach_recorder
from tactar.server._rig import (
    ArrowFeed,
    ArrowSample,
    CameraFeed,
    EpisodeRecorder,
    NullRecorder,
    Rig,
    TactileFeed,
)
from tactar.server._run import ServerThread, listen_socket, serve
from tactar.server._settings import (
    CameraConfig,
    SensorConfig,
    ServeSettings,
    StreamSettings,
    load_settings,
    session_token,
)
from tactar.server._tls import (
    CertificatePaths,
    certificate_fingerprint,
    ensure_certificate,
    lan_addresses,
)
from tactar.server._tracking_process import ProcessTactileFeed

__all__ = [
    "ArrowFeed",
    "ArrowSample",
    "CameraConfig",
    "CameraFeed",
    "CertificatePaths",
    "EpisodeRecorder",
    "NullRecorder",
    "OperatorConfig",
    "ProcessTactileFeed",
    "Rig",
    "ScriptedOperator",
    "SensorConfig",
    "ServeSettings",
    "ServerCore",
    "ServerThread",
    "StreamSettings",
    "TactileFeed",
    "attach_recorder",
    "banner",
    "build_rig",
    "certificate_fingerprint",
    "create_app",
    "ensure_certificate",
    "lan_addresses",
    "listen_socket",
    "load_settings",
    "protocol",
    "record_through_server",
    "rest",
    "serve",
    "session_token",
]
