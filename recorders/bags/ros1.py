"""Bags → read: the stamps of a ROS 1 bag (format 2.0; chunks uncompressed, bz2 or lz4).

A ROS 1 bag is ``#ROSBAG V2.0\\n`` and records, each a header (length-prefixed ``name=value``
fields, ``op`` its kind) and data: a bag header (where the index is), chunks (compressed records:
connections and message data, whose header holds ``conn`` and ``time``, the reception time, u32
seconds and u32 nanoseconds), after each chunk one index-data record per connection (the time and
offset in the uncompressed chunk of each of its messages), and at the end the connections again
and chunk infos. Each connection carries its type and message definition, parsed by rosbags
(:func:`.ros.ros_types`, ROS 1 rules: no encapsulation header, no alignment; a
``std_msgs/Header``'s stamp at payload bytes 4..12, after its ``seq``).

The file's records are walked header by header (the chunks' data skipped over). A chunk is read
through its index records: the offsets of each topic's messages, at which one gather reads every
message header at once, checks it against the first one's layout (op, conn, time at the same
places) and takes the times and the stamps (at a fixed offset, :func:`.catalog.prefix_stamps`)
as arrays. A message whose header does not fit the layout, or whose stamp has no fixed offset,
is parsed and decoded alone; a chunk without index records, or whose connections the file does
not define outside its chunks (a bag cut short before its index), is walked record by record.

A file cut short is read to its last whole chunk, with a warning; a chunk that does not
decompress, or whose records do not parse, is a :class:`~aoi_trace.errors.LogError`.
"""

from __future__ import annotations

import bz2
import os
import struct
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

import lz4.frame
import numpy as np
from numpy.typing import NDArray

from aoi_trace.arrays import IntArray
from aoi_trace.errors import ConfigError, LogError

from .catalog import TopicBuilder, finish, prefix_need, prefix_stamps, topic_stamp
from .fields import NoStamp
from .recording import Recording
from .ros import ros_types

ROS1_MAGIC = b"#ROSBAG V"
_V2 = b"#ROSBAG V2.0\n"
_OP_MSG, _OP_BAG, _OP_INDEX, _OP_CHUNK, _OP_INFO, _OP_CONN = 2, 3, 4, 5, 6, 7
_MAX_HEADER = 1 << 20


class _Cut(Exception):
    """The file ends inside a record."""


def _fields(header: bytes, where: str) -> dict[str, bytes]:
    out: dict[str, bytes] = {}
    pos = 0
    while pos < len(header):
        if pos + 4 > len(header):
            raise LogError(f"{where} has a record header that does not parse")
        (n,) = struct.unpack_from("<I", header, pos)
        pos += 4
        if pos + n > len(header) or b"=" not in header[pos : pos + n]:
            raise LogError(f"{where} has a record header that does not parse")
        name, _, value = header[pos : pos + n].partition(b"=")
        out[name.decode("latin-1")] = value
        pos += n
    return out


def _u32(fields: dict[str, bytes], name: str, where: str) -> int:
    value = fields.get(name)
    if value is None or len(value) != 4:
        raise LogError(f"{where} has a record without its {name} field")
    return int(struct.unpack("<I", value)[0])


def _time(value: bytes) -> int:
    secs, nsecs = struct.unpack("<II", value)
    return int(secs) * 1_000_000_000 + int(nsecs)


@dataclass
class _Chunk:
    number: int
    pos: int  # of the record
    data: int  # where its compressed records start
    length: int
    compression: str
    size: int
    index: list[tuple[int, bytes]] = field(default_factory=list)  # (conn, entries of 12 bytes)


@dataclass
class _Connection:
    conn: int
    topic: str
    typename: str
    definition: str


def _connection(header: dict[str, bytes], data: bytes, where: str) -> _Connection:
    body = _fields(data, where)
    topic = (body.get("topic") or header.get("topic") or b"").decode("utf-8", "replace")
    return _Connection(
        conn=_u32(header, "conn", where),
        topic=topic,
        typename=(body.get("type") or b"").decode("utf-8", "replace"),
        definition=(body.get("message_definition") or b"").decode("utf-8", "replace"),
    )


