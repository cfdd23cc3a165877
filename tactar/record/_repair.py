"""Salvage an episode cut short by a crash into a valid, finalised MCAP file."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from mcap.records import Channel, Message, Metadata, Schema
from mcap.writer import CompressionType, Writer

from tactar.record._errors import BadRecordingError
from tactar.record._file import END_META, EPISODE_META, PART_SUFFIX
from tactar.record._mcapio import ReadResult, check_file, is_complete, salvage_records


@dataclass(frozen=True)
class RepairReport:
    """Outcome of :func:`repair_recording`.

    Attributes:
        source: the damaged file.
        output: the repaired file written.
        messages: messages salvaged.
        last_time_ns: capture time of the last message salvaged (0 when none).
        stopped_because: the read error at the first incomplete or corrupt chunk.
        already_complete: the source was a finalised file (copied through unchanged).
    """

    source: Path
    output: Path
    messages: int
    last_time_ns: int
    stopped_because: str | None
    already_complete: bool


def default_repair_output(path: Path) -> Path:
    name = path.name
    if name.endswith(PART_SUFFIX):
        return path.with_name(name.removesuffix(PART_SUFFIX))
    stem = name.removesuffix(".mcap")
    return path.with_name(f"{stem}.repaired.mcap")


def repair_recording(
    path: str | Path,
    output: str | Path | None = None,
    *,
    overwrite: bool = False,
    remove_source: bool = False,
) -> RepairReport:
    """Rewrite every complete chunk of ``path`` into a finalised MCAP at ``output``.

    The default output of ``NAME.mcap.part`` is ``NAME.mcap``; of any other file
    ``NAME.repaired.mcap``. The result is written to a temporary file, verified with the
    seeking reader and only then moved into place, so an existing good file is never
    replaced by a partial one; an existing output is an error unless ``overwrite``.
    Missing end metadata is added with ``label=unknown`` and ``repaired=true``.
    ``remove_source`` deletes the source after a verified repair.
    """
    src = Path(path)
    check_file(src)
    dst = Path(output) if output is not None else default_repair_output(src)
    if dst.resolve() == src.resolve():
        raise BadRecordingError("the repaired file must not replace its source; choose another output")
    if dst.exists() and not overwrite:
        raise FileExistsError(f"{dst} exists; pass an other output or overwrite=True (--force)")
    result = ReadResult()
    already = is_complete(src)
    tmp = dst.with_name(f".{dst.name}.tmp-{os.getpid()}")
    count = 0
    last_ns = 0
    saw_episode = False
    saw_end = False
    try:
        with open(tmp, "wb") as fh:
            writer = Writer(fh, compression=CompressionType.ZSTD)
            writer.start(profile="", library="tactar repair")
            schema_ids: dict[int, int] = {}
            channel_ids: dict[int, int] = {}
            pending_channels: dict[int, Channel] = {}
            for record in salvage_records(src, result):
                if isinstance(record, Schema):
                    if record.id not in schema_ids:
                        schema_ids[record.id] = writer.register_schema(
                            record.name, record.encoding, record.data
                        )
                elif isinstance(record, Channel):
                    pending_channels[record.id] = record
                elif isinstance(record, Metadata):
                    saw_episode |= record.name == EPISODE_META
                    saw_end |= record.name == END_META
                    writer.add_metadata(record.name, dict(record.metadata))
                elif isinstance(record, Message):
                    cid = channel_ids.get(record.channel_id)
                    if cid is None:
                        ch = pending_channels.get(record.channel_id)
                        if ch is None:
                            continue  # its channel was in a lost part of the file
                        cid = writer.register_channel(
                            ch.topic, ch.message_encoding, schema_ids.get(ch.schema_id, 0),
                            dict(ch.metadata),
                        )
                        channel_ids[record.channel_id] = cid
                    writer.add_message(
                        cid, log_time=record.log_time, data=record.data,
                        publish_time=record.publish_time, sequence=record.sequence,
                    )
                    count += 1
                    last_ns = max(last_ns, record.log_time)
            if not saw_end:
                writer.add_metadata(
                    END_META,
                    {
                        "label": "unknown",
                        "repaired": "true",
                        "salvaged_messages": str(count),
                        "last_time_ns": str(last_ns),
                        "stopped_because": result.error or "",
                    },
                )
            writer.finish()
            fh.flush()
            os.fsync(fh.fileno())
        if not saw_episode:
            raise BadRecordingError(
                f"{src}: no readable tactar.episode metadata (is it a tactar recording?)"
            )
        if not is_complete(tmp):
            raise BadRecordingError(f"repaired file {tmp} does not verify")
        if dst.exists() and not overwrite:
            raise FileExistsError(f"{dst} appeared while repairing; not replaced")
        os.replace(tmp, dst)
    finally:
        tmp.unlink(missing_ok=True)
    if remove_source:
        src.unlink()
    return RepairReport(src, dst, count, last_ns, result.error, already)
