"""The control thread: the only thread that touches the robot and the teleop state.

The event loop only moves bytes; every parsed uplink message, every connect and
disconnect and the periodic state tick run here, one at a time. A robot call that blocks
(the simulator's lock, a real arm's socket) therefore never delays the tactile or camera
streams.

Jobs wait in *lanes*, one per client plus one for the server itself, each bounded on its
own: a client that floods can only lose its own messages. The server's lane goes first,
then the lane of the controlling client (its frames are never behind a watcher's), then
the others in turn. Order within a lane is kept (a client's connect, its messages and its
disconnect arrive in that order).

The loop cannot die: a job's failure goes to its caller, a failing tick is logged and
reported to ``on_error`` (which holds the arms) and the loop goes on. A watchdog thread
holds the arms through ``on_stall`` if the loop ever stops beating for ``stall_s``.
"""

from __future__ import annotations

import collections
import concurrent.futures
import logging
import threading
import time
from collections.abc import Callable, Hashable
from dataclasses import dataclass
from typing import Any

log = logging.getLogger("tactar.server")

SERVER_LANE = "server"
"""The lane of the server's own jobs (REST calls, shutdown): always served first."""

_Job = tuple[Callable[..., Any], tuple[Any, ...], "concurrent.futures.Future[Any] | None"]


@dataclass
class ControlStats:
    """What the control loop did (read from any thread; approximate while it runs)."""

    jobs: int = 0
    ticks: int = 0
    tick_errors: int = 0
    loop_errors: int = 0
    dropped: int = 0
    stalls: int = 0
    longest_stall_s: float = 0.0