class _File:
    """One bag file: its records walked header by header."""

    def __init__(self, path: Path) -> None:
        self.path = path
        try:
            self.fh: BinaryIO = path.open("rb")
        except OSError as exc:
            raise LogError(f"cannot open {path}: {exc.strerror or exc}") from None
        self.size = os.fstat(self.fh.fileno()).st_size

    def read(self, pos: int, n: int) -> bytes:
        self.fh.seek(pos)
        data = self.fh.read(n)
        if len(data) < n:
            raise _Cut
        return data

    def record(self, pos: int) -> tuple[dict[str, bytes], int, int, int]:
        """The record at ``pos``: its header fields, its data's position and length, the next record's position."""
        (hlen,) = struct.unpack("<I", self.read(pos, 4))
        if hlen > _MAX_HEADER:
            raise LogError(f"the ROS 1 bag {self.path} has a record at byte {pos:,} whose header claims {hlen:,} bytes")
        header = _fields(self.read(pos + 4, hlen), f"the ROS 1 bag {self.path} at byte {pos:,}")
        (dlen,) = struct.unpack("<I", self.read(pos + 4 + hlen, 4))
        data = pos + 8 + hlen
        if data + dlen > self.size:
            raise _Cut
        return header, data, dlen, data + dlen


def _op(header: dict[str, bytes], where: str) -> int:
    op = header.get("op")
    if op is None or len(op) != 1:
        raise LogError(f"{where} has a record without its op field")
    return op[0]


