"""A trained policy on the live rig (``tactar serve --policy RUN``).

The fast loop (its own thread, at the policy's rate) observes, steps the fast policy and
commands the arms through the same robot the teleoperation drives (recorded with
``source: policy``); the slow policy samples the next chunk in a process of its own
(:class:`tactar.policy.PlannerProcess`: it never holds this process's interpreter lock), so
the fast loop never waits for it: a chunk that arrives late has its past actions skipped
(latency matching). An operator who squeezes the grip of the controller driving an arm takes
that arm over at once (the clutch latches on its pose); releasing hands it back to the
policy, which re-plans from the current observation. Any doubt (a non-finite action, a
contact force over the limit, a missing observation, a planner that fails) holds the arms and
says so.
"""

from __future__ import annotations

import functools
import logging
import math
import os
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from numpy.typing import NDArray

from tactar.errors import ConfigError, InputError
from tactar.geometry import Transform
from tactar.policy import PlannerProcess, PlanResult, PolicyRunner, RDPPolicy, RunnerConfig
from tactar.robot import Robot
from tactar.schema import stream_name
from tactar.server._rig import at_sim_rate
from tactar.tactile import MarkerFrame

if TYPE_CHECKING:
    from tactar.server._core import ServerCore
    from tactar.server._rig import Rig

log = logging.getLogger("tactar.server")

Driver = Literal["teleop", "policy", "hold"]
SWITCH_INTERVAL_S = 0.001
"""Python's thread switch interval while a policy runs: a thread waiting for the
interpreter lock waits this long at most (the default is 5 ms)."""


class RigReadings:
    """What the policy observes besides the arms, from the live rig: the newest marker flow
    of every tracked pad (under its recorded name) and a simulated task's object poses
    (taken on the simulation thread)."""

    def __init__(self, rig: Rig, *, object_hz: float = 60.0) -> None:
        self._flow: dict[str, NDArray[np.float64]] = {}
        self._objects: dict[str, Transform] = {}
        self.sensors: set[str] = set()
        for feed in rig.feeds:
            if hasattr(feed, "add_frame_callback"):
                name = stream_name(feed.name)
                self.sensors.add(name)
                feed.add_frame_callback(functools.partial(self._on_frame, name))
        self.objects: tuple[str, ...] = ()
        task, robot = rig.task, rig.robot
        if task is not None and hasattr(robot, "add_tick_callback"):
            self.objects = tuple(task.objects)

            def take(sim: Any) -> None:
                self._objects = task.object_poses()

            at_sim_rate(robot, object_hz, take)

    def _on_frame(self, name: str, frame: MarkerFrame) -> None:
        self._flow[name] = frame.flow_px

    def marker_flow(self, sensor: str) -> NDArray[np.floating] | None:
        return self._flow.get(sensor)

    def camera_rgb(self, camera: str) -> NDArray[np.uint8] | None:
        return None

    def object_pose(self, name: str) -> Transform | None:
        return self._objects.get(name)


@dataclass
class LivePolicyStats:
    steps: int = 0
    plans: int = 0
    rejected_targets: int = 0
    interventions: int = 0
    plan_ms: deque[float] = field(default_factory=lambda: deque(maxlen=256))
    period_error_ms: deque[float] = field(default_factory=lambda: deque(maxlen=4096))
    """|actual - nominal| step period of the fast loop (its jitter)."""
    planning_steps: deque[bool] = field(default_factory=lambda: deque(maxlen=4096))
    """Whether the slow policy was planning during that step."""
    plan_times_s: deque[float] = field(default_factory=lambda: deque(maxlen=16))

    def jitter_p99_ms(self, *, while_planning: bool | None = None) -> float:
        pairs = [e for e, p in zip(self.period_error_ms, self.planning_steps, strict=False)
                 if while_planning is None or p == while_planning]
        return float(np.percentile(pairs, 99)) if pairs else math.nan

    def plan_rate_hz(self) -> float:
        t = list(self.plan_times_s)
        return (len(t) - 1) / (t[-1] - t[0]) if len(t) >= 2 and t[-1] > t[0] else 0.0


