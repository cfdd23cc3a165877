"""One episode file being written: an MCAP writer flushed in short chunks.

Used only from the recorder's writer thread. While recording the file is
``<name>.mcap.part``; :meth:`EpisodeFile.finish` writes the summary, fsyncs and renames
it to ``<name>.mcap``. A killed process leaves the ``.part`` file, whose complete chunks
:func:`tactar.record.repair_recording` salvages.
"""

from __future__ import annotations

import json
import logging
import os
import time
from collections import Counter
from pathlib import Path
from typing import Any

from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer

from tactar.schema import FORMAT, SCHEMA_BYTES

log = logging.getLogger("tactar.record")

PART_SUFFIX = ".part"
CLOCK_MISMATCH_NS = 60_000_000_000
EPISODE_META = "tactar.episode"
END_META = "tactar.episode_end"

_COMPRESSION = {
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
    "none": CompressionType.NONE,
}


def meta_strings(values: dict[str, Any]) -> dict[str, str]:
    """MCAP metadata is str -> str: strings stay, everything else becomes JSON."""
    return {
        str(k): v if isinstance(v, str) else json.dumps(v, default=str) for k, v in values.items()
    }


def flush_writer(writer: Writer) -> None:
    """Close the chunk in progress and push everything to the stream."""
    flush = getattr(writer, "flush", None)
    if flush is not None:  # mcap >= 1.6
        flush()
    else:  # older mcap: same effect through the chunk finaliser
        writer._Writer__finalize_chunk()  # type: ignore[attr-defined]


class EpisodeFile:
    """MCAP file of one episode. Not thread-safe (the writer thread owns it)."""

    def __init__(
        self,
        final_path: Path,
        *,
        compression: str = "zstd",
        chunk_max_bytes: int = 4 << 20,
        fsync: bool = True,
    ) -> None:
        self.final_path = final_path
        self.path = final_path.with_name(final_path.name + PART_SUFFIX)
        self._fh = open(self.path, "xb")  # noqa: SIM115 - closed in finish/abort
        self._fsync = fsync
        self.writer = Writer(
            self._fh, chunk_size=chunk_max_bytes, compression=_COMPRESSION[compression]
        )
        self.writer.start(profile="", library=f"tactar ({FORMAT})")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self.counts: Counter[str] = Counter()
        self.bytes_written = 0
        self.first_ns: int | None = None
        self.last_ns: int | None = None
        self._last_flush = time.monotonic()
        self._warned = False

    def add_metadata(self, name: str, values: dict[str, Any]) -> None:
        self.writer.add_metadata(name, meta_strings(values))

    def _channel(self, topic: str, schema: str) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            sid = self._schemas.get(schema)
            if sid is None:
                sid = self.writer.register_schema(
                    schema, SchemaEncoding.JSONSchema, SCHEMA_BYTES[schema]
                )
                self._schemas[schema] = sid
            cid = self.writer.register_channel(topic, MessageEncoding.JSON, sid)
            self._channels[topic] = cid
        return cid

    def add(self, topic: str, schema: str, data: bytes, *, log_ns: int, publish_ns: int) -> None:
        cid = self._channel(topic, schema)
        if not self._warned and abs(int(log_ns) - int(publish_ns)) > CLOCK_MISMATCH_NS:
            self._warned = True  # once per file
            log.warning(
                "%s: capture time %.1f s away from the recorder clock: are the sensors and "
                "the recorder on one clock (Recorder(clock=...) for the simulator)?",
                topic,
                (int(log_ns) - int(publish_ns)) * 1e-9,
            )
        log_ns = max(int(log_ns), 0)
        self.writer.add_message(
            cid,
            log_time=log_ns,
            data=data,
            publish_time=max(int(publish_ns), 0),
            sequence=self.counts[topic],
        )
        self.counts[topic] += 1
        self.bytes_written += len(data)
        self.first_ns = log_ns if self.first_ns is None else min(self.first_ns, log_ns)
        self.last_ns = log_ns if self.last_ns is None else max(self.last_ns, log_ns)

    def maybe_flush(self, chunk_s: float) -> None:
        now = time.monotonic()
        if now - self._last_flush >= chunk_s:
            self.flush()

    def flush(self) -> None:
        flush_writer(self.writer)
        self._fh.flush()
        if self._fsync:
            os.fsync(self._fh.fileno())
        self._last_flush = time.monotonic()

    def finish(self, end_metadata: dict[str, Any]) -> Path:
        """Write the end metadata and the summary, then rename to the final name."""
        flush_writer(self.writer)
        self.add_metadata(END_META, end_metadata)
        self.writer.finish()
        self._fh.flush()
        if self._fsync:
            os.fsync(self._fh.fileno())
        self._fh.close()
        target = self.final_path if not self.final_path.exists() else unique_path(self.final_path)
        os.replace(self.path, target)
        self.final_path = target
        return target

    def abort(self, *, delete: bool) -> None:
        try:
            self._fh.close()
        finally:
            if delete:
                self.path.unlink(missing_ok=True)


def unique_path(path: Path) -> Path:
    """``path`` if free, else ``stem_2.mcap``, ``stem_3.mcap``, ..."""
    if not path.exists() and not path.with_name(path.name + PART_SUFFIX).exists():
        return path
    stem = path.name.removesuffix(".mcap")
    for k in range(2, 10_000):
        candidate = path.with_name(f"{stem}_{k}.mcap")
        if (
            not candidate.exists()
            and not candidate.with_name(candidate.name + PART_SUFFIX).exists()
        ):
            return candidate
    raise FileExistsError(f"no free file name for {path}")
