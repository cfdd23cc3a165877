"""Reading episode files, finished or cut short; every read checks the chunk CRCs.

A finished file is read with the seeking reader (summary, indexes), each chunk's CRC
checked: a damaged byte is an error naming the repair command, never changed data. A
file cut by a crash (``.part``, no footer) is read with
:class:`mcap.stream_reader.StreamReader` up to its last complete, CRC-valid chunk. A
finished file damaged later is salvaged chunk by chunk through its index: the damaged
chunks are skipped, every intact one before and after them is kept.
"""

from __future__ import annotations

import io
import json
import struct
import zlib
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.data_stream import ReadDataStream
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk

from tactar.record._errors import BadRecordingError
from tactar.record._file import END_META, EPISODE_META

_RECORD_LIMIT = 512 << 20  # a corrupt length field must not allocate gigabytes


@dataclass(frozen=True)
class RawMessage:
    topic: str
    schema: str
    log_time: int
    publish_time: int
    sequence: int
    data: bytes


@dataclass
class ReadResult:
    """What reading a file found besides its messages.

    Attributes:
        complete: the file has a valid summary and footer (a clean stop).
        error: why reading stopped early (None when complete).
        metadata: name -> str map of every metadata record found.
        message_count: messages read.
    """

    complete: bool = True
    error: str | None = None
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    message_count: int = 0


def decode_meta(values: dict[str, str]) -> dict[str, Any]:
    """Metadata strings back to values (JSON where it parses, else the string)."""
    out: dict[str, Any] = {}
    for k, v in values.items():
        try:
            out[k] = json.loads(v)
        except ValueError:
            out[k] = v
    return out


def check_file(path: Path) -> None:
    if not path.exists():
        raise BadRecordingError(f"{path}: no such file")
    if path.is_dir():
        raise BadRecordingError(f"{path} is a folder, not an MCAP file")
    if path.stat().st_size < 8:
        raise BadRecordingError(f"{path} is empty or too short to be an MCAP file")
    with open(path, "rb") as fh:
        if fh.read(8) != b"\x89MCAP0\r\n":
            raise BadRecordingError(f"{path} is not an MCAP file (bad magic bytes)")


def summary_crc_error(path: Path) -> str | None:
    """Why the summary section fails its CRC (the footer's), or None when it holds or
    the file has none. Cheap: reads only the summary and the footer."""
    with open(path, "rb") as fh:
        fh.seek(0, io.SEEK_END)
        size = fh.tell()
        footer_at = size - 8 - 29  # magic (8) after a footer record (1 + 8 + 20)
        if footer_at < 8:
            return "too short for a footer"
        fh.seek(footer_at)
        raw = fh.read(29)
        if raw[0] != 0x02:
            return "no footer record"
        summary_start, _summary_offset, crc = struct.unpack_from("<QQI", raw, 9)
        if crc == 0 or summary_start == 0:
            return None
        if not 8 <= summary_start <= footer_at:
            return f"footer points outside the file (summary at byte {summary_start})"
        fh.seek(summary_start)
        calculated = zlib.crc32(fh.read(footer_at + 25 - summary_start))
    if calculated != crc:
        return f"summary CRC mismatch (expected {crc}, calculated {calculated})"
    return None


def is_complete(path: Path) -> bool:
    """True when the file opens with the seeking reader (footer and summary intact)."""
    try:
        with open(path, "rb") as fh:
            summary = SeekingReader(fh, record_size_limit=_RECORD_LIMIT).get_summary()
        return summary is not None
    except Exception:  # McapError, EndOfFile, struct.error from a damaged footer
        return False


def iter_messages(
    path: Path,
    result: ReadResult,
    *,
    topics: Iterable[str] | None = None,
    topic_filter: Callable[[str], bool] | None = None,
    salvage: bool = True,
) -> Iterator[RawMessage]:
    """Messages of ``path`` in file order (not necessarily time order).

    ``result`` is filled as reading goes: metadata, completeness, the salvage error.
    With ``salvage=False`` an incomplete file raises :class:`BadRecordingError`.
    """
    check_file(path)
    wanted = set(topics) if topics is not None else None

    def keep(topic: str) -> bool:
        if wanted is not None and topic not in wanted:
            return False
        return topic_filter is None or topic_filter(topic)

    if is_complete(path) and summary_crc_error(path) is None:
        result.complete = True
        with open(path, "rb") as fh:
            reader = SeekingReader(fh, validate_crcs=True, record_size_limit=_RECORD_LIMIT)
            try:
                for meta in reader.iter_metadata():
                    result.metadata[meta.name] = dict(meta.metadata)
                summary = reader.get_summary()
                assert summary is not None
                names = [c.topic for c in summary.channels.values() if keep(c.topic)]
                for schema, channel, msg in reader.iter_messages(
                    topics=names, log_time_order=False
                ):
                    result.message_count += 1
                    yield RawMessage(
                        channel.topic,
                        schema.name if schema is not None else "",
                        msg.log_time,
                        msg.publish_time,
                        msg.sequence,
                        msg.data,
                    )
            except Exception as exc:  # CRC mismatch, zstd error, bad record, bad UTF-8
                raise BadRecordingError(
                    f"{path}: damaged although its summary is intact ({describe(exc)}); "
                    f"salvage what is intact with `tactar recordings repair {path}`"
                ) from exc
        return
    result.complete = False
    damaged_index = has_footer(path)
    if not salvage:
        if damaged_index:
            raise BadRecordingError(
                f"{path}: its summary (index) is damaged; `tactar recordings repair {path}` "
                "rebuilds it from the data chunks"
            )
        raise BadRecordingError(
            f"{path} was not finalised (the recording process stopped before the end); "
            f"salvage it with `tactar recordings repair {path}`"
        )
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    for record in salvage_records(path, result):
        if isinstance(record, Schema):
            schemas[record.id] = record
        elif isinstance(record, Channel):
            channels[record.id] = record
        elif isinstance(record, Metadata):
            result.metadata[record.name] = dict(record.metadata)
        elif isinstance(record, Message):
            ch = channels.get(record.channel_id)
            if ch is None or not keep(ch.topic):
                continue
            sc = schemas.get(ch.schema_id)
            result.message_count += 1
            yield RawMessage(
                ch.topic,
                sc.name if sc else "",
                record.log_time,
                record.publish_time,
                record.sequence,
                record.data,
            )


