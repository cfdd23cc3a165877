"""`tactar serve --policy RUN`: a policy trained in the test drives the real simulator through
the real server; the operator takes an arm over with the grip and hands it back."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from tactar.errors import ConfigError
from tactar.record import load_episode
from tactar.server import ServerThread, build_rig
from tests.conftest import pressing_down, tactar_command
from tests.server.server_doubles import (
    TOKEN,
    WsClient,
    arm_state,
    hello,
    make_settings,
    tcp_position,
    wait_for,
    xr_frame,
)

pytest.importorskip("mujoco")
pytest.importorskip("torch")


@pytest.fixture
def policy_server(tmp_path: Path, trained):
    # a policy trained for seconds may press the sponge hard: the force stop has its own test
    settings = make_settings(tmp_path, sim=True, sim_cameras=False, task="wipe",
                             policy=trained.checkpoint.parent, policy_max_force_n=1000.0)
    with ServerThread(settings, rig=build_rig(settings)) as srv:
        yield srv


def test_the_policy_drives_the_arm_and_its_plans_reach_the_page(policy_server) -> None:
    srv = policy_server
    start = tcp_position(srv.url)
    with WsClient(f"{srv.ws_url}?token={TOKEN}") as ws, \
            WsClient(srv.ws_url) as tokenless:  # two watchers, one without the token
        ws.send(hello(want_control=False))
        tokenless.send(hello())
        ws.next_json("welcome")
        assert tokenless.next_json("welcome")["role"] == "watch"
        assert tokenless.next_json("plan", timeout_s=30)["arm"] == "main"  # both see plans
        plan = ws.next_json("plan", timeout_s=30)
        state = ws.next_json("state")
        assert plan["arm"] == "main" and len(plan["points_xr"]) >= 2
        assert plan["rate_hz"] >= 0 and plan["age_ms"] < 1000
        # where the arm goes on along the drawn path is at the TCP (WebXR local-floor, as
        # the page draws both)
        tcp_xr = np.asarray(state["arms"]["main"]["T_xr_tcp"]["position"])
        assert np.linalg.norm(np.asarray(plan["points_xr"][plan["skipped"]]) - tcp_xr) < 0.01
        assert wait_for(lambda: arm_state(srv.url)["driver"] == "policy")
        time.sleep(2.0)
    moved = np.linalg.norm(tcp_position(srv.url) - start)
    assert moved > 0.005, "the arm moved with no controller input"
    stats = srv.core.policy.stats
    assert stats.plans >= 2 and stats.steps > 20
    # the fast loop kept stepping while the slow policy planned in its own process
    assert any(stats.planning_steps), "no fast step ran while a plan was being sampled"


class SteadyController:
    """Sends the controller's ``frame`` (``xr_frame`` options) at 60 Hz from its own thread,
    as a headset does: the server's 200 ms deadman must not see the test's own waits."""

    def __init__(self, ws: WsClient) -> None:
        self.ws, self.frame = ws, {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> SteadyController:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()

    def _run(self) -> None:
        seq = 0
        while not self._stop.is_set():
            self.ws.send(xr_frame(seq, **self.frame))
            seq += 1
            time.sleep(1 / 60)


def test_grip_takes_the_arm_over_and_release_hands_it_back(policy_server) -> None:
    srv = policy_server
    assert wait_for(lambda: arm_state(srv.url)["driver"] == "policy", timeout_s=30)
    with WsClient(f"{srv.ws_url}?token={TOKEN}") as ws:
        ws.send(hello())
        ws.next_json("welcome")
        ws.send('{"type": "command", "name": "start_episode"}')
        with SteadyController(ws) as hand:  # 60 Hz whatever the test waits on (deadman)
            time.sleep(0.1)  # the controller, grip released: the policy keeps the arm
            assert arm_state(srv.url)["driver"] == "policy"
            hand.frame = {"grip": True}
            assert wait_for(lambda: arm_state(srv.url)["driver"] == "teleop")
            p0 = tcp_position(srv.url)
            for k in range(80):  # hand 3 cm to the left in local-floor: robot +y, then still
                hand.frame = {"grip": True, "dx": -0.03 * min(1.0, k / 30)}
                time.sleep(1 / 60)
            time.sleep(0.3)
            moved, fault = tcp_position(srv.url) - p0, arm_state(srv.url)["fault"]
            assert moved[1] > 0.02 and fault == "", (moved, arm_state(srv.url))
            hand.frame = {"dx": -0.03}  # release: the policy re-plans from here, drives again
            assert wait_for(lambda: arm_state(srv.url)["driver"] == "policy", timeout_s=5)
            time.sleep(0.5)
        ws.send('{"type": "command", "name": "stop_episode"}')
        assert wait_for(lambda: len(srv.core.rig.recorder.saved) == 1, timeout_s=10)
    ep = load_episode(srv.core.rig.recorder.saved[0])
    sources = set(ep.commands["main"].source)
    assert {"policy", "teleop"} <= sources, sources
    names = [name for _, name, _ in ep.events]
    assert "intervention_start" in names and "intervention_end" in names
    assert names.index("intervention_start") < names.index("intervention_end")
    # no jump at either hand-over: consecutive accepted targets stay under the jump guard
    cmd = ep.commands["main"]
    ok = np.asarray(cmd.accepted, bool) & np.all(np.isfinite(cmd.position_m), axis=1)
    steps = np.linalg.norm(np.diff(np.asarray(cmd.position_m)[ok], axis=0), axis=1)
    assert steps.max() < 0.06, steps.max()

    # the operator's corrections as a dataset, and the policy fine-tuned on it (the CLI)
    rec = Path(srv.core.rig.recorder.saved[0]).parent
    out = rec.parent / "corrections.zarr"
    run = subprocess.run([*tactar_command(), "export", str(rec), "--to", "zarr", "--out",
                          str(out), "--interventions-only", "--context", "0.5",
                          "--no-progress", "--json"], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    report = json.loads(run.stdout.strip().splitlines()[-1])
    (span,) = report["episodes"]  # the one takeover, with up to half a second before it
    start, end = (t for t, name, _ in ep.events if name.startswith("intervention_"))
    taken_s = (end - start) * 1e-9
    assert taken_s - 0.1 < span["duration_s"] < taken_s + 0.6, (span, taken_s)
    assert span["duration_s"] < ep.duration_s - 0.3  # not the whole episode
    tuned = rec.parent / "tuned"
    run = subprocess.run([*tactar_command(), "train", str(out), "--out", str(tuned), "--init",
                          str(srv.settings.policy), "--tokenizer-epochs", "1",
                          "--diffusion-epochs", "1", "--val-episodes", "0", "--json"],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    from tactar.policy import RDPPolicy

    fine = RDPPolicy.load(tuned / "policy.pt")
    base = RDPPolicy.load(Path(srv.settings.policy) / "policy.pt")
    assert fine.meta.training["init"] == str(srv.settings.policy)
    assert fine.features == base.features and fine.meta.model == base.meta.model


def test_a_rebased_chunk_after_a_takeover_starts_where_the_operator_left_the_arm(
        policy_server) -> None:
    """Chunks started where the last target was (an object-anchored policy's default):
    after a takeover the last target is the operator's, not the policy's own from before
    it, or the hand-back would drive the arm back to where the policy left it."""
    srv = policy_server
    srv.core.policy.runner.rebase_steps = 24  # as an anchored policy has it
    assert wait_for(lambda: arm_state(srv.url)["driver"] == "policy", timeout_s=30)
    with WsClient(f"{srv.ws_url}?token={TOKEN}") as ws:
        ws.send(hello())
        ws.next_json("welcome")
        ws.send('{"type": "command", "name": "start_episode"}')
        with SteadyController(ws) as hand:
            time.sleep(0.5)  # the policy drives, its last targets remembered
            hand.frame = {"grip": True}
            assert wait_for(lambda: arm_state(srv.url)["driver"] == "teleop")
            for k in range(80):  # 4 cm to the left, then still
                hand.frame = {"grip": True, "dx": -0.04 * min(1.0, k / 30)}
                time.sleep(1 / 60)
            time.sleep(0.3)
            hand.frame = {"dx": -0.04}
            assert wait_for(lambda: arm_state(srv.url)["driver"] == "policy", timeout_s=5)
            time.sleep(0.5)
        ws.send('{"type": "command", "name": "stop_episode"}')
        assert wait_for(lambda: len(srv.core.rig.recorder.saved) == 1, timeout_s=10)
    cmd = load_episode(srv.core.rig.recorder.saved[0]).commands["main"]
    source = np.asarray(cmd.source)
    ok = np.asarray(cmd.accepted, bool) & np.all(np.isfinite(cmd.position_m), axis=1)
    pos = np.asarray(cmd.position_m)
    teleop = np.flatnonzero((source == "teleop") & ok)
    assert teleop.size and np.ptp(pos[teleop, 1]) > 0.03  # the operator moved the arm
    back = np.flatnonzero((source == "policy") & ok & (np.arange(len(source)) > teleop[-1]))
    assert back.size, "the policy did not drive again"
    # the policy's first target after the hand-back is where the operator left the arm
    jump = np.linalg.norm(pos[back[0]] - pos[teleop[-1]])
    assert jump < 0.01, jump


def test_b_stops_the_policy_the_arm_holds_and_b_resumes_it(policy_server) -> None:
    srv = policy_server
    assert wait_for(lambda: arm_state(srv.url)["driver"] == "policy", timeout_s=30)
    with WsClient(f"{srv.ws_url}?token={TOKEN}") as ws:
        ws.send(hello())
        ws.next_json("welcome")
        ws.send(xr_frame(0))
        ws.send(xr_frame(1, buttons={"secondary": True}))
        event = ws.next_json("event", where=lambda m: m["name"] == "policy")
        assert "B" in event["detail"]["stopped"]
        assert wait_for(lambda: arm_state(srv.url)["driver"] == "hold")
        p0 = tcp_position(srv.url)
        time.sleep(0.5)
        assert np.linalg.norm(tcp_position(srv.url) - p0) < 2e-3
        ws.send(xr_frame(2))  # B again: the policy resumes from here
        ws.send(xr_frame(3, buttons={"secondary": True}))
        assert wait_for(lambda: arm_state(srv.url)["driver"] == "policy", timeout_s=10)


def test_a_missing_or_foreign_policy_is_one_clear_error(tmp_path: Path, trained) -> None:
    settings = make_settings(tmp_path, sim=True, sim_cameras=False, policy=tmp_path / "nope")
    with pytest.raises(ConfigError, match=r"no policy\.pt"):
        ServerThread(settings, rig=build_rig(settings)).start()
    settings = make_settings(tmp_path, sim=True, sim_cameras=False, bimanual=True,
                             policy=trained.checkpoint)
    with pytest.raises(ConfigError, match="drives arm"):
        ServerThread(settings, rig=build_rig(settings)).start()


@pytest.mark.parametrize("fault", ["nan", "force", "planner"])
def test_a_failing_policy_holds_says_why_and_the_operator_can_take_over(
        tmp_path: Path, trained, fault: str) -> None:
    import torch

    from tactar.policy import load_checkpoint, save_checkpoint

    run = trained.checkpoint.parent
    limit = 1000.0
    if fault == "nan":  # a real checkpoint whose fast policy outputs NaN
        model, meta = load_checkpoint(trained.checkpoint)
        with torch.no_grad():
            model.tokenizer.head.bias.fill_(float("nan"))
        run = tmp_path / "broken"
        save_checkpoint(run / "policy.pt", model, meta)
    settings = make_settings(tmp_path, sim=True, sim_cameras=False, task="wipe", policy=run,
                             policy_max_force_n=limit)
    rig = build_rig(settings)
    if fault == "force":  # a real checkpoint that presses the arm down onto the table
        run = tmp_path / "presser"
        R_world_tcp = rig.robot.get_state("main").T_world_tcp.rotation
        save_checkpoint(run / "policy.pt", *pressing_down(trained.checkpoint, R_world_tcp))
        settings = settings.model_copy(update={"policy": run, "policy_max_force_n": 2.0})
    start_z = rig.robot.get_state("main").T_world_tcp.position[2]
    with ServerThread(settings, rig=rig) as srv, \
            WsClient(f"{srv.ws_url}?token={TOKEN}") as ws:
        ws.send(hello())
        ws.next_json("welcome")
        if fault == "planner":  # the slow policy's process dies while the policy drives
            assert wait_for(lambda: arm_state(srv.url)["driver"] == "policy", timeout_s=30)
            pid = srv.core.policy.planner.pid
            assert pid is not None
            os.kill(pid, signal.SIGKILL)
        event = ws.next_json("event", where=lambda m: m["name"] == "policy", timeout_s=30)
        why = event["detail"]["stopped"]
        expected = {"nan": "non-finite", "force": "contact force", "planner": "planner process"}
        assert expected[fault] in why, why
        if fault == "force":  # stopped on the vase below (seed 0: the gel meets it ~2 cm
            # down; where the hold lands varies by mm with the machine's speed), not at the start
            assert tcp_position(srv.url)[2] < start_z - 0.01
        assert wait_for(lambda: arm_state(srv.url)["driver"] == "hold")
        p0 = tcp_position(srv.url)
        seq = 0
        ws.send(xr_frame(seq))
        ws.send(xr_frame(seq + 1, grip=True))
        seq += 2
        assert wait_for(lambda: arm_state(srv.url)["driver"] == "teleop")
        for k in range(60):  # the operator moves the arm up and away: robot +z
            up = 1.0 + 0.03 * min(1.0, k / 30)
            ws.send(xr_frame(seq, grip=True).replace("1.0, -0.3]", f"{up}, -0.3]"))
            seq += 1
            time.sleep(1 / 60)
        assert tcp_position(srv.url)[2] - p0[2] > 0.02
        ws.send(xr_frame(seq))  # released: the stopped policy does not take it back
        assert wait_for(lambda: arm_state(srv.url)["driver"] == "hold")


def test_bench_live_policy_measures_the_fast_loop(trained) -> None:
    from tactar.bench.live_policy import run

    # the tiny policy may press the vase past 60 N (CI: 121.8 N after 19 steps), which stops
    # it and ends the measurement: this measures the loop, not the policy, so no force stop
    result = run(trained.checkpoint.parent, task="wipe", seconds=5.0, max_force_n=None)
    assert not result.data["stopped"], result.data["stopped"]
    assert [f.unit for f in result.figures] == ["ms", "ms"]
    # the 5 s are counted from the first fast step, however long the planner took to start
    assert 0 < result.data["startup_s"] < 120
    assert result.data["steps"] > 20 and result.data["plans"] >= 2
    assert all(np.isfinite(f.value) and f.value >= 0 for f in result.figures)
