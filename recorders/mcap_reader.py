"""The MCAP reader: one log in, blocks of slots out (docs/log-format.md).

:func:`open_log` scans the file's records once (reading only record headers, not chunk data)
and then takes one of two paths:

Fast path, for logs written by this package's recorder (the Header's ``library`` starts with
``aoi-trace/``, every channel is a contract topic with exactly the recorder's protobuf schema).
Every message of a channel then has the same length, so a chunk is decoded with no Python loop
per message: its MessageIndex records give the message offsets, one fancy-indexed gather per
channel copies the records into a contiguous array, and each field is a strided copy out of it.
Chunks are read, decompressed, CRC-checked and gathered by a few worker threads (zstandard, zlib
and numpy release the GIL), in file order, a few chunks ahead of the consumer: memory is
O(chunk), not O(file). A chunk whose message indexes do not describe it exactly (the last chunk
of a truncated file) is decoded message by message instead.

General path, for any other log that follows the topic contract: any chunking, compression,
channel interleaving or message order, protobuf messages decoded by the schema's
``FileDescriptorSet`` (so any integer or floating field types), or ``json`` messages with the
same field names. It decodes the whole file at open, sorts each topic by slot, checks the
per-slot topics cover one contiguous slot range with one message per slot, and holds the decoded
columns (not the messages) of the whole log in memory.

The file's records are walked here rather than by the ``mcap`` package's readers, because a
crash-truncated file must be recovered up to its last complete chunk, a damaged chunk must be
named by index and offset, and no length field may be trusted before it is checked against the
file size; the ``mcap`` package supplies the opcodes and record types.

Damaged input is a :class:`~aoi_trace.errors.LogError` with one sentence: not MCAP, empty, a bad
chunk CRC (naming the chunk), a malformed record, a missing required topic or field. A truncated
file (a crash leaves no summary or footer) is recovered from its records up to the last complete
chunk, with a warning saying how many slots were recovered. Record lengths are checked against
the file size before anything is allocated, so a corrupt length never becomes a MemoryError.

Topics: ``/plant/state`` and ``/estimator/estimate`` are required. ``/sampler/sample`` and
``/channel/departure`` may be empty; a log without such a channel (loggers often create channels
on their first message) reads with an empty table and a warning. ``/plant/noise`` is optional:
without it, ``Block.w`` is None.
"""

from __future__ import annotations

import json
import os
import struct
import threading
import zlib
from collections import deque
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from operator import attrgetter
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any, BinaryIO

import lz4.frame
import numpy as np
import zstandard
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.descriptor import Descriptor, FieldDescriptor
from google.protobuf.message import DecodeError
from mcap.opcode import Opcode
from mcap.records import Channel, Schema
from numpy.typing import NDArray

from aoi_trace.block import Block, Departures, Samples
from aoi_trace.errors import ConfigError, LogError

from . import schema as sc

if TYPE_CHECKING:
    import pandas

MAGIC = b"\x89MCAP0\r\n"
RECORDER_LIBRARY_PREFIX = "aoi-trace/"
#: Slots per block on the general path when the caller sets no size (the simulator's default).
DEFAULT_BLOCK_SLOTS = 1 << 17

_REQUIRED_TOPICS = (sc.TOPIC_STATE, sc.TOPIC_ESTIMATE)
_MESSAGE_HEADER_SIZE = 31  # opcode, length, channel_id, sequence, log_time, publish_time
_FOOTER_RECORD_SIZE = 9 + 20
_MAX_UNCOMPRESSED_CHUNK = 1 << 32  # a larger claimed size is corruption, not data
_INT64_MAX = (1 << 63) - 1
_WORKERS = max(1, min(4, os.cpu_count() or 1))
_PREAD: Callable[[int, int, int], bytes] | None = getattr(os, "pread", None)
_LOOSE_BATCH = 1 << 16  # messages outside chunks decoded per batch

_INTEGER_TYPES = frozenset(
    {
        FieldDescriptor.TYPE_INT64,
        FieldDescriptor.TYPE_UINT64,
        FieldDescriptor.TYPE_INT32,
        FieldDescriptor.TYPE_UINT32,
        FieldDescriptor.TYPE_SINT32,
        FieldDescriptor.TYPE_SINT64,
        FieldDescriptor.TYPE_FIXED32,
        FieldDescriptor.TYPE_FIXED64,
        FieldDescriptor.TYPE_SFIXED32,
        FieldDescriptor.TYPE_SFIXED64,
    }
)
_FLOAT_TYPES = frozenset({FieldDescriptor.TYPE_DOUBLE, FieldDescriptor.TYPE_FLOAT})

Columns = dict[str, NDArray[Any]]


def _is_repeated(fd: FieldDescriptor) -> bool:
    # ``is_repeated`` is new in protobuf 6; ``label`` is deprecated there.
    flag = getattr(fd, "is_repeated", None)
    return bool(flag) if flag is not None else fd.label == FieldDescriptor.LABEL_REPEATED


class _Malformed(Exception):
    """A record's bytes do not parse; the caller turns it into a LogError or a truncation."""


# --------------------------------------------------------------------------- record parsing
class _Cursor:
    """Bounds-checked little-endian reads from one record body."""

    __slots__ = ("data", "pos")

    def __init__(self, data: bytes | memoryview, pos: int = 0) -> None:
        self.data = data
        self.pos = pos

    def take(self, n: int) -> bytes:
        end = self.pos + n
        if n < 0 or end > len(self.data):
            raise _Malformed(f"a field of {n} bytes runs past the end of the record")
        out = bytes(self.data[self.pos : end])
        self.pos = end
        return out

    def u(self, fmt: str) -> int:
        size = struct.calcsize(fmt)
        if self.pos + size > len(self.data):
            raise _Malformed("the record ends inside a field")
        (value,) = struct.unpack_from(fmt, self.data, self.pos)
        self.pos += size
        return int(value)

    def string(self) -> str:
        raw = self.take(self.u("<I"))
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError:
            raise _Malformed("a string is not UTF-8") from None

    def string_map(self) -> dict[str, str]:
        length = self.u("<I")
        end = self.pos + length
        if end > len(self.data):
            raise _Malformed("a map runs past the end of the record")
        out: dict[str, str] = {}
        while self.pos < end:
            key = self.string()
            out[key] = self.string()
        if self.pos != end:
            raise _Malformed("a map's entries overrun its length")
        return out


def _parse_schema(body: bytes | memoryview) -> Schema:
    c = _Cursor(body)
    return Schema(id=c.u("<H"), name=c.string(), encoding=c.string(), data=c.take(c.u("<I")))


def _parse_channel(body: bytes | memoryview) -> Channel:
    c = _Cursor(body)
    cid, schema_id = c.u("<H"), c.u("<H")
    return Channel(id=cid, schema_id=schema_id, topic=c.string(), message_encoding=c.string(), metadata=c.string_map())


@dataclass
class _Chunk:
    """Where one chunk and its message indexes are in the file (nothing of its data is read)."""

    number: int  # position among the file's chunks, from 0
    offset: int  # file offset of the Chunk record's opcode
    start_time: int
    end_time: int
    compression: str
    uncompressed_size: int
    crc: int
    data_offset: int
    data_length: int
    # channel id -> (file offset of the (log_time, offset) pairs, number of pairs)
    message_indexes: dict[int, tuple[int, int]] = field(default_factory=dict)
    record_end: int = 0  # file offset just past the Chunk record
    index_end: int = 0  # file offset just past its last MessageIndex record (record_end if none)

    def describe(self) -> str:
        return f"chunk {self.number} (at byte {self.offset})"


@dataclass
class _Scan:
    """What one pass over the file's records found."""

    library: str = ""
    profile: str = ""
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    config_raw: dict[str, str] | None = None
    chunks: list[_Chunk] = field(default_factory=list)
    loose_messages: list[tuple[int, int]] = field(default_factory=list)  # (body offset, length)
    truncated: bool = False
    data_end: bool = False  # the DataEnd record was read: every chunk is there
    stop_offset: int = 0
    stop_reason: str = ""
    notes: list[str] = field(default_factory=list)
    # For `aoi-trace info --check` and `recover`: where the other records are (file offsets).
    # Metadata records as (offset, record length, name, map or None when the map is malformed).
    metadata: list[tuple[int, int, str, dict[str, str] | None]] = field(default_factory=list)
    attachments: int = 0
    data_end_offset: int | None = None
    data_end_crc: int = 0
    footer_offset: int | None = None
    summary: list[tuple[int, int, int]] = field(default_factory=list)  # (opcode, offset, length) after DataEnd


