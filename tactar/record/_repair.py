"""Salvage an episode cut short by a crash into a valid, finalised MCAP file."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

from mcap.records import Channel, Message, Metadata, Schema
from mcap.writer import CompressionType, Writer

from tactar.record._errors import BadRecordingError, OutputExistsError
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
        raise BadRecordingError(
            "the repaired file must not replace its source; choose another output"
        )
    if dst.exists() and not overwrite:
        raise OutputExistsError(f"{dst} exists; choose another output or overwrite (--force)")
    result = ReadResult()
    already = is_complete(src)
    tmp = dst.with_name(f".{dst.name}.tmp-{os.getpid()}")
    try:
        count, last_ns, saw_episode = _rewrite(src, tmp, result, end_update={"repaired": "true"})
        if not saw_episode:
            raise BadRecordingError(
                f"{src}: no readable tactar.episode metadata (is it a tactar recording?)"
            )
        if not is_complete(tmp):
            raise BadRecordingError(f"repaired file {tmp} does not verify")
        if dst.exists() and not overwrite:
            raise OutputExistsError(f"{dst} appeared while repairing; not replaced")
        os.replace(tmp, dst)
    finally:
        tmp.unlink(missing_ok=True)
    if remove_source:
        src.unlink()
    return RepairReport(src, dst, count, last_ns, result.error, already)


def _rewrite(
    src: Path, dst: Path, result: ReadResult, *, end_update: dict[str, str] | None
) -> tuple[int, int, bool]:
    """Copy every readable record of ``src`` into a new finalised MCAP ``dst``.

    Adds the end metadata when missing (repair); ``end_update`` overrides its fields
    (relabel). Returns (messages, last log time, episode metadata seen).
    """
    count = 0
    last_ns = 0
    saw_episode = False
    end: dict[str, str] | None = None
    with open(dst, "wb") as fh:
        writer = Writer(fh, compression=CompressionType.ZSTD)
        writer.start(profile="", library="tactar rewrite")
        schema_ids: dict[int, int] = {}
        channel_ids: dict[int, int] = {}
        pending: dict[int, Channel] = {}
        for record in salvage_records(src, result):
            if isinstance(record, Schema):
                if record.id not in schema_ids:
                    schema_ids[record.id] = writer.register_schema(
                        record.name, record.encoding, record.data
                    )
            elif isinstance(record, Channel):
                pending[record.id] = record
            elif isinstance(record, Metadata):
                if record.name == END_META:
                    end = dict(record.metadata)  # written last, after any update
                    continue
                saw_episode |= record.name == EPISODE_META
                writer.add_metadata(record.name, dict(record.metadata))
            elif isinstance(record, Message):
                cid = channel_ids.get(record.channel_id)
                if cid is None:
                    ch = pending.get(record.channel_id)
                    if ch is None:
                        continue  # its channel was in a lost part of the file
                    cid = writer.register_channel(
                        ch.topic,
                        ch.message_encoding,
                        schema_ids.get(ch.schema_id, 0),
                        dict(ch.metadata),
                    )
                    channel_ids[record.channel_id] = cid
                writer.add_message(
                    cid,
                    log_time=record.log_time,
                    data=record.data,
                    publish_time=record.publish_time,
                    sequence=record.sequence,
                )
                count += 1
                last_ns = max(last_ns, record.log_time)
        if end is None:
            end = {
                "label": "unknown",
                "repaired": "true",
                "salvaged_messages": str(count),
                "last_time_ns": str(last_ns),
                "stopped_because": result.error or "",
            }
        writer.add_metadata(END_META, {**end, **(end_update or {})})
        writer.finish()
        fh.flush()
        os.fsync(fh.fileno())
    return count, last_ns, saw_episode


def relabel_recording(
    path: str | Path, label: str, *, score: float | None = None, notes: str | None = None
) -> Path:
    """Set the success label (and score, notes) of a finished episode file in place.

    The file is rewritten beside itself, verified, then atomically renamed over the
    original: a crash leaves the old file intact.
    """
    from tactar.record._recorder import LABELS

    if label not in LABELS:
        raise ValueError(f"label must be one of {', '.join(LABELS)}, got {label!r}")
    src = Path(path)
    check_file(src)
    if not is_complete(src):
        raise BadRecordingError(f"{src} is unfinished; run `tactar recordings repair {src}` first")
    update = {"label": label}
    if score is not None:
        update["score"] = json.dumps(float(score))
    if notes:
        update["notes"] = notes
    tmp = src.with_name(f".{src.name}.tmp-{os.getpid()}")
    try:
        result = ReadResult()
        _, _, saw_episode = _rewrite(src, tmp, result, end_update=update)
        if result.error or not saw_episode or not is_complete(tmp):
            raise BadRecordingError(f"{src}: could not rewrite it ({result.error})")
        os.replace(tmp, src)
    finally:
        tmp.unlink(missing_ok=True)
    return src
