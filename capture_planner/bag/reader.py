"""``BagReader``: iterate the messages of a rosbag2-layout MCAP file (pure Python, no rclpy).

Normal mode reads the summary (channels, statistics, chunk indexes) and then the chunks it
indexes, in log-time order.  ``recover=True`` reads the file front to back: a chunk that does not
decode (bad compression, CRC mismatch, broken records inside) is skipped and listed in
``skipped_chunks`` (its file offset), broken framing is resynchronised at the next chunk that
decodes with a valid CRC, and a file that ends mid-record (a recorder killed) is readable up to
its last complete chunk (``truncated``).

Every decode problem (zstandard, lz4, struct, truncated or oversized records, CRC) is a
``BagCorruptError`` naming the chunk offset; nothing else escapes the reader.  The chunk decoding
is written here rather than taken from mcap's readers because they neither report the offset of a
bad chunk nor continue after it.
"""

from __future__ import annotations

import heapq
import os
import struct
import zlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import yaml
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Message,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.stream_reader import breakup_chunk

from capture_planner.bag.errors import BagCorruptError, BagError, BagNotFoundError

_READ_ERRORS = (McapError, struct.error, ValueError, EOFError, zlib.error, OSError, KeyError,
                IndexError, MemoryError, RuntimeError)
MAGIC = b"\x89MCAP0\r\n"
_RECORD_TYPES = {Opcode.ATTACHMENT: Attachment, Opcode.ATTACHMENT_INDEX: AttachmentIndex,
                 Opcode.CHANNEL: Channel, Opcode.CHUNK: Chunk, Opcode.CHUNK_INDEX: ChunkIndex,
                 Opcode.DATA_END: DataEnd, Opcode.FOOTER: Footer, Opcode.HEADER: Header,
                 Opcode.MESSAGE: Message, Opcode.MESSAGE_INDEX: MessageIndex,
                 Opcode.METADATA: Metadata, Opcode.METADATA_INDEX: MetadataIndex,
                 Opcode.SCHEMA: Schema, Opcode.STATISTICS: Statistics,
                 Opcode.SUMMARY_OFFSET: SummaryOffset}


class _BadChunk(Exception):
    """A chunk at ``offset`` does not decode (internal; surfaces as BagCorruptError)."""

    def __init__(self, offset: int, cause: BaseException) -> None:
        super().__init__(f"chunk at offset {offset}: {type(cause).__name__}: {cause}")
        self.offset = offset


def _parse_record(opcode: int, body: bytes) -> Any:
    """One record from its body bytes (``None`` for an unknown opcode); raises on bad bytes."""
    cls = _RECORD_TYPES.get(opcode)
    if cls is None:
        return None
    stream = ReadDataStream(_BytesReader(body))
    return cls.read(stream, len(body)) if cls is Message else cls.read(stream)


class _BytesReader:
    """A minimal read-only stream over bytes/memoryview (ReadDataStream needs ``read``); a short
    read raises instead of silently returning fewer bytes."""

    def __init__(self, data: bytes) -> None:
        self._data, self._pos = data, 0

    def read(self, n: int) -> bytes:
        if n < 0 or self._pos + n > len(self._data):
            raise EOFError(f"record needs {n} bytes at {self._pos}, has {len(self._data)}")
        out = bytes(self._data[self._pos:self._pos + n])
        self._pos += n
        return out


def _chunk_records(chunk: Chunk, offset: int) -> list[Any]:
    """The records inside a chunk, CRC checked; ``_BadChunk`` on any decode error."""
    try:
        return breakup_chunk(chunk, validate_crc=True)
    except Exception as exc:  # zstandard.ZstdError, lz4's RuntimeError, struct.error, CRC...
        raise _BadChunk(offset, exc) from exc


class BagMessage(NamedTuple):
    """One message: topic, type (``pkg/msg/Type``), log and publish time (ns), CDR bytes."""

    topic: str
    type: str
    log_time_ns: int
    publish_time_ns: int
    data: bytes


@dataclass
class TopicInfo:
    """A topic of the bag: type, message count, channel metadata (QoS YAML, type hash)."""

    name: str
    type: str
    message_count: int = 0
    offered_qos_profiles: list[dict[str, Any]] = field(default_factory=list)
    type_hash: str = ""


