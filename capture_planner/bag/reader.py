"""``BagReader``: iterate the messages of a rosbag2-layout MCAP file (pure Python, no rclpy).

Normal mode uses mcap's seeking reader (summary and indexes, messages in log-time order).
``recover=True`` reads the file front to back with mcap's non-seeking stream reader and stops
quietly at the first incomplete or corrupt record: a bag whose recorder was killed is readable
up to its last complete chunk.
"""

from __future__ import annotations

import os
import struct
import zlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import yaml
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from capture_planner.bag.errors import BagCorruptError, BagError, BagNotFoundError

_READ_ERRORS = (McapError, struct.error, ValueError, EOFError, zlib.error, OSError, KeyError,
                IndexError, MemoryError)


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
    (without ``recover``) has no valid summary, e.g. because it was truncated.
    """

    def __init__(self, path: str | os.PathLike[str], recover: bool = False) -> None:
        self.path = Path(path)
        self.recover = recover
        if not self.path.is_file():
            raise BagNotFoundError(f"bag file not found: {self.path}")
        self.truncated = False
        self._topics: dict[str, TopicInfo] = {}
        self._metadata: dict[str, dict[str, str]] = {}
        self._profile = ""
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
                for md in reader.iter_metadata():
                    self._metadata[md.name] = dict(md.metadata)
        except BagError:
            raise
        except _READ_ERRORS as exc:
            raise BagCorruptError(f"{self.path}: not a complete MCAP file ({type(exc).__name__}: "
                                  f"{exc}); open with recover=True to read up to the last "
                                  "complete chunk") from exc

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

    def _records(self) -> Iterator[Any]:
        """Records front to back; stops (setting ``truncated``) at the first broken record."""
        with self.path.open("rb") as f:
            stream = StreamReader(f, validate_crcs=True)
            it = iter(stream.records)
            first = True
            while True:
                try:
                    rec = next(it)
                except StopIteration:
                    return
                except _READ_ERRORS as exc:
                    if first:
                        raise BagCorruptError(f"{self.path}: not an MCAP file ({exc})") from exc
                    self.truncated = True
                    return
                first = False
                yield rec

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
            elif type(rec).__name__ == "Header":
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

    def rosbag2_metadata(self) -> dict[str, Any] | None:
        """The parsed ``rosbag2``/``serialized_metadata`` record, or None if absent."""
        text = self._metadata.get("rosbag2", {}).get("serialized_metadata")
        if text is None:
            return None
        data = yaml.safe_load(text)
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
            try:
                with self.path.open("rb") as f:
                    reader = make_reader(f)
                    for sch, ch, msg in reader.iter_messages(
                            topics=list(wanted) if wanted is not None else None,
                            log_time_order=log_time_order):
                        yield BagMessage(ch.topic, sch.name if sch else "", msg.log_time,
                                         msg.publish_time, msg.data)
            except _READ_ERRORS as exc:
                raise BagCorruptError(f"{self.path}: error reading messages: {exc}") from exc
            return
        it = self._recover_messages(wanted)
        if log_time_order:
            yield from sorted(it, key=lambda m: m.log_time_ns)
        else:
            yield from it

    def _recover_messages(self, wanted: set[str] | None) -> Iterator[BagMessage]:
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        for rec in self._records():
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, Message):
                ch = channels.get(rec.channel_id)
                if ch is None or (wanted is not None and ch.topic not in wanted):
                    continue
                sch = schemas.get(ch.schema_id)
                yield BagMessage(ch.topic, sch.name if sch else "", rec.log_time,
                                 rec.publish_time, rec.data)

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