class ControlThread:
    """Runs submitted jobs lane by lane and ``tick(now_ns)`` every ``period_s``.

    Args:
        tick: the periodic job (deadman, state stream).
        period_s: its period.
        lane_limit: jobs a lane may hold; beyond it ``submit`` drops (counted).
        priority_lane: returns the lane served right after the server's (the controller).
        on_error: called on the control thread after an unexpected failure of ``tick``
            or of the loop itself (hold the arms there).
        stall_s: the watchdog fires when the loop did not beat for this long.
        on_stall: called on the watchdog thread with the stall's length so far, once
            per stall (hold the arms: the control thread may be stuck).
    """

    def __init__(
        self,
        tick: Callable[[int], None],
        *,
        period_s: float,
        lane_limit: int = 256,
        priority_lane: Callable[[], Hashable | None] = lambda: None,
        on_error: Callable[[BaseException], None] | None = None,
        stall_s: float = 0.5,
        on_stall: Callable[[float], None] | None = None,
    ) -> None:
        self._tick = tick
        self._period_s = period_s
        self._lane_limit = lane_limit
        self._priority_lane = priority_lane
        self._on_error = on_error
        self._stall_s = stall_s
        self._on_stall = on_stall
        self._lanes: dict[Hashable, collections.deque[_Job]] = {}
        self._cond = threading.Condition(threading.Lock())
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="tactar-control", daemon=True)
        self._watchdog = threading.Thread(target=self._watch, name="tactar-watchdog",
                                          daemon=True)
        self.stats = ControlStats()
        self.beat_ns = time.monotonic_ns()
        """Monotonic time of the loop's last beat (once per job and per tick)."""
        self.stalled_s = 0.0
        """Length of the current stall (0 while the loop beats)."""
        self._stall_reported = False

    # ---------------------------------------------------------------- any thread

    def start(self) -> None:
        self.beat_ns = time.monotonic_ns()
        self._thread.start()
        self._watchdog.start()

    def submit(self, fn: Callable[..., Any], *args: Any, lane: Hashable = SERVER_LANE,
               bounded: bool = True) -> bool:
        """Queue ``fn(*args)`` in ``lane``; never blocks. False: dropped (the lane is full).

        ``bounded=False`` always queues (connects and disconnects must not be lost).
        """
        return self._put(lane, (fn, args, None), bounded)

    def call(self, fn: Callable[..., Any], *args: Any,
             lane: Hashable = SERVER_LANE) -> concurrent.futures.Future[Any]:
        """Queue ``fn(*args)`` and return a future of its result.

        Giving up on the future (``cancel()``, or ``asyncio.wait_for`` on a wrapped one)
        is fine: a job not started yet is skipped, one running finishes normally.
        """
        fut: concurrent.futures.Future[Any] = concurrent.futures.Future()
        if not self._put(lane, (fn, args, fut), True):
            fut.set_exception(RuntimeError("control thread overloaded"))
        return fut

    def _put(self, lane: Hashable, job: _Job, bounded: bool) -> bool:
        with self._cond:
            queue = self._lanes.get(lane)
            if queue is None:
                queue = self._lanes[lane] = collections.deque()
            if bounded and len(queue) >= self._lane_limit:
                self.stats.dropped += 1
                return False
            queue.append(job)
            self._cond.notify()
        return True

    def waiting(self, lane: Hashable) -> int:
        """Jobs waiting in ``lane``."""
        with self._cond:
            queue = self._lanes.get(lane)
            return 0 if queue is None else len(queue)

    @property
    def alive(self) -> bool:
        return self._thread.is_alive() and not self._stop.is_set()

    @property
    def stalled(self) -> bool:
        return self.stalled_s > 0.0

    @property
    def is_control_thread(self) -> bool:
        return threading.current_thread() is self._thread

    def stop(self, timeout_s: float = 5.0) -> None:
        """Finish the job in progress, then stop; queued jobs are dropped."""
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        for thread in (self._thread, self._watchdog):
            if thread.is_alive() and thread is not threading.current_thread():
                thread.join(timeout=timeout_s)

    # ------------------------------------------------------------ control thread

    def _next_job(self, timeout_s: float) -> _Job | None:
        with self._cond:
            job = self._pop()
            if job is None and timeout_s > 0 and not self._stop.is_set():
                self._cond.wait(timeout_s)
                job = self._pop()
            return job

    def _pop(self) -> _Job | None:
        """Server lane, then the priority lane, then the next non-empty lane in turn."""
        lanes = self._lanes
        server = lanes.get(SERVER_LANE)
        if server:
            return server.popleft()
        first = self._priority_lane()
        if first is not None:
            queue = lanes.get(first)
            if queue:
                return queue.popleft()
        for lane in list(lanes):
            queue = lanes[lane]
            if queue:
                job = queue.popleft()
                lanes[lane] = lanes.pop(lane)  # to the back: the others go next
                return job
            if lane != SERVER_LANE:
                del lanes[lane]  # empty: forget it (a new job re-creates it)
        return None

    def _run(self) -> None:
        next_tick = time.monotonic()
        while not self._stop.is_set():
            try:
                next_tick = self._iterate(next_tick)
            except Exception as exc:  # the loop machinery itself: log, hold, go on
                self.stats.loop_errors += 1
                log.exception("control loop error")
                self._report(exc)
                next_tick = time.monotonic() + self._period_s

    def _iterate(self, next_tick: float) -> float:
        self.beat_ns = time.monotonic_ns()
        job = self._next_job(next_tick - time.monotonic())
        if job is not None:
            self._run_job(job)
            self.stats.jobs += 1
            self.beat_ns = time.monotonic_ns()
        now = time.monotonic()
        if now < next_tick:
            return next_tick
        try:
            self._tick(time.monotonic_ns())
        except Exception as exc:
            self.stats.tick_errors += 1
            log.exception("state tick failed")
            self._report(exc)
        self.stats.ticks += 1
        next_tick += self._period_s
        if next_tick < now - self._period_s:  # fell behind: do not burst
            next_tick = now + self._period_s
        return next_tick

    def _report(self, exc: BaseException) -> None:
        if self._on_error is None:
            return
        try:
            self._on_error(exc)
        except Exception:
            log.exception("control error handler failed")

    @staticmethod
    def _run_job(job: _Job) -> None:
        fn, args, fut = job
        if fut is not None and not fut.set_running_or_notify_cancel():
            return  # the caller gave up before it started
        try:
            result = fn(*args)
        except Exception as exc:
            if fut is None:
                log.exception("control job %s failed", getattr(fn, "__name__", fn))
            else:
                fut.set_exception(exc)
        else:
            if fut is not None:
                fut.set_result(result)

    # ------------------------------------------------------------------ watchdog

    def _watch(self) -> None:
        interval_s = min(0.05, self._stall_s / 4)
        while not self._stop.wait(interval_s):
            silent_s = (time.monotonic_ns() - self.beat_ns) * 1e-9
            if silent_s < self._stall_s:
                if self.stalled_s > 0.0:
                    log.warning("control loop beats again after %.2f s", self.stalled_s)
                self.stalled_s = 0.0
                self._stall_reported = False
                continue
            self.stalled_s = silent_s
            self.stats.longest_stall_s = max(self.stats.longest_stall_s, silent_s)
            if self._stall_reported:
                continue
            self._stall_reported = True
            self.stats.stalls += 1
            log.error("control loop stalled for %.2f s: holding the arms", silent_s)
            if self._on_stall is not None:
                try:
                    self._on_stall(silent_s)
                except Exception:
                    log.exception("watchdog stall handler failed")
