"""Record ⇄ read: the MCAP records, each laid out once, and the Message record of the topic contract.

The records are the ``mcap`` package's classes (``mcap.records``: one dataclass per record with
``write`` and ``read``). Every body is read through :class:`RecordBody`, a ``ReadDataStream`` whose
reads are bounds-checked: ``mcap``'s own stream returns short reads without a word, and a log is
input like any other, so a length that runs past its record is a :class:`Malformed` sentence here.

Three records are not parsed by their ``read``, for the fast path's sake (the figures, from
``benchmarks/bench_reader.py``, which prints them: docs/performance.md §The MCAP log):

- Chunk: ``Chunk.read`` reads the compressed records to learn the 40 bytes of header before them:
  the whole file read at open, many times the cost of reading the headers alone. The walk reads
  the header only (:func:`read_chunk_header`, ``Chunk.read``'s fields in its order); a chunk's
  data is read when, and in the worker thread where, it is decoded.
- MessageIndex: ``MessageIndex.read`` builds a list of (log_time, offset) tuples, one Python step
  per message: several times the log's whole read, against next to nothing for the numpy view of
  the same bytes that the reader and :func:`.chunks.read_index` take. The walk reads its 6-byte
  head only (:func:`message_index_head`).
- Message: a chunk holds thousands; their headers are one numpy dtype, :data:`MESSAGE_HEADER`,
  gathered for all messages of a chunk at once, and the recorder's whole records are
  :class:`MessageLayout` (a numpy structured dtype of header and payload).
"""

from __future__ import annotations

import io
import struct
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache
from typing import Any

import numpy as np
from mcap.data_stream import ReadDataStream, RecordBuilder
from mcap.opcode import Opcode
from mcap.records import Channel, McapRecord, Metadata
from numpy.typing import NDArray

from aoi_trace.kernel import compiled_c

from . import schema as sc

MAGIC = b"\x89MCAP0\r\n"
RECORD_HEADER_SIZE = 9  # opcode (1 byte) and body length (8)
FOOTER_RECORD_SIZE = RECORD_HEADER_SIZE + 20
#: The Message record before its payload: opcode, record length, channel id, sequence, log time,
#: publish time (MCAP spec, little endian, no padding).
MESSAGE_HEADER = np.dtype(
    [
        ("opcode", "u1"),
        ("record_length", "<u8"),
        ("channel_id", "<u2"),
        ("sequence", "<u4"),
        ("log_time", "<u8"),
        ("publish_time", "<u8"),
    ]
)
MESSAGE_HEADER_SIZE = MESSAGE_HEADER.itemsize  # 31
MESSAGE_MIN_BODY = MESSAGE_HEADER_SIZE - RECORD_HEADER_SIZE  # channel id, sequence, log time, publish time

_U8 = struct.Struct("<B").unpack_from
_U16 = struct.Struct("<H").unpack_from
_U32 = struct.Struct("<I").unpack_from
_U64 = struct.Struct("<Q").unpack_from


class Malformed(Exception):
    """A record's bytes do not parse; the caller turns it into a LogError or a truncation."""


class RecordBody(ReadDataStream):
    """One record body, read by the ``mcap`` package's record classes with every read bounds-checked."""

    def __init__(self, data: bytes | memoryview, pos: int = 0) -> None:
        super().__init__(io.BytesIO())
        self._data = data
        self._count = pos

    @property
    def size(self) -> int:
        return len(self._data)

    def read(self, length: int) -> bytes:
        end = self._count + length
        if length < 0 or end > len(self._data):
            raise Malformed(f"a field of {length} bytes runs past the end of the record")
        out = bytes(self._data[self._count : end])
        self._count = end
        return out

    def _fixed(self, unpack: Callable[[Any, int], tuple[int]], size: int) -> int:
        if self._count + size > len(self._data):
            raise Malformed("the record ends inside a field")
        (value,) = unpack(self._data, self._count)
        self._count += size
        return int(value)

    def read1(self) -> int:
        return self._fixed(_U8, 1)

    def read2(self) -> int:
        return self._fixed(_U16, 2)

    def read4(self) -> int:
        return self._fixed(_U32, 4)

    def read8(self) -> int:
        return self._fixed(_U64, 8)

    def read_prefixed_string(self) -> str:
        raw = self.read(self.read4())
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError:
            raise Malformed("a string is not UTF-8") from None


