"""MCAP → read: the stamps of any topic of a recording (MCAP, rosbag2 SQLite3, ROS 1): generation and reception times.

:func:`read_stamps` reads one recording (several files are one split recording, a rosbag2
directory its ``.mcap`` files) and gives, for every topic, its schema and message count and, for
each selected topic that has a stamp, two arrays in file order: the generation times g_i (ns, from
the stamp) and the reception times r_i (ns, the MCAP ``log_time``). The age of information is
computed from them by :mod:`aoi_trace.analysis.age` (docs/theory.md §The age of foreign logs).

The stamp (:mod:`.fields`)
--------------------------------
``stamp`` names a field by its path (``header.stamp``, ``stamp``, ``info.stamp``, any nested path)
holding a ``builtin_interfaces/Time`` (``sec``, ``nanosec``; any message of two such integer fields,
and protobuf's ``google.protobuf.Timestamp``), an integer of nanoseconds or a floating number of
seconds; or ``publish_time``, the MCAP record's publish time. Without one: ``header.stamp`` when the
message has a ``std_msgs/Header``, else a top-level Time field named ``stamp`` (or ``timestamp``,
the name Foxglove's schemas use); a topic with neither has no stamp, and says why.

Decoding by the log's own schemas: ``cdr`` messages with ``ros2msg`` or ``ros2idl`` schemas and
``ros1`` messages with ``ros1msg`` schemas through rosbags' type system (:mod:`.ros`, which says
why rosbags), ``protobuf`` through the schema's ``FileDescriptorSet``, ``json`` by the path in each
message (:mod:`.fields`).

The records
-----------
Each file is read by the record layer that every reader shares: :func:`.walk.scan_file` finds the
schemas, channels, chunks with their message indexes and the messages outside chunks (and where
a crash cut the file). A few worker threads load the chunks, a few ahead of the one being read
(memory: O(chunk)): each decompresses its chunk (:func:`.chunks.load_chunk`: size- and
CRC-checked), finds its Message records channel by channel through the message indexes where
these tile the records (:func:`.fast.indexed_records`; else :func:`..mcaplog.chunks.messages_of`
walks the records, so an incomplete index never drops a message), and gathers each channel's
times by the channel's plan (:class:`.fast.Plan`: the stamps as arrays where they have a
fixed offset). The reading thread registers the schema and channel records found in chunks,
decodes the messages whose stamp has no fixed offset, and puts the arrays together. A chunk
loaded before its channels' first message was read is gathered by the plan the channel will
have (found on a stand-in), or by the whole header when that is not known yet.

Other formats
-------------
A rosbag2 bag with SQLite3 storage (a directory whose ``metadata.yaml`` names ``sqlite3``, or
``.db3`` files) is read by :mod:`.sqlite`, a ROS 1 bag (``#ROSBAG V2.0``) by :mod:`.ros1`
(:func:`recording_format` tells them apart by their first bytes; a recording is of one format).

A file still being written (no summary, no footer) is read to its last complete record, with a
note; :mod:`.live` follows one as it grows, reading each time only the records appended
(:meth:`_Reader.read_records` from the first chunk not read yet).

Bad input is a :class:`~aoi_trace.errors.LogError` (or, for a ``stamp`` that does not exist or is
not a time, a :class:`~aoi_trace.errors.ConfigError`) of one sentence. A truncated file is read to
its last whole chunk, with a warning.
"""

from __future__ import annotations

import os
import re
from bisect import bisect_left
from collections import deque
from collections.abc import Iterable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor, wait
from dataclasses import dataclass, field
from operator import itemgetter
from pathlib import Path
from typing import Any

import numpy as np
from mcap.records import Channel, Schema
from numpy.typing import NDArray

from aoi_trace.errors import AoiTraceError, ConfigError, LogError
from aoi_trace.recorders.mcaplog.chunks import Messages, load_chunk, messages_of, read_index
from aoi_trace.recorders.mcaplog.records import RECORD_HEADER_SIZE, Malformed
from aoi_trace.recorders.mcaplog.walk import ChunkInfo, LogFile, Scan, scan_file

