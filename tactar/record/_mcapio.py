"""Reading episode files, finished or cut short.

A finished file is read with the seeking reader (summary, indexes). A file cut by a crash
(``.part``, no footer) or damaged later is read with :class:`mcap.stream_reader.StreamReader`
up to its last complete, CRC-valid chunk: everything after it is lost, everything before
it is returned.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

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

    if is_complete(path):
        result.complete = True
        with open(path, "rb") as fh:
            reader = SeekingReader(fh, record_size_limit=_RECORD_LIMIT)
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
            except (McapError, ValueError, EOFError) as exc:
                raise BadRecordingError(
                    f"{path}: damaged although its summary is intact ({exc}); salvage what is "
                    f"readable with `tactar recordings repair {path}`"
                ) from exc
        return
    result.complete = False
    if not salvage:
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


def salvage_records(path: Path, result: ReadResult) -> Iterator[Any]:
    """Records up to the last complete chunk; ``result.error`` says where reading stopped."""
    with open(path, "rb") as fh:
        reader = StreamReader(fh, validate_crcs=True, record_size_limit=_RECORD_LIMIT)
        records = reader.records
        while True:
            try:
                record = next(records)
            except StopIteration:
                return
            except Exception as exc:  # EndOfFile, CRC mismatch, zstd error, bad opcode
                result.error = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
                return
            yield record


def episode_metadata(result: ReadResult) -> tuple[dict[str, Any], dict[str, Any] | None]:
    """(start metadata, end metadata or None) decoded from a read."""
    start = result.metadata.get(EPISODE_META)
    if start is None:
        raise BadRecordingError("no tactar.episode metadata: not a tactar episode file")
    end = result.metadata.get(END_META)
    return decode_meta(start), None if end is None else decode_meta(end)