class _File:
    """Positioned reads of one file, safe from several threads.

    ``os.pread`` where the OS has it (no shared file position, no lock); elsewhere (Windows) a
    seek and read under a lock.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self._lock = threading.Lock()
        self._fh: BinaryIO | None = None
        try:
            self._fh = open(path, "rb", buffering=0)  # closed by close(), or when collected
        except OSError as exc:
            raise LogError(f"cannot open {path}: {exc.strerror or exc}") from None
        try:
            self.size = os.fstat(self._fh.fileno()).st_size
        except OSError as exc:
            self.close()
            raise LogError(f"cannot read {path}: {exc.strerror or exc}") from None

    @property
    def closed(self) -> bool:
        return self._fh is None

    def read(self, offset: int, length: int) -> bytes:
        fh = self._fh
        if fh is None:
            raise LogError(f"{self.path} is closed")
        if length < 0 or offset + length > self.size:
            raise LogError(f"{self.path}: a read of {length} bytes at byte {offset} runs past the end of the file")
        try:
            if _PREAD is not None:
                data = _PREAD(fh.fileno(), length, offset)
            else:
                with self._lock:
                    fh.seek(offset)
                    data = fh.read(length)
        except (OSError, ValueError) as exc:  # ValueError: closed by another thread meanwhile
            raise LogError(f"cannot read {self.path}: {getattr(exc, 'strerror', None) or exc}") from None
        if len(data) != length:
            raise LogError(f"{self.path} changed size while it was read")
        return data

    def close(self) -> None:
        fh, self._fh = self._fh, None
        if fh is not None:
            fh.close()

    def __del__(self) -> None:
        self.close()


def _has_footer(f: _File) -> bool:
    """Whether the file ends with a Footer record and the closing magic (a finished file)."""
    if f.size < 8 + _FOOTER_RECORD_SIZE + 8:
        return False
    tail = f.read(f.size - 8 - _FOOTER_RECORD_SIZE, _FOOTER_RECORD_SIZE + 8)
    opcode, length = struct.unpack_from("<BQ", tail)
    return tail[-8:] == MAGIC and opcode == Opcode.FOOTER and length == 20


def _scan(f: _File, *, strict: bool = True) -> _Scan:
    """Walk the file's records from the start, reading headers only; stop at the Footer.

    In a finished file (footer present) a malformed record is an error, unless ``strict`` is
    False (``info --check`` and ``recover`` want to know how far the file is sound). In an
    unfinished one the walk stops at the first record that does not fit or parse: what comes
    before is recovered.
    """
    path = f.path
    if f.size == 0:
        raise LogError(f"{path} is empty (0 bytes), not an MCAP log")
    head = f.read(0, min(8, f.size))
    if head != MAGIC:
        if f.size < 8 and MAGIC.startswith(head):
            raise LogError(f"{path} is truncated inside the MCAP magic ({f.size} bytes); nothing can be recovered")
        raise LogError(f"{path} is not an MCAP file (bad magic {head!r}{_looks_like(head)})")
    out = _Scan(truncated=not _has_footer(f))
    pos = 8
    after_chunk = False  # MessageIndex records belong to the chunk right before them

    def stop(reason: str) -> None:
        if strict and not out.truncated:
            raise LogError(f"{path} is damaged: {reason}")
        out.stop_offset, out.stop_reason = pos, reason

    while True:
        if pos + 9 > f.size:
            if pos == f.size:
                stop(f"it ends at byte {f.size}, after a whole record")
            else:
                stop(f"it ends at byte {f.size}, inside the record header at byte {pos}")
            break
        opcode, length = struct.unpack("<BQ", f.read(pos, 9))
        body = pos + 9
        if opcode == 0:
            stop(f"the record at byte {pos} has the invalid opcode 0")
            break
        if length > f.size - body:
            stop(f"the record at byte {pos} claims {length} bytes, past the end of the file at byte {f.size}")
            break
        if pos == 8 and opcode != Opcode.HEADER:
            raise LogError(f"{path} is not a valid MCAP file: its first record is not a Header")
        if out.data_end and opcode != Opcode.FOOTER:
            out.summary.append((opcode, pos, length))
        try:
            if opcode == Opcode.HEADER:
                c = _Cursor(f.read(body, length))
                out.profile = c.string()
                out.library = c.string()
            elif opcode == Opcode.FOOTER:
                out.footer_offset = pos
                break
            elif opcode == Opcode.DATA_END:
                out.data_end = True
                out.data_end_offset = pos
                if length >= 4:
                    out.data_end_crc = struct.unpack("<I", f.read(body, 4))[0]
            elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
                rec: Schema | Channel
                if opcode == Opcode.SCHEMA:
                    rec = _parse_schema(f.read(body, length))
                    table: dict[int, Any] = out.schemas
                else:
                    rec = _parse_channel(f.read(body, length))
                    table = out.channels
                if rec.id != 0 or opcode == Opcode.CHANNEL:
                    table.setdefault(rec.id, rec)  # the summary repeats the data section's records
            elif opcode == Opcode.CHUNK:
                out.chunks.append(_chunk_header(f, len(out.chunks), pos, body, length))
            elif opcode == Opcode.MESSAGE_INDEX:
                if after_chunk:
                    c = _Cursor(f.read(body, min(length, 6)))
                    cid, nbytes = c.u("<H"), c.u("<I")
                    if nbytes % 16 or 6 + nbytes > length:
                        raise _Malformed("a MessageIndex holds a partial (log_time, offset) pair")
                    out.chunks[-1].message_indexes[cid] = (body + 6, nbytes // 16)
                    out.chunks[-1].index_end = body + length
            elif opcode == Opcode.MESSAGE:
                if length < _MESSAGE_HEADER_SIZE - 9:
                    raise _Malformed("a Message record is shorter than its header")
                out.loose_messages.append((body, length))
            elif opcode == Opcode.ATTACHMENT:
                out.attachments += 1
            elif opcode == Opcode.METADATA:
                c = _Cursor(f.read(body, length))
                name = c.string()
                try:
                    values: dict[str, str] | None = c.string_map()
                except _Malformed:
                    if name == sc.CONFIG_METADATA_NAME:
                        raise
                    values = None  # another tool's metadata: not ours to judge here
                out.metadata.append((pos, 9 + length, name, values))
                if name == sc.CONFIG_METADATA_NAME:
                    if out.config_raw is None:
                        out.config_raw = values
                    else:
                        out.notes.append(f"the log has more than one {name} metadata record; the first is used")
        except _Malformed as exc:
            stop(f"the {_opcode_name(opcode)} record at byte {pos} is malformed ({exc})")
            break
        if opcode == Opcode.CHUNK:
            after_chunk = True
        elif opcode != Opcode.MESSAGE_INDEX:
            after_chunk = False
        pos = body + length
    return out


def _looks_like(head: bytes) -> str:
    """What a file that is not MCAP seems to be, for the error sentence ("" when unknown)."""
    if head.startswith(b"RRF"):
        return "; it is a Rerun recording (.rrd), which `rerun` opens, not an MCAP log"
    stripped = head.lstrip()
    if stripped[:1] in (b"{", b"["):
        return "; it looks like JSON text"
    if head and not head.strip(b"\x00"):
        return "; the file starts with zero bytes"
    return ""


def _opcode_name(opcode: int) -> str:
    try:
        return Opcode(opcode).name.title().replace("_", "")
    except ValueError:
        return f"opcode-{opcode:#x}"


def _chunk_header(f: _File, number: int, pos: int, body: int, length: int) -> _Chunk:
    # Fixed fields (40 bytes with an empty compression name), then the compressed records.
    c = _Cursor(f.read(body, min(length, 64)))
    start_time, end_time = c.u("<Q"), c.u("<Q")
    uncompressed_size, crc = c.u("<Q"), c.u("<I")
    name_length = c.u("<I")
    if 32 + name_length + 8 > length:
        raise _Malformed(f"its compression name of {name_length} bytes runs past the record")
    if c.pos + name_length + 8 > len(c.data):
        c = _Cursor(f.read(body, 32 + name_length + 8), c.pos)
    compression = c.take(name_length).decode("utf-8", errors="replace")
    data_length = c.u("<Q")
    data_offset = body + c.pos
    if data_length > body + length - data_offset:
        raise _Malformed(f"its records claim {data_length} bytes, more than the record holds")
    if uncompressed_size > _MAX_UNCOMPRESSED_CHUNK:
        raise _Malformed(f"it claims an absurd uncompressed size of {uncompressed_size} bytes")
    end = body + length
    return _Chunk(
        number, pos, start_time, end_time, compression, uncompressed_size, crc, data_offset, data_length,
        record_end=end, index_end=end,
    )  # fmt: skip


_local = threading.local()


def _zstd() -> zstandard.ZstdDecompressor:
    """This thread's decompressor: a context is not thread-safe, and reusing it saves time."""
    dctx = getattr(_local, "zstd", None)
    if dctx is None:
        dctx = _local.zstd = zstandard.ZstdDecompressor()
    return dctx