def parse(read: Callable[[ReadDataStream], Any], data: bytes | memoryview) -> Any:
    """One record body parsed by an ``mcap`` record class's ``read`` (``Schema.read``, ...).

    Raises
    ------
    Malformed
        A field runs past the end of the body, or a string is not UTF-8.
    """
    return read(RecordBody(data))


def _with_map(
    read: Callable[[ReadDataStream], Any], data: bytes | memoryview, skip: Callable[[RecordBody], Any]
) -> Any:
    """A record whose last field is a string map, with the map's length checked as well."""
    head = RecordBody(data)
    skip(head)  # the fields before the map
    end = head.read4()
    end += head.count
    if end > head.size:
        raise Malformed("a map runs past the end of the record")
    body = RecordBody(data)
    record = read(body)
    if body.count != end:
        raise Malformed("a map's entries overrun its length")
    return record


def _channel_head(body: RecordBody) -> None:
    body.read2()  # id
    body.read2()  # schema id
    body.read_prefixed_string()  # topic
    body.read_prefixed_string()  # message encoding


def parse_channel(data: bytes | memoryview) -> Channel:
    """A Channel record body (``Channel.read``), its metadata map's length checked."""
    channel: Channel = _with_map(Channel.read, data, _channel_head)
    return channel


def metadata_name(data: bytes | memoryview) -> str:
    """The name of a Metadata record, which is there even when its map is malformed."""
    return RecordBody(data).read_prefixed_string()


def parse_metadata(data: bytes | memoryview) -> Metadata:
    """A Metadata record body (``Metadata.read``), its map's length checked."""
    metadata: Metadata = _with_map(Metadata.read, data, RecordBody.read_prefixed_string)
    return metadata


def record_bytes(*records: McapRecord) -> bytes:
    """The records, encoded one after the other by their ``write``."""
    builder = RecordBuilder()
    for record in records:
        record.write(builder)
    return bytes(builder.end())  # type: ignore[no-untyped-call]  # mcap's RecordBuilder.end is unannotated


_CHUNK_HEAD = struct.Struct("<BQQQQI")  # opcode, record length, start and end time, uncompressed size, CRC


def chunk_head(
    *, message_start_time: int, message_end_time: int, uncompressed_size: int, uncompressed_crc: int,
    compression: str, data_length: int,
) -> bytes:
    """A Chunk record up to its compressed records, which follow it (``data_length`` bytes of them).

    The bytes ``record_bytes(Chunk(...))`` begins with, so that the writer hands the OS the head and
    the compressed records as they are, with no copy of the records into one record.
    """
    name = compression.encode()
    body_length = _CHUNK_HEAD.size - RECORD_HEADER_SIZE + 4 + len(name) + 8 + data_length
    return (
        _CHUNK_HEAD.pack(
            Opcode.CHUNK, body_length, message_start_time, message_end_time, uncompressed_size, uncompressed_crc
        )
        + struct.pack("<I", len(name))
        + name
        + struct.pack("<Q", data_length)
    )


def opcode_name(opcode: int) -> str:
    """A record's name as the MCAP spec spells it ("ChunkIndex"), or ``opcode-0x..``."""
    try:
        return Opcode(opcode).name.title().replace("_", "")
    except ValueError:
        return f"opcode-{opcode:#x}"


@dataclass(frozen=True)
class ChunkHeader:
    """The fields of a Chunk record before its compressed records (``Chunk`` less its data)."""

    message_start_time: int
    message_end_time: int
    uncompressed_size: int
    uncompressed_crc: int
    compression: str
    data_start: int  # position of the compressed records in the body
    data_length: int