@dataclass(frozen=True)
class PlanView:
    """A new plan of one arm, as the downlink sends it."""

    arm: str
    index: int
    t_ns: int
    """Monotonic time the plan was installed."""
    positions_world: NDArray[np.float32]
    """(T, 3) TCP positions of its actions, robot world frame: the first is one step from
    where the TCP was at the observation it was sampled from."""
    skipped: int = 0
    """Actions already past when it arrived (latency matching): execution starts there."""


class LivePolicy:
    """Drives the arms of a live server with a trained policy (see the module docstring)."""

    def __init__(self, core: ServerCore, checkpoint: Path, *,
                 max_contact_force_n: float | None = 60.0,
                 realtime_priority: int = 10) -> None:
        run = Path(checkpoint)
        path = run / "policy.pt" if run.is_dir() else run
        if not path.is_file():
            raise ConfigError(f"--policy {checkpoint}: no policy.pt there (tactar train "
                              "writes RUN/policy.pt)")
        try:
            self.policy = RDPPolicy.load(path)
        except Exception as exc:  # a damaged or foreign file
            raise ConfigError(f"--policy {path}: cannot load it ({exc})") from exc
        self.core = core
        f = self.policy.features
        missing = [a for a in f.arms if a not in core.robot.arm_names]
        if missing:
            raise ConfigError(f"--policy {path}: it drives arm(s) {', '.join(missing)}; the rig "
                              f"has {', '.join(core.robot.arm_names)}")
        self.readings = RigReadings(core.rig)
        lacking = [s for s in f.sensors if s not in self.readings.sensors]
        lacking += [f"object {o}" for o in f.objects if o not in self.readings.objects]
        lacking += [f"camera {c}" for c in f.cameras]
        if lacking:
            raise ConfigError(f"--policy {path}: it observes {', '.join(lacking)}, which this "
                              "rig does not provide (simulated tasks give their object poses; "
                              "live camera observations are not supported yet)")
        robot: Robot = core.robot
        with_source = getattr(robot, "with_source", None)
        self.robot: Robot = with_source("policy") if with_source is not None else robot
        self.runner = PolicyRunner(self.policy, self.robot, self.readings,
                                   RunnerConfig(max_contact_force_n=max_contact_force_n))
        self.arms = tuple(f.arms)
        self.rate_hz = float(f.rate_hz)
        self.stats = LivePolicyStats()
        self.realtime_priority = realtime_priority
        self.realtime = False
        """The fast loop got real-time priority."""
        self.stopped: str | None = None
        """Why the policy stopped (the arms hold until the operator takes over), or None."""
        self._taken: dict[str, bool] = dict.fromkeys(self.arms, False)
        self.planner = PlannerProcess(path)
        self._asked: tuple[int, list[Any]] | None = None  # the request in flight, its window
        self._request_id = 0
        self._epoch = 0  # a plan asked for before a hand-back (or resume) is not used
        self._have_chunk = False
        self._executed = 0
        self._step = 0
        self._plan_index = 0
        self._held = False
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []

    # ---------------------------------------------------------------- lifetime

    def start(self) -> None:
        import torch

        torch.set_num_threads(1)  # the fast policy's GRU step: one core is plenty
        sys.setswitchinterval(min(sys.getswitchinterval(), SWITCH_INTERVAL_S))
        self.policy.reset()
        self.planner.start()  # it loads the checkpoint while the fast loop holds
        sim = self.core.rig.robot
        if hasattr(sim, "add_tick_callback") and hasattr(sim, "contact_force_n"):
            sim.add_tick_callback(self._guard_tick)  # the force stop at the control rate
        t = threading.Thread(target=self._fast_loop, name="tactar-policy", daemon=True)
        t.start()
        self._threads.append(t)

    def close(self) -> None:
        sim = self.core.rig.robot
        if hasattr(sim, "remove_tick_callback"):
            sim.remove_tick_callback(self._guard_tick)
        self._stop.set()
        for t in self._threads:
            t.join(timeout=5.0)
        self._threads = []
        self.planner.close()

    def driver(self, arm: str) -> Driver:
        """Who drives ``arm`` now."""
        if self.core.teleop.status(arm).engaged:
            return "teleop"
        if arm not in self._taken or self.stopped is not None or not self._have_chunk:
            return "hold"
        return "policy"

    def toggle(self, reason: str) -> None:
        """Button B: stop the policy (the arms hold), or resume a stopped one (it re-plans
        from the current observation)."""
        if self.stopped is None:
            self.stop(reason)
            return
        log.warning("policy resumed (%s)", reason)
        self.stopped = None
        self._have_chunk = False
        self._epoch += 1
        self._held = False
        self.core.downlink.event("policy", {"stopped": ""})

    def stop(self, reason: str) -> None:
        """Stop acting and hold (button B, a safety stop); the operator can still take over."""
        if self.stopped is None:
            self.stopped = reason
            log.warning("policy stopped: %s", reason)
            for arm in self.arms:
                if not self.core.teleop.status(arm).engaged:
                    self.robot.hold(arm)
            self.core.downlink.event("policy", {"stopped": reason[:200]})

    # --------------------------------------------------------------- fast loop

    def _realtime(self) -> None:
        """Real-time (SCHED_FIFO) priority for this thread, as robot control loops run:
        on 2 busy cores the normal scheduler wakes it up to 3 ms late."""
        priority = self.realtime_priority
        if not priority or not hasattr(os, "sched_setscheduler"):
            return
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            self.realtime = True
        except (OSError, ValueError) as exc:
            log.warning("the policy's fast loop runs without real-time priority (%s): its "
                        "timing jitters by a few ms on a busy machine; allow it with "
                        "CAP_SYS_NICE or an rtprio limit (limits.conf)", exc)

    def _fast_loop(self) -> None:
        self._realtime()
        period = 1.0 / self.rate_hz
        next_t = time.perf_counter()
        last_t: float | None = None
        while not self._stop.is_set():
            now = time.perf_counter()
            if now < next_t:
                time.sleep(next_t - now)
                continue
            if last_t is not None:
                self.stats.period_error_ms.append(abs(now - last_t - period) * 1e3)
                self.stats.planning_steps.append(self.planner.busy)
            last_t = now
            next_t += period
            if next_t < now - period:  # far behind (a stall): do not catch up in a burst
                next_t = now + period
            try:
                self._step_once()
            except Exception as exc:  # whatever it was, the arms hold
                log.exception("policy step failed")
                try:
                    self.stop(f"{type(exc).__name__}: {exc}")
                except Exception:
                    log.exception("policy stop failed")

    def _guard_tick(self, sim: Any) -> None:
        """After every control tick of a simulated arm (the simulation thread, under its
        lock): the fast loop checks the force at 24 Hz, time for a chunk to press a stiff
        contact far past the limit between two checks (a real arm's own force limit plays
        this part on hardware)."""
        over = self.runner.over_limit({arm: sim.contact_force_n(arm) for arm in self.arms})
        if over is None:
            return
        if self.stopped is None:
            self.stop(over)
            return
        for arm in self.arms:  # a target the fast loop sent as the stop came: hold again
            if not self._taken[arm] and sim.get_state(arm).T_world_target is not None:
                self.robot.hold(arm)

    def _step_once(self) -> None:
        self._step += 1
        engaged = {arm: self.core.teleop.status(arm).engaged for arm in self.arms}
        for arm, now in engaged.items():
            if now != self._taken[arm]:
                self._taken[arm] = now
                self._intervention(arm, started=now)
        if self.stopped is not None:
            return
        states = {arm: self.robot.get_state(arm) for arm in self.arms}
        over = self.runner.over_force(states)
        if over is not None:
            self.stop(over)
            return
        try:
            obs = self.runner.observation(states)
        except InputError as exc:  # a sensor not seen yet: wait, holding
            self._hold_once(str(exc))
            return
        self.policy.observe(obs)
        self._take_result()
        if not self._have_chunk or self.policy.steps_left == 0:
            self._request()
            self._hold_once("waiting for the first plan")
            return
        if self._executed >= self.runner.execute_steps:
            self._request()
        targets = self.policy.act(obs)  # FloatingPointError -> stop, hold
        if self.stopped is not None:  # the force stop came from the control tick meanwhile
            return
        self._held = False
        self.stats.rejected_targets += self.runner.send(  # the operator has the engaged arms
            targets, skip={arm for arm, on in engaged.items() if on})
        self._executed += 1
        self.stats.steps += 1

    def _hold_once(self, why: str) -> None:
        if not self._held:
            self._held = True
            log.info("policy holds: %s", why)
            for arm in self.arms:
                if not self._taken[arm]:
                    self.robot.hold(arm)

    def _intervention(self, arm: str, *, started: bool) -> None:
        recorder = getattr(self.core.rig, "recorder", None)
        name = "intervention_start" if started else "intervention_end"
        if recorder is not None and hasattr(recorder, "write_event"):
            recorder.write_event(name, {"arm": arm})
        self.core.downlink.event(name, {"arm": arm})
        if started:
            self.stats.interventions += 1
            return
        fault = self.core.teleop.status(arm).fault
        if fault:  # the link or the tracking ended it, not the operator: hold
            self.stop(f"{arm}: the takeover ended with {fault}")
            return
        self._have_chunk = False  # back to the policy: re-plan from where the operator left
        self._epoch += 1
        self._held = False

    # ----------------------------------------------------------------- planning

    def _request(self) -> None:
        if self.planner.busy or not self.planner.ready:  # a window sampled later is stale
            return
        self._request_id += 1
        window = self.policy.window()
        if self.planner.submit(window, (self._request_id, self._step, self._epoch)):
            self._asked = (self._request_id, window)

    def _take_result(self) -> None:
        result: PlanResult | None = self.planner.poll()  # PlannerError -> stop, hold
        if result is None:
            return
        request, asked_at, epoch = result.tag
        asked, self._asked = self._asked, None
        if asked is None or asked[0] != request or epoch != self._epoch:
            return  # not the window asked for, or sampled before the operator moved the arm
        window = asked[1]
        if not np.all(np.isfinite(result.latent)) or not all(
                np.all(np.isfinite(v)) for v in result.preview.values()):
            raise FloatingPointError("the policy produced a non-finite plan")
        late = max(0, self._step - asked_at)  # steps already past when it arrives
        if late >= self.policy.horizon - 1:  # nothing of it is left to do: sample anew
            self._request()
            return
        plan = self.policy.plan_from(result.latent, window)
        if not self._have_chunk:  # after a start, hold, stop or takeover: from the arm
            self.policy.continue_from(self._commanded())
        self.policy.install(plan, skip=late, crossfade=self.runner.crossfade_steps,
                            rebase=self.runner.rebase_steps)
        self._have_chunk = True
        self._executed = 0
        self.stats.plans += 1
        self.stats.plan_ms.append(result.ms)
        self.stats.plan_times_s.append(time.monotonic())
        self._plan_index += 1
        self._publish_plan(self.policy.as_installed(result.preview, late), late)

    def _commanded(self) -> dict[str, NDArray[np.float32]]:
        """Each policy-driven arm's commanded position (its held or last target; the
        measured TCP where it has none): where a chunk after a gap starts."""
        out: dict[str, NDArray[np.float32]] = {}
        for arm in self.arms:
            if self._taken[arm]:
                continue
            state = self.robot.get_state(arm)
            T = state.T_world_target if state.T_world_target is not None else state.T_world_tcp
            out[arm] = np.asarray(T.position, np.float32)
        return out

    def _publish_plan(self, preview: dict[str, NDArray[np.float32]], skipped: int) -> None:
        now = time.monotonic_ns()
        for arm, positions in preview.items():
            view = PlanView(arm=arm, index=self._plan_index, t_ns=now,
                            positions_world=positions, skipped=skipped)
            self.core.downlink.publish_plan(view, self.stats.plan_rate_hz())