def _load_chunk(f: _File, chunk: _Chunk, validate_crc: bool) -> bytes:
    """A chunk's records: read, decompressed and (when asked) checked against the stored CRC."""
    data = f.read(chunk.data_offset, chunk.data_length)
    size = chunk.uncompressed_size
    try:
        if chunk.compression == "zstd":
            out = _zstd().decompress(data, max_output_size=size)
        elif chunk.compression == "lz4":
            out = lz4.frame.LZ4FrameDecompressor().decompress(data, max_length=size)
        elif chunk.compression == "":
            out = data
        else:
            raise LogError(
                f"{f.path}: {chunk.describe()} uses the compression {chunk.compression!r}; "
                "the reader supports zstd, lz4 and none"
            )
    except (zstandard.ZstdError, RuntimeError, ValueError, MemoryError) as exc:
        if isinstance(exc, LogError):
            raise
        raise LogError(f"{f.path}: {chunk.describe()} cannot be decompressed ({chunk.compression}: {exc})") from None
    if len(out) != size:
        raise LogError(f"{f.path}: {chunk.describe()} decompresses to {len(out)} bytes, but its header says {size}")
    if validate_crc and chunk.crc != 0:
        actual = zlib.crc32(out)
        if actual != chunk.crc:
            raise LogError(
                f"{f.path}: {chunk.describe()} fails its CRC check (stored {chunk.crc:#010x}, computed "
                f"{actual:#010x}); the file is damaged (aoi-trace recover keeps the chunks before it; --no-crc or "
                "validate_crc=False reads it anyway)"
            )
    return out


def _walk(buf: bytes, where: str) -> Iterator[tuple[int, int, int]]:
    """(opcode, body offset, body length) of every record in a chunk's records."""
    pos, n = 0, len(buf)
    unpack = struct.Struct("<BQ").unpack_from
    while pos < n:
        if pos + 9 > n:
            raise LogError(f"{where} ends inside a record header at byte {pos} of its records")
        opcode, length = unpack(buf, pos)
        body = pos + 9
        if length > n - body:
            raise LogError(f"{where} holds a record at byte {pos} claiming {length} bytes, past the chunk's end")
        yield opcode, body, length
        pos = body + length


# --------------------------------------------------------------------------- decoding
def _int_column(values: list[Any] | NDArray[Any], what: str) -> NDArray[np.int64]:
    """Integers from any numeric encoding (int64, uint32, integral floats): int64, or LogError."""
    try:
        arr = np.asarray(values)
    except (ValueError, TypeError):
        raise LogError(f"{what} holds values that are not numbers") from None
    if arr.size == 0:
        return np.zeros(0, dtype=np.int64)
    if arr.dtype.kind == "u":
        if int(arr.max()) > _INT64_MAX:
            raise LogError(f"{what} holds a value above 2**63 - 1")
        return arr.astype(np.int64)
    if arr.dtype.kind == "i":
        return arr.astype(np.int64, copy=False)
    if arr.dtype.kind == "f":
        if not np.all(np.isfinite(arr)) or not np.all(arr == np.round(arr)) or np.abs(arr).max() >= 2.0**63:
            raise LogError(f"{what} holds a value that is not an integer")
        return arr.astype(np.int64)
    if arr.dtype == object and all(isinstance(v, int) and not isinstance(v, bool) for v in arr.flat):
        raise LogError(f"{what} holds integers outside the int64 range")
    raise LogError(f"{what} holds values that are not integers")


def _vector_column(flat: list[float], lengths: list[int], what: str) -> NDArray[np.float64]:
    n = len(lengths)
    if n == 0:
        return np.zeros((0, 0), dtype=np.float64)
    width = lengths[0]
    if any(length != width for length in lengths):
        other = next(length for length in lengths if length != width)
        raise LogError(f"{what} has vectors of different lengths ({width} and {other})")
    try:
        arr = np.asarray(flat, dtype=np.float64)
    except (ValueError, TypeError):
        raise LogError(f"{what} holds values that are not numbers") from None
    return arr.reshape(n, width)


class _Decoder:
    """Decodes one channel's payloads into the contract's columns, by the channel's schema."""

    def __init__(self, topic: str, encoding: str, parse: Callable[[bytes], Any], get: Callable[[Any, str], Any]):
        spec = sc.TOPIC_SCHEMAS[topic]
        self.topic = topic
        self.encoding = encoding
        self.parse = parse
        self.get = get
        self.scalars = [f.name for f in spec.fields if not f.repeated]
        self.vectors = [f.name for f in spec.fields if f.repeated]

    def decode(self, payloads: list[bytes], log_times: list[int]) -> Columns:
        scalar_values: list[list[Any]] = [[] for _ in self.scalars]
        flats: list[list[float]] = [[] for _ in self.vectors]
        lengths: list[list[int]] = [[] for _ in self.vectors]
        get, parse = self.get, self.parse
        for i, payload in enumerate(payloads):
            try:
                msg = parse(payload)
                for values, name in zip(scalar_values, self.scalars, strict=True):
                    values.append(get(msg, name))
                for flat, lens, name in zip(flats, lengths, self.vectors, strict=True):
                    v = get(msg, name)
                    if isinstance(v, int | float) and not isinstance(v, bool):
                        v = (v,)  # a scalar where a vector is expected: a vector of length 1
                    flat.extend(v)
                    lens.append(len(v))
            except (DecodeError, ValueError, TypeError, KeyError, AttributeError) as exc:
                reason = f"has no field {exc.args[0]!r}" if isinstance(exc, KeyError) else f"cannot be decoded ({exc})"
                raise LogError(
                    f"the {self.topic} message at log time {log_times[i]} ns ({self.encoding}) {reason}"
                ) from None
        out: Columns = {}
        for values, name in zip(scalar_values, self.scalars, strict=True):
            out[name] = _int_column(values, f"the {self.topic} field {name!r}")
        for flat, lens, name in zip(flats, lengths, self.vectors, strict=True):
            out[name] = _vector_column(flat, lens, f"the {self.topic} field {name!r}")
        return out


def _message_descriptor(schema: Schema, topic: str) -> Descriptor:
    try:
        fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
    except DecodeError:
        raise LogError(f"the schema {schema.name!r} of {topic} is not a serialized FileDescriptorSet") from None
    pool = descriptor_pool.DescriptorPool()
    pending = list(fds.file)
    added: set[str] = set()
    names = {fd.name for fd in pending}
    try:
        while pending:
            # FileDescriptorSets list files in any order; add each after the files it imports.
            ready = [fd for fd in pending if all(dep in added or dep not in names for dep in fd.dependency)]
            if not ready:
                raise LogError(f"the schema {schema.name!r} of {topic} has circular imports")
            for fd in ready:
                pool.Add(fd)
                added.add(fd.name)
            pending = [fd for fd in pending if fd.name not in added]
        return pool.FindMessageTypeByName(schema.name.lstrip("."))
    except LogError:
        raise
    except Exception as exc:  # the protobuf runtime raises TypeError, KeyError or its own errors
        raise LogError(f"the protobuf schema {schema.name!r} of {topic} cannot be loaded ({exc})") from None