class _Ros1Reader:
    def __init__(self, topics: Sequence[str] | None, stamp: str | None) -> None:
        self.wanted = None if topics is None else list(dict.fromkeys(topics))
        self.stamp = stamp
        self.topics: dict[str, TopicBuilder] = {}
        self.conns: dict[int, TopicBuilder] = {}
        self.needs: dict[str, int | None] = {}
        self.warnings: list[str] = []
        self.chunks = 0

    def read_file(self, path: Path) -> None:
        f = _File(path)
        try:
            self._read(f)
        finally:
            f.fh.close()

    def _read(self, f: _File) -> None:
        try:
            magic = f.read(0, len(_V2))
        except _Cut:
            raise LogError(f"{f.path} is too short to be a ROS 1 bag") from None
        if magic != _V2:
            raise LogError(f"{f.path} is a ROS 1 bag of format {magic[9:12].decode('latin-1')!r}; only 2.0 is read")
        chunks: list[_Chunk] = []
        conns: dict[int, _Connection] = {}  # the connections defined outside chunks (the index section)
        pos, cut = len(_V2), None
        while pos < f.size:
            try:
                header, data, dlen, nxt = f.record(pos)
            except _Cut:
                cut = pos
                break
            where = f"the ROS 1 bag {f.path} at byte {pos:,}"
            op = _op(header, where)
            if op == _OP_CHUNK:
                size = _u32(header, "size", where)
                comp = (header.get("compression") or b"none").decode("latin-1")
                chunks.append(_Chunk(len(chunks) + 1, pos, data, dlen, comp, size))
            elif op == _OP_INDEX and chunks:
                conn, count = _u32(header, "conn", where), _u32(header, "count", where)
                entries = f.read(data, dlen)
                if len(entries) != 12 * count:
                    raise LogError(f"{where} has an index record of {count:,} entries in {dlen:,} bytes")
                chunks[-1].index.append((conn, entries))
            elif op == _OP_CONN:
                c = _connection(header, f.read(data, dlen), where)
                conns.setdefault(c.conn, c)
            elif op == _OP_MSG:
                raise LogError(f"{where} holds a message outside a chunk, which a 2.0 bag does not")
            pos = nxt
        if cut is not None:
            what = f"{len(chunks):,} whole chunk{'s' * (len(chunks) != 1)}"
            self.warnings.append(
                f"{f.path} is truncated at byte {cut:,} of {f.size:,} (a recording cut short): read to its last "
                f"whole chunk, {what}"
            )
        for chunk in chunks:
            self._chunk(f, chunk, conns)
        self.chunks += len(chunks)

    # connections and topics
    def _register(self, c: _Connection, where: str) -> TopicBuilder:
        topic = self.conns.get(c.conn)
        if topic is not None:
            return topic
        topic = self.topics.get(c.topic)
        if topic is None:
            selected = self.wanted is None or c.topic in self.wanted
            topic = self.topics[c.topic] = TopicBuilder(
                name=c.topic, schema=c.typename, encoding="ros1", selected=selected
            )
            if selected:
                self._resolve(topic, c, where)
        self.conns[c.conn] = topic
        return topic

    def _resolve(self, topic: TopicBuilder, c: _Connection, where: str) -> None:
        if not c.definition.strip():
            topic.reason = f"its connection carries no definition of {c.typename}"
            return
        types = ros_types(c.typename, "ros1msg", c.definition, f"{c.topic} in {where}")
        found = topic_stamp(types, self.stamp, self.wanted is not None, c.topic)
        if isinstance(found, NoStamp):
            topic.reason = found.reason
            return
        topic.stamp = found
        topic.decoder = lambda: types.decoder(found)
        self.needs[topic.name] = prefix_need(found, 0)

    # chunks
    def _chunk(self, f: _File, chunk: _Chunk, conns: dict[int, _Connection]) -> None:
        where = f"the ROS 1 bag {f.path}: chunk {chunk.number} (at byte {chunk.pos:,})"
        try:
            raw = f.read(chunk.data, chunk.length)
        except _Cut:
            raise LogError(f"{where} ends past the file") from None
        try:
            if chunk.compression == "none":
                data = raw
            elif chunk.compression == "bz2":
                data = bz2.decompress(raw)
            elif chunk.compression == "lz4":
                data = lz4.frame.decompress(raw)
            else:
                raise LogError(f"{where} is compressed by {chunk.compression!r}, which ROS 1 bags do not use")
        except (OSError, ValueError, RuntimeError, EOFError) as exc:
            raise LogError(f"{where} does not decompress as {chunk.compression} ({exc})") from None
        if len(data) != chunk.size:
            raise LogError(f"{where} holds {len(data):,} bytes of records, not the {chunk.size:,} its header says")
        if chunk.index and all(conn in conns or conn in self.conns for conn, _ in chunk.index):
            self._indexed(data, chunk, conns, where)
        else:
            self._walk(data, where)

    def _indexed(self, data: bytes, chunk: _Chunk, conns: dict[int, _Connection], where: str) -> None:
        """A chunk's messages through its index records, topic by topic, as arrays."""
        buf = np.frombuffer(data, dtype=np.uint8)
        by_topic: dict[str, list[tuple[int, NDArray[np.int64]]]] = {}
        for conn, entries in sorted(chunk.index, key=lambda e: e[0]):  # by connection id, as MCAP channels are
            topic = self._register(conns[conn] if conn in conns else _known(self.conns[conn], conn), where)
            offs = np.frombuffer(entries, dtype="<u4").reshape(-1, 3)[:, 2].astype(np.int64)
            by_topic.setdefault(topic.name, []).append((conn, offs))

        def first(name: str) -> int:
            return min(c for c, _ in by_topic[name])

        for name in sorted(by_topic, key=first):  # by connection id, as an MCAP reader takes channels
            parts = by_topic[name]
            offs = np.concatenate([o for _, o in parts])
            cids = np.concatenate([np.full(o.size, c, dtype=np.int64) for c, o in parts])
            order = np.argsort(offs, kind="stable")
            self._messages(buf, data, self.topics[name], offs[order], cids[order], where)

    def _messages(
        self, buf: NDArray[np.uint8], data: bytes, topic: TopicBuilder, offs: IntArray, cids: IntArray, where: str
    ) -> None:
        n = int(offs.size)
        topic.messages += n
        if topic.stamp is None or n == 0:
            return
        size = int(buf.size)
        if int(offs.min()) < 0 or int(offs.max()) + 4 > size:
            raise LogError(f"{where} has an index record pointing past its records")
        first = int(offs[0])
        (hlen,) = struct.unpack_from("<I", data, first)
        layout = _layout(data, first, hlen, where)
        width = 4 + hlen + 4
        fit = offs + width <= size
        head = np.zeros((n, width), dtype=np.uint8)
        idx = np.flatnonzero(fit)
        head[idx] = _rows(buf, offs[idx], width)
        same = fit & np.all((head == head[0]) | layout.free, axis=1)
        conn = head[:, layout.conn : layout.conn + 4].copy().view("<u4").reshape(-1).astype(np.int64)
        same &= conn == cids
        t = head[:, layout.time : layout.time + 8].copy().view("<u4").reshape(-1, 2).astype(np.int64)
        r = t[:, 0] * 1_000_000_000 + t[:, 1]
        dlen = head[:, width - 4 :].copy().view("<u4").reshape(-1).astype(np.int64)
        start = offs + width
        same &= start + dlen <= size
        need = self.needs.get(topic.name)
        stamp = topic.stamp
        if need is None:
            g = np.zeros(n, dtype=np.int64)
            ok = np.zeros(n, dtype=bool)
        else:
            enough = same & (dlen >= need)
            heads = np.zeros((n, need), dtype=np.uint8)
            k = np.flatnonzero(enough)
            heads[k] = _rows(buf, start[k], need)
            g, ok = prefix_stamps(heads, stamp, 0, None)
            ok &= enough
        for i in np.flatnonzero(~ok).tolist():
            if same[i]:
                payload = data[int(start[i]) : int(start[i] + dlen[i])]
            else:
                header, payload = _message_at(data, int(offs[i]), where)
                r[i] = _time(header["time"])
            g[i] = topic.decode_one(payload, int(r[i]), str(where))
        topic.add(g, r)

    def _walk(self, data: bytes, where: str) -> None:
        """A chunk's records one by one (no index records, or connections the file does not define outside)."""
        pos = 0
        rows: dict[str, tuple[list[int], list[bytes]]] = {}
        while pos < len(data):
            header, payload, nxt = _record_in(data, pos, where)
            op = _op(header, where)
            if op == _OP_CONN:
                fields = _fields(payload, where)
                self._register(
                    _Connection(
                        conn=_u32(header, "conn", where),
                        topic=(fields.get("topic") or header.get("topic") or b"").decode("utf-8", "replace"),
                        typename=(fields.get("type") or b"").decode("utf-8", "replace"),
                        definition=(fields.get("message_definition") or b"").decode("utf-8", "replace"),
                    ),
                    where,
                )
            elif op == _OP_MSG:
                conn = _u32(header, "conn", where)
                topic = self.conns.get(conn)
                if topic is None:
                    raise LogError(f"{where} holds a message on connection {conn}, which no record defines")
                times, payloads = rows.setdefault(topic.name, ([], []))
                time = header.get("time")
                if time is None or len(time) != 8:
                    raise LogError(f"{where} has a message without its time")
                times.append(_time(time))
                payloads.append(payload)
            pos = nxt
        first = {t.name: min(c for c, tt in self.conns.items() if tt is t) for t in self.topics.values()}
        for name in sorted(rows, key=first.__getitem__):  # by connection id, as an MCAP reader takes channels
            times, payloads = rows[name]
            self._batch(self.topics[name], times, payloads, where)

    def _batch(self, topic: TopicBuilder, times: list[int], payloads: list[bytes], where: str) -> None:
        n = len(times)
        topic.messages += n
        if topic.stamp is None:
            return
        r = np.array(times, dtype=np.int64)
        need = self.needs.get(topic.name)
        if need is None:
            g = np.fromiter((topic.decode_one(p, t, where) for p, t in zip(payloads, times, strict=True)), np.int64, n)
        else:
            short = np.fromiter(map(len, payloads), np.int64, n) < need
            joined = b"".join(p[:need].ljust(need, b"\0") for p in payloads)
            g, ok = prefix_stamps(np.frombuffer(joined, dtype=np.uint8).reshape(n, need), topic.stamp, 0, None)
            ok &= ~short
            for i in np.flatnonzero(~ok).tolist():
                g[i] = topic.decode_one(payloads[i], times[i], where)
        topic.add(g, r)


