"""A recording process killed mid-episode: repair salvages every complete chunk."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from mcap.reader import make_reader

from tactar.export import ExportConfig, export_zarr
from tactar.record import BadRecordingError, load_episode, repair_recording
from tests.conftest import REPO, tactar_command

WRITER = textwrap.dedent(
    """
    import sys, time
    from pathlib import Path
    import numpy as np
    from tactar.camera import Frame
    from tactar.geometry import Transform
    from tactar.record import Recorder, RecorderConfig, SensorInfo
    from tactar.robot import ArmState
    from tests.record.record_helpers import tracked_frames

    frames, images = tracked_frames()
    out = Path(sys.argv[1])
    cfg = RecorderConfig(out_dir=out, task="wipe", chunk_s=0.05,
                         sensors={"left": SensorInfo("gelsight-mini")})
    rec = Recorder(cfg).open()
    part = rec.start_episode(metadata={"notes": "to be killed"})
    k = 0
    announced = False
    while True:  # forever: the test kills us
        t = time.monotonic_ns()
        rec.write_arm_state("main", ArmState(time_ns=t, T_world_tcp=Transform(
            position=np.array([0.4, 0.0, 0.2])), wrench_tcp=np.array([0, 0, -3.0, 0, 0, 0])))
        rec.write_command("main", Transform(position=np.array([0.4, 0.0, 0.19])), 0.02, t)
        if k % 4 == 0:
            f = frames[(k // 4) % len(frames)]
            rec.write_marker_frame("left", f.__class__(t, k, f.reference_px, f.flow_px, f.valid,
                                                       f.inferred, True, f.image_size))
            rec.write_image("wrist", Frame(images[(k // 4) % len(images)], t, k))
        k += 1
        if not announced and k > 200 and part.stat().st_size > 50_000:
            print("WRITTEN", part, flush=True)
            announced = True
        time.sleep(0.002)
    """
)


def _kill_mid_episode(folder: Path) -> Path:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen(
        [sys.executable, "-c", WRITER, str(folder)],
        stdout=subprocess.PIPE,
        text=True,
        cwd=REPO,
        env=env,
    )
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        assert line.startswith("WRITTEN"), line
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL
    parts = list(folder.glob("*.mcap.part"))
    assert len(parts) == 1 and not list(folder.glob("*.mcap"))
    return parts[0]


@pytest.fixture(scope="module")
def killed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _kill_mid_episode(tmp_path_factory.mktemp("killed"))


def test_killed_file_is_unreadable_by_the_seeking_reader(killed: Path) -> None:
    with open(killed, "rb") as fh, pytest.raises(Exception):  # noqa: B017 - any mcap error
        make_reader(fh).get_summary()
    with pytest.raises(BadRecordingError, match="repair"):
        load_episode(killed, salvage=False)


def test_repair_writes_a_valid_file_with_every_complete_chunk(killed: Path, tmp_path: Path) -> None:
    src = tmp_path / killed.name
    shutil.copy(killed, src)
    salvaged = load_episode(src)  # in-memory salvage, as the exporter does
    assert not salvaged.complete and salvaged.salvage_error
    report = repair_recording(src)
    assert report.output == tmp_path / killed.name.removesuffix(".part")
    assert report.messages == sum(_all_counts(report.output).values())
    assert report.messages > 100 and report.stopped_because
    with open(report.output, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        n = sum(1 for _ in reader.iter_messages())
    assert summary is not None and n == report.messages
    assert meta["tactar.episode"]["notes"] == "to be killed"
    assert meta["tactar.episode_end"]["repaired"] == "true"
    assert meta["tactar.episode_end"]["label"] == "unknown"
    ep = load_episode(report.output)
    assert ep.complete and ep.repaired and ep.counts == salvaged.counts
    assert len(ep.markers["left"].time_ns) > 5 and len(ep.cameras["wrist"]) > 5
    with pytest.raises(FileExistsError):
        repair_recording(src)  # never replaces an existing output


def _all_counts(path: Path) -> dict[str, int]:
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        return {
            summary.channels[c].topic: k
            for c, k in summary.statistics.channel_message_counts.items()
        }


def test_export_salvages_the_killed_episode(killed: Path, tmp_path: Path) -> None:
    folder = tmp_path / "rec"
    folder.mkdir()
    shutil.copy(killed, folder / killed.name)
    report = export_zarr(folder, tmp_path / "out.zarr", ExportConfig(progress=False))
    (ep,) = report.episodes
    assert ep.salvaged and "salvaged" in ep.note and ep.steps > 5
    assert report.keys["wrist_img"][0][0] == ep.steps


def test_cli_repair_then_list(killed: Path, tmp_path: Path) -> None:
    src = tmp_path / killed.name
    shutil.copy(killed, src)
    listed = subprocess.run(
        [*tactar_command(), "recordings", "list", str(tmp_path), "--json"],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=60,
    )
    assert listed.returncode == 0, listed.stderr
    (row,) = json.loads(listed.stdout)
    assert row["state"] == "unfinished" and row["task"] == "wipe"
    done = subprocess.run(
        [*tactar_command(), "recordings", "repair", str(src), "--remove-source"],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=60,
    )
    assert done.returncode == 0, done.stderr
    assert "messages salvaged" in done.stdout and not src.exists()
    listed = subprocess.run(
        [*tactar_command(), "recordings", "list", str(tmp_path), "--json"],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=60,
    )
    (row,) = json.loads(listed.stdout)
    assert row["state"] == "repaired" and row["label"] == "unknown" and row["duration_s"] > 0