def _protobuf_decoder(schema: Schema, topic: str) -> _Decoder:
    desc = _message_descriptor(schema, topic)
    for f in sc.TOPIC_SCHEMAS[topic].fields:
        fd = desc.fields_by_name.get(f.name)
        if fd is None:
            raise LogError(
                f"the schema {schema.name!r} of {topic} has no field {f.name!r}, which the topic contract needs"
            )
        numeric = fd.type in _INTEGER_TYPES or fd.type in _FLOAT_TYPES
        repeated = _is_repeated(fd)
        if not numeric or (repeated and not f.repeated):
            kind = "repeated " if repeated else ""
            type_name = descriptor_pb2.FieldDescriptorProto.Type.Name(fd.type).removeprefix("TYPE_").lower()
            raise LogError(
                f"the field {f.name!r} of the schema {schema.name!r} of {topic} is {kind}{type_name}, "
                f"not {'numbers' if f.repeated else 'one integer'}"
            )
    cls = message_factory.GetMessageClass(desc)
    return _Decoder(topic, "protobuf", cls.FromString, getattr)


def _json_get(msg: Any, name: str) -> Any:
    if not isinstance(msg, dict):
        raise TypeError("it is not a JSON object")
    return msg[name]


def _json_decoder(schema: Schema | None, topic: str) -> _Decoder:
    if schema is not None and schema.encoding == "jsonschema" and schema.data:
        try:
            props = json.loads(schema.data).get("properties")
        except (ValueError, AttributeError):
            raise LogError(f"the JSON schema {schema.name!r} of {topic} is not a JSON object") from None
        if isinstance(props, dict):
            for f in sc.TOPIC_SCHEMAS[topic].fields:
                if f.name not in props:
                    raise LogError(f"the JSON schema {schema.name!r} of {topic} has no property {f.name!r}")
    return _Decoder(topic, "json", json.loads, _json_get)


def _decoder(channel: Channel, schemas: dict[int, Schema]) -> _Decoder:
    topic = channel.topic
    schema = schemas.get(channel.schema_id)
    if channel.schema_id != 0 and schema is None:
        raise LogError(f"the channel of {topic} refers to schema {channel.schema_id}, which the log does not define")
    if channel.message_encoding == "protobuf":
        if schema is None or schema.encoding != "protobuf":
            raise LogError(f"{topic} is protobuf-encoded but has no protobuf schema")
        return _protobuf_decoder(schema, topic)
    if channel.message_encoding == "json":
        return _json_decoder(schema, topic)
    raise LogError(
        f"{topic} uses the message encoding {channel.message_encoding!r}; the reader accepts protobuf and json"
    )


# --------------------------------------------------------------------------- the fast path
def _vector_bytes(n: int) -> int:
    """Wire size of a packed repeated double of n values: tag, length varint, doubles."""
    return 1 + len(sc.varint(8 * n)) + 8 * n


def _vector_count(nbytes: int) -> int | None:
    """The n with ``_vector_bytes(n) == nbytes``, if any."""
    for lv in range(1, 11):
        n, rest = divmod(nbytes - 1 - lv, 8)
        if n >= 0 and rest == 0 and len(sc.varint(8 * n)) == lv:
            return n
    return None


def _dimensions_from_payloads(state: int, estimate: int) -> tuple[int, int] | None:
    """(d, q) from the payload lengths of the first state and estimate messages."""
    d = _vector_count(estimate - 18)  # slot and aoi: tag + 8 bytes each
    if d is None:
        return None
    q = _vector_count(state - 9 - _vector_bytes(d))
    return None if q is None else (d, q)


@dataclass(frozen=True)
class _ChannelLayout:
    """One channel's fixed message record: its size, header check values and field positions."""

    topic: str
    channel_id: int
    size: int
    head8: int  # bytes 0..7 as <u8: opcode and the low 7 bytes of the record length
    head4: int  # bytes 7..10 as <u4: the length's top 2 bytes (0) and the channel id
    fields: tuple[tuple[str, int, np.dtype], ...]  # (name, byte position in the record, dtype)


def _channel_layout(topic: str, channel_id: int, d: int, q: int) -> _ChannelLayout:
    payload, _ = sc.payload_layout(topic, d, q)
    size = _MESSAGE_HEADER_SIZE + payload.itemsize
    fields = []
    by_name = payload.fields
    assert by_name is not None
    for f in sc.TOPIC_SCHEMAS[topic].fields:
        dtype, position = by_name[f.name][:2]
        # Integers are read as <i8: the recorder writes non-negative int64 values only.
        fields.append((f.name, _MESSAGE_HEADER_SIZE + position, dtype if f.repeated else np.dtype("<i8")))
    return _ChannelLayout(
        topic=topic,
        channel_id=channel_id,
        size=size,
        head8=int(Opcode.MESSAGE) | ((size - 9) << 8),
        head4=channel_id << 16,
        fields=tuple(fields),
    )


def _gather_records(buf: NDArray[np.uint8], offsets: NDArray[np.int64], size: int) -> NDArray[np.void]:
    """The records of one length at arbitrary byte offsets of buf, as one contiguous array.

    A view whose items are record-sized and start at every byte (stride 1) turns the gather into
    one fancy-indexing call, which numpy runs as a memcpy per record.
    """
    void = np.dtype((np.void, size))
    starts = np.ndarray(shape=(buf.size - size + 1,), dtype=void, buffer=buf, strides=(1,))
    return starts[offsets]


def _field(recs: NDArray[np.void], position: int, dtype: np.dtype) -> NDArray[Any]:
    """One fixed-position field of contiguous records: a strided view (no copy)."""
    size = recs.dtype.itemsize
    inner = (dtype.base.itemsize,) if dtype.shape else ()
    return np.ndarray(
        shape=(recs.size, *dtype.shape), dtype=dtype.base, buffer=recs, offset=position, strides=(size, *inner)
    )


def _message_offsets(buf: bytes, where: str) -> dict[int, NDArray[np.int64]] | None:
    """Record offsets per channel id, by walking the records; None if any is not a Message."""
    offsets: dict[int, list[int]] = {}
    channel = struct.Struct("<H").unpack_from
    for opcode, body, _length in _walk(buf, where):
        if opcode != Opcode.MESSAGE:
            return None
        (cid,) = channel(buf, body)
        offsets.setdefault(cid, []).append(body - 9)
    return {cid: np.asarray(v, dtype=np.int64) for cid, v in offsets.items()}


def _fast_columns(
    buf: bytes, pairs: dict[int, NDArray[np.int64]], layouts: dict[int, _ChannelLayout]
) -> dict[str, Columns] | None:
    """Decode a recorder chunk from its message offsets; None if the indexes do not fit it exactly."""
    if set(pairs) - set(layouts):
        return None
    total = sum(int(pairs[cid].size) * lay.size for cid, lay in layouts.items() if cid in pairs)
    if total != len(buf):
        return None  # some messages are not indexed (or other records are there): walk instead
    arr = np.frombuffer(buf, dtype=np.uint8)
    out: dict[str, Columns] = {}
    for cid, lay in layouts.items():
        off = pairs.get(cid)
        if off is None or off.size == 0:
            continue
        if int(off.min()) < 0 or int(off.max()) > arr.size - lay.size:
            return None
        recs = _gather_records(arr, off, lay.size)
        # Every indexed offset must hold a Message record of this channel and length.
        if not (
            np.all(_field(recs, 0, np.dtype("<u8")) == lay.head8)
            and np.all(_field(recs, 7, np.dtype("<u4")) == lay.head4)
        ):
            return None
        # Copies, so that a block's columns are contiguous and do not pin the records.
        out[lay.topic] = {name: _field(recs, pos, dtype).copy() for name, pos, dtype in lay.fields}
    return out


# --------------------------------------------------------------------------- assembly
_EVENT_FIELDS = {
    sc.TOPIC_SAMPLE: ("packet", "slot", "wait", "prev_transmission"),
    sc.TOPIC_DEPARTURE: ("packet", "generated_slot", "slot", "transmission"),
}


def _empty_events(topic: str) -> Columns:
    return {name: np.zeros(0, dtype=np.int64) for name in _EVENT_FIELDS[topic]}


