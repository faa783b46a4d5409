"""MCAP → read: one channel's stamps out of a chunk's Message records, as arrays where the stamp has a fixed offset.

Where every field before the stamp has a fixed size, the stamp sits at a fixed byte offset of the
payload: CDR puts the first field right after the 4-byte encapsulation header, so a leading
``std_msgs/Header``'s stamp is int32 sec + uint32 nanosec at payload bytes 4..12 (any other
offset follows from CDR's alignment rules, :mod:`.ros`; ROS 1 has no header and no alignment).

Each channel says what it reads of each of its Message records, at fixed positions from the
record's opcode, and how that gives its times: its :class:`Plan` (a numpy structured dtype of the
opcode and the record length always, and the log time, the publish time, the encapsulation header
and the stamp as the channel needs them). :func:`gather_records` reads those bytes of every
message of a channel in one fancy-indexed gather (:func:`.records.record_view`) out of the
decompressed records, and :meth:`Plan.values` turns them into (g, r) arrays with no Python step
per message, on the thread that loaded the chunk; :meth:`ChannelStamps.take` decodes the messages
that do not fit (another CDR encapsulation, a payload too short) by the channel's decoder, as it
does the stamps at no fixed offset, and keeps the arrays.

:func:`indexed_records` finds a chunk's messages channel by channel through its message indexes
(each channel's offsets are there, grouped, so the messages need no sort by channel) and keeps
them only when the indexed records tile the chunk's records exactly, as
:func:`.chunks.messages_of` demands (else the caller walks the records): an incomplete index never
drops a message.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, NoReturn

import numpy as np
from mcap.opcode import Opcode
from numpy.typing import NDArray

from aoi_trace.arrays import IntArray
from aoi_trace.errors import ConfigError, LogError
from aoi_trace.recorders.mcaplog.chunks import Messages
from aoi_trace.recorders.mcaplog.records import (
    MESSAGE_HEADER,
    MESSAGE_HEADER_SIZE,
    MESSAGE_MIN_BODY,
    RECORD_HEADER_SIZE,
    record_view,
)

from .fields import NoStamp, StampDecoder, StampField, json_decoder, json_default, json_stamp

#: Records that are not messages, as (opcode, body offset, body length) in a records buffer.
Others = list[tuple[int, int, int]]
#: Makes a channel's decoder when a message first needs it (a type system is slow to build).
DecoderFactory = Callable[[], StampDecoder]

_ENCAP_CDR_LE = 0x0100  # the encapsulation header 00 01 of plain little-endian CDR (what ROS 2 writes), read as <u2
_CDR_HEADER = 4  # bytes before the first field of a CDR payload
_MAX_SPAN = 96  # a stamp further into the record than this is gathered apart from the header
_MAX_GAPS = 64  # unindexed stretches of a chunk walked record by record before the whole chunk is walked
_SLOT_BITS = 4
_SLOT = 1 << _SLOT_BITS  # bytes per slot of the map of record starts (less than the shortest record, 31 bytes)
_HEADER_FIELDS: dict[str, tuple[np.dtype[Any] | str, int]] = {
    "opcode": ("u1", 0), "record_length": ("<u8", 1), "channel_id": ("<u2", 9), "sequence": ("<u4", 11),
    "log_time": ("<u8", 15), "publish_time": ("<u8", 23),
}  # MESSAGE_HEADER's fields and positions  # fmt: skip

#: What a channel that only counts its messages reads: the opcode and record length (for the tiling check).
COUNT_LAYOUT = np.dtype({"names": ["opcode", "record_length"], "formats": ["u1", "<u8"], "offsets": [0, 1]})
#: The whole Message header (a channel whose layout is not known yet, or one decoded message by message).
HEADER_LAYOUT = MESSAGE_HEADER


@dataclass(frozen=True, kw_only=True)
class Values:
    """The times of one channel's messages in a records buffer, as far as arrays take them.

    ``reception`` (the log times) and ``generation`` (the stamps; those at ``slow`` are to be
    decoded message by message, their entries meanwhile 0 or garbage), and ``bad``, the first
    message whose float stamp is not finite (-1 when none is).
    """

    reception: IntArray
    generation: IntArray
    slow: NDArray[np.intp]
    bad: int = -1
    bad_value: float = 0.0


@dataclass(frozen=True, kw_only=True)
class Plan:
    """What a channel reads of each of its Message records, and how that gives its times.

    The same on any thread (the readers' workers run it as they load a chunk): ``layout`` the
    fields gathered (:func:`layout`), ``kind`` the stamp's (None: the messages are only counted,
    or their stamp is not known yet), ``need`` the payload bytes up to the stamp's end (None: no
    fixed offset, every message decoded), ``encap`` the CDR encapsulation header a message must
    have for its stamp to be read in place, ``apart`` the stamp's position in the record when
    the layout leaves it out (too far in), ``dtypes`` its parts.
    """

    layout: np.dtype[Any]
    kind: str | None = None
    need: int | None = None
    encap: int | None = None
    apart: int | None = None
    dtypes: tuple[str, ...] = ()

    def values(self, buf: NDArray[np.uint8], offs: IntArray, length: IntArray, recs: NDArray[np.void]) -> Values:
        """The times of these messages (``recs`` gathered by this plan's layout); ``kind`` must be set."""
        r = recs["log_time"].astype(np.int64)
        n = int(offs.size)
        if self.kind == "publish_time":
            return Values(reception=r, generation=recs["publish_time"].astype(np.int64), slow=np.zeros(0, np.intp))
        if self.need is None:
            return Values(reception=r, generation=np.zeros(n, dtype=np.int64), slow=np.arange(n))
        fits = length >= MESSAGE_MIN_BODY + self.need
        if self.encap is not None:
            fits &= recs["encap"] == self.encap
        whole = bool(fits.all())
        slow = np.zeros(0, dtype=np.intp) if whole else np.flatnonzero(~fits)
        if self.apart is not None:
            size = sum(np.dtype(d).itemsize for d in self.dtypes)
            parts_dtype = layout(_packed(_PART_NAMES[self.kind], self.dtypes, 0))
            if buf.size < size:  # no message holds the stamp
                parts: NDArray[Any] = np.zeros(n, dtype=parts_dtype)
            else:
                parts = gather(buf, np.minimum(offs + self.apart, buf.size - size), parts_dtype)
        else:
            parts = recs
        if self.kind == "time":  # two 4-byte integers (the only Time with a fixed offset, :mod:`.ros`)
            g = parts["sec"].astype(np.int64)
            g *= 1_000_000_000
            g += parts["nsec"]
            return Values(reception=r, generation=g, slow=slow)
        if self.kind == "ns":
            return Values(reception=r, generation=parts["value"].astype(np.int64), slow=slow)
        seconds = parts["value"].astype(np.float64)
        if not whole:
            seconds[slow] = 0.0
        bad = np.flatnonzero(~np.isfinite(seconds))
        if bad.size:
            i = int(bad[0])
            return Values(reception=r, generation=np.zeros(n, np.int64), slow=slow, bad=i, bad_value=float(seconds[i]))
        return Values(reception=r, generation=np.rint(seconds * 1e9).astype(np.int64), slow=slow)


_PART_NAMES: dict[str | None, tuple[str, ...]] = {"time": ("sec", "nsec"), "ns": ("value",), "seconds": ("value",)}


def _packed(names: tuple[str, ...], dtypes: tuple[str, ...], at: int) -> dict[str, tuple[np.dtype[Any] | str, int]]:
    """Fields one after the other from byte ``at``: a stamp's parts."""
    out: dict[str, tuple[np.dtype[Any] | str, int]] = {}
    for name, dtype in zip(names, dtypes, strict=True):
        out[name] = (dtype, at)
        at += np.dtype(dtype).itemsize
    return out


#: A channel that only counts its messages: the opcode and record length (for the tiling check).
COUNT_PLAN = Plan(layout=COUNT_LAYOUT)
#: A channel whose plan is not known yet (its first message makes it): the whole header.
HEADER_PLAN = Plan(layout=HEADER_LAYOUT)


@dataclass
class ChannelRecords:
    """One channel's Message records in a records buffer, in file order.

    ``offset`` is where each record starts, ``length`` its body length, ``fields`` what ``plan``'s
    layout reads of it (the opcode and record length at least), ``values`` the times ``plan``
    gives (when it gives any and they were taken, on the thread that loaded the buffer).
    """

    channel: int
    offset: IntArray
    length: IntArray
    fields: NDArray[np.void]
    plan: Plan
    values: Values | None = None

    def take_values(self, buf: NDArray[np.uint8]) -> None:
        """Compute :attr:`values` by the plan (when it has a stamp kind)."""
        if self.plan.kind is not None and self.offset.size:
            self.values = self.plan.values(buf, self.offset, self.length, self.fields)


def layout(fields: Mapping[str, tuple[np.dtype[Any] | str, int]]) -> np.dtype[np.void]:
    """A record layout: named fields at byte positions from the record's opcode, as small as they allow."""
    names = list(fields)
    formats = [np.dtype(fields[n][0]) for n in names]
    offsets = [fields[n][1] for n in names]
    size = max(o + f.itemsize for o, f in zip(offsets, formats, strict=True))
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": size})


def gather(buf: NDArray[np.uint8], pos: IntArray, dtype: str | np.dtype[Any]) -> NDArray[Any]:
    """The value of type ``dtype`` at each byte position ``pos`` of ``buf`` (unaligned; one gather)."""
    dt = np.dtype(dtype)
    return record_view(buf, dt.itemsize)[pos].view(dt)


def gather_records(buf: NDArray[np.uint8], offs: IntArray, dtype: np.dtype[Any]) -> NDArray[np.void]:
    """The ``dtype`` fields of the Message records at ``offs`` (ascending; each whole header in ``buf``).

    One gather. A record near the end of ``buf`` that is shorter than the layout gets its header
    right and zeros past the buffer's end (its payload is too short for the stamp: the caller's
    fit test sends it to the decoder).
    """
    span = dtype.itemsize
    limit = buf.size - span
    if offs.size == 0 or int(offs[-1]) <= limit:
        return record_view(buf, span)[offs].view(dtype)
    k = int(np.searchsorted(offs, limit, side="right"))
    out = np.zeros((offs.size, span), dtype=np.uint8)
    out[:k] = record_view(buf, span)[offs[:k]].view(np.uint8).reshape(k, span)
    head = min(span, MESSAGE_HEADER_SIZE)
    out[k:, :head] = record_view(buf, head)[offs[k:]].view(np.uint8).reshape(-1, head)
    return out.view(dtype).reshape(-1)


def _channel_records(buf: NDArray[np.uint8], cid: int, offs: IntArray, plan: Plan) -> ChannelRecords:
    fields = gather_records(buf, offs, plan.layout)
    return ChannelRecords(cid, offs, fields["record_length"].astype(np.int64), fields, plan)


def indexed_records(
    buf: NDArray[np.uint8], index: Mapping[int, NDArray[np.uint64]], plans: Mapping[int, Plan]
) -> tuple[Others, list[ChannelRecords]] | None:
    """A chunk's messages by channel (in channel-id order) through its message indexes; None unless they tile it.

    The indexed records tile the buffer exactly (what :func:`.chunks.messages_of` checks on the
    sorted offsets) when offset 0 is one of them, every one is a Message whose header fits, every
    record's end is another's start or the buffer's end, and their sizes add up to the buffer's:
    following the ends from offset 0 then reaches the buffer's end through records that abut, and
    the sum leaves no room for a record off that chain or for one listed twice. When they leave
    stretches between them (the Schema and Channel records a writer puts before a channel's first
    message), those are walked record by record, and must hold whole records and no Message.
    Each channel's fields are gathered by its plan's layout (``plans``; the whole header for a
    channel not in it).
    """
    n = int(buf.size)
    if not index or n < MESSAGE_HEADER_SIZE:
        return None
    starts = _Starts(n)
    out: list[ChannelRecords] = []
    for cid in sorted(index):
        pairs = index[cid]
        if pairs.shape[0] == 0:
            continue
        offs = pairs[:, 1].astype(np.int64)  # an offset of 2^63 or more turns negative, and fails below
        if offs.size > 1 and not bool(np.all(offs[1:] > offs[:-1])):
            offs.sort()  # an index in another order than the file's (repeats fail the checks below)
        if int(offs[0]) < 0 or int(offs[-1]) > n - MESSAGE_HEADER_SIZE:
            return None
        recs = _channel_records(buf, cid, offs, plans.get(cid, HEADER_PLAN))
        if not bool(np.all(recs.fields["opcode"] == Opcode.MESSAGE)):
            return None
        if int(recs.length.min()) < MESSAGE_MIN_BODY or int(recs.length.max()) > n:
            return None
        out.append(recs)
        starts.add(offs)
    if not out:
        return None
    starts.add(np.array([n], dtype=np.int64))
    total = 0
    tiled = starts.has(np.zeros(1, dtype=np.int64))
    for recs in out:
        ends = recs.offset + RECORD_HEADER_SIZE
        ends += recs.length
        if int(ends.max()) > n:
            return None
        tiled = tiled and starts.has(ends)
        total += RECORD_HEADER_SIZE * int(recs.offset.size) + int(recs.length.sum())
    if tiled and total == n:
        return [], out
    others = _between(buf, out)
    return None if others is None else (others, out)


class _Starts:
    """A set of positions in a buffer of ``n`` bytes, each at least 31 bytes from the others (record starts), and n.

    One byte per 16-byte slot holds the position's place in its slot, plus one (0: none): 64 KiB
    for a chunk of 1 MiB, which stays in the cache beside the chunk where a byte per position
    would not. Two positions of a tiling never share a slot (records are longer than a slot);
    where a damaged index puts two in one, the later one stays, so :meth:`has` can only say no
    more often, never yes wrongly (a slot says yes only for the exact position written to it).
    """

    def __init__(self, n: int) -> None:
        self.slots = np.zeros((n >> _SLOT_BITS) + 1, dtype=np.uint8)

    def add(self, pos: IntArray) -> None:
        self.slots[pos >> _SLOT_BITS] = _place(pos)

    def has(self, pos: IntArray) -> bool:
        """Whether every one of ``pos`` (each in 0 .. n) was added."""
        return bool(np.array_equal(self.slots[pos >> _SLOT_BITS], _place(pos)))


def _place(pos: IntArray) -> NDArray[np.uint8]:
    """Each position's place in its slot, plus one."""
    place = pos.astype(np.uint8)  # the low byte
    place &= _SLOT - 1
    place += 1
    return place


def _between(buf: NDArray[np.uint8], out: list[ChannelRecords]) -> Others | None:
    """The records in the stretches the indexed messages leave (none a Message), or None if they do not fit."""
    offs = np.concatenate([c.offset for c in out])
    order = np.argsort(offs, kind="stable")
    starts = offs[order]
    ends = starts + RECORD_HEADER_SIZE
    ends += np.concatenate([c.length for c in out])[order]
    gap_from = np.concatenate([[0], ends])
    gap_to = np.concatenate([starts, [buf.size]])
    if bool(np.any(gap_from > gap_to)):
        return None  # records that overlap (or one listed twice)
    gaps = np.flatnonzero(gap_from < gap_to)
    if gaps.size > _MAX_GAPS:
        return None
    others: Others = []
    for k in gaps.tolist():
        lo, hi = int(gap_from[k]), int(gap_to[k])
        pos = lo
        while pos < hi:
            if pos + RECORD_HEADER_SIZE > hi:
                return None
            opcode = int(buf[pos])
            length = int(buf[pos + 1 : pos + RECORD_HEADER_SIZE].view("<u8")[0])
            if opcode == Opcode.MESSAGE or length > hi - pos - RECORD_HEADER_SIZE:
                return None  # a message the index does not list, or a record across an indexed one
            others.append((opcode, pos + RECORD_HEADER_SIZE, length))
            pos += RECORD_HEADER_SIZE + length
    return others


def grouped_records(buf: NDArray[np.uint8], msgs: Messages, plans: Mapping[int, Plan]) -> list[ChannelRecords]:
    """The messages of a walked records buffer by channel (in channel-id order), each gathered by its plan."""
    if len(msgs) == 0:
        return []
    order = np.argsort(msgs.channel, kind="stable")
    ids, first = np.unique(msgs.channel[order], return_index=True)
    bounds = [*first.tolist(), len(msgs)]
    out: list[ChannelRecords] = []
    for k, cid in enumerate(ids.tolist()):
        offs = msgs.offset[order[bounds[k] : bounds[k + 1]]]
        out.append(_channel_records(buf, cid, offs, plans.get(cid, HEADER_PLAN)))
    return out


class Column:
    """An int64 array filled a chunk at a time, in room reserved ahead (the message indexes' counts).

    The reading thread copies each chunk's times in as the chunk arrives, while the workers load
    the next ones, rather than joining them all at the end; room not reserved is made by doubling.
    """

    def __init__(self) -> None:
        self._data = np.zeros(0, dtype=np.int64)
        self._size = 0
        self._reserved = 0

    def reserve(self, n: int) -> None:
        """Room for ``n`` more values than reserved so far (a hint: appending past it works)."""
        self._reserved += n

    def append(self, values: IntArray) -> None:
        end = self._size + int(values.size)
        if end > self._data.size:
            grown = np.empty(max(end, self._reserved, 2 * self._data.size), dtype=np.int64)
            grown[: self._size] = self._data[: self._size]
            self._data = grown
        self._data[self._size : end] = values
        self._size = end

    def __len__(self) -> int:
        return self._size

    def array(self) -> IntArray:
        """The values appended, in order (the buffer itself when it holds just them)."""
        if self._size == self._data.size:
            return self._data
        return self._data[: self._size].copy()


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
    g: Column = field(default_factory=Column)
    r: Column = field(default_factory=Column)
    decoded: int = 0


class ChannelStamps:
    """One channel of one file: its stamp (once resolved) and the stamps of its messages, chunk by chunk."""

    def __init__(self, topic: TopicParts, where: str, file: str) -> None:
        self.topic, self.where, self.file = topic, where, file
        self.field: StampField | None = None
        self._decoder: DecoderFactory | None = None
        self.decode: StampDecoder | None = None  # made on the first message that needs it
        self.base = _CDR_HEADER  # bytes before the first field (ROS 1: 0)
        self.encap: int | None = _ENCAP_CDR_LE
        self.pending_json: str | None = None  # a json topic resolves its stamp on its first message
        self.lenient = False  # a --stamp missing from this topic (not asked for by name) means: no stamp
        self.active = False
        self.plan: Plan = COUNT_PLAN

    def ros1(self) -> None:
        """ROS 1 payloads: no encapsulation header, the first field at byte 0."""
        self.base, self.encap = 0, None

    def json_topic(self, requested: str | None, lenient: bool) -> None:
        """A json topic: its stamp (``requested`` or the default) is resolved on its first message."""
        self.pending_json, self.lenient = requested or "", lenient
        self.plan = HEADER_PLAN

    def set_stamp(self, stamp: StampField | NoStamp | None, decoder: DecoderFactory | None) -> None:
        if isinstance(stamp, NoStamp):
            if not self.topic.reason:
                self.topic.reason = stamp.reason
            return
        if stamp is None:
            return
        self.field, self._decoder, self.active = stamp, decoder, True
        if stamp.path not in self.topic.stamps:
            self.topic.stamps.append(stamp.path)
        self.plan = self._plan(stamp)

    def _plan(self, stamp: StampField) -> Plan:
        fields: dict[str, tuple[np.dtype[Any] | str, int]] = dict(_HEADER_FIELDS)
        if stamp.kind != "publish_time":
            del fields["publish_time"]
        del fields["channel_id"], fields["sequence"]
        if stamp.kind == "publish_time" or stamp.offset is None:
            return Plan(layout=layout(fields), kind=stamp.kind)  # no fixed offset: decoded message by message
        if self.encap is not None:
            fields["encap"] = ("<u2", MESSAGE_HEADER_SIZE)
        at = MESSAGE_HEADER_SIZE + self.base + stamp.offset
        size = sum(np.dtype(d).itemsize for d in stamp.dtypes)
        need = self.base + stamp.offset + size
        apart = at if at + size > _MAX_SPAN else None
        if apart is None:
            fields.update(_packed(_PART_NAMES[stamp.kind], stamp.dtypes, at))
        return Plan(
            layout=layout(fields), kind=stamp.kind, need=need, encap=self.encap, apart=apart, dtypes=stamp.dtypes
        )

    def take(self, buf: NDArray[np.uint8], records: ChannelRecords) -> None:
        """This channel's Message records of a records buffer.

        Their times are taken from ``records.values`` when the plan they were taken by is this
        channel's, else by its plan here (gathering its fields first if they were gathered by
        another layout, before this channel's plan was known).
        """
        offs, length = records.offset, records.length
        n = int(offs.size)
        self.topic.messages += n
        if self.pending_json is not None and n:
            self._resolve_json(buf, int(offs[0]), int(length[0]))
        if not self.active or n == 0:
            return
        values = records.values
        if values is None or records.plan != self.plan:
            recs = records.fields
            if recs.dtype != self.plan.layout:
                recs = gather_records(buf, offs, self.plan.layout)
            values = self.plan.values(buf, offs, length, recs)
        r, g = values.reception, values.generation
        if values.bad >= 0:
            self._fail(int(r[values.bad]), f"has the stamp {values.bad_value}")
        if values.slow.size:
            for i in values.slow.tolist():
                g[i] = self._decode_one(_payload(buf, int(offs[i]), int(length[i])), int(r[i]))
            self.topic.decoded += int(values.slow.size)
        self.topic.g.append(g)
        self.topic.r.append(r)

    def reserve(self, n: int) -> None:
        """Room for this many messages' times (the channel's count in the file's message indexes)."""
        if self.active:
            self.topic.g.reserve(n)
            self.topic.r.reserve(n)

    def _decode_one(self, payload: bytes, log_time: int) -> int:
        try:
            if self.decode is None:
                assert self._decoder is not None
                self.decode = self._decoder()
            return self.decode(payload)
        except Exception as exc:  # a decoder raises whatever its format's runtime raises
            self._fail(log_time, f"cannot be decoded ({str(exc).strip() or type(exc).__name__})")

    def _fail(self, log_time: int, why: str) -> NoReturn:
        stamp = self.field.path if self.field is not None else "stamp"
        raise LogError(f"{self.file}: the {self.where} message at log time {log_time} ns {why} (stamp {stamp})")

    def _resolve_json(self, buf: NDArray[np.uint8], off: int, length: int) -> None:
        requested, self.pending_json = self.pending_json, None
        try:
            first = json.loads(_payload(buf, off, length))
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
        self.set_stamp(stamp, lambda: json_decoder(stamp))


def _payload(buf: NDArray[np.uint8], off: int, length: int) -> bytes:
    """The payload of the Message record at ``off`` whose body is ``length`` bytes."""
    return buf[off + MESSAGE_HEADER_SIZE : off + RECORD_HEADER_SIZE + length].tobytes()


__all__ = [
    "COUNT_LAYOUT",
    "COUNT_PLAN",
    "HEADER_LAYOUT",
    "HEADER_PLAN",
    "ChannelRecords",
    "ChannelStamps",
    "Column",
    "DecoderFactory",
    "IntArray",
    "Others",
    "Plan",
    "TopicParts",
    "Values",
    "gather",
    "gather_records",
    "grouped_records",
    "indexed_records",
    "layout",
]
