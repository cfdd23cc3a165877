"""Quick per-file facts for ``tactar recordings list`` without decoding the messages."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from mcap.reader import SeekingReader
from mcap.records import Metadata
from mcap.stream_reader import StreamReader

from tactar.record._errors import BadRecordingError
from tactar.record._file import END_META, EPISODE_META, PART_SUFFIX
from tactar.record._mcapio import (
    check_file,
    decode_meta,
    describe,
    has_footer,
    is_complete,
    summary_crc_error,
)
from tactar.schema import Stream, parse_topic


@dataclass(frozen=True)
class RecordingSummary:
    """One row of ``tactar recordings list``.

    Attributes:
        path: the file.
        episode: file name without ``.mcap`` / ``.mcap.part``.
        state: "complete", "repaired", "unfinished" (needs repair) or "unreadable".
        duration_s: capture time span (None when unknown without a repair).
        task, label: from the metadata.
        sensors: tactile sensors and cameras recorded.
        size_bytes: file size.
        messages: total messages (None when unknown).
        error: why the file is unreadable.
    """

    path: Path
    episode: str
    state: str
    duration_s: float | None
    task: str
    label: str
    sensors: tuple[str, ...]
    size_bytes: int
    messages: int | None = None
    error: str = ""


def _episode_name(path: Path) -> str:
    return path.name.removesuffix(PART_SUFFIX).removesuffix(".mcap")


def summarize(path: str | Path) -> RecordingSummary:
    """One row of ``tactar recordings list``; a damaged file is a row that says so."""
    path = Path(path)
    try:
        return _summarize(path)
    except Exception as exc:  # a damaged summary: bad bytes, bad UTF-8, bad lengths
        size = path.stat().st_size if path.exists() else 0
        return RecordingSummary(path, _episode_name(path), "damaged", None, "?", "?", (), size,
                                error=f"{describe(exc)}; try `tactar recordings repair {path}`")


def _summarize(path: Path) -> RecordingSummary:
    size = path.stat().st_size if path.exists() else 0
    name = _episode_name(path)
    try:
        check_file(path)
    except BadRecordingError as exc:
        return RecordingSummary(path, name, "unreadable", None, "?", "?", (), size, error=str(exc))
    if not is_complete(path) and has_footer(path):
        return RecordingSummary(path, name, "damaged", None, "?", "?", (), size,
                                error="its summary (index) is unreadable; try "
                                f"`tactar recordings repair {path}`")
    if not is_complete(path):
        task = "?"
        try:
            with open(path, "rb") as fh:
                for record in StreamReader(fh, record_size_limit=64 << 20).records:
                    if isinstance(record, Metadata) and record.name == EPISODE_META:
                        task = str(decode_meta(dict(record.metadata)).get("task", "?"))
                        break
        except Exception:  # cut inside the first records: nothing more to say
            pass
        return RecordingSummary(path, name, "unfinished", None, task, "-", (), size)
    bad_summary = summary_crc_error(path)
    if bad_summary is not None:
        return RecordingSummary(path, name, "damaged", None, "?", "?", (), size,
                                error=f"{bad_summary}; try `tactar recordings repair {path}`")
    with open(path, "rb") as fh:
        reader = SeekingReader(fh)
        summary = reader.get_summary()
        meta = {m.name: decode_meta(dict(m.metadata)) for m in reader.iter_metadata()}
    assert summary is not None
    start, end = meta.get(EPISODE_META, {}), meta.get(END_META)
    stats = summary.statistics
    counts = stats.channel_message_counts if stats else {}
    topics = [c.topic for cid, c in summary.channels.items() if counts.get(cid, 0) > 0]
    parsed = [p for p in map(parse_topic, topics) if p is not None]
    sensors = sorted({p.name for p in parsed if p.stream is Stream.MARKERS}) + sorted(
        {f"cam:{p.name}" for p in parsed if p.stream is Stream.CAMERA})
    duration = (
        (stats.message_end_time - stats.message_start_time) * 1e-9
        if stats and stats.message_count
        else 0.0
    )
    repaired = end is not None and str(end.get("repaired", "false")).lower() == "true"
    return RecordingSummary(
        path=path,
        episode=name,
        state="repaired" if repaired else "complete",
        duration_s=duration,
        task=str(start.get("task", "?")),
        label=str(end.get("label", "unknown")) if end else "-",
        sensors=tuple(sensors),
        size_bytes=size,
        messages=stats.message_count if stats else None,
    )


def topic_counts(path: str | Path) -> dict[str, int] | None:
    """Messages per topic from a finished file's summary (None when unfinished)."""
    path = Path(path)
    if not is_complete(path):
        return None
    try:
        with open(path, "rb") as fh:
            summary = SeekingReader(fh).get_summary()
    except Exception as exc:
        raise BadRecordingError(f"{path}: damaged summary ({describe(exc)}); try "
                                f"`tactar recordings repair {path}`") from exc
    if summary is None or summary.statistics is None:
        return None
    counts = summary.statistics.channel_message_counts
    return {c.topic: int(counts.get(cid, 0)) for cid, c in summary.channels.items()}


def list_recordings(folder: str | Path = "recordings") -> list[RecordingSummary]:
    """Every ``*.mcap`` and ``*.mcap.part`` of ``folder`` (not ``discarded/``), by name."""
    folder = Path(folder)
    if not folder.is_dir():
        raise BadRecordingError(f"{folder}: no such folder")
    files = sorted(
        [*folder.glob("*.mcap"), *folder.glob(f"*.mcap{PART_SUFFIX}")], key=lambda p: p.name
    )
    return [summarize(p) for p in files if not p.name.startswith(".")]
