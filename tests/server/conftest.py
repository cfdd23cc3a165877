"""Fixtures of the server tests: the real server on a loopback port with test doubles."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from tactar.server import Rig, ServerThread
from tactar.tactile._profile import load_profile
from tests.server.server_doubles import ManualFeed, make_settings
from tests.teleop.teleop_doubles import RecordingRobot


@pytest.fixture
def robot() -> RecordingRobot:
    return RecordingRobot()


@pytest.fixture
def feed() -> ManualFeed:
    return ManualFeed()


@pytest.fixture
def server(tmp_path: Path, robot: RecordingRobot, feed: ManualFeed) -> Iterator[ServerThread]:
    rig = Rig(robot=robot, feeds=[feed], wrench_profile=load_profile("ft-6axis"))
    with ServerThread(make_settings(tmp_path), rig=rig) as srv:
        yield srv


@pytest.fixture
def http(server: ServerThread) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=server.url, timeout=10.0) as client:
        yield client