def read_chunk_header(body: RecordBody, length: int, more: Callable[[int], bytes | memoryview]) -> ChunkHeader:
    """The header of a Chunk record of ``length`` body bytes, of which ``body`` holds the first few.

    The fields are ``Chunk.read``'s, in its order; ``more(n)`` gives the first n body bytes when the
    compression name runs past what ``body`` holds.
    """
    start_time, end_time = body.read8(), body.read8()
    uncompressed_size, crc = body.read8(), body.read4()
    name_length = body.read4()
    if 32 + name_length + 8 > length:
        raise Malformed(f"its compression name of {name_length} bytes runs past the record")
    if body.count + name_length + 8 > body.size:
        body = RecordBody(more(32 + name_length + 8), body.count)
    compression = body.read(name_length).decode("utf-8", errors="replace")
    data_length = body.read8()
    return ChunkHeader(start_time, end_time, uncompressed_size, crc, compression, body.count, data_length)


def message_index_head(body: RecordBody, length: int) -> tuple[int, int]:
    """(channel id, number of (log_time, offset) pairs) of a MessageIndex record of ``length`` body bytes."""
    channel_id, nbytes = body.read2(), body.read4()
    if nbytes % 16 or 6 + nbytes > length:
        raise Malformed("a MessageIndex holds a partial (log_time, offset) pair")
    return channel_id, nbytes // 16


_MESSAGE_INDEX_HEAD = np.dtype(
    [("opcode", "u1"), ("record_length", "<u8"), ("channel_id", "<u2"), ("pairs_bytes", "<u4")]
)


#: Up to this many channels, a chunk's MessageIndex pairs are copied channel by channel (one contiguous copy
#: each: a single loop's chunk); past it, scattered pair by pair with one numpy call (a network's thousands).
PAIRS_BY_CHANNEL_MAX = 64


def message_index_records(index: dict[int, NDArray[np.uint64]], at: int) -> tuple[bytes, dict[int, int]]:
    """MessageIndex records, by channel id, of (log_time, offset) pairs given as (n, 2) arrays.

    Returns the records and the file offset of each (``at`` is where the first one goes), as a
    ChunkIndex lists them. Each record is opcode, body length, channel id, the pairs' byte length
    and the pairs (``<u8``); all of them are laid out with a few numpy calls, however many channels.
    """
    cids = sorted(index)
    if not cids:
        return b"", {}
    counts = np.array([index[c].shape[0] for c in cids], dtype=np.int64)
    head_size = _MESSAGE_INDEX_HEAD.itemsize
    sizes = head_size + 16 * counts
    starts = np.cumsum(sizes) - sizes
    buf = np.empty(int(sizes.sum()), dtype=np.uint8)
    heads = np.empty(len(cids), dtype=_MESSAGE_INDEX_HEAD)
    heads["opcode"] = Opcode.MESSAGE_INDEX
    heads["record_length"] = sizes - RECORD_HEADER_SIZE
    heads["channel_id"] = cids
    heads["pairs_bytes"] = 16 * counts
    record_view(buf, head_size)[starts] = heads.view(np.dtype((np.void, head_size)))
    if len(cids) <= PAIRS_BY_CHANNEL_MAX:
        for cid, start, count in zip(cids, (starts + head_size).tolist(), counts.tolist(), strict=True):
            pairs = np.ascontiguousarray(index[cid], dtype="<u8")
            buf[start : start + 16 * count] = pairs.view(np.uint8).reshape(-1)
    elif counts.sum():
        pairs = np.ascontiguousarray(np.concatenate([index[c] for c in cids]), dtype="<u8").reshape(-1, 2)
        first_pair = np.cumsum(counts) - counts
        pair_at = np.repeat(starts + head_size - 16 * first_pair, counts) + 16 * np.arange(pairs.shape[0])
        record_view(buf, 16)[pair_at] = pairs.view(np.dtype((np.void, 16))).reshape(-1)
    return buf.tobytes(), dict(zip(cids, (starts + at).tolist(), strict=True))


_CHUNK_INDEX_HEAD = struct.Struct("<BQQQQQI")  # opcode, record length, times, chunk offset and length, map bytes
_CHUNK_INDEX_TAIL = struct.Struct("<QI")  # message index length, compression name length