def _known(topic: TopicBuilder, conn: int) -> _Connection:
    """A connection registered from an earlier chunk (its topic already resolved)."""
    return _Connection(conn=conn, topic=topic.name, typename=topic.schema, definition="")


@dataclass(frozen=True)
class _Layout:
    """Where a message record's conn and time values are, and which bytes of its first 4+h+4 may differ."""

    conn: int
    time: int
    free: NDArray[np.bool_]


def _layout(data: bytes, pos: int, hlen: int, where: str) -> _Layout:
    if pos + 8 + hlen > len(data):
        raise LogError(f"{where} has a message record past its records")
    free = np.zeros(4 + hlen + 4, dtype=bool)
    free[-4:] = True  # the data length
    at = pos + 4
    conn = time = -1
    end = at + hlen
    while at < end:
        (n,) = struct.unpack_from("<I", data, at)
        name, _, _ = data[at + 4 : at + 4 + n].partition(b"=")
        value = at + 4 + len(name) + 1 - pos
        if name == b"conn":
            conn = value
        elif name == b"time":
            time = value
        at += 4 + n
    if conn < 0 or time < 0:
        raise LogError(f"{where} has a message record without its conn or time")
    free[conn : conn + 4] = True
    free[time : time + 8] = True
    return _Layout(conn=conn, time=time, free=free)


