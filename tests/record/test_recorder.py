"""The recorder writes real MCAP files that the seeking reader and Foxglove can open."""

from __future__ import annotations

import base64
import json
import threading
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from tactar.camera import Frame
from tactar.geometry import Transform
from tactar.record import (
    Recorder,
    RecorderConfig,
    RecordingError,
    SensorInfo,
    load_episode,
)
from tactar.robot import ArmState
from tests.record.record_helpers import (
    ARM_HZ,
    COMMAND_LEAD_M,
    arm_position,
    tracked_frames,
    write_episode,
)


def _read(path: Path):
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        msgs = [(s.name, c.topic, c.message_encoding, m) for s, c, m in reader.iter_messages()]
    return summary, meta, msgs


def test_episode_file_opens_with_foxglove_schemas(tmp_path: Path) -> None:
    info = write_episode(tmp_path, seconds=1.0)
    assert info.path.suffix == ".mcap" and info.path.exists()
    assert not list(tmp_path.glob("*.part"))
    assert "wipe" in info.path.name
    summary, meta, msgs = _read(info.path)
    schema_of = {topic: schema for schema, topic, _, _ in msgs}
    assert schema_of["/arm/main/tcp"] == "foxglove.FrameTransform"
    assert schema_of["/arm/main/target"] == "foxglove.PoseInFrame"
    assert schema_of["/camera/wrist/image"] == "foxglove.CompressedImage"
    assert schema_of["/tactile/left/image"] == "foxglove.CompressedImage"
    assert schema_of["/tactile/left/arrows"] == "foxglove.SceneUpdate"
    assert schema_of["/arm/main/state"] == "tactar.ArmState"
    assert schema_of["/arm/main/command"] == "tactar.Command"
    assert schema_of["/tactile/left/markers"] == "tactar.MarkerFrame"
    assert {enc for _, _, enc, _ in msgs} == {"json"}
    for s in summary.schemas.values():
        assert s.encoding == "jsonschema"
        assert json.loads(s.data)["title"] == s.name
    counts = {t: sum(1 for _, tt, _, _ in msgs if tt == t) for t in schema_of}
    assert counts["/arm/main/state"] == 120 and counts["/arm/main/command"] == 120
    assert counts["/tactile/left/markers"] == 30 and counts["/camera/wrist/image"] == 30
    assert counts == info.messages
    start = meta["tactar.episode"]
    assert start["task"] == "wipe" and start["format"] == "tactar-mcap/1"
    assert json.loads(start["software"])["tactar"]
    assert json.loads(start["sensors"]) == {"left": {"profile": "gelsight-mini", "arm": "main"}}
    assert start["notes"] == "synthetic"
    end = meta["tactar.episode_end"]
    assert end["label"] == "success" and json.loads(end["dropped"]) == {}
    assert float(end["score"]) == 1.0


def test_capture_times_and_commanded_target_are_recorded(tmp_path: Path) -> None:
    info = write_episode(tmp_path, seconds=0.5)
    _, _, msgs = _read(info.path)
    states = [(m.log_time, json.loads(m.data)) for _, t, _, m in msgs if t == "/arm/main/state"]
    for log_time, st in states:
        assert log_time == st["time_ns"]  # log time is the capture time, int64 ns
        assert isinstance(st["time_ns"], int)
        np.testing.assert_allclose(st["position_m"], arm_position(st["time_ns"]), atol=1e-12)
    cmds = [json.loads(m.data) for _, t, _, m in msgs if t == "/arm/main/command"]
    assert all(c["accepted"] and c["gripper_width_m"] == 0.025 for c in cmds)
    c = cmds[7]
    np.testing.assert_allclose(
        c["position_m"], arm_position(c["time_ns"]) + COMMAND_LEAD_M, atol=1e-12
    )
    image = next(json.loads(m.data) for _, t, _, m in msgs if t == "/camera/wrist/image")
    assert image["format"] == "jpeg" and base64.b64decode(image["data"])[:2] == b"\xff\xd8"
    fx = next(json.loads(m.data) for _, t, _, m in msgs if t == "/arm/main/tcp")
    assert fx["parent_frame_id"] == "world" and fx["child_frame_id"] == "main_tcp"
    upd = next(json.loads(m.data) for _, t, _, m in msgs if t == "/tactile/left/arrows")
    ent = upd["entities"][0]
    assert ent["frame_id"] == "main_tcp" and len(ent["arrows"]) == 63