def chunk_index_record(
    *, message_start_time: int, message_end_time: int, chunk_start_offset: int, chunk_length: int,
    message_index_offsets: dict[int, int], message_index_length: int, compression: str, compressed_size: int,
    uncompressed_size: int,
) -> bytes:
    """A ChunkIndex record: the bytes ``record_bytes(ChunkIndex(...))`` gives, packed at once."""
    entries = np.empty(len(message_index_offsets), dtype=[("channel_id", "<u2"), ("offset", "<u8")])
    entries["channel_id"] = list(message_index_offsets.keys())
    entries["offset"] = list(message_index_offsets.values())
    name = compression.encode()
    body_length = _CHUNK_INDEX_HEAD.size - RECORD_HEADER_SIZE + entries.nbytes + _CHUNK_INDEX_TAIL.size + len(name) + 16
    return b"".join((
        _CHUNK_INDEX_HEAD.pack(
            Opcode.CHUNK_INDEX, body_length, message_start_time, message_end_time, chunk_start_offset, chunk_length,
            entries.nbytes,
        ),
        entries.tobytes(),
        _CHUNK_INDEX_TAIL.pack(message_index_length, len(name)),
        name,
        struct.pack("<QQ", compressed_size, uncompressed_size),
    ))


# --------------------------------------------------------------------------- the recorder's Message records
def record_view(buf: NDArray[np.uint8], size: int) -> NDArray[np.void]:
    """A view of buf whose items are ``size``-byte records starting at every byte (stride 1).

    Indexing it with byte offsets gathers records (one memcpy each), and assigning to it scatters
    them, with one numpy call and no per-byte index arrays.
    """
    void = np.dtype((np.void, size))
    return np.ndarray(shape=(max(buf.size - size + 1, 0),), dtype=void, buffer=buf, strides=(1,))


def field_view(recs: NDArray[np.void], position: int, dtype: np.dtype[Any]) -> NDArray[Any]:
    """One fixed-position field of contiguous records: a strided view (no copy)."""
    size = recs.dtype.itemsize
    inner = (dtype.base.itemsize,) if dtype.shape else ()
    return np.ndarray(
        shape=(recs.size, *dtype.shape), dtype=dtype.base, buffer=recs, offset=position, strides=(size, *inner)
    )


