"""The slow policy in a process of its own, so its sampling never holds the interpreter
lock that the fast loop, the physics and the server need, and runs at a lower priority than
they do. (On its own this did not bring the fast loop's period error p99 under 2 ms on 2
cores: that took real-time priority for the loop, see ``tactar.server._policy``.)

The process loads the same checkpoint, samples one window at a time and answers with plain
numbers: the latent chunk, the preview of where it takes each TCP, the time it took. The
caller builds the :class:`~tactar.policy.Plan` from the latent with
:meth:`RDPPolicy.plan_from`, which is cheap. Nothing is shared but the pipe; a planner that
dies or fails is reported by :meth:`PlannerProcess.poll` as a :class:`PlannerError`, and the
caller holds the arms.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import time
import traceback
from dataclasses import dataclass
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from tactar.policy._policy import Observation


class PlannerError(RuntimeError):
    """The planner process failed (its message says how) or is gone."""


@dataclass(frozen=True)
class PlanResult:
    """One answer of the planner.

    Attributes:
        tag: what the caller submitted with the window (given back as it was).
        latent: the sampled chunk (:meth:`RDPPolicy.sample_latent`).
        preview: {arm: (T, 3) world positions of the chunk's actions}.
        ms: time the process spent sampling it.
    """

    tag: Any
    latent: NDArray[np.float32]
    preview: dict[str, NDArray[np.float32]]
    ms: float


def _serve(conn: Connection, checkpoint: str, seed: int, threads: int, nice: int) -> None:
    """The planner process: load, say ready, then sample every window that comes."""
    try:
        if nice:  # the fast loop and the physics come first when the cores are busy
            with contextlib.suppress(OSError):
                os.nice(nice)
        import torch

        torch.set_num_threads(threads)
        from tactar.policy._policy import RDPPolicy

        policy = RDPPolicy.load(checkpoint, seed=seed)
        conn.send(("ready", None))
    except BaseException:
        conn.send(("error", traceback.format_exc(limit=3)))
        return
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):  # the server is gone
            return
        if msg is None:
            return
        tag, window = msg
        t0 = time.perf_counter()
        try:
            latent = policy.sample_latent(window)
            preview = policy.preview(policy.plan_from(latent, window))
            conn.send(("plan", (tag, latent, preview, (time.perf_counter() - t0) * 1e3)))
        except BaseException as exc:
            conn.send(("error", f"{type(exc).__name__}: {exc}"))


class PlannerProcess:
    """Samples plans of ``checkpoint`` in a child process (see the module docstring).

    ``submit`` and ``poll`` never wait: one window at a time is in flight. ``nice``: the
    process's niceness (lower priority than the server's threads: on a busy machine the
    fast loop wakes on time and the plan comes a little later, which latency matching
    absorbs); ``threads``: its torch threads.
    """

    def __init__(self, checkpoint: Path, *, seed: int = 0, threads: int = 1,
                 nice: int = 10) -> None:
        self.checkpoint = Path(checkpoint)
        self.seed, self.threads, self.nice = seed, threads, nice
        self._conn: Connection | None = None
        self._process: mp.process.BaseProcess | None = None
        self._ready = False
        self.busy = False
        """A window is being sampled (its result not yet polled)."""

    def start(self) -> None:
        ctx = mp.get_context("spawn")  # no fork of a process with threads and torch state
        parent, child = ctx.Pipe()
        self._process = ctx.Process(
            target=_serve, args=(child, str(self.checkpoint), self.seed, self.threads, self.nice),
            name="tactar-planner", daemon=True)
        self._process.start()
        child.close()
        self._conn = parent

    @property
    def ready(self) -> bool:
        """The process has loaded the checkpoint (known once :meth:`poll` has seen it)."""
        return self._ready

    @property
    def pid(self) -> int | None:
        """The planner process's id (None before :meth:`start`)."""
        return self._process.pid if self._process is not None else None

    def submit(self, window: list[Observation], tag: Any = None) -> bool:
        """Send ``window`` to be sampled; False (nothing sent) while one is in flight."""
        if self.busy or self._conn is None:
            return False
        try:
            self._conn.send((tag, window))
        except (OSError, ValueError) as exc:
            raise PlannerError(f"the planner process is gone ({exc})") from exc
        self.busy = True
        return True

    def poll(self) -> PlanResult | None:
        """The next answer if one has come, else None; raises :class:`PlannerError` when the
        process failed or died."""
        conn = self._conn
        if conn is None:
            return None
        try:
            while conn.poll():
                kind, payload = conn.recv()
                if kind == "ready":
                    self._ready = True
                    continue
                self.busy = False
                if kind == "error":
                    raise PlannerError(f"the slow policy failed: {payload}")
                tag, latent, preview, ms = payload
                return PlanResult(tag=tag, latent=latent, preview=preview, ms=ms)
        except (EOFError, OSError) as exc:
            raise PlannerError("the planner process is gone") from exc
        if self._process is not None and not self._process.is_alive():
            raise PlannerError(f"the planner process died (exit code {self._process.exitcode})")
        return None

    def close(self, timeout_s: float = 5.0) -> None:
        conn, proc = self._conn, self._process
        self._conn, self._process = None, None
        if conn is not None:
            with contextlib.suppress(OSError, ValueError):
                conn.send(None)
        if proc is not None:
            proc.join(timeout_s)
            if proc.is_alive():
                proc.terminate()
                proc.join(1.0)
        if conn is not None:
            conn.close()