def test_load_episode_round_trips_marker_flow(tmp_path: Path) -> None:
    info = write_episode(tmp_path, seconds=1.0)
    ep = load_episode(info.path)
    frames, _ = tracked_frames()
    mk = ep.markers["left"]
    assert mk.flow_px.shape == (30, 63, 2)
    np.testing.assert_allclose(mk.flow_px[5], frames[5].flow_px, atol=1e-4)
    np.testing.assert_allclose(mk.reference_px, frames[0].reference_px, atol=1e-4)
    assert ep.label == "success" and ep.complete and not ep.repaired
    assert ep.cameras["wrist"].decode(3).shape == (480, 640, 3)
    assert np.all(np.diff(ep.arms["main"].time_ns) > 0)


def test_writes_from_many_threads_are_all_kept(tmp_path: Path) -> None:
    cfg = RecorderConfig(out_dir=tmp_path, task="threads", fsync=False)
    T = Transform(position=np.array([0.4, 0.0, 0.2]))
    with Recorder(cfg) as rec:
        rec.start_episode()

        def arm(name: str) -> None:
            for k in range(300):
                rec.write_arm_state(name, ArmState(time_ns=k * 1_000_000, T_world_tcp=T))

        threads = [threading.Thread(target=arm, args=(f"arm{i}",)) for i in range(4)]
        for th in threads:
            th.start()
        for th in threads:
            th.join()
        info = rec.stop_episode()
    assert info is not None and info.dropped_total == 0 and info.label == "unknown"
    for i in range(4):
        assert info.messages[f"/arm/arm{i}/state"] == 300


def test_a_full_queue_drops_and_counts_instead_of_blocking(tmp_path: Path) -> None:
    cfg = RecorderConfig(out_dir=tmp_path, queue_max_bytes=1000, fsync=False)
    with Recorder(cfg) as rec:
        rec.start_episode()
        rec.write_image("wrist", jpeg=b"\xff\xd8" + bytes(5000), time_ns=1)  # larger than the bound
        rec.write_arm_state("main", ArmState(time_ns=2, T_world_tcp=Transform()))
        info = rec.stop_episode("failure")
    assert info is not None
    assert info.dropped == {"/camera/wrist/image": 1}
    assert "/camera/wrist/image" not in info.messages and info.messages["/arm/main/state"] == 1
    ep = load_episode(info.path)
    assert ep.end is not None and ep.end["dropped"] == {"/camera/wrist/image": 1}
    assert rec.stats().dropped == {"/camera/wrist/image": 1}


def test_episode_state_machine_and_server_status(tmp_path: Path) -> None:
    from tactar.server._messages import RecordingStatus

    with Recorder(RecorderConfig(out_dir=tmp_path, fsync=False)) as rec:
        assert rec.stop_episode() is None
        assert rec.discard_episode() is None
        assert RecordingStatus.model_validate(rec.status()).state == "idle"
        part = rec.start_episode("peel")
        assert part.name.endswith(".mcap.part") and part.exists()
        assert RecordingStatus.model_validate(rec.status()).state == "recording"
        with pytest.raises(RecordingError, match="already recording"):
            rec.start_episode()
        rec.write_arm_state("main", ArmState(time_ns=1, T_world_tcp=Transform()))
        assert rec.discard_episode() == part
        assert not part.exists() and not list(tmp_path.glob("*.mcap"))
        rec.start_episode("peel")
        first = rec.stop_episode("success")
        rec.start_episode("peel")
        second = rec.stop_episode("failure")
        assert first is not None and second is not None and first.path != second.path
        status = RecordingStatus.model_validate(rec.status())
        assert status.saved == 2 and status.recorder == "mcap"
        moved = rec.discard_episode()  # idle: the last saved episode goes to discarded/
        assert moved == tmp_path / "discarded" / second.path.name and moved.exists()
        assert not second.path.exists() and rec.saved == (first.path,)
        with pytest.raises(ValueError, match="label"):
            rec.start_episode()
            rec.stop_episode("great")
        rec.stop_episode("success")


def test_close_while_recording_finalises(tmp_path: Path) -> None:
    rec = Recorder(RecorderConfig(out_dir=tmp_path, fsync=False)).open()
    rec.start_episode("lift")
    rec.write_image("wrist", Frame(np.zeros((48, 64, 3), np.uint8), 10, 0))
    rec.close()
    files = list(tmp_path.glob("*.mcap"))
    assert len(files) == 1 and not list(tmp_path.glob("*.part"))
    ep = load_episode(files[0])
    assert ep.complete and ep.label == "unknown" and len(ep.cameras["wrist"]) == 1
    assert ep.cameras["wrist"].decode(0).shape == (
        48,
        64,
        3,
    )  # raw frame JPEG-encoded by the writer
    with pytest.raises(RecordingError, match="closed"):
        rec.open()