def describe(exc: BaseException) -> str:
    """An exception as a short phrase for an error line."""
    text = str(exc)
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def has_footer(path: Path) -> bool:
    """The file was finished (it ends with the closing magic) even if its summary is not
    readable: then the data chunks are intact and only the index is damaged."""
    with open(path, "rb") as fh:
        fh.seek(0, io.SEEK_END)
        if fh.tell() < 16:
            return False
        fh.seek(-8, io.SEEK_END)
        return fh.read(8) == b"\x89MCAP0\r\n"


def salvage_records(path: Path, result: ReadResult) -> Iterator[Any]:
    """Every intact record; ``result.error`` says what was lost.

    A finished file is read chunk by chunk through its index (damaged chunks skipped); one
    without a readable summary up to its last complete chunk.
    """
    if is_complete(path) and summary_crc_error(path) is None:
        yield from _salvage_indexed(path, result)
        return
    with open(path, "rb") as fh:
        reader = StreamReader(fh, validate_crcs=True, record_size_limit=_RECORD_LIMIT)
        records = reader.records
        while True:
            try:
                record = next(records)
            except StopIteration:
                return
            except Exception as exc:  # EndOfFile, CRC mismatch, zstd error, bad opcode
                result.error = describe(exc)
                if has_footer(path):
                    result.error = (f"damaged summary (index); every data chunk was read "
                                    f"and CRC-checked up to: {result.error}")
                return
            yield record


def _salvage_indexed(path: Path, result: ReadResult) -> Iterator[Any]:
    """Schemas, channels and metadata from the summary, then every chunk whose CRC holds."""
    errors: list[str] = []
    with open(path, "rb") as fh:
        reader = SeekingReader(fh, record_size_limit=_RECORD_LIMIT)
        summary = reader.get_summary()
        assert summary is not None
        yield from summary.schemas.values()
        yield from summary.channels.values()
        for index in summary.metadata_indexes:
            try:
                fh.seek(index.offset, io.SEEK_SET)
                record = next(StreamReader(fh, skip_magic=True,
                                           record_size_limit=_RECORD_LIMIT).records)
                if isinstance(record, Metadata):
                    dict(record.metadata)  # decodes: a damaged one raises here
                    yield record
            except Exception as exc:
                errors.append(f"metadata at byte {index.offset}: {describe(exc)}")
        for chunk_index in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
            try:
                fh.seek(chunk_index.chunk_start_offset + 1 + 8, io.SEEK_SET)
                chunk = Chunk.read(ReadDataStream(fh))
                records = list(breakup_chunk(chunk, validate_crc=True))
            except Exception as exc:
                errors.append(f"chunk at byte {chunk_index.chunk_start_offset}: {describe(exc)}")
                continue
            yield from records
    if errors:
        result.error = f"{len(errors)} damaged part(s) skipped: " + "; ".join(errors[:3])


def episode_topics(path: Path) -> list[str]:
    """The topics of ``path`` that hold messages (a finished file's summary), or every
    channel that can be salvaged from an unfinished or damaged one."""
    check_file(path)
    if is_complete(path) and summary_crc_error(path) is None:
        with open(path, "rb") as fh:
            summary = SeekingReader(fh, record_size_limit=_RECORD_LIMIT).get_summary()
        assert summary is not None
        counts = summary.statistics.channel_message_counts if summary.statistics else {}
        return [c.topic for cid, c in summary.channels.items() if counts.get(cid, 1) > 0]
    result = ReadResult()
    return [r.topic for r in salvage_records(path, result) if isinstance(r, Channel)]


def episode_metadata(result: ReadResult) -> tuple[dict[str, Any], dict[str, Any] | None]:
    """(start metadata, end metadata or None) decoded from a read."""
    start = result.metadata.get(EPISODE_META)
    if start is None:
        raise BadRecordingError("no tactar.episode metadata: not a tactar episode file")
    end = result.metadata.get(END_META)
    return decode_meta(start), None if end is None else decode_meta(end)
