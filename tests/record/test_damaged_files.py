"""Damaged episode files (issue 10): every read checks CRCs, every command says one line.

A flipped byte in a chunk used to change data silently; a damaged summary crashed
``recordings list``. Now every path names the damage and the repair command, and repair
keeps every intact chunk, before and after the damaged one.
"""

from __future__ import annotations

import struct
import subprocess
from pathlib import Path

import pytest
from mcap.reader import make_reader

from tactar.export import ExportError, export_zarr
from tactar.record import BadRecordingError, load_episode, repair_recording
from tactar.record._summary import list_recordings
from tests.conftest import tactar_command
from tests.record.record_helpers import write_episode


def _chunks(path: Path) -> list[tuple[int, int]]:
    """(offset, length) of every chunk, from the file's own index."""
    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    return sorted((c.chunk_start_offset, c.chunk_length) for c in summary.chunk_indexes)


def _flip(path: Path, offset: int, out: Path) -> Path:
    data = bytearray(path.read_bytes())
    data[offset] ^= 0xFF
    out.write_bytes(bytes(data))
    return out


@pytest.fixture(scope="module")
def episode(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("good")
    info = write_episode(folder, seconds=3.0, cameras=(), chunk_max_bytes=64 << 10)
    return Path(info.path)


@pytest.fixture
def chunk_flipped(episode: Path, tmp_path: Path) -> Path:
    """A finished file with one byte flipped inside the payload of a middle chunk."""
    chunks = _chunks(episode)
    assert len(chunks) >= 3, "the test needs several chunks"
    offset, length = chunks[len(chunks) // 2]
    folder = tmp_path / "bad"
    folder.mkdir()
    return _flip(episode, offset + length - 40, folder / "flipped.mcap")


@pytest.fixture
def summary_flipped(episode: Path, tmp_path: Path) -> Path:
    data = episode.read_bytes()
    summary_start = struct.unpack_from("<Q", data, len(data) - 8 - 20)[0]
    folder = tmp_path / "bad_summary"
    folder.mkdir()
    return _flip(episode, summary_start + 30, folder / "summary.mcap")


def test_a_flipped_byte_in_a_chunk_is_an_error_not_other_data(chunk_flipped: Path) -> None:
    with pytest.raises(BadRecordingError, match="repair"):
        load_episode(chunk_flipped, images=False)


def test_a_damaged_summary_is_said_and_the_data_read_from_the_chunks(
        summary_flipped: Path, episode: Path) -> None:
    """The summary is only an index: the CRC-checked chunks still hold every message."""
    salvaged = load_episode(summary_flipped, images=False)
    total = load_episode(episode, images=False)
    assert not salvaged.complete and "damaged summary" in (salvaged.salvage_error or "")
    assert len(salvaged.arms["main"].time_ns) == len(total.arms["main"].time_ns)
    (row,) = list_recordings(summary_flipped.parent)
    assert row.state == "damaged" and "repair" in row.error


def test_repair_keeps_every_intact_chunk(chunk_flipped: Path, episode: Path) -> None:
    total = load_episode(episode, images=False)
    report = repair_recording(chunk_flipped)
    repaired = load_episode(report.output, images=False)
    n_total = len(total.arms["main"].time_ns)
    n_kept = len(repaired.arms["main"].time_ns)
    assert 0.5 * n_total < n_kept < n_total  # one chunk lost, the others kept
    # data after the damaged chunk survived too (the end of the episode is there)
    assert repaired.arms["main"].time_ns[-1] == total.arms["main"].time_ns[-1]
    assert "skipped" in (report.stopped_because or "")


def test_repair_of_a_damaged_summary_reads_the_chunks(summary_flipped: Path,
                                                     episode: Path) -> None:
    report = repair_recording(summary_flipped)
    repaired = load_episode(report.output, images=False)
    total = load_episode(episode, images=False)
    assert len(repaired.arms["main"].time_ns) == len(total.arms["main"].time_ns)


def test_export_of_a_damaged_file_is_one_clear_error(chunk_flipped: Path,
                                                      tmp_path: Path) -> None:
    with pytest.raises(ExportError, match="--skip-bad"):
        export_zarr(chunk_flipped.parent, tmp_path / "x.zarr")


@pytest.mark.parametrize("args", [
    ["recordings", "show", "{chunk}"],
    ["export", "{chunk_dir}", "--to", "zarr", "--out", "{tmp}/x.zarr"],
    ["export", "{chunk_dir}", "--to", "zarr", "--out", "{chunk}/inside-a-file.zarr"],
    ["recordings", "label", "{chunk}", "success"],
])
def test_commands_on_damaged_files_say_one_line(args: list[str], chunk_flipped: Path,
                                                summary_flipped: Path, tmp_path: Path) -> None:
    values = {"chunk": chunk_flipped, "summary": summary_flipped, "tmp": tmp_path,
              "chunk_dir": chunk_flipped.parent, "summary_dir": summary_flipped.parent}
    argv = [a.format(**values) for a in args]
    p = subprocess.run([*tactar_command(), *argv], capture_output=True, text=True, timeout=120)
    assert p.returncode == 2, p.stdout + p.stderr
    assert "Traceback" not in p.stderr
    errors = [line for line in p.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1, p.stderr


def test_list_shows_a_damaged_file_as_a_row(summary_flipped: Path) -> None:
    p = subprocess.run([*tactar_command(), "recordings", "list", str(summary_flipped.parent)],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0 and "Traceback" not in p.stderr
    assert "damaged" in p.stdout or "CRC" in p.stdout