from .catalog import DEFAULT_ROS_DISTRO, check_distro
from .fast import (
    COUNT_PLAN,
    HEADER_PLAN,
    ChannelRecords,
    ChannelStamps,
    Others,
    Plan,
    TopicParts,
    grouped_records,
    indexed_records,
)
from .fields import PUBLISH_TIME, NoStamp, ProtoTypes, StampField, proto_descriptor, split_path
from .recording import Recording, TopicStamps
from .ros import ROS_ENCODINGS, RosTypes, ros_types
from .ros1 import ROS1_MAGIC, read_ros1
from .sqlite import METADATA, SQLITE_MAGIC, read_db3

_LOOSE_BATCH = 1 << 16  # messages outside chunks handled per batch
_WORKERS = max(1, min(4, os.cpu_count() or 1))  # threads that load chunks
_AHEAD = 2 * _WORKERS  # chunks loaded ahead of the one being read (memory: O(chunk))


# --------------------------------------------------------------------------- one pass over a recording
@dataclass
class _File:
    """One file being read: its records' walk and the stamps of each of its channels."""

    log: LogFile
    scan: Scan
    handlers: dict[int, ChannelStamps] = field(default_factory=dict)
    # The plan each channel will have, for the chunks loaded before its first message is read.
    plans: dict[int, Plan] = field(default_factory=dict)

    @property
    def path(self) -> Path:
        return self.log.path


#: A records buffer, its records that are not messages (opcode, body offset, length), its messages by channel.
_Loaded = tuple[NDArray[np.uint8], Others, list[ChannelRecords]]
#: The chunks being loaded, in file order, each with its job.
_Queue = deque[tuple[Future[_Loaded], ChunkInfo]]


def _load(log: LogFile, chunk: ChunkInfo, validate_crc: bool, plans: dict[int, Plan]) -> _Loaded:
    """A chunk's records and each channel's times, by its plan (on a worker thread).

    Decompression and numpy's gathers release the GIL, so the chunks ahead load on other cores
    while the caller reads the one before; what is left to the caller is the messages to decode
    one by one and the appending.
    """
    raw = load_chunk(log, chunk, validate_crc)
    buf = np.frombuffer(raw, dtype=np.uint8)
    index = read_index(log, chunk)
    found = indexed_records(buf, index, plans)
    if found is not None:
        others, records = found
    else:
        msgs = messages_of(raw, index, f"{log.path}: {chunk.describe()}")
        others, records = msgs.others, grouped_records(buf, msgs, plans)
    for recs in records:
        recs.take_values(buf)
    return buf, others, records


