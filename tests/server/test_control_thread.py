"""The control thread on its own: it cannot die, it is fair, its watchdog fires."""

from __future__ import annotations

import asyncio
import threading
import time

import pytest

from tactar.server._control import ControlThread
from tests.server.server_doubles import wait_for


@pytest.fixture
def ticks() -> list[int]:
    return []


def make(ticks: list[int], **kw: object) -> ControlThread:
    ct = ControlThread(ticks.append, period_s=0.01, **kw)  # type: ignore[arg-type]
    ct.start()
    return ct


def test_a_caller_that_gives_up_does_not_kill_the_loop(ticks: list[int]) -> None:
    """The REST handler waits a while for its job and then cancels it; the job must be
    skipped (or finish), never raise InvalidStateError on the control thread."""
    ct = make(ticks)
    try:
        async def give_up() -> None:
            blocker = ct.call(time.sleep, 0.5)  # running when the next one is given up
            with pytest.raises(TimeoutError):
                await asyncio.wait_for(asyncio.wrap_future(ct.call(lambda: 42)), 0.2)
            with pytest.raises(TimeoutError):  # giving up on the running one too
                await asyncio.wait_for(asyncio.wrap_future(blocker), 0.1)

        asyncio.run(give_up())
        assert ct.call(lambda: "still here").result(timeout=2) == "still here"
        n = len(ticks)
        wait_for(lambda: len(ticks) > n + 5, timeout_s=2)
        assert ct.alive and ct.stats.loop_errors == 0
    finally:
        ct.stop()


def test_a_failing_tick_is_reported_and_the_loop_goes_on() -> None:
    calls: list[int] = []
    errors: list[BaseException] = []

    def tick(now_ns: int) -> None:
        calls.append(now_ns)
        if len(calls) == 3:
            raise RuntimeError("a bug in the tick")

    ct = ControlThread(tick, period_s=0.01, on_error=errors.append)
    ct.start()
    try:
        wait_for(lambda: len(calls) > 10, timeout_s=3)
        assert len(errors) == 1 and "a bug in the tick" in str(errors[0])
        assert ct.alive and ct.stats.tick_errors == 1
    finally:
        ct.stop()


def test_a_failing_job_goes_to_its_caller(ticks: list[int]) -> None:
    ct = make(ticks)
    try:
        fut = ct.call(lambda: 1 / 0)
        with pytest.raises(ZeroDivisionError):
            fut.result(timeout=2)
        ct.submit(lambda: 1 / 0)  # nobody waits: logged, not raised
        assert ct.call(lambda: 5).result(timeout=2) == 5
    finally:
        ct.stop()


def test_a_flooding_lane_loses_only_its_own_jobs(ticks: list[int]) -> None:
    gate = threading.Event()
    ct = make(ticks, lane_limit=16, priority_lane=lambda: "controller")
    done: list[str] = []
    try:
        ct.submit(gate.wait, 5.0)  # hold the loop while the lanes fill
        time.sleep(0.05)
        accepted = sum(ct.submit(done.append, "flood", lane="flooder") for _ in range(1000))
        for i in range(10):
            assert ct.submit(done.append, f"frame{i}", lane="controller")
        assert accepted == 16 and ct.stats.dropped == 1000 - 16
        gate.set()
        wait_for(lambda: len(done) == 26, timeout_s=3)
        # the controller's lane is served first, in order
        assert done[:10] == [f"frame{i}" for i in range(10)]
    finally:
        gate.set()
        ct.stop()


def test_lanes_take_turns(ticks: list[int]) -> None:
    gate = threading.Event()
    ct = make(ticks)
    order: list[str] = []
    try:
        ct.submit(gate.wait, 5.0)
        time.sleep(0.05)
        for i in range(3):
            ct.submit(order.append, f"a{i}", lane="a")
        for i in range(3):
            ct.submit(order.append, f"b{i}", lane="b")
        gate.set()
        wait_for(lambda: len(order) == 6, timeout_s=3)
        assert order == ["a0", "b0", "a1", "b1", "a2", "b2"]
    finally:
        gate.set()
        ct.stop()


def test_the_watchdog_reports_a_stall_once_and_its_end(ticks: list[int]) -> None:
    stalls: list[float] = []
    ct = make(ticks, stall_s=0.2, on_stall=stalls.append)
    try:
        ct.submit(time.sleep, 0.6)
        wait_for(lambda: ct.stalled, timeout_s=2)
        wait_for(lambda: not ct.stalled, timeout_s=3)
        assert len(stalls) == 1 and stalls[0] >= 0.2
        assert ct.stats.stalls == 1 and ct.stats.longest_stall_s >= 0.4
        assert ct.alive
    finally:
        ct.stop()
