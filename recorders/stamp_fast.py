"""MCAP → read: one channel's stamps out of a chunk's Message records, as arrays where the stamp has a fixed offset.

Where every field before the stamp has a fixed size, the stamp sits at a fixed byte offset of the
payload: CDR puts the first field right after the 4-byte encapsulation header, so a leading
``std_msgs/Header``'s stamp is int32 sec + uint32 nanosec at payload bytes 4..12 (any other
offset follows from CDR's alignment rules, :mod:`.ros`; ROS 1 has no header and no alignment).
Then :meth:`ChannelStamps.take` reads the stamps of all of a chunk's messages on the channel with
one fancy-indexed gather (:func:`.records.record_view`) out of the decompressed records, from the
message offsets the record layer found (:func:`.chunks.messages_of`), with no Python step per
message. A message that does not fit (another CDR encapsulation, a payload too short) is decoded
by the channel's decoder, as are the stamps at no fixed offset.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any, NoReturn

import numpy as np
from numpy.typing import NDArray

from aoi_trace.errors import ConfigError, LogError

from .records import MESSAGE_HEADER_SIZE, MESSAGE_MIN_BODY, RECORD_HEADER_SIZE, record_view
from .stamp_fields import NoStamp, StampDecoder, StampField, json_decoder, json_default, json_stamp

IntArray = NDArray[np.int64]

_ENCAP_CDR_LE = 0x0100  # the encapsulation header 00 01 of plain little-endian CDR (what ROS 2 writes), read as <u2
_CDR_HEADER = 4  # bytes before the first field of a CDR payload


def gather(buf: NDArray[np.uint8], pos: IntArray, dtype: str | np.dtype[Any]) -> NDArray[Any]:
    """The value of type ``dtype`` at each byte position ``pos`` of ``buf`` (unaligned; one gather)."""
    dt = np.dtype(dtype)
    return record_view(buf, dt.itemsize)[pos].view(dt)


@dataclass
class TopicParts:
    """What is gathered for one topic, over every channel and file of a recording."""

    name: str
    selected: bool
    schemas: list[str] = field(default_factory=list)
    encodings: list[str] = field(default_factory=list)
    messages: int = 0
    stamps: list[str] = field(default_factory=list)
    reason: str = ""
    g: list[IntArray] = field(default_factory=list)
    r: list[IntArray] = field(default_factory=list)
    decoded: int = 0


class ChannelStamps:
    """One channel of one file: its stamp (once resolved) and the stamps of its messages, chunk by chunk."""

    def __init__(self, topic: TopicParts, where: str, file: str) -> None:
        self.topic, self.where, self.file = topic, where, file
        self.field: StampField | None = None
        self.decode: StampDecoder | None = None
        self.base = _CDR_HEADER  # bytes before the first field (ROS 1: 0)
        self.encap: int | None = _ENCAP_CDR_LE
        self.pending_json: str | None = None  # a json topic resolves its stamp on its first message
        self.lenient = False  # a --stamp missing from this topic (not asked for by name) means: no stamp
        self.active = False

    def ros1(self) -> None:
        """ROS 1 payloads: no encapsulation header, the first field at byte 0."""
        self.base, self.encap = 0, None

    def json_topic(self, requested: str | None, lenient: bool) -> None:
        """A json topic: its stamp (``requested`` or the default) is resolved on its first message."""
        self.pending_json, self.lenient = requested or "", lenient

    def set_stamp(self, stamp: StampField | NoStamp | None, decode: StampDecoder | None) -> None:
        if isinstance(stamp, NoStamp):
            if not self.topic.reason:
                self.topic.reason = stamp.reason
            return
        if stamp is None:
            return
        self.field, self.decode, self.active = stamp, decode, True
        if stamp.path not in self.topic.stamps:
            self.topic.stamps.append(stamp.path)

    def take(
        self,
        raw: bytes,
        offs: IntArray,
        length: IntArray,
        log_time: NDArray[np.uint64],
        publish_time: NDArray[np.uint64],
    ) -> None:
        """This channel's Message records of a records buffer: where each starts, its body length and times."""
        n = int(offs.size)
        self.topic.messages += n
        if self.pending_json is not None and n:
            self._resolve_json(raw, int(offs[0]), int(length[0]))
        if not self.active or n == 0:
            return
        stamp = self.field
        assert stamp is not None
        r = log_time.view(np.int64)
        if stamp.kind == "publish_time":
            self.topic.r.append(r)
            self.topic.g.append(publish_time.view(np.int64))
            return
        buf = np.frombuffer(raw, dtype=np.uint8)
        g = np.zeros(n, dtype=np.int64)
        slow = np.ones(n, dtype=bool)
        if stamp.offset is not None:
            need = self.base + stamp.offset + sum(np.dtype(d).itemsize for d in stamp.dtypes)  # payload bytes
            fits = length >= MESSAGE_MIN_BODY + need
            if self.encap is not None:
                fits &= gather(buf, np.minimum(offs + MESSAGE_HEADER_SIZE, buf.size - 2), "<u2") == self.encap
            fast = np.flatnonzero(fits)
            if fast.size:
                at = offs[fast] + (MESSAGE_HEADER_SIZE + self.base + stamp.offset)
                if stamp.kind == "time":
                    parts = gather(buf, at, np.dtype([("sec", stamp.dtypes[0]), ("nsec", stamp.dtypes[1])]))
                    g[fast] = parts["sec"].astype(np.int64) * 1_000_000_000 + parts["nsec"].astype(np.int64)
                elif stamp.kind == "ns":
                    g[fast] = gather(buf, at, stamp.dtypes[0]).astype(np.int64)
                else:
                    seconds = gather(buf, at, stamp.dtypes[0]).astype(np.float64)
                    bad = np.flatnonzero(~np.isfinite(seconds))
                    if bad.size:
                        self._fail(int(r[fast[bad[0]]]), f"has the stamp {seconds[bad[0]]}")
                    g[fast] = np.rint(seconds * 1e9).astype(np.int64)
                slow[fast] = False
        for i in np.flatnonzero(slow).tolist():
            g[i] = self._decode_one(_payload(raw, int(offs[i]), int(length[i])), int(r[i]))
        self.topic.decoded += int(np.count_nonzero(slow))
        self.topic.g.append(g)
        self.topic.r.append(r)

    def _decode_one(self, payload: bytes, log_time: int) -> int:
        assert self.decode is not None
        try:
            return self.decode(payload)
        except Exception as exc:  # a decoder raises whatever its format's runtime raises
            self._fail(log_time, f"cannot be decoded ({str(exc).strip() or type(exc).__name__})")

    def _fail(self, log_time: int, why: str) -> NoReturn:
        stamp = self.field.path if self.field is not None else "stamp"
        raise LogError(f"{self.file}: the {self.where} message at log time {log_time} ns {why} (stamp {stamp})")

    def _resolve_json(self, raw: bytes, off: int, length: int) -> None:
        requested, self.pending_json = self.pending_json, None
        try:
            first = json.loads(_payload(raw, off, length))
        except ValueError:
            raise LogError(f"{self.file}: the first {self.where} message is not JSON text") from None
        path = requested or json_default(first)
        if path is None:
            self.set_stamp(NoStamp("no header.stamp and no stamp field holding a time"), None)
            return
        try:
            stamp = json_stamp(path, first, self.where)
        except ConfigError as exc:
            if not (self.lenient and "has no field" in str(exc)):
                raise
            self.set_stamp(NoStamp(str(exc).removeprefix(f"--stamp {path}: ")), None)
            return
        self.set_stamp(stamp, json_decoder(stamp))


def _payload(raw: bytes, off: int, length: int) -> bytes:
    """The payload of the Message record at ``off`` whose body is ``length`` bytes."""
    return raw[off + MESSAGE_HEADER_SIZE : off + RECORD_HEADER_SIZE + length]


__all__ = ["ChannelStamps", "IntArray", "TopicParts", "gather"]