class _Reader:
    """One pass over the files of a recording."""

    def __init__(
        self, topics: Sequence[str] | None, stamp: str | None, validate_crc: bool, pool: ThreadPoolExecutor
    ) -> None:
        self.wanted = None if topics is None else list(dict.fromkeys(topics))
        self.stamp = stamp
        self.validate_crc = validate_crc
        self.topics: dict[str, TopicParts] = {}
        self.types: dict[tuple[str, str, bytes], RosTypes | ProtoTypes] = {}
        self.warnings: list[str] = []
        self.chunks = 0
        self._pool = pool

    # one file
    def read_file(self, path: Path) -> None:
        log = LogFile(path)
        try:
            state = _File(log, scan_file(log))
            self.read_records(state, 0, 0)
            self.end_file(state)
        finally:
            log.close()

    def read_records(self, state: _File, first_chunk: int, first_loose: int) -> None:
        """The file's chunks from ``first_chunk`` on and its messages outside chunks from ``first_loose`` on.

        A file still being written is read a stretch at a time (:mod:`.live`): each call reads the
        records its walk found since the last one, and the topics' arrays grow as one read of the
        whole file would have made them.
        """
        queue: _Queue = deque()
        try:
            self._read(state, queue, first_chunk, first_loose)
        finally:
            for job, _ in queue:
                job.cancel()
            wait([job for job, _ in queue])

    def _read(self, state: _File, queue: _Queue, first_chunk: int, first_loose: int) -> None:
        """The chunks and the messages outside them, in file order."""
        scan = state.scan
        loose = scan.loose_messages
        done = first_loose  # messages outside chunks handled so far
        for chunk in scan.chunks[first_chunk:]:
            before = bisect_left(loose, chunk.offset, lo=done, key=itemgetter(0))
            if before > done:
                self._drain(state, queue, 0)  # the chunks before them first
                self._loose(state, loose[done:before])
                done = before
            plans = self._plans(state, chunk.message_indexes)
            queue.append((self._pool.submit(_load, state.log, chunk, self.validate_crc, plans), chunk))
            self._drain(state, queue, _AHEAD)
        self._drain(state, queue, 0)
        if done < len(loose):
            self._loose(state, loose[done:])

    def end_file(self, state: _File) -> None:
        """After the file's last record: its channels without messages, its chunks, a note if it has no summary."""
        scan = state.scan
        for cid, channel in scan.channels.items():  # a channel without messages (a dead sensor) is listed too
            if cid not in state.handlers:
                self._topic(channel, scan.schemas.get(channel.schema_id))
        self.chunks += len(scan.chunks)
        if scan.truncated:
            self.warnings.append(unfinished_note(state.path, scan, state.log.size))

    def silent_channels(self, state: _File) -> dict[str, TopicParts]:
        """The topics of the file's channels without a message so far that no message has registered yet."""
        out: dict[str, TopicParts] = {}
        for cid, channel in state.scan.channels.items():
            if cid not in state.handlers and channel.topic not in self.topics and channel.topic not in out:
                topic = out[channel.topic] = TopicParts(
                    channel.topic, self.wanted is None or channel.topic in self.wanted
                )
                schema = state.scan.schemas.get(channel.schema_id)
                topic.schemas.append(schema.name if schema is not None else "")
                topic.encodings.append(channel.message_encoding)
        return out

    def _drain(self, state: _File, queue: _Queue, keep: int) -> None:
        """Read the loaded chunks in file order until at most ``keep`` are in flight."""
        while len(queue) > keep:
            job, chunk = queue[0]
            buf, others, records = job.result()
            queue.popleft()
            self._messages(state, buf, others, records, chunk.describe())

    def _loose(self, state: _File, loose: list[tuple[int, int]]) -> None:
        """Messages outside chunks (an unchunked file), a batch at a time, read like a chunk's records."""
        for start in range(0, len(loose), _LOOSE_BATCH):
            batch = loose[start : start + _LOOSE_BATCH]
            lo = batch[0][0] - RECORD_HEADER_SIZE
            hi = batch[-1][0] + batch[-1][1]
            raw = state.log.read(lo, hi - lo)  # their span: the walk checked each fits the file
            bodies = np.fromiter((body for body, _ in batch), dtype=np.int64, count=len(batch))
            offs = bodies - (lo + RECORD_HEADER_SIZE)
            msgs = Messages.of(raw, offs, [])
            buf = np.frombuffer(raw, dtype=np.uint8)
            records = grouped_records(buf, msgs, self._plans(state, msgs.channels()))
            self._messages(state, buf, [], records, "the messages outside chunks")

    def _messages(
        self, state: _File, buf: NDArray[np.uint8], others: Others, records: list[ChannelRecords], label: str,
    ) -> None:  # fmt: skip
        """Register the schemas and channels among the records, hand each channel's messages to it."""
        try:
            for opcode, body, length in others:
                state.scan.register(opcode, buf[body : body + length].tobytes())
        except Malformed as exc:
            raise LogError(f"{state.path}: {label} holds a malformed record ({exc})") from None
        for recs in records:
            handler = self._handler(state, recs.channel)
            if handler is None:
                self.warnings.append(
                    f"{state.path}: {recs.offset.size:,} message(s) in {label} are on channel {recs.channel}, "
                    "which no record defines"
                )
                continue
            handler.take(buf, recs)

    def _plans(self, state: _File, channels: Iterable[int]) -> dict[int, Plan]:
        """Each channel's plan: its handler's, else the one it will have (the whole header if not known)."""
        out = {}
        for cid in channels:
            handler = state.handlers.get(cid)
            if handler is not None:
                out[cid] = handler.plan
                continue
            known = state.plans.get(cid)
            if known is None:
                known = state.plans[cid] = self._probe(state, cid)
            out[cid] = known
        return out

    def _probe(self, state: _File, cid: int) -> Plan:
        """The plan a channel's handler will have, found on a stand-in (no topic is registered, nothing raised)."""
        channel = state.scan.channels.get(cid)
        if channel is None:
            return HEADER_PLAN  # defined inside a chunk not read yet
        if not (self.wanted is None or channel.topic in self.wanted):
            return COUNT_PLAN
        probe = ChannelStamps(TopicParts(channel.topic, True), channel.topic, str(state.path))
        try:
            self._resolve(probe, channel, state.scan.schemas.get(channel.schema_id))
        except AoiTraceError:
            return HEADER_PLAN  # the handler raises it when the channel's first message is read
        return probe.plan

    # channels
    def _handler(self, state: _File, cid: int) -> ChannelStamps | None:
        handler = state.handlers.get(cid)
        if handler is not None:
            return handler
        channel = state.scan.channels.get(cid)
        if channel is None:
            return None
        schema = state.scan.schemas.get(channel.schema_id)
        topic = self._topic(channel, schema)
        handler = state.handlers[cid] = ChannelStamps(topic, channel.topic, str(state.path))
        if topic.selected:
            self._resolve(handler, channel, schema)
            handler.reserve(sum(c.message_indexes.get(cid, (0, 0))[1] for c in state.scan.chunks))
        return handler

    def _topic(self, channel: Channel, schema: Schema | None) -> TopicParts:
        """The topic of a channel, registered on its first channel, with the channel's schema and encoding."""
        topic = self.topics.get(channel.topic)
        if topic is None:
            selected = self.wanted is None or channel.topic in self.wanted
            topic = self.topics[channel.topic] = TopicParts(channel.topic, selected)
        name = schema.name if schema is not None else ""
        if name not in topic.schemas:
            topic.schemas.append(name)
        if channel.message_encoding not in topic.encodings:
            topic.encodings.append(channel.message_encoding)
        return topic

    def _resolve(self, handler: ChannelStamps, channel: Channel, schema: Schema | None) -> None:
        explicit = self.wanted is not None  # a topic asked for by name must have the stamp asked for
        where = channel.topic
        if self.stamp == PUBLISH_TIME:
            handler.set_stamp(StampField(path=PUBLISH_TIME, kind="publish_time"), None)
            return
        enc = channel.message_encoding
        if enc == "json":
            handler.json_topic(self.stamp, self.stamp is not None and not explicit)
            return
        if channel.schema_id != 0 and schema is None:
            raise LogError(
                f"{handler.file}: the channel of {where} refers to schema {channel.schema_id}, which is not defined"
            )
        if schema is None:
            handler.set_stamp(NoStamp(f"its {enc or 'unnamed'} messages have no schema"), None)
            return
        types = self._types(enc, schema, where)
        if types is None:
            handler.set_stamp(
                NoStamp(f"no decoder for {enc} messages with {schema.encoding or 'no'} schemas (publish_time works)"),
                None,
            )
            return
        if isinstance(types, RosTypes) and types.ros1:
            handler.ros1()
        path = self.stamp or types.default()
        if path is None:
            handler.set_stamp(NoStamp("no std_msgs/Header and no Time field named stamp"), None)
            return
        try:
            stamp = types.resolve(path, where)
        except ConfigError as exc:
            if self.stamp is None or explicit or "has no field" not in str(exc):
                raise
            handler.set_stamp(NoStamp(str(exc).removeprefix(f"--stamp {path}: ")), None)
            return
        decoder = types.decoder  # made when a message first needs it: rosbags' type store takes milliseconds
        handler.set_stamp(stamp, lambda: decoder(stamp))

    def _types(self, enc: str, schema: Schema, where: str) -> RosTypes | ProtoTypes | None:
        key = (enc, schema.encoding, schema.data)
        types = self.types.get(key)
        if types is not None:
            return types
        if schema.encoding in ROS_ENCODINGS.get(enc, ()):
            try:
                text = schema.data.decode("utf-8")
            except UnicodeDecodeError:
                raise LogError(f"the {schema.encoding} schema {schema.name!r} of {where} is not UTF-8 text") from None
            types = ros_types(schema.name, schema.encoding, text, where)
        elif enc == "protobuf" and schema.encoding == "protobuf":
            types = ProtoTypes(proto_descriptor(schema.name, schema.data, where))
        else:
            return None
        self.types[key] = types
        return types

    def result(
        self, paths: tuple[Path, ...], *, partial: bool = False, extra: dict[str, TopicParts] | None = None,
        warnings: Sequence[str] = (), chunks: int = 0,
    ) -> Recording:  # fmt: skip
        """The recording read so far (``partial``: of one still being written, so no topic is missed yet)."""
        if partial:
            return self._recording(paths, [*self.topics.values(), *(extra or {}).values()], warnings, chunks)
        if self.wanted is not None:
            missing = [t for t in self.wanted if t not in self.topics]
            if missing:
                known = ", ".join(sorted(self.topics)) or "none"
                raise ConfigError(f"no topic {missing[0]} in {_name(paths)} (its topics: {known})")
        if self.stamp is not None and self.stamp != PUBLISH_TIME:
            if not any(t.stamps for t in self.topics.values() if t.selected):
                reasons = [t.reason for t in self.topics.values() if t.selected and t.reason]
                why = f" ({reasons[0]})" if reasons else ""
                raise ConfigError(f"--stamp {self.stamp}: no topic of {_name(paths)} has that field{why}")
        return self._recording(paths, list(self.topics.values()), (), 0)

    def _recording(
        self, paths: tuple[Path, ...], topics: list[TopicParts], warnings: Sequence[str], chunks: int
    ) -> Recording:
        out = []
        for t in topics:
            has = bool(t.stamps)
            g, r = t.g.array(), t.r.array()
            reason = "" if has else (t.reason or ("not selected" if not t.selected else "no messages"))
            out.append(
                TopicStamps(
                    topic=t.name,
                    schema=", ".join(s for s in t.schemas if s) or "(no schema)",
                    encoding=", ".join(t.encodings),
                    messages=t.messages,
                    stamp=" / ".join(t.stamps) if has else None,
                    reason=reason,
                    generation_ns=g,
                    reception_ns=r,
                    decoded=t.decoded,
                )
            )
        return Recording(
            paths=paths, topics=tuple(out), warnings=(*self.warnings, *warnings), chunks=self.chunks + chunks
        )


