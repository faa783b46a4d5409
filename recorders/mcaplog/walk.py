"""MCAP → read: one walk over a log's records, shared by the reader, ``info``, ``--check`` and ``recover``.

:func:`scan_file` walks the file's records from the start, reading record headers (and the small
records' bodies) but no chunk data, and says where everything is: the schemas, channels,
metadata, chunks with their message indexes, messages outside chunks, the summary's records.
:func:`walk_records` walks the records of one chunk, in memory.

The walk is written here rather than taken from ``mcap.stream_reader``, because a crash-truncated
file must be recovered up to its last complete chunk, a damaged chunk must be named by index and
offset, and no length field may be trusted before it is checked against the file size (so a
corrupt length never becomes a MemoryError); the records themselves are parsed by the ``mcap``
package's classes (:mod:`.records`).
"""

from __future__ import annotations

import os
import struct
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

from isal import isal_zlib
from mcap.opcode import Opcode
from mcap.records import Channel, DataEnd, Header, Schema

from aoi_trace.errors import LogError

from . import schema as sc
from .records import (
    FOOTER_RECORD_SIZE,
    MAGIC,
    MESSAGE_MIN_BODY,
    RECORD_HEADER_SIZE,
    Malformed,
    RecordBody,
    message_index_head,
    metadata_name,
    opcode_name,
    parse,
    parse_channel,
    parse_metadata,
    read_chunk_header,
)

#: ``progress(done_bytes, total_bytes)``, called as a walk over the chunks goes on.
Progress = Callable[[int, int], None]

_MAX_UNCOMPRESSED_CHUNK = 1 << 32  # a larger claimed size is corruption, not data
_PREAD: Callable[[int, int, int], bytes] | None = getattr(os, "pread", None)
_CRC_READ = 8 << 20

# CRC-32 (zlib's polynomial, as MCAP's CRCs are) by ISA-L: several times zlib's speed, which matters
# on every CRC-checked read of a long log (docs/performance.md §The MCAP log).
crc32 = isal_zlib.crc32
_HEAD = struct.Struct("<BQ")


class LogFile:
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

    def crc(self, start: int, end: int) -> int:
        """The CRC-32 of bytes start .. end - 1, read in pieces of bounded size."""
        crc = 0
        for pos in range(start, end, _CRC_READ):
            crc = crc32(self.read(pos, min(_CRC_READ, end - pos)), crc)
        return crc

    def close(self) -> None:
        fh, self._fh = self._fh, None
        if fh is not None:
            fh.close()

    def __del__(self) -> None:
        self.close()


@dataclass
class ChunkInfo:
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
class Scan:
    """What one pass over the file's records found."""

    library: str = ""
    profile: str = ""
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    config_raw: dict[str, str] | None = None
    chunks: list[ChunkInfo] = field(default_factory=list)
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

    def register(self, opcode: int, body: bytes | memoryview) -> None:
        """Add a Schema or Channel record found in a chunk (the first of each id counts; schema 0 is none)."""
        if opcode == Opcode.CHANNEL:
            c = parse_channel(body)
            self.channels.setdefault(c.id, c)
        elif opcode == Opcode.SCHEMA:
            s: Schema = parse(Schema.read, body)
            if s.id:
                self.schemas.setdefault(s.id, s)

    def contract_channels(self) -> dict[int, str]:
        """Channel id -> topic, of the channels on a contract topic (a loop's too, in a network log)."""
        return {cid: c.topic for cid, c in self.channels.items() if sc.is_contract_topic(c.topic)}

    def claims_aoi_trace(self) -> bool:
        """Whether the file says it is an aoi-trace log, whose topic contract then applies: it has the
        ``aoi_trace.config`` metadata, aoi-trace's library string, or a channel on a contract topic.
        Any other MCAP file (a ROS 2 bag, a Foxglove recording) is described and checked as MCAP only."""
        return self.config_raw is not None or self.library.startswith("aoi-trace/") or bool(self.contract_channels())

    def torn_index(self, chunk: ChunkInfo) -> bool:
        """Whether the file is cut inside the message indexes of this, its last, chunk."""
        return self.truncated and chunk is self.chunks[-1] and chunk.index_end == self.stop_offset


def has_footer(f: LogFile) -> bool:
    """Whether the file ends with a Footer record and the closing magic (a finished file)."""
    if f.size < 8 + FOOTER_RECORD_SIZE + 8:
        return False
    tail = f.read(f.size - 8 - FOOTER_RECORD_SIZE, FOOTER_RECORD_SIZE + 8)
    opcode, length = _HEAD.unpack_from(tail)
    return tail[-8:] == MAGIC and opcode == Opcode.FOOTER and length == 20


def scan_file(f: LogFile, *, strict: bool = True) -> Scan:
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
    out = Scan(truncated=not has_footer(f))
    _walk(f, out, 8, False, strict)
    return out


