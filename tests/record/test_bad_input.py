"""Bad input gives clear errors, and a partial result never replaces a good one."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import zarr

from tactar.export import ExportConfig, ExportError, export_zarr
from tactar.record import BadRecordingError, load_episode, repair_recording
from tactar.record._summary import list_recordings
from tests.record.record_helpers import write_episode

NO_BAR = ExportConfig(progress=False)


@pytest.fixture(scope="module")
def good(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("good")
    write_episode(folder, seconds=1.0)
    return next(folder.glob("*.mcap"))


def test_not_an_mcap_file(tmp_path: Path) -> None:
    bad = tmp_path / "notes.mcap"
    bad.write_text("hello, this is not MCAP")
    with pytest.raises(BadRecordingError, match="not an MCAP file"):
        load_episode(bad)
    with pytest.raises(BadRecordingError, match="not an MCAP file"):
        repair_recording(bad)
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(BadRecordingError, match="empty or too short"):
        load_episode(empty)
    with pytest.raises(BadRecordingError, match="no such file"):
        load_episode(tmp_path / "missing.mcap")
    rows = {r.episode: r for r in list_recordings(tmp_path)}
    assert rows["notes"].state == "unreadable" and "not an MCAP" in rows["notes"].error


def test_truncated_inside_the_header(good: Path, tmp_path: Path) -> None:
    cut = tmp_path / "cut.mcap.part"
    cut.write_bytes(good.read_bytes()[:40])
    with pytest.raises(BadRecordingError, match=r"tactar\.episode"):
        load_episode(cut)  # nothing salvageable: not even the episode metadata
    with pytest.raises(BadRecordingError, match=r"tactar\.episode"):
        repair_recording(cut)
    assert not (tmp_path / "cut.mcap").exists()


def test_corrupt_chunk_stops_the_salvage_there(tmp_path: Path) -> None:
    good = write_episode(tmp_path / "rec", seconds=1.0, chunk_max_bytes=64 << 10).path
    data = bytearray(good.read_bytes())
    mid = len(data) // 2
    data[mid : mid + 64] = bytes(64)  # zero a stretch inside a chunk: CRC or decoding fails
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(bytes(data[: len(data) * 3 // 4]))  # and lose the summary
    full = load_episode(good)
    part = load_episode(broken)
    assert not part.complete and part.salvage_error
    assert sum(part.counts.values()) < sum(full.counts.values())
    report = repair_recording(broken)
    assert report.output.name == "broken.repaired.mcap" and report.messages > 0
    assert load_episode(report.output).repaired


def test_empty_folder_and_missing_folder(tmp_path: Path) -> None:
    with pytest.raises(ExportError, match="no episodes"):
        export_zarr(tmp_path, tmp_path / "out.zarr", NO_BAR)
    with pytest.raises(ExportError, match="no such folder"):
        export_zarr(tmp_path / "nope", tmp_path / "out.zarr", NO_BAR)
    assert not (tmp_path / "out.zarr").exists()
    with pytest.raises(BadRecordingError, match="no such folder"):
        list_recordings(tmp_path / "nope")


def test_episode_missing_a_stream(tmp_path: Path) -> None:
    folder = tmp_path / "rec"
    write_episode(folder, seconds=1.0)
    write_episode(folder, seconds=1.0, cameras=(), t0_ns=30_000_000_000)
    with pytest.raises(ExportError, match=r"missing stream.*camera/wrist"):
        export_zarr(folder, tmp_path / "out.zarr", NO_BAR)
    assert not (tmp_path / "out.zarr").exists()
    assert not [p for p in tmp_path.iterdir() if "partial" in p.name]
    r = export_zarr(folder, tmp_path / "out.zarr", ExportConfig(skip_bad=True, progress=False))
    assert len(r.episodes) == 1 and len(r.skipped) == 1 and "camera/wrist" in r.skipped[0].note


def test_existing_output_is_kept_unless_overwrite(good: Path, tmp_path: Path) -> None:
    folder = tmp_path / "rec"
    folder.mkdir()
    shutil.copy(good, folder / good.name)
    out = tmp_path / "out.zarr"
    first = export_zarr(folder, out, NO_BAR)
    with pytest.raises(ExportError, match="exists"):
        export_zarr(folder, out, NO_BAR)
    # a failing export with --overwrite leaves the good output untouched
    (folder / "zz_bad.mcap").write_text("not mcap")
    with pytest.raises(ExportError, match=r"zz_bad\.mcap"):
        export_zarr(folder, out, ExportConfig(overwrite=True, progress=False))
    root = zarr.open_group(str(out), mode="r")
    assert int(root["meta/episode_ends"][-1]) == first.total_steps
    (folder / "zz_bad.mcap").unlink()
    write_episode(folder, seconds=1.0, t0_ns=40_000_000_000)
    second = export_zarr(folder, out, ExportConfig(overwrite=True, progress=False))
    root = zarr.open_group(str(out), mode="r")
    assert len(root["meta/episode_ends"][:]) == 2 == len(second.episodes)
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out.zarr")]


def test_bad_options() -> None:
    with pytest.raises(ExportError, match="rate"):
        ExportConfig(rate_hz=0)
    with pytest.raises(ExportError, match="align"):
        ExportConfig(align="cubic")  # type: ignore[arg-type]
    with pytest.raises(ExportError, match="outside"):
        from tactar.export._zarr import select

        select([Path("a.mcap")], "3-4")


def test_relabel_rewrites_atomically(tmp_path: Path) -> None:
    from tactar.record import relabel_recording

    info = write_episode(tmp_path, seconds=0.5, label="unknown")
    before = load_episode(info.path)
    relabel_recording(info.path, "failure", score=0.25, notes="eraser slipped")
    after = load_episode(info.path)
    assert after.label == "failure" and after.end is not None and after.end["score"] == 0.25
    assert after.end["notes"] == "eraser slipped" and after.counts == before.counts
    assert after.metadata == before.metadata
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]
    with pytest.raises(ValueError, match="label"):
        relabel_recording(info.path, "maybe")
    part = tmp_path / "x.mcap.part"
    part.write_bytes(info.path.read_bytes()[:-200])
    with pytest.raises(BadRecordingError, match="unfinished"):
        relabel_recording(part, "success")