@dataclass(frozen=True)
class MessageLayout:
    """One channel's Message records as the recorder writes them, for state dimension d, control q.

    Every record of the channel has the same length and the same bytes but its values:
    ``dtype`` names the :data:`MESSAGE_HEADER` fields and then the payload's
    (:func:`.schema.payload_layout`), ``template`` is a record with every value zero.

    Attributes
    ----------
    topic : str
    channel_id : int
    dtype : numpy.dtype
        Packed structured dtype of the whole record.
    template : (size,) uint8
        The constant bytes: opcode, record length, channel id, the payload's tags and lengths.
    fields : tuple of (name, byte position, dtype)
        The contract's fields, integers as ``<i8`` (the recorder writes non-negative int64 only).
    """

    topic: str
    channel_id: int
    dtype: np.dtype[np.void]
    template: NDArray[np.uint8]
    fields: tuple[tuple[str, int, np.dtype[Any]], ...]

    @property
    def size(self) -> int:
        return int(self.dtype.itemsize)

    @property
    def head(self) -> bytes:
        """The bytes every record of the channel begins with: its opcode, record length and channel id."""
        return self.template[: RECORD_HEADER_SIZE + 2].tobytes()  # the channel id: 2 bytes

    @property
    def head8(self) -> int:
        """Bytes 0..7 as ``<u8``: the opcode and the low 7 bytes of the record length."""
        return int(Opcode.MESSAGE) | ((self.size - RECORD_HEADER_SIZE) << 8)

    @property
    def head4(self) -> int:
        """Bytes 7..10 as ``<u4``: the length's top 2 bytes (0) and the channel id."""
        return self.channel_id << 16

    def records(self, n: int) -> NDArray[np.void]:
        """n records holding the constant bytes, ready for their value columns."""
        out = np.empty(n, dtype=self.dtype)
        out.view(np.uint8).reshape(n, self.size)[...] = self.template
        return out

    def holds(self, recs: NDArray[np.void]) -> bool:
        """Whether every record (viewed as this layout's size) is a Message of this channel and length."""
        return bool(
            np.all(field_view(recs, 0, np.dtype("<u8")) == self.head8)
            and np.all(field_view(recs, 7, np.dtype("<u4")) == self.head4)
        )

    def columns(self, recs: NDArray[np.void]) -> dict[str, NDArray[Any]]:
        """The contract's fields of the records, as contiguous copies (they do not pin the records)."""
        return {name: field_view(recs, pos, dtype).copy() for name, pos, dtype in self.fields}

    def gather(self, buf: NDArray[np.uint8], offsets: NDArray[np.int64]) -> dict[str, NDArray[Any]] | None:
        """The contract's fields of the records at byte ``offsets`` of buf (as :meth:`columns`), or None
        unless every offset holds a Message record of this channel and length inside buf (:meth:`holds`).

        In C (aoi_trace/_kernel.c's ``gather_records``: one pass, no copy of the records) where it was
        built; with numpy, the records gathered, checked and copied out field by field: the same columns.
        """
        n = offsets.size
        if compiled_c is None:
            if n and (int(offsets.min()) < 0 or int(offsets.max()) > buf.size - self.size):
                return None
            recs = record_view(buf, self.size)[offsets]
            return self.columns(recs) if self.holds(recs) else None
        out = {name: np.empty((n, *dtype.shape), dtype=dtype.base) for name, _, dtype in self.fields}
        columns = tuple((pos, dtype.itemsize, out[name]) for name, pos, dtype in self.fields)
        if not compiled_c.gather_records(buf, offsets, self.head, self.size, columns):
            return None
        return out


@cache
def message_layout(topic: str, channel_id: int, d: int, q: int) -> MessageLayout:
    """The :class:`MessageLayout` of a contract topic on a channel, for dimensions d and q."""
    payload, payload_template = sc.payload_layout(topic, d, q)
    payload_fields = payload.fields
    assert payload_fields is not None
    names = list(MESSAGE_HEADER.names or ()) + list(payload.names or ())
    formats = [MESSAGE_HEADER[n] for n in MESSAGE_HEADER.names or ()] + [payload[n] for n in payload.names or ()]
    dtype = np.dtype({"names": names, "formats": formats})  # packed: no alignment padding
    assert dtype.itemsize == MESSAGE_HEADER_SIZE + payload.itemsize
    head = np.zeros(1, dtype=MESSAGE_HEADER)
    head["opcode"] = Opcode.MESSAGE
    head["record_length"] = dtype.itemsize - RECORD_HEADER_SIZE  # everything after opcode and length
    head["channel_id"] = channel_id
    template = np.concatenate([head.view(np.uint8), payload_template])
    template.flags.writeable = False  # shared by every recorder and reader of these dimensions
    fields = []
    for f in sc.topic_schema(topic).fields:
        field_dtype, position = payload_fields[f.name][:2]
        fields.append((f.name, MESSAGE_HEADER_SIZE + position, field_dtype if f.repeated else np.dtype("<i8")))
    return MessageLayout(topic, channel_id, dtype, template, tuple(fields))


__all__ = [
    "FOOTER_RECORD_SIZE",
    "MAGIC",
    "MESSAGE_HEADER",
    "MESSAGE_HEADER_SIZE",
    "MESSAGE_MIN_BODY",
    "RECORD_HEADER_SIZE",
    "ChunkHeader",
    "Malformed",
    "MessageLayout",
    "PAIRS_BY_CHANNEL_MAX",
    "RecordBody",
    "chunk_head",
    "chunk_index_record",
    "field_view",
    "message_index_head",
    "message_index_records",
    "message_layout",
    "metadata_name",
    "opcode_name",
    "parse",
    "parse_channel",
    "parse_metadata",
    "read_chunk_header",
    "record_bytes",
    "record_view",
]