def resume_scan(f: LogFile, out: Scan) -> int:
    """Walk on from where the walk of a file that was still being written stopped, over what ``f`` now holds.

    ``out`` is the :class:`Scan` of the same file opened before (its walk stopped at
    ``out.stop_offset``, the end of its last complete record); the chunks and messages outside
    chunks found after it are appended to it, as a walk of the whole file would have found them.
    Gives the offset the walk went on from (the bytes before it are not read again).
    """
    pos = out.stop_offset
    out.truncated = not has_footer(f)
    after_chunk = bool(out.chunks) and out.chunks[-1].index_end == pos  # its indexes may follow
    _walk(f, out, pos, after_chunk, True)
    return pos


class _IndexRun:
    """Reads of the record headers and MessageIndex heads after a chunk, from windows of the file.

    A chunk is followed by one MessageIndex record per channel; reading each one's few head bytes
    by itself costs a system call per channel per chunk. After a chunk, reads come from a window
    of the file that doubles (from :data:`_RUN_WINDOW` to :data:`_RUN_WINDOW_MAX`) as long as the
    run of records goes on; elsewhere, plain reads. After a record longer than :data:`_RUN_WINDOW`
    (a single loop's index of a chunk's thousands of messages), the next head is read by itself:
    a window would read the long record's (log_time, offset) pairs only to skip them.
    """

    def __init__(self, f: LogFile) -> None:
        self._f = f
        self._start = 0
        self._data = b""
        self._window = _RUN_WINDOW

    def read(self, offset: int, length: int, in_run: bool) -> bytes:
        at = offset - self._start
        if 0 <= at and at + length <= len(self._data):
            return self._data[at : at + length]
        if not in_run:
            self._window = _RUN_WINDOW
            return self._f.read(offset, length)
        size = min(max(self._window, length), self._f.size - offset)
        if size < length:
            return self._f.read(offset, length)  # runs past the end: the file's own sentence
        self._start, self._data = offset, self._f.read(offset, size)
        self._window = min(2 * self._window, _RUN_WINDOW_MAX)
        return self._data[:length]

    def passed(self, length: int) -> None:
        """The walk skips a record of ``length`` bytes after its head: past a long one, no window."""
        if length > _RUN_WINDOW:
            self._window = 0
        elif self._window == 0:
            self._window = _RUN_WINDOW


_RUN_WINDOW = 1 << 16
_RUN_WINDOW_MAX = 1 << 22