def unfinished_note(path: Path, scan: Scan, size: int) -> str:
    """The note on an MCAP file without its summary, read to its last complete record: one sentence."""
    n = len(scan.chunks)
    what = f"{n:,} whole chunk{'s' * (n != 1)}" if n else f"{len(scan.loose_messages):,} messages outside chunks"
    pos = scan.stop_offset
    cut = f"is truncated at byte {pos:,} of {size:,}" if pos < size else f"ends at byte {size:,}"
    return (
        f"{path} {cut} without its summary (a recording still being written, or cut short): read to its last "
        f"complete record, {what}"
    )


def _name(paths: tuple[Path, ...]) -> str:
    return str(paths[0]) if len(paths) == 1 else f"{paths[0]} (and {len(paths) - 1} more)"


def _natural(path: Path) -> list[Any]:
    return [int(s) if s.isdigit() else s for s in re.split(r"(\d+)", path.name)]


def recording_files(paths: Iterable[str | os.PathLike[str]]) -> tuple[Path, ...]:
    """The files of a recording: each path, a rosbag2 directory's ``.mcap`` files in their numbered order."""
    out: list[Path] = []
    for p in paths:
        path = Path(p)
        try:
            is_dir = path.is_dir()
        except OSError:  # a name too long, say: the reader says why it cannot be opened
            is_dir = False
        if is_dir:
            files = sorted((f for f in path.iterdir() if f.suffix == ".mcap" and f.is_file()), key=_natural)
            if not files:
                raise LogError(f"{path} is a directory without .mcap files")
            out.extend(files)
        else:
            out.append(path)
    if not out:
        raise ConfigError("no log given")
    return tuple(out)