def _first_bad_slot(topic: str, slots: NDArray[np.int64], first: int, n: int) -> str | None:
    """Why ``slots`` is not exactly first .. first + n - 1 (one message per slot), or None."""
    m = slots.size
    common = min(m, n)
    expected = np.arange(first, first + common, dtype=np.int64)
    bad = np.flatnonzero(slots[:common] != expected)
    if bad.size:
        i = int(bad[0])
        s = int(slots[i])
        if i > 0 and s == int(slots[i - 1]):
            return f"{topic} has more than one message for slot {s}"
        if s < int(expected[i]):
            return f"{topic} has a message for slot {s} where slot {int(expected[i])} was due (out of order)"
        return f"{topic} has no message for slot {int(expected[i])} (the first bad slot)"
    if m < n:
        return f"{topic} has no message for slot {first + m} (the first bad slot)"
    if m > n:
        return f"{topic} has a message for slot {int(slots[n])}, past the last slot {first + n - 1} of {sc.TOPIC_STATE}"
    return None


class _Assembler:
    """Turns decoded parts (per-topic columns, slot-ordered) into blocks of contiguous slots."""

    def __init__(
        self, path: Path, d: int, q: int, has_noise: bool, block_slots: int | None, *, copy: bool = False
    ) -> None:
        self.path, self.d, self.q, self.has_noise, self.block_slots = path, d, q, has_noise, block_slots
        self.copy = copy  # blocks get their own arrays (when the parts are kept by the reader)
        self.first_slot: int | None = None  # the log's first slot
        self.next_slot: int | None = None  # first slot not received yet
        self.emitted: int | None = None  # first slot not yet in a block
        self.pending: list[Columns] = []  # per-slot columns (slot, x, u, x_hat, aoi[, w])
        self.pending_slots = 0
        self.events: dict[str, list[Columns]] = {t: [] for t in _EVENT_FIELDS}

    def _fail(self, why: str) -> LogError:
        return LogError(f"{self.path} does not follow the topic contract: {why}")

    def add(self, part: dict[str, Columns]) -> Iterator[Block]:
        state = part.get(sc.TOPIC_STATE)
        n = 0 if state is None else int(state["slot"].size)
        first = self.next_slot
        if n:
            assert state is not None
            if first is None:
                first = self.first_slot = self.emitted = int(state["slot"][0])
            topics = [sc.TOPIC_STATE, sc.TOPIC_ESTIMATE] + ([sc.TOPIC_NOISE] if self.has_noise else [])
            for topic in topics:
                cols = part.get(topic)
                slots = cols["slot"] if cols is not None else np.zeros(0, dtype=np.int64)
                if cols is not None and slots.size > 1 and not bool(np.all(slots[1:] > slots[:-1])):
                    order = np.argsort(slots, kind="stable")  # out of order inside the part
                    cols = part[topic] = {k: v[order] for k, v in cols.items()}
                    slots = cols["slot"]
                why = _first_bad_slot(topic, slots, first, n)
                if why:
                    raise self._fail(why)
            est = part[sc.TOPIC_ESTIMATE]
            cols = {"slot": state["slot"], "x": state["x"], "u": state["u"], "x_hat": est["x_hat"], "aoi": est["aoi"]}
            if self.has_noise:
                cols["w"] = part[sc.TOPIC_NOISE]["w"]
            self.pending.append(cols)
            self.pending_slots += n
            self.next_slot = first + n
        else:
            for topic in (sc.TOPIC_ESTIMATE, sc.TOPIC_NOISE):
                cols = part.get(topic)
                if cols is not None and cols["slot"].size:
                    raise self._fail(f"{topic} has a message for slot {int(cols['slot'][0])}, "
                                     f"which has no {sc.TOPIC_STATE} message")  # fmt: skip
        for topic in _EVENT_FIELDS:
            cols = part.get(topic)
            if cols is None or cols["slot"].size == 0:
                continue
            slot = cols["slot"]
            if slot.size > 1 and not bool(np.all(slot[1:] >= slot[:-1])):
                order = np.lexsort((cols["packet"], slot))
                cols = {k: v[order] for k, v in cols.items()}
                slot = cols["slot"]
            low = int(slot[0])
            if self.first_slot is None or low < self.first_slot:
                raise self._fail(f"{topic} has a message for slot {low}, before the first slot of {sc.TOPIC_STATE}")
            if self.emitted is not None and low < self.emitted:
                raise self._fail(
                    f"{topic} has a message for slot {low}, after the blocks of that slot were finished "
                    "(its messages are out of order across chunks)"
                )
            self.events[topic].append(cols)
        return self._emit(final=False)

    def finish(self) -> Iterator[Block]:
        yield from self._emit(final=True)
        for topic, parts in self.events.items():
            if parts:
                raise self._fail(
                    f"{topic} has a message for slot {int(parts[0]['slot'][0])}, past the last slot of {sc.TOPIC_STATE}"
                )

    def _emit(self, final: bool) -> Iterator[Block]:
        size = self.block_slots
        while self.pending_slots and (final or size is None or self.pending_slots >= size):
            take = self.pending_slots if size is None else min(size, self.pending_slots)
            if len(self.pending) > 1 and self.pending[0]["slot"].size < take:
                # Join the pending parts once, then cut blocks off the front as views.
                self.pending = [{k: np.concatenate([p[k] for p in self.pending]) for k in self.pending[0]}]
            head = self.pending[0]
            if head["slot"].size == take:
                cols = self.pending.pop(0)
            else:
                cols = {k: v[:take] for k, v in head.items()}
                self.pending[0] = {k: v[take:] for k, v in head.items()}
            self.pending_slots -= take
            yield self._block(cols)

    def _block(self, cols: Columns) -> Block:
        slot = cols["slot"]
        end = int(slot[-1]) + 1
        tables: dict[str, Columns] = {}
        for topic, parts in self.events.items():
            taken: list[Columns] = []
            while parts:
                s = parts[0]["slot"]
                k = int(np.searchsorted(s, end, side="left"))
                if k == s.size:
                    taken.append(parts.pop(0))
                    continue
                if k:
                    taken.append({f: v[:k] for f, v in parts[0].items()})
                    parts[0] = {f: v[k:] for f, v in parts[0].items()}
                break
            if not taken:
                tables[topic] = _empty_events(topic)
            elif len(taken) == 1:
                tables[topic] = taken[0]
            else:
                tables[topic] = {f: np.concatenate([t[f] for t in taken]) for f in _EVENT_FIELDS[topic]}
        self.emitted = end
        if self.copy:
            cols = {k: v.copy() for k, v in cols.items()}
            tables = {t: {k: v.copy() for k, v in table.items()} for t, table in tables.items()}
        return Block(
            slot=slot,
            x=cols["x"],
            u=cols["u"],
            x_hat=cols["x_hat"],
            aoi=cols["aoi"],
            w=cols.get("w"),
            samples=Samples(**tables[sc.TOPIC_SAMPLE]),
            departures=Departures(**tables[sc.TOPIC_DEPARTURE]),
        )


# --------------------------------------------------------------------------- the reader
def _decode_config(raw: dict[str, str] | None, notes: list[str]) -> dict[str, Any] | None:
    if raw is None:
        return None
    out: dict[str, Any] = {}
    for key, text in raw.items():
        try:
            out[key] = json.loads(text)
        except ValueError:
            out[key] = text
            notes.append(f"the configuration value {key!r} is not JSON text; it is kept as a string")
    return out


_CONFIG_INTEGERS = {"slot_ns": 1, "seed": 0, "slots": 0, "max_wait": 0}  # key: the smallest valid value