def _rows(buf: NDArray[np.uint8], pos: IntArray, width: int) -> NDArray[np.uint8]:
    """The ``width`` bytes at each position (each within ``buf``), one row each."""
    if pos.size == 0:
        return np.zeros((0, width), dtype=np.uint8)
    view = np.lib.stride_tricks.sliding_window_view(buf, width)
    return view[pos]


def _record_in(data: bytes, pos: int, where: str) -> tuple[dict[str, bytes], bytes, int]:
    if pos + 4 > len(data):
        raise LogError(f"{where} has records that do not parse (one is cut at byte {pos:,})")
    (hlen,) = struct.unpack_from("<I", data, pos)
    if pos + 8 + hlen > len(data):
        raise LogError(f"{where} has records that do not parse (one is cut at byte {pos:,})")
    header = _fields(data[pos + 4 : pos + 4 + hlen], where)
    (dlen,) = struct.unpack_from("<I", data, pos + 4 + hlen)
    start = pos + 8 + hlen
    if start + dlen > len(data):
        raise LogError(f"{where} has records that do not parse (one is cut at byte {pos:,})")
    return header, data[start : start + dlen], start + dlen


def _message_at(data: bytes, pos: int, where: str) -> tuple[dict[str, bytes], bytes]:
    header, payload, _ = _record_in(data, pos, where)
    if _op(header, where) != _OP_MSG or len(header.get("time", b"")) != 8:
        raise LogError(f"{where} has an index record that points at no message")
    return header, payload


def read_ros1(paths: Sequence[Path], *, topics: Sequence[str] | None = None, stamp: str | None = None) -> Recording:
    """The topics and stamps of ROS 1 bags (several files: one recording, in the order given)."""
    files: list[Path] = []
    for p in paths:
        if p.is_dir():
            found = sorted(f for f in p.iterdir() if f.suffix == ".bag" and f.is_file())
            if not found:
                raise LogError(f"{p} is a directory without .bag files")
            files.extend(found)
        else:
            files.append(p)
    if not files:
        raise ConfigError("no log given")
    reader = _Ros1Reader(topics, stamp)
    for f in files:
        reader.read_file(f)
    return finish(tuple(files), list(reader.topics.values()), reader.wanted, stamp, reader.warnings, reader.chunks)


__all__ = ["ROS1_MAGIC", "read_ros1"]