def test_unwritable_folder_is_a_clear_error(tmp_path: Path) -> None:
    blocker = tmp_path / "not_a_folder"
    blocker.write_text("x")
    with pytest.raises(RecordingError, match="cannot create an episode"):
        Recorder(RecorderConfig(out_dir=blocker / "sub", fsync=False)).start_episode()


def test_sensor_names_with_slashes_become_one_topic_level(tmp_path: Path) -> None:
    frames, _ = tracked_frames()
    cfg = RecorderConfig(
        out_dir=tmp_path, fsync=False, sensors={"main/gel": SensorInfo("gelsight-mini")}
    )
    with Recorder(cfg) as rec:
        rec.start_episode()
        rec.write_marker_frame("main/gel", frames[3])
        info = rec.stop_episode()
    assert info is not None and "/tactile/main_gel/markers" in info.messages
    assert "/tactile/main_gel/arrows" in info.messages


def test_arm_rate_matches_what_was_written(tmp_path: Path) -> None:
    info = write_episode(tmp_path, seconds=1.0)
    ep = load_episode(info.path, images=False)
    period = np.diff(ep.arms["main"].time_ns).mean() * 1e-9
    assert period == pytest.approx(1 / ARM_HZ, rel=1e-6)
    assert not ep.cameras  # images=False skips them


def test_hooks_record_commands_states_markers_and_jpegs(tmp_path: Path) -> None:
    from tactar.record import RecordingRobot, StateSampler, camera_callback, marker_callback
    from tactar.robot import GripperCommand
    from tactar.sim import SimRobot

    sim = SimRobot()
    sim.connect()
    frames, _ = tracked_frames()
    with Recorder(RecorderConfig(out_dir=tmp_path, fsync=False), clock=lambda: sim.time_ns) as rec:
        robot = RecordingRobot(sim, rec)
        sampler = StateSampler(robot, rec, rate_hz=200.0)
        sampler.sample_once()  # idle: nothing recorded
        assert sampler.samples == 0
        rec.start_episode()
        home = sim.get_state("main").T_world_tcp
        target = Transform(position=home.position + [0.01, 0.0, 0.0], quat_wxyz=home.quat_wxyz)
        assert robot.set_tcp_target("main", target) is not None
        robot.set_gripper("main", GripperCommand(width_m=0.01, max_force_n=20.0))
        for _ in range(5):
            robot.step(ticks=2)  # SimRobot extras pass through
            sampler.sample_once()
        marker_callback(rec, "gel")(frames[2])
        camera_callback(rec, "wrist")(123, 0, b"\xff\xd8jpeg")
        info = rec.stop_episode("success")
    assert info is not None
    sim.close()
    assert info.messages["/arm/main/state"] == 5 and sampler.samples == 5
    ep = load_episode(info.path)
    assert np.all(np.diff(ep.arms["main"].time_ns) > 0)  # simulated capture times
    cmd = ep.commands["main"]
    np.testing.assert_allclose(cmd.position_m[0], target.position)
    assert np.isnan(cmd.gripper_width_m[0]) and cmd.gripper_width_m[1] == 0.01
    assert ep.markers["gel"].flow_px.shape == (1, 63, 2)
    assert (
        ep.cameras["wrist"].jpeg(0) == b"\xff\xd8jpeg"
        and int(ep.cameras["wrist"].time_ns[0]) == 123
    )


def test_interpreter_exit_finalises_an_open_episode(tmp_path: Path) -> None:
    import subprocess
    import sys

    from tests.conftest import REPO

    code = (
        "from pathlib import Path\n"
        "from tactar.geometry import Transform\n"
        "from tactar.record import Recorder, RecorderConfig\n"
        "from tactar.robot import ArmState\n"
        f"rec = Recorder(RecorderConfig(out_dir=Path({str(tmp_path)!r}))).open()\n"
        "rec.start_episode('exit')\n"
        "rec.write_arm_state('main', ArmState(time_ns=7, T_world_tcp=Transform()))\n"
        "raise SystemExit(3)  # no close(): atexit must finalise\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 3, done.stderr
    (path,) = tmp_path.glob("*.mcap")
    ep = load_episode(path)
    assert ep.complete and ep.counts["/arm/main/state"] == 1 and ep.task == "exit"