def _checked_config(config: dict[str, Any] | None, d: int, q: int, notes: list[str]) -> dict[str, Any] | None:
    """The configuration without the values a consumer would misread, each dropped with a note.

    A log is input like any other: A, B, Σ, K and the LQR weights Q, R must be finite matrices of
    the shapes the messages give (Σ, Q, R symmetric positive semi-definite), slot_ns, seed, slots
    and max_wait integers in range, channel, policy and objective strings. What is dropped counts as absent, which every
    consumer already handles (f(Δ) taken as Δ, theory null, replay refusing with a reason).
    """
    if config is None:
        return None
    out = dict(config)

    def drop(key: str, why: str) -> None:
        del out[key]
        notes.append(f"the configuration value {key!r} {why}; it is ignored")

    for key, shape in (("A", (d, d)), ("B", (d, q)), ("Sigma", (d, d)), ("K", (q, d)), ("Q", (d, d)), ("R", (q, q))):
        if key not in out:
            continue
        try:
            m = np.atleast_2d(np.asarray(out[key], dtype=float))
        except (TypeError, ValueError, OverflowError):
            drop(key, "is not a matrix of numbers")
            continue
        if m.shape != shape:
            drop(key, f"is {'x'.join(map(str, m.shape))}, not {shape[0]}x{shape[1]} as the messages have it")
        elif not np.all(np.isfinite(m)):
            drop(key, "holds a value that is not a finite number")
        elif key in ("Sigma", "Q", "R") and not _is_covariance(m):
            drop(key, "is not a symmetric positive semi-definite matrix")
        else:
            out[key] = m.tolist()  # a scalar becomes [[a]]: consumers see a d x d (or d x q) matrix
    for key, low in _CONFIG_INTEGERS.items():
        v = out.get(key)
        if key in out and (isinstance(v, bool) or not isinstance(v, int) or not low <= v < 1 << 63):
            drop(key, f"is not an integer >= {low}")
    for key in ("channel", "policy", "objective"):
        if key in out and not isinstance(out[key], str):
            drop(key, "is not a string")
    return out


def _is_covariance(m: NDArray[np.float64]) -> bool:
    scale = max(1.0, float(np.abs(m).max()))
    symmetric = bool(np.allclose(m, m.T, rtol=0, atol=1e-9 * scale))
    return symmetric and float(np.linalg.eigvalsh((m + m.T) / 2).min()) >= -1e-9 * scale


def _config_dimensions(config: dict[str, Any] | None) -> tuple[int | None, int | None]:
    """(d, q) from the configuration's A and B, where they say."""
    if not config:
        return None, None
    d = q = None
    try:
        A = np.asarray(config.get("A"), dtype=float)
        d = 1 if A.ndim == 0 else (A.shape[0] if A.ndim == 2 and A.shape[0] == A.shape[1] else None)
        B = np.asarray(config.get("B"), dtype=float)
        q = 1 if B.ndim == 0 else (B.shape[1] if B.ndim == 2 else None)
    except (TypeError, ValueError):
        pass
    return d, q