def _index_run(f: LogFile, run: _IndexRun, chunk: ChunkInfo, pos: int) -> int:
    """Take the well-formed MessageIndex records from ``pos`` on into the chunk's indexes, as the walk
    would, one :data:`_INDEX_HEAD` unpacked each; the offset of the first other record (or of a
    malformed one, the walk's to judge)."""
    while pos + _INDEX_HEAD.size <= f.size:
        opcode, length, cid, nbytes = _INDEX_HEAD.unpack(run.read(pos, _INDEX_HEAD.size, True))
        body = pos + RECORD_HEADER_SIZE
        if opcode != Opcode.MESSAGE_INDEX or length > f.size - body or nbytes % 16 or 6 + nbytes > length:
            break
        chunk.message_indexes[cid] = (body + 6, nbytes // 16)
        chunk.index_end = body + length
        pos = body + length
        run.passed(length)
    return pos


_INDEX_HEAD = struct.Struct("<BQHI")  # a MessageIndex record's opcode, body length, channel id, pairs' bytes


def _walk(f: LogFile, out: Scan, pos: int, after_chunk: bool, strict: bool) -> None:
    """The walk from byte ``pos`` (``after_chunk``: a MessageIndex there belongs to the last chunk)."""
    path = f.path
    run = _IndexRun(f)

    def stop(reason: str) -> None:
        if strict and not out.truncated:
            raise LogError(f"{path} is damaged: {reason}")
        out.stop_offset, out.stop_reason = pos, reason

    while True:
        if after_chunk and out.chunks and not out.data_end:
            pos = _index_run(f, run, out.chunks[-1], pos)
        if pos + RECORD_HEADER_SIZE > f.size:
            if pos == f.size:
                stop(f"it ends at byte {f.size}, after a whole record")
            else:
                stop(f"it ends at byte {f.size}, inside the record header at byte {pos}")
            break
        opcode, length = _HEAD.unpack(run.read(pos, RECORD_HEADER_SIZE, after_chunk))
        body = pos + RECORD_HEADER_SIZE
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
                header: Header = parse(Header.read, f.read(body, length))
                out.profile, out.library = header.profile, header.library
            elif opcode == Opcode.FOOTER:
                out.footer_offset = pos
                break
            elif opcode == Opcode.DATA_END:
                out.data_end = True
                out.data_end_offset = pos
                if length >= 4:
                    data_end: DataEnd = parse(DataEnd.read, f.read(body, 4))
                    out.data_end_crc = data_end.data_section_crc
            elif opcode == Opcode.SCHEMA:
                s: Schema = parse(Schema.read, f.read(body, length))
                if s.id != 0:
                    out.schemas.setdefault(s.id, s)  # the summary repeats the data section's records
            elif opcode == Opcode.CHANNEL:
                c = parse_channel(f.read(body, length))
                out.channels.setdefault(c.id, c)
            elif opcode == Opcode.CHUNK:
                out.chunks.append(_chunk_info(f, len(out.chunks), pos, body, length))
            elif opcode == Opcode.MESSAGE_INDEX:
                if after_chunk:
                    cid, count = message_index_head(RecordBody(run.read(body, min(length, 6), True)), length)
                    out.chunks[-1].message_indexes[cid] = (body + 6, count)
                    out.chunks[-1].index_end = body + length
            elif opcode == Opcode.MESSAGE:
                if length < MESSAGE_MIN_BODY:
                    raise Malformed("a Message record is shorter than its header")
                out.loose_messages.append((body, length))
            elif opcode == Opcode.ATTACHMENT:
                out.attachments += 1
            elif opcode == Opcode.METADATA:
                _metadata(out, pos, f.read(body, length))
        except Malformed as exc:
            stop(f"the {opcode_name(opcode)} record at byte {pos} is malformed ({exc})")
            break
        if opcode == Opcode.CHUNK:
            after_chunk = True
        elif opcode != Opcode.MESSAGE_INDEX:
            after_chunk = False
        pos = body + length


def _metadata(out: Scan, pos: int, body: bytes) -> None:
    name = metadata_name(body)
    try:
        values: dict[str, str] | None = parse_metadata(body).metadata
    except Malformed:
        if name == sc.CONFIG_METADATA_NAME:
            raise
        values = None  # another tool's metadata: not ours to judge here
    out.metadata.append((pos, RECORD_HEADER_SIZE + len(body), name, values))
    if name == sc.CONFIG_METADATA_NAME:
        if out.config_raw is None:
            out.config_raw = values
        else:
            out.notes.append(f"the log has more than one {name} metadata record; the first is used")


def _looks_like(head: bytes) -> str:
    """What a file that is not MCAP seems to be, for the error sentence ("" when unknown)."""
    if head.startswith(b"RRF"):
        return "; it is a Rerun recording (.rrd), which `rerun` opens, not an MCAP log"
    stripped = head.lstrip()
    if stripped[:1] in (b"{", b"["):
        return "; it looks like JSON text"
    if head and not head.strip(b"\x00"):
        return "; the file starts with zero bytes"
    if head.startswith(b"SQLite f"):
        return "; it is an SQLite database (a rosbag2 .db3 bag, which `aoi-trace age`, `info` and `view --age` read)"
    if head.startswith(b"#ROSBAG"):
        return "; it is a ROS 1 bag, which `aoi-trace age`, `info` and `view --age` read"
    return ""


def _chunk_info(f: LogFile, number: int, pos: int, body: int, length: int) -> ChunkInfo:
    # Fixed fields (40 bytes with an empty compression name), then the compressed records.
    h = read_chunk_header(RecordBody(f.read(body, min(length, 64))), length, lambda n: f.read(body, n))
    data_offset = body + h.data_start
    if h.data_length > body + length - data_offset:
        raise Malformed(f"its records claim {h.data_length} bytes, more than the record holds")
    if h.uncompressed_size > _MAX_UNCOMPRESSED_CHUNK:
        raise Malformed(f"it claims an absurd uncompressed size of {h.uncompressed_size} bytes")
    end = body + length
    return ChunkInfo(
        number, pos, h.message_start_time, h.message_end_time, h.compression, h.uncompressed_size,
        h.uncompressed_crc, data_offset, h.data_length, record_end=end, index_end=end,
    )  # fmt: skip


def walk_records(buf: bytes, where: str) -> Iterator[tuple[int, int, int]]:
    """(opcode, body offset, body length) of every record in a chunk's records."""
    pos, n = 0, len(buf)
    unpack = _HEAD.unpack_from
    while pos < n:
        if pos + RECORD_HEADER_SIZE > n:
            raise LogError(f"{where} ends inside a record header at byte {pos} of its records")
        opcode, length = unpack(buf, pos)
        body = pos + RECORD_HEADER_SIZE
        if length > n - body:
            raise LogError(f"{where} holds a record at byte {pos} claiming {length} bytes, past the chunk's end")
        yield opcode, body, length
        pos = body + length


# --------------------------------------------------------------------------- wording, for info --check and recover
def about_the_log(exc: Exception, path: Path) -> str:
    """A reader error as a sentence about "the log" rather than about its path."""
    text = str(exc)
    if text.startswith(f"{path} does not follow the topic contract: "):
        return text.split(": ", 1)[1]  # the check says "the topic contract:" itself
    if text.startswith(f"{path}: "):
        return text[len(str(path)) + 2 :]
    if text.startswith(f"{path} "):
        return "the log " + text[len(str(path)) + 1 :]
    return text


def plural(n: int, word: str) -> str:
    return f"{n:,} {word}" if n == 1 else f"{n:,} {word}s"


__all__ = [
    "ChunkInfo",
    "LogFile",
    "Progress",
    "Scan",
    "about_the_log",
    "has_footer",
    "plural",
    "scan_file",
    "walk_records",
]
