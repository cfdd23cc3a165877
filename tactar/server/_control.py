"""The control thread: the only thread that touches the robot and the teleop state.

The event loop only moves bytes; every parsed uplink message, every connect and
disconnect and the periodic state tick run here, one at a time and in arrival order. A
robot call that blocks (the simulator's lock, a real arm's socket) therefore never delays
the tactile or camera streams.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import logging
import queue
import threading
import time
from collections.abc import Callable
from typing import Any

log = logging.getLogger("tactar.server")


class ControlThread:
    """Runs submitted jobs in order and ``tick(now_ns)`` every ``period_s``.

    Args:
        tick: the periodic job (deadman, state stream).
        period_s: its period.
        max_queue: jobs waiting beyond this are dropped (counted in ``dropped``).
    """

    def __init__(self, tick: Callable[[int], None], *, period_s: float,
                 max_queue: int = 2048) -> None:
        self._tick = tick
        self._period_s = period_s
        self._jobs: queue.Queue[tuple[Callable[..., Any], tuple[Any, ...],
                                      concurrent.futures.Future[Any] | None]] = queue.Queue(
            maxsize=max_queue
        )
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="tactar-control", daemon=True)
        self.dropped = 0
        self.ticks = 0

    def start(self) -> None:
        self._thread.start()

    def submit(self, fn: Callable[..., Any], *args: Any) -> None:
        """Queue ``fn(*args)``; never blocks (drops when the queue is full)."""
        try:
            self._jobs.put_nowait((fn, args, None))
        except queue.Full:
            self.dropped += 1

    def call(self, fn: Callable[..., Any], *args: Any) -> concurrent.futures.Future[Any]:
        """Queue ``fn(*args)`` and return a future of its result."""
        fut: concurrent.futures.Future[Any] = concurrent.futures.Future()
        try:
            self._jobs.put_nowait((fn, args, fut))
        except queue.Full:
            fut.set_exception(RuntimeError("control thread overloaded"))
        return fut

    @property
    def alive(self) -> bool:
        return self._thread.is_alive() and not self._stop.is_set()

    @property
    def is_control_thread(self) -> bool:
        return threading.current_thread() is self._thread

    def _run(self) -> None:
        next_tick = time.monotonic()
        while not self._stop.is_set():
            timeout = next_tick - time.monotonic()
            if timeout > 0:
                with contextlib.suppress(queue.Empty):  # _run_job itself never raises
                    self._run_job(self._jobs.get(timeout=timeout))
            else:
                # the tick is due: first apply what already arrived (after a stall the
                # deadman must see the frames that are waiting, not fire past them)
                for _ in range(self._jobs.qsize()):
                    try:
                        self._run_job(self._jobs.get_nowait())
                    except queue.Empty:
                        break
            now = time.monotonic()
            if now >= next_tick:
                try:
                    self._tick(time.monotonic_ns())
                except Exception:
                    log.exception("state tick failed")
                self.ticks += 1
                next_tick += self._period_s
                if next_tick < now - self._period_s:  # fell behind: do not burst
                    next_tick = now + self._period_s

    @staticmethod
    def _run_job(job: tuple[Callable[..., Any], tuple[Any, ...],
                            concurrent.futures.Future[Any] | None]) -> None:
        fn, args, fut = job
        try:
            result = fn(*args)
        except Exception as exc:
            log.exception("control job %s failed", getattr(fn, "__name__", fn))
            if fut is not None:
                fut.set_exception(exc)
        else:
            if fut is not None:
                fut.set_result(result)

    def stop(self, timeout_s: float = 5.0) -> None:
        """Finish the job in progress, then stop; queued jobs are dropped."""
        self._stop.set()
        if self._thread.is_alive() and not self.is_control_thread:
            self._thread.join(timeout=timeout_s)