class LogReader:
    """An open MCAP log; use :func:`open_log`.

    Attributes
    ----------
    path : pathlib.Path
        The file.
    config : dict or None
        The ``aoi_trace.config`` Metadata record, every value JSON-decoded; None when absent.
    d, q : int
        State and control dimensions.
    has_noise : bool
        Whether the log has ``/plant/noise`` (then every block carries ``w``).
    slots : int
        Total slot count (of the recovered part, for a truncated file).
    warnings : list of str
        Things a reader of the results should know: truncation, missing event channels, ...
    fast_path : bool
        Whether the log is read by the recorder-format fast path.
    """

    path: Path
    config: dict[str, Any] | None
    d: int
    q: int
    has_noise: bool
    slots: int
    warnings: list[str]
    fast_path: bool

    def __init__(self, path: str | os.PathLike[str], *, validate_crc: bool = True, fast: bool = True) -> None:
        self.path = Path(path)
        self.validate_crc = validate_crc
        self._file = _File(self.path)
        try:
            self._open(fast)
        except BaseException:
            self._file.close()
            raise

    # ----------------------------------------------------------------- opening
    def _open(self, fast: bool) -> None:
        scan = _scan(self._file)
        self._scan_result = scan
        self.warnings = list(scan.notes)
        self.config = _decode_config(scan.config_raw, self.warnings)
        self._chunks = scan.chunks
        self._part: dict[str, Columns] | None = None
        self._layouts: dict[int, _ChannelLayout] = {}
        self._decoders: dict[int, _Decoder] = {}
        self._tail: tuple[int, dict[str, Columns]] | None = None  # (chunk number, decoded columns)
        if scan.truncated and not scan.chunks and not scan.loose_messages:
            raise LogError(
                f"{self.path} is truncated ({scan.stop_reason}) before its first complete chunk; "
                "no slot can be recovered"
            )
        self.fast_path = fast and self._recorder_format(scan) and self._open_fast(scan)
        if not self.fast_path:
            self._open_general(scan)
        self.config = _checked_config(self.config, self.d, self.q, self.warnings)

    def _recorder_format(self, scan: _Scan) -> bool:
        """Whether the log is laid out as the recorder writes it (the fast path applies)."""
        if not scan.library.startswith(RECORDER_LIBRARY_PREFIX) or scan.loose_messages:
            return False
        topics = [c.topic for c in scan.channels.values()]
        if len(set(topics)) != len(topics) or not set(_REQUIRED_TOPICS) <= set(topics):
            return False
        for c in scan.channels.values():
            s = scan.schemas.get(c.schema_id)
            if (
                c.topic not in sc.TOPIC_SCHEMAS
                or c.message_encoding != sc.MESSAGE_ENCODING
                or s is None
                or s.encoding != sc.SCHEMA_ENCODING
                or s.name != sc.TOPIC_SCHEMAS[c.topic].schema_name
                or s.data != sc.schema_data(c.topic)
            ):
                return False
        return True

    def _topic_channels(self, channels: dict[int, Channel]) -> dict[str, list[int]]:
        out: dict[str, list[int]] = {}
        for c in channels.values():
            if c.topic in sc.TOPIC_SCHEMAS:
                out.setdefault(c.topic, []).append(c.id)
        return out

    def _check_topics(self, topics: dict[str, list[int]]) -> None:
        for topic in _REQUIRED_TOPICS:
            if topic not in topics:
                raise LogError(f"{self.path} has no {topic} channel, which the topic contract requires")
        for topic in sc.EVENT_TOPICS:
            if topic not in topics:
                self.warnings.append(f"the log has no {topic} channel; its table is empty")
        self.has_noise = sc.TOPIC_NOISE in topics

    def _open_fast(self, scan: _Scan) -> bool:
        """Prepare the fast path; False if the chunks are not laid out as the recorder does."""
        topics = self._topic_channels(scan.channels)
        dims = None
        for i, chunk in enumerate(scan.chunks):
            if chunk.uncompressed_size == 0:
                continue
            try:
                dims = self._dimensions_of(chunk)
            except LogError:
                if scan.truncated and i == len(scan.chunks) - 1:
                    break  # a torn last chunk: dropped below
                raise
            if dims is None:
                return False  # not the recorder's message lengths
            break
        if dims is None:
            d, q = _config_dimensions(self.config)
            if d is None or q is None:
                return False
            dims = (d, q)
        self.d, self.q = dims
        self._layouts = {ids[0]: _channel_layout(t, ids[0], self.d, self.q) for t, ids in topics.items()}
        # The recorder's chunks hold whole slots in increasing time order and are indexed
        # exactly; only the last chunk of a truncated file may have lost its indexes. Anything
        # else (another writer claiming the library) is read by the general path.
        body = scan.chunks[:-1] if scan.truncated else scan.chunks
        if not all(self._indexes_fit(c) for c in body) or any(
            a.end_time >= b.start_time for a, b in zip(scan.chunks, scan.chunks[1:], strict=False)
        ):
            self._layouts = {}
            return False
        self._check_topics(topics)
        self._update_decoders(scan)  # for a chunk the indexes do not describe (built here: threads share them)
        state_id = topics[sc.TOPIC_STATE][0]
        slots = 0
        for i, chunk in enumerate(scan.chunks):
            # A crash can tear the last chunk of a truncated file: decode it now, CRC included.
            torn = scan.truncated and i == len(scan.chunks) - 1
            if self._indexes_fit(chunk) and not (torn and self.validate_crc):
                slots += chunk.message_indexes.get(state_id, (0, 0))[1]
                continue
            try:
                part = self._load_part(chunk)
            except LogError as exc:
                if not torn:
                    raise
                self._chunks = scan.chunks[:-1]
                self.warnings.append(f"the last complete chunk is dropped: {exc}")
                break
            if torn:
                self._tail = (chunk.number, part)  # decoded once: blocks() takes it from here
            state = part.get(sc.TOPIC_STATE)
            slots += 0 if state is None else int(state["slot"].size)
        if scan.truncated and slots == 0:
            raise LogError(f"{self.path} is truncated ({scan.stop_reason}); no complete chunk can be recovered")
        self.slots = slots
        if scan.truncated:
            self.warnings.insert(0, self._truncation_warning(scan, slots, len(self._chunks), exact=True))
        return True

    def _truncation_warning(self, scan: _Scan, slots: int, chunks: int, *, exact: bool) -> str:
        where = "in its summary, after all its data" if scan.data_end else "no summary"
        text = (
            f"the log is truncated ({scan.stop_reason}; {where}): recovered {slots} slots from {chunks} complete chunks"
        )
        if not exact and not scan.data_end:
            text += " (the events near the cut are complete if each topic was written in slot order)"
        return text

    def _dimensions_of(self, chunk: _Chunk) -> tuple[int, int] | None:
        buf = _load_chunk(self._file, chunk, self.validate_crc)
        ids = self._topic_channels(self._scan_result.channels)
        state_id, est_id = ids[sc.TOPIC_STATE][0], ids[sc.TOPIC_ESTIMATE][0]
        lengths: dict[int, int] = {}
        for opcode, body, length in _walk(buf, f"{self.path}: {chunk.describe()}"):
            if opcode == Opcode.MESSAGE and length >= 22:
                (cid,) = struct.unpack_from("<H", buf, body)
                lengths.setdefault(cid, length - 22)
                if state_id in lengths and est_id in lengths:
                    return _dimensions_from_payloads(lengths[state_id], lengths[est_id])
        return None

    def _indexes_fit(self, chunk: _Chunk) -> bool:
        """Whether the chunk's message indexes account for exactly its bytes (no walk needed)."""
        total = 0
        for cid, (_, count) in chunk.message_indexes.items():
            lay = self._layouts.get(cid)
            if lay is None:
                return False
            total += count * lay.size
        return total == chunk.uncompressed_size

    def _load_part(self, chunk: _Chunk) -> dict[str, Columns]:
        """One chunk decoded into per-topic columns (runs in a worker thread on the fast path)."""
        cached = self._tail
        if cached is not None and cached[0] == chunk.number:
            # copies: the caller may change a block in place, the next read must not see it
            return {t: {k: v.copy() for k, v in cols.items()} for t, cols in cached[1].items()}
        buf = _load_chunk(self._file, chunk, self.validate_crc)
        where = f"{self.path}: {chunk.describe()}"
        if self._indexes_fit(chunk):
            pairs = {}
            for cid, (offset, count) in chunk.message_indexes.items():
                # (log_time, offset) pairs: the offsets, as a view (they are < 2**63)
                pairs[cid] = np.frombuffer(self._file.read(offset, 16 * count), dtype="<i8")[1::2]
            cols = _fast_columns(buf, pairs, self._layouts)
            if cols is not None:
                return cols
        # No usable index: find the records by walking them (one short Python step per record),
        # then gather as above; if even that does not fit, decode message by message.
        walked = _message_offsets(buf, where)
        cols = None if walked is None else _fast_columns(buf, walked, self._layouts)
        if cols is not None:
            return cols
        return self._decode_groups(self._group_messages(buf, where, None))

    # ----------------------------------------------------------------- general decoding
    def _update_decoders(self, scan: _Scan) -> None:
        """Build the decoder of every contract channel known so far (this checks its schema)."""
        for cid, c in scan.channels.items():
            if cid not in self._decoders and c.topic in sc.TOPIC_SCHEMAS:
                self._decoders[cid] = _decoder(c, scan.schemas)

    def _group_messages(
        self, buf: bytes, where: str, registry: _Scan | None
    ) -> dict[int, tuple[list[bytes], list[int]]]:
        """Payloads and log times per channel, of the Message records in a chunk's records.

        Schema and Channel records inside the chunk are registered in ``registry`` (the general
        path); the fast path passes None (the recorder writes them before the chunks).
        """
        groups: dict[int, tuple[list[bytes], list[int]]] = {}
        header = struct.Struct("<HIQ")
        mv = memoryview(buf)
        try:
            for opcode, body, length in _walk(buf, where):
                if opcode == Opcode.MESSAGE:
                    if length < 22:
                        raise LogError(f"{where} holds a Message record shorter than its header")
                    cid, _, log_time = header.unpack_from(buf, body)
                    group = groups.get(cid)
                    if group is None:
                        group = groups[cid] = ([], [])
                    group[0].append(bytes(mv[body + 22 : body + length]))
                    group[1].append(log_time)
                elif registry is not None and opcode == Opcode.SCHEMA:
                    s = _parse_schema(mv[body : body + length])
                    registry.schemas.setdefault(s.id, s)
                elif registry is not None and opcode == Opcode.CHANNEL:
                    c = _parse_channel(mv[body : body + length])
                    registry.channels.setdefault(c.id, c)
        except _Malformed as exc:
            raise LogError(f"{where} holds a malformed record ({exc})") from None
        return groups

    def _decode_groups(self, groups: dict[int, tuple[list[bytes], list[int]]]) -> dict[str, Columns]:
        out: dict[str, list[Columns]] = {}
        for cid, (payloads, times) in groups.items():
            dec = self._decoders.get(cid)
            if dec is None:
                if cid not in self._scan_result.channels:
                    raise LogError(f"{self.path} has messages on channel {cid}, which no Channel record defines")
                continue  # a topic outside the contract
            out.setdefault(dec.topic, []).append(dec.decode(payloads, times))
        return {t: _concat_columns(parts) for t, parts in out.items()}

    def _open_general(self, scan: _Scan) -> None:
        parts: dict[str, list[Columns]] = {}

        def add(decoded: dict[str, Columns]) -> None:
            for topic, cols in decoded.items():
                parts.setdefault(topic, []).append(cols)

        chunks = list(scan.chunks)
        for i, chunk in enumerate(chunks):
            where = f"{self.path}: {chunk.describe()}"
            try:
                buf = _load_chunk(self._file, chunk, self.validate_crc)
            except LogError as exc:
                if scan.truncated and i == len(chunks) - 1:
                    self._chunks = chunks[:-1]
                    self.warnings.append(f"the last complete chunk is dropped: {exc}")
                    break
                raise
            groups = self._group_messages(buf, where, scan)
            self._update_decoders(scan)  # the chunk may have defined channels
            add(self._decode_groups(groups))
        for decoded in self._decode_loose(scan):
            add(decoded)
        self._update_decoders(scan)  # checks the schema of every contract channel, even an empty one
        topics = self._topic_channels(scan.channels)
        self._check_topics(topics)
        merged = {t: _concat_columns(p) for t, p in parts.items()}
        self._part = self._validated(merged, scan)
        state = self._part[sc.TOPIC_STATE]
        self.slots = int(state["slot"].size)
        if scan.truncated and self.slots == 0:
            raise LogError(f"{self.path} is truncated ({scan.stop_reason}); no complete chunk can be recovered")
        if scan.truncated:
            self.warnings.insert(0, self._truncation_warning(scan, self.slots, len(self._chunks), exact=False))

    def _decode_loose(self, scan: _Scan) -> Iterator[dict[str, Columns]]:
        """Messages outside chunks (an unchunked file), decoded in batches of bounded size."""
        self._update_decoders(scan)
        groups: dict[int, tuple[list[bytes], list[int]]] = {}
        for i, (body, length) in enumerate(scan.loose_messages, start=1):
            raw = self._file.read(body, length)
            cid, _, log_time = struct.unpack_from("<HIQ", raw)
            group = groups.setdefault(cid, ([], []))
            group[0].append(raw[22:])
            group[1].append(log_time)
            if i % _LOOSE_BATCH == 0:
                yield self._decode_groups(groups)
                groups = {}
        yield self._decode_groups(groups)

    def _validated(self, merged: dict[str, Columns], scan: _Scan) -> dict[str, Columns]:
        """Sort every topic by slot, fix d and q, and trim a truncated log to its common prefix."""
        # In file order, the last event of a topic bounds what a cut can have lost of it.
        last_events = {t: int(merged[t]["slot"][-1]) for t in sc.EVENT_TOPICS if t in merged and merged[t]["slot"].size}
        for topic, cols in merged.items():
            slot = cols["slot"]
            if slot.size > 1 and not bool(np.all(slot[1:] >= slot[:-1])):
                order = np.lexsort((cols["packet"], slot)) if "packet" in cols else np.argsort(slot, kind="stable")
                merged[topic] = {k: v[order] for k, v in cols.items()}
        state = merged.get(sc.TOPIC_STATE)
        if state is None or state["slot"].size == 0:
            cd, cq = _config_dimensions(self.config)
            if cd is None or cq is None:
                raise LogError(f"{self.path} has no slots and no configuration: its dimensions are unknown")
            self.d, self.q = cd, cq
        else:
            self.d, self.q = int(state["x"].shape[1]), int(state["u"].shape[1])
        empty = {
            sc.TOPIC_STATE: {"slot": np.zeros(0, np.int64), "x": np.zeros((0, self.d)), "u": np.zeros((0, self.q))},
            sc.TOPIC_ESTIMATE: {"slot": np.zeros(0, np.int64), "x_hat": np.zeros((0, self.d)),
                                "aoi": np.zeros(0, np.int64)},
            sc.TOPIC_NOISE: {"slot": np.zeros(0, np.int64), "w": np.zeros((0, self.d))},
        }  # fmt: skip
        for topic, cols in empty.items():
            if topic not in merged or merged[topic]["slot"].size == 0:
                merged[topic] = cols
        for topic in sc.EVENT_TOPICS:
            if topic not in merged:
                merged[topic] = _empty_events(topic)
        for topic, name in ((sc.TOPIC_ESTIMATE, "x_hat"), (sc.TOPIC_NOISE, "w")):
            width = merged[topic][name].shape[1]
            if merged[topic]["slot"].size and width != self.d:
                raise LogError(
                    f"{self.path} does not follow the topic contract: {topic} has {name} of length {width}, "
                    f"but {sc.TOPIC_STATE} has x of length {self.d}"
                )
        per_slot = [sc.TOPIC_STATE, sc.TOPIC_ESTIMATE] + ([sc.TOPIC_NOISE] if self.has_noise else [])
        if scan.truncated and not scan.data_end:
            merged = self._common_prefix(merged, per_slot, last_events)
        return merged

    def _common_prefix(
        self, merged: dict[str, Columns], per_slot: list[str], last_events: dict[str, int]
    ) -> dict[str, Columns]:
        """Trim a truncated log to the slots whose messages all survived the cut.

        A per-slot topic is complete up to its first missing slot. An event topic is complete up
        to (and including) the slot of its last message in file order, if the writer wrote each
        topic in slot order, as the contract asks (docs/log-format.md §Time); for a writer that did not, the
        recovered events near the cut may be incomplete.
        """
        start, end = 0, 0
        if all(merged[t]["slot"].size for t in per_slot):
            start = max(int(merged[t]["slot"][0]) for t in per_slot)
            end = min((last + 1 for last in last_events.values()), default=_INT64_MAX)
            for t in per_slot:
                s = merged[t]["slot"]
                s = s[s >= start]
                gaps = np.flatnonzero(s != start + np.arange(s.size))
                run = int(gaps[0]) if gaps.size else int(s.size)
                end = min(end, start + run)
            end = max(end, start)
        for t, cols in merged.items():
            s = cols["slot"]
            keep = (s >= start) & (s < end)
            if not bool(np.all(keep)):
                merged[t] = {k: v[keep] for k, v in cols.items()}
        return merged

    # ----------------------------------------------------------------- public API
    def blocks(self, max_slots_per_block: int | None = None) -> Iterator[Block]:
        """The log's slots as blocks: contiguous ranges in order, from the first slot.

        Parameters
        ----------
        max_slots_per_block : int, optional
            Slots per block (the last block may be shorter). By default a block per chunk on the
            fast path and :data:`DEFAULT_BLOCK_SLOTS` on the general path.

        Yields
        ------
        Block
            Per-slot columns and the samples and departures whose slot lies inside.

        Raises
        ------
        LogError
            A chunk is damaged or the messages break the topic contract.
        """
        if max_slots_per_block is not None and (
            not isinstance(max_slots_per_block, int | np.integer) or max_slots_per_block < 1
        ):
            raise ConfigError(f"max_slots_per_block must be a positive integer, got {max_slots_per_block!r}")
        if self._file.closed:
            raise LogError(f"{self.path} is closed")
        if self.fast_path:
            return self._fast_blocks(max_slots_per_block)
        return self._general_blocks(max_slots_per_block or DEFAULT_BLOCK_SLOTS)

    def _general_blocks(self, size: int) -> Iterator[Block]:
        assert self._part is not None
        # The reader keeps the decoded log: every block gets copies, so reading it again is safe.
        asm = _Assembler(self.path, self.d, self.q, self.has_noise, size, copy=True)
        yield from asm.add(self._part)
        yield from asm.finish()

    def _fast_blocks(self, size: int | None) -> Iterator[Block]:
        asm = _Assembler(self.path, self.d, self.q, self.has_noise, size)
        chunks = iter(self._chunks)
        pool = ThreadPoolExecutor(max_workers=_WORKERS, thread_name_prefix="aoi-trace-read")
        futures: deque[Future[dict[str, Columns]]] = deque()

        def submit() -> None:
            chunk = next(chunks, None)
            if chunk is not None:
                futures.append(pool.submit(self._load_part, chunk))

        try:
            # A few chunks in flight: the workers decompress ahead while blocks are consumed.
            for _ in range(_WORKERS + 1):
                submit()
            while futures:
                part = futures.popleft().result()
                submit()
                yield from asm.add(part)
            yield from asm.finish()
        finally:
            for fut in futures:
                fut.cancel()
            pool.shutdown(wait=True, cancel_futures=True)

    def to_pandas(self) -> dict[str, pandas.DataFrame]:
        """The whole log as three DataFrames (it must fit in memory).

        Returns
        -------
        dict
            ``"slots"``: slot, x_0.., u_0.., x_hat_0.., aoi and w_0.. (when recorded);
            ``"samples"``: packet, slot, wait, prev_transmission;
            ``"departures"``: packet, generated_slot, slot, transmission.

        Raises
        ------
        LogError
            pandas is not installed, or the log cannot be read.
        """
        try:
            import pandas as pd
        except ImportError:
            raise LogError("to_pandas needs pandas (pip install pandas)") from None
        blocks = list(self.blocks())

        def column(get: Callable[[Block], NDArray[Any]], empty: NDArray[Any]) -> NDArray[Any]:
            return np.concatenate([get(b) for b in blocks]) if blocks else empty

        no_ints = np.zeros(0, dtype=np.int64)
        per_slot: dict[str, NDArray[Any]] = {"slot": column(attrgetter("slot"), no_ints)}
        vectors = [("x", self.d), ("u", self.q), ("x_hat", self.d)] + ([("w", self.d)] if self.has_noise else [])
        for name, width in vectors:
            values = column(attrgetter(name), np.zeros((0, width)))
            per_slot.update({f"{name}_{j}": values[:, j] for j in range(width)})
            if name == "x_hat":
                per_slot["aoi"] = column(attrgetter("aoi"), no_ints)

        def table(attr: str, names: tuple[str, ...]) -> pandas.DataFrame:
            return pd.DataFrame({n: column(attrgetter(f"{attr}.{n}"), no_ints) for n in names})

        return {
            "slots": pd.DataFrame(per_slot),
            "samples": table("samples", _EVENT_FIELDS[sc.TOPIC_SAMPLE]),
            "departures": table("departures", _EVENT_FIELDS[sc.TOPIC_DEPARTURE]),
        }

    def close(self) -> None:
        """Close the file (blocks can no longer be read)."""
        self._file.close()

    def __enter__(self) -> LogReader:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


def _concat_columns(parts: list[Columns]) -> Columns:
    if len(parts) == 1:
        return parts[0]
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def open_log(path: str | os.PathLike[str], *, validate_crc: bool = True, fast: bool = True) -> LogReader:
    """Open an MCAP log that follows the topic contract (docs/log-format.md).

    Parameters
    ----------
    path : str or os.PathLike
        The log.
    validate_crc : bool
        Check every chunk against its stored CRC (a mismatch is a LogError naming the chunk).
    fast : bool
        Use the recorder-format fast path when the log allows it; False forces the general
        path (for tests and benchmarks).

    Returns
    -------
    LogReader
        A context manager; its ``blocks()`` yields the log's slots.

    Raises
    ------
    LogError
        The file is not a readable MCAP log following the topic contract.
    """
    return LogReader(path, validate_crc=validate_crc, fast=fast)


__all__ = ["DEFAULT_BLOCK_SLOTS", "MAGIC", "RECORDER_LIBRARY_PREFIX", "LogReader", "open_log"]