def _format_of(path: Path) -> str:
    """``mcap``, ``db3`` or ``ros1``: what a path holds (a directory by its metadata.yaml or its files)."""
    try:
        is_dir = path.is_dir()
    except OSError:
        return "mcap"  # the MCAP reader says why it cannot be opened
    if is_dir:
        info = path / METADATA
        if info.is_file():
            text = info.read_text(encoding="utf-8", errors="replace")
            return "db3" if "storage_identifier: sqlite3" in text else "mcap"
        kinds = {
            kind for f in path.iterdir() if f.is_file() for kind, ends in _ENDINGS.items() if f.name.endswith(ends)
        }
        if len(kinds) > 1:
            names = ", ".join(sorted(kinds))
            raise LogError(f"{path} holds bags of {len(kinds)} formats ({names}): give the files of one")
        return kinds.pop() if kinds else "mcap"
    try:
        with path.open("rb") as fh:
            head = fh.read(16)
    except OSError:
        return "mcap"  # the MCAP reader says why it cannot be opened
    if head == SQLITE_MAGIC or path.name.endswith(".db3.zstd"):
        return "db3"
    if head.startswith(ROS1_MAGIC):
        return "ros1"
    return "mcap"


_ENDINGS = {"mcap": (".mcap",), "db3": (".db3", ".db3.zstd"), "ros1": (".bag",)}