class BagReader:
    """Read a bag written by :class:`~capture_planner.bag.writer.BagWriter` or rosbag2.

    ``BagNotFoundError`` if the file is missing; ``BagCorruptError`` if it is not MCAP, or
    (without ``recover``) has no valid summary, e.g. because it was truncated, or a chunk does not
    decode (``.offset`` names it).  With ``recover`` bad chunks are skipped (``skipped_chunks``).
    """

    def __init__(self, path: str | os.PathLike[str], recover: bool = False) -> None:
        self.path = Path(path)
        self.recover = recover
        if not self.path.is_file():
            raise BagNotFoundError(f"bag file not found: {self.path}")
        self.truncated = False
        self.skipped_chunks: list[int] = []  # file offsets of chunks skipped in recover mode
        self._topics: dict[str, TopicInfo] = {}
        self._metadata: dict[str, dict[str, str]] = {}
        self._profile = ""
        self._chunk_indexes: list[ChunkIndex] = []
        self._channels: dict[int, Channel] = {}
        self._schemas: dict[int, Schema] = {}
        if recover:
            self._scan()
        else:
            self._open_summary()

    # ------------------------------------------------------------------ opening
    def _open_summary(self) -> None:
        try:
            with self.path.open("rb") as f:
                reader = make_reader(f)
                self._profile = reader.get_header().profile
                summary = reader.get_summary()
                if summary is None:
                    raise BagCorruptError(f"{self.path}: no summary section (recorder killed or "
                                          "file truncated?); open with recover=True")
                counts = summary.statistics.channel_message_counts if summary.statistics else {}
                for cid, ch in summary.channels.items():
                    sch = summary.schemas.get(ch.schema_id)
                    self._add_channel(ch, sch, counts.get(cid, 0))
                self._channels, self._schemas = dict(summary.channels), dict(summary.schemas)
                self._chunk_indexes = list(summary.chunk_indexes)
                for md in reader.iter_metadata():
                    self._metadata[md.name] = dict(md.metadata)
        except BagError:
            raise
        except Exception as exc:  # whatever mcap raises on a damaged summary
            raise BagCorruptError(f"{self.path}: not a complete MCAP file ({type(exc).__name__}: "
                                  f"{str(exc)[:200]}); open with recover=True to read up to the "
                                  "last complete chunk") from exc

    def _add_channel(self, ch: Channel, sch: Schema | None, count: int) -> None:
        qos_text = ch.metadata.get("offered_qos_profiles", "")
        try:
            qos = yaml.safe_load(qos_text) if qos_text else []
        except yaml.YAMLError:
            qos = []
        self._topics[ch.topic] = TopicInfo(
            name=ch.topic, type=sch.name if sch else "", message_count=count,
            offered_qos_profiles=qos if isinstance(qos, list) else [],
            type_hash=ch.metadata.get("topic_type_hash", ""))

    def _read_chunk_at(self, buf: bytes, offset: int, file_offset: int | None = None
                       ) -> list[Any]:
        """Decode the chunk record at ``offset`` of ``buf`` (at ``file_offset`` in the file,
        default ``offset``); ``_BadChunk`` on any error."""
        where = offset if file_offset is None else file_offset
        try:
            if offset + 9 > len(buf):
                raise EOFError("chunk header past the end of the file")
            opcode = buf[offset]
            (length,) = struct.unpack_from("<Q", buf, offset + 1)
            if opcode != Opcode.CHUNK or offset + 9 + length > len(buf):
                raise ValueError(f"no chunk record here (opcode {opcode}, length {length})")
            chunk = _parse_record(opcode, buf[offset + 9:offset + 9 + length])
        except Exception as exc:
            raise _BadChunk(where, exc) from exc
        return _chunk_records(chunk, where)

    def _read_chunk_from(self, f: Any, offset: int) -> list[Any]:
        """Decode the chunk record at ``offset`` of the open file ``f``; ``_BadChunk`` on error."""
        try:
            f.seek(offset)
            head = f.read(9)
            if len(head) < 9:
                raise EOFError("chunk header past the end of the file")
            (length,) = struct.unpack_from("<Q", head, 1)
            if length > self.path.stat().st_size - offset - 9:
                raise EOFError(f"chunk length {length} past the end of the file")
            data = head + f.read(length)
        except _BadChunk:
            raise
        except Exception as exc:
            raise _BadChunk(offset, exc) from exc
        return self._read_chunk_at(data, 0, offset)

    def _walk(self, buf: bytes) -> Iterator[Any]:
        """Records front to back (chunks opened into their records).  A bad chunk is skipped
        (``skipped_chunks``); broken framing is resynchronised at the next chunk that decodes;
        a record cut by the end of the file sets ``truncated``."""
        size = len(buf)
        if size < len(MAGIC) or bytes(buf[:len(MAGIC)]) != MAGIC:
            raise BagCorruptError(f"{self.path}: not an MCAP file (no MCAP magic)")
        pos = len(MAGIC)
        skipped: set[int] = set()
        while pos < size:
            if pos + 9 > size:
                self.truncated = True
                return
            opcode = buf[pos]
            (length,) = struct.unpack_from("<Q", buf, pos + 1)
            end = pos + 9 + length
            record: Any = None
            if opcode in _RECORD_TYPES and end <= size:
                try:
                    record = _parse_record(opcode, buf[pos + 9:end])
                except Exception:
                    record = None
            if record is None:  # cut by the end of the file, or damaged bytes
                nxt = self._resync(buf, pos + 1)
                if nxt is None:
                    self.truncated = True  # nothing readable after it (a killed recorder)
                    return
                if opcode == Opcode.CHUNK or end <= size:
                    skipped.add(pos)
                    self.skipped_chunks.append(pos)
                pos = nxt
                continue
            if isinstance(record, Chunk):
                try:
                    yield from _chunk_records(record, pos)
                except _BadChunk:
                    if pos not in skipped:
                        skipped.add(pos)
                        self.skipped_chunks.append(pos)
            else:
                yield record
            if isinstance(record, Footer):
                return
            pos = end

    def _resync(self, buf: Any, start: int) -> int | None:
        """Offset of the next chunk at or after ``start`` that decodes with a valid CRC."""
        size = len(buf)
        pos = start
        while True:
            pos = buf.find(bytes([Opcode.CHUNK]), pos)
            if pos < 0 or pos + 9 > size:
                return None
            (length,) = struct.unpack_from("<Q", buf, pos + 1)
            if 40 <= length <= size - pos - 9:  # a chunk record body has >= 40 fixed bytes
                try:
                    self._read_chunk_at(buf, pos)
                    return pos
                except _BadChunk:
                    pass
            pos += 1

    def _records(self) -> Iterator[Any]:
        """Records front to back (recover mode; the file is read into memory)."""
        self.skipped_chunks = []
        yield from self._walk(self.path.read_bytes())

    def _scan(self) -> None:
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        counts: dict[int, int] = {}
        for rec in self._records():
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, Message):
                counts[rec.channel_id] = counts.get(rec.channel_id, 0) + 1
            elif isinstance(rec, Metadata):
                self._metadata[rec.name] = dict(rec.metadata)
            elif isinstance(rec, Header):
                self._profile = rec.profile
        for cid, ch in channels.items():
            self._add_channel(ch, schemas.get(ch.schema_id), counts.get(cid, 0))

    # ------------------------------------------------------------------ queries
    @property
    def profile(self) -> str:
        """The MCAP header profile (``ros2`` for rosbag2 files)."""
        return self._profile

    @property
    def topics(self) -> dict[str, TopicInfo]:
        """Topic name -> :class:`TopicInfo`."""
        return dict(self._topics)

    @property
    def message_counts(self) -> dict[str, int]:
        """Topic -> number of messages (from the summary, or counted in recover mode)."""
        return {t.name: t.message_count for t in self._topics.values()}

    @property
    def message_count(self) -> int:
        """Total number of messages."""
        return sum(t.message_count for t in self._topics.values())

    def metadata(self) -> dict[str, dict[str, str]]:
        """The bag's MCAP metadata records by name (e.g. ``rosbag2``, the scenario)."""
        return {k: dict(v) for k, v in self._metadata.items()}

    def rosbag2_metadata(self) -> dict[str, Any] | None:
        """The parsed ``rosbag2``/``serialized_metadata`` record, or None if absent."""
        text = self._metadata.get("rosbag2", {}).get("serialized_metadata")
        if text is None:
            return None
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise BagCorruptError(f"{self.path}: rosbag2 metadata is not YAML") from exc
        if isinstance(data, dict) and "rosbag2_bagfile_information" in data:
            data = data["rosbag2_bagfile_information"]
        return data

    def messages(self, topics: Iterable[str] | None = None,
                 log_time_order: bool = True) -> Iterator[BagMessage]:
        """Iterate :class:`BagMessage` tuples (optionally only ``topics``).

        In normal mode messages come in log-time order; in recover mode in file order, sorted
        by log time if ``log_time_order`` (which loads the recovered messages in memory).
        """
        wanted = set(topics) if topics is not None else None
        if not self.recover:
            yield from self._indexed_messages(wanted, log_time_order)
            return
        it = self._recover_messages(wanted)
        if log_time_order:
            yield from sorted(it, key=lambda m: m.log_time_ns)
        else:
            yield from it

    def _indexed_messages(self, wanted: set[str] | None,
                          log_time_order: bool) -> Iterator[BagMessage]:
        """Normal mode: the chunks of the summary's chunk index, merged in log-time order (a
        chunk is decoded when the merge reaches its first log time)."""
        order = sorted(self._chunk_indexes, key=(
            (lambda c: (c.message_start_time, c.chunk_start_offset)) if log_time_order
            else (lambda c: c.chunk_start_offset)))
        with self.path.open("rb") as f:
            heap: list[tuple[int, int, int, BagMessage]] = []
            seq = 0
            i = 0
            while i < len(order) or heap:
                while i < len(order) and (not heap or not log_time_order
                                          or order[i].message_start_time <= heap[0][0]):
                    offset = order[i].chunk_start_offset
                    i += 1
                    try:
                        records = self._read_chunk_from(f, offset)
                    except _BadChunk as exc:
                        raise BagCorruptError(f"{self.path}: {exc}; open with recover=True to "
                                              "skip it", offset=exc.offset) from exc
                    for rec in records:
                        if isinstance(rec, Message):
                            m = self._to_message(rec, wanted)
                            if m is not None:
                                heapq.heappush(heap, (m.log_time_ns if log_time_order else 0,
                                                      offset, seq, m))
                                seq += 1
                    if not log_time_order:
                        break
                if heap:
                    yield heapq.heappop(heap)[3]

    def _to_message(self, rec: Message, wanted: set[str] | None) -> BagMessage | None:
        ch = self._channels.get(rec.channel_id)
        if ch is None or (wanted is not None and ch.topic not in wanted):
            return None
        sch = self._schemas.get(ch.schema_id)
        return BagMessage(ch.topic, sch.name if sch else "", rec.log_time, rec.publish_time,
                          rec.data)

    def _recover_messages(self, wanted: set[str] | None) -> Iterator[BagMessage]:
        self._channels, self._schemas = {}, {}
        for rec in self._records():
            if isinstance(rec, Schema):
                self._schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                self._channels[rec.id] = rec
            elif isinstance(rec, Message):
                m = self._to_message(rec, wanted)
                if m is not None:
                    yield m

    def __iter__(self) -> Iterator[BagMessage]:
        return self.messages()


def summarize(path: str | os.PathLike[str], recover: bool = False) -> dict[str, Any]:
    """Small summary of a bag: topics with type and count, total, time span (ns)."""
    r = BagReader(path, recover=recover)
    first = last = None
    for m in r.messages(log_time_order=False):
        first = m.log_time_ns if first is None else min(first, m.log_time_ns)
        last = m.log_time_ns if last is None else max(last, m.log_time_ns)
    return {
        "path": str(r.path),
        "truncated": r.truncated,
        "message_count": r.message_count,
        "topics": {t.name: {"type": t.type, "count": t.message_count} for t in r.topics.values()},
        "start_ns": first,
        "end_ns": last,
    }


__all__ = ["BagMessage", "TopicInfo", "BagReader", "summarize"]