def recording_format(paths: Sequence[Path]) -> str:
    """The format of a recording's paths (all one format): ``mcap``, ``db3`` (rosbag2 SQLite3) or ``ros1``."""
    kinds = {p: _format_of(p) for p in paths}
    found = sorted(set(kinds.values()))
    if len(found) > 1:
        names = ", ".join(found)
        raise LogError(f"{_name(tuple(paths))} are bags of {len(found)} formats ({names}), not one recording")
    return found[0] if found else "mcap"


def read_stamps(
    paths: str | os.PathLike[str] | Sequence[str | os.PathLike[str]],
    *,
    topics: Sequence[str] | None = None,
    stamp: str | None = None,
    validate_crc: bool = True,
    ros_distro: str = DEFAULT_ROS_DISTRO,
    msg_dir: str | os.PathLike[str] | None = None,
) -> Recording:
    """Read a recording's topics and, for each selected topic with a stamp, its (g_i, r_i) in file order.

    Parameters
    ----------
    paths : path or sequence of paths
        MCAP files of one recording (a split bag), or rosbag2 directories.
    topics : sequence of str, optional
        The topics to read (default: every topic; those without a stamp are listed as such). A
        topic named here that the recording lacks, or on which ``stamp`` does not resolve, is a
        :class:`~aoi_trace.errors.ConfigError`.
    stamp : str, optional
        A field path (``header.stamp``) or ``publish_time``; default: see the module docstring.
    validate_crc : bool
        Check each chunk's CRC where the writer stored one.
    ros_distro : str
        A rosbag2 ``.db3`` bag without message definitions: the ROS 2 distribution whose type store
        has its types (:mod:`.catalog`).
    msg_dir : path, optional
        A directory of ``.msg`` files, for custom types a ``.db3`` bag does not define.
    """
    if isinstance(paths, str | os.PathLike):
        paths = [paths]
    check_distro(ros_distro)
    given = [Path(p) for p in paths]
    kind = recording_format(given)
    if kind == "db3":
        return read_db3(given, topics=topics, stamp=stamp, ros_distro=ros_distro, msg_dir=msg_dir)
    if kind == "ros1":
        return read_ros1(given, topics=topics, stamp=stamp)
    files = recording_files(paths)
    if stamp is not None and stamp != PUBLISH_TIME:
        split_path(stamp)
    with ThreadPoolExecutor(max_workers=_WORKERS, thread_name_prefix="aoi-stamps") as pool:
        reader = _Reader(topics, stamp, validate_crc, pool)
        for f in files:
            reader.read_file(f)
    return reader.result(files)


__all__ = [
    "PUBLISH_TIME",
    "Recording",
    "StampField",
    "TopicStamps",
    "read_stamps",
    "recording_files",
    "recording_format",
]
