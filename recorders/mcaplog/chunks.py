"""Record ⇄ read: one MCAP chunk — compressed for the file, loaded back, its indexes and message headers.

:func:`compress_chunk` is the recorder's one compression step and :func:`decompress_chunk` the one
decompression step of every reader of chunks (the reader, ``info``, ``--check``, ``recover``); both
run in worker threads (zstandard, lz4 and zlib release the GIL). :func:`load_chunk` reads a chunk,
decompresses it bounded by its stated size, checks the size and (when asked) the CRC.

A chunk's Message records are :class:`Messages`: their headers gathered with numpy from the
message indexes when these tile the records exactly (the recorder's chunks), else found by
walking the records.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from dataclasses import dataclass, field

import lz4.frame
import numpy as np
import zstandard
from mcap.opcode import Opcode
from numpy.typing import NDArray

from aoi_trace.errors import LogError

from .compression import COMPRESSIONS, ZSTD_LEVEL, ZSTD_LEVELS, Compression, parse_compression
from .records import MESSAGE_HEADER, MESSAGE_HEADER_SIZE, MESSAGE_MIN_BODY, RECORD_HEADER_SIZE, record_view
from .walk import ChunkInfo, LogFile, Scan, crc32, walk_records

#: The Chunk record's compression field for each choice ("" is uncompressed).
CHUNK_COMPRESSION_NAME: dict[str, str] = {"zstd": "zstd", "lz4": "lz4", "none": ""}

_LOOSE_BATCH = 1 << 16  # messages outside chunks per records buffer

_local = threading.local()


def _zstd_compressor(level: int) -> zstandard.ZstdCompressor:
    """This thread's compressor at ``level``: a context is not thread-safe, and reusing it saves time.

    Its output depends on the data and the level only, so chunks compressed on any thread of a
    pool are the bytes one thread would write.
    """
    contexts: dict[int, zstandard.ZstdCompressor] | None = getattr(_local, "zstd_contexts", None)
    if contexts is None:
        contexts = _local.zstd_contexts = {}
    cctx = contexts.get(level)
    if cctx is None:
        cctx = contexts[level] = zstandard.ZstdCompressor(level=level)
    return cctx


def compress_chunk(data: NDArray[np.uint8], compression: Compression, level: int = ZSTD_LEVEL) -> tuple[bytes, int]:
    """A chunk's compressed records and the CRC of the uncompressed ones (runs on a pool of threads).

    zstandard, lz4 and zlib release the GIL here, so chunks compress on every core while the
    caller encodes the next ones.
    """
    view = data.data  # the records as a buffer, no copy
    crc = crc32(view)
    if compression == "zstd":
        return _zstd_compressor(level).compress(view), crc
    if compression == "lz4":
        return lz4.frame.compress(view), crc
    return data.tobytes(), crc


def _zstd() -> zstandard.ZstdDecompressor:
    """This thread's decompressor: a context is not thread-safe, and reusing it saves time."""
    dctx: zstandard.ZstdDecompressor | None = getattr(_local, "zstd", None)
    if dctx is None:
        dctx = _local.zstd = zstandard.ZstdDecompressor()
    return dctx


def decompress_chunk(data: bytes, compression: str, size: int) -> bytes:
    """A chunk's records from its compressed bytes, at most ``size`` of them (its stated size).

    Raises zstandard's, lz4's (RuntimeError) or a ValueError for damaged data; ``compression``
    must be one of zstd, lz4 or "" (checked by :func:`load_chunk`).
    """
    out: bytes
    if compression == "zstd":
        out = _zstd().decompress(data, max_output_size=size)
    elif compression == "lz4":
        out = lz4.frame.LZ4FrameDecompressor().decompress(data, max_length=size)
    else:
        out = data
    return out


def load_chunk(f: LogFile, chunk: ChunkInfo, validate_crc: bool) -> bytes:
    """A chunk's records: read, decompressed and (when asked) checked against the stored CRC."""
    if chunk.compression not in ("zstd", "lz4", ""):
        raise LogError(
            f"{f.path}: {chunk.describe()} uses the compression {chunk.compression!r}; "
            "the reader supports zstd, lz4 and none"
        )
    data = f.read(chunk.data_offset, chunk.data_length)
    size = chunk.uncompressed_size
    try:
        out = decompress_chunk(data, chunk.compression, size)
    except (zstandard.ZstdError, RuntimeError, ValueError, MemoryError) as exc:
        raise LogError(f"{f.path}: {chunk.describe()} cannot be decompressed ({chunk.compression}: {exc})") from None
    if len(out) != size:
        raise LogError(f"{f.path}: {chunk.describe()} decompresses to {len(out)} bytes, but its header says {size}")
    if validate_crc:
        bad = crc_mismatch(chunk, out)
        if bad is not None:
            raise LogError(
                f"{f.path}: {chunk.describe()} fails its CRC check (stored {bad[0]:#010x}, computed "
                f"{bad[1]:#010x}); the file is damaged (aoi-trace recover keeps the chunks before it; --no-crc or "
                "validate_crc=False reads it anyway)"
            )
    return out


def load_chunk_into(f: LogFile, chunk: ChunkInfo, validate_crc: bool, out: memoryview) -> bool:
    """A chunk's records written into ``out`` (at least its stated size): True when they pass every
    check of :func:`load_chunk`, False when one fails (:func:`load_chunk` then says which).

    zstd decompresses straight into ``out`` (the reader's child process: no copy, no new memory
    for each chunk); the other compressions are loaded and copied.
    """
    size = chunk.uncompressed_size
    if chunk.compression != "zstd":
        try:
            records = load_chunk(f, chunk, validate_crc)
        except LogError:
            return False
        out[:size] = records
        return True
    try:
        data = f.read(chunk.data_offset, chunk.data_length)
        target = out[:size]
        done = 0
        with _zstd().stream_reader(data) as reader:
            while done < size:
                n = reader.readinto(target[done:])
                if n == 0:
                    return False  # fewer records than the chunk states
                done += n
            if reader.read(1):
                return False  # more records than the chunk states
    except (LogError, zstandard.ZstdError, ValueError, MemoryError):
        return False
    return not (validate_crc and crc_mismatch(chunk, target) is not None)


def crc_mismatch(chunk: ChunkInfo, records: bytes | memoryview) -> tuple[int, int] | None:
    """(stored, computed) CRC when the chunk's records fail its CRC check; None when they pass (or it has none)."""
    if chunk.crc == 0:
        return None
    actual = crc32(records)
    return None if actual == chunk.crc else (chunk.crc, actual)


def read_index(f: LogFile, chunk: ChunkInfo) -> dict[int, NDArray[np.uint64]]:
    """The chunk's MessageIndex records as (n, 2) arrays of (log_time, offset) pairs per channel."""
    return {
        cid: np.frombuffer(f.read(pos, 16 * count), dtype="<u8").reshape(count, 2)
        for cid, (pos, count) in chunk.message_indexes.items()
    }


def loose_batches(f: LogFile, scan: Scan) -> Iterator[bytes]:
    """Messages outside chunks (an unchunked file), copied into records buffers of bounded size."""
    for start in range(0, len(scan.loose_messages), _LOOSE_BATCH):
        parts = []
        for body, length in scan.loose_messages[start : start + _LOOSE_BATCH]:
            parts.append(f.read(body - RECORD_HEADER_SIZE, RECORD_HEADER_SIZE + length))
        yield b"".join(parts)


# --------------------------------------------------------------------------- messages of a chunk
@dataclass
class Messages:
    """The Message records of one chunk's records, in file order.

    ``offset`` is where each record starts in the records buffer, ``length`` its body length;
    ``others`` lists the records that are not messages (opcode, body offset, body length).
    """

    offset: NDArray[np.int64]
    length: NDArray[np.int64]
    channel: NDArray[np.int64]
    sequence: NDArray[np.int64]
    log_time: NDArray[np.uint64]
    publish_time: NDArray[np.uint64]
    others: list[tuple[int, int, int]] = field(default_factory=list)

    def __len__(self) -> int:
        return int(self.offset.size)

    @staticmethod
    def of(buf: bytes, offset: NDArray[np.int64], others: list[tuple[int, int, int]]) -> Messages:
        head = record_view(np.frombuffer(buf, dtype=np.uint8), MESSAGE_HEADER_SIZE)[offset].view(MESSAGE_HEADER)
        return Messages(
            offset=offset,
            length=head["record_length"].astype(np.int64),
            channel=head["channel_id"].astype(np.int64),
            sequence=head["sequence"].astype(np.int64),
            log_time=head["log_time"].copy(),
            publish_time=head["publish_time"].copy(),
            others=others,
        )

    def channels(self) -> list[int]:
        """The channel ids that have messages here, in increasing order."""
        return [int(c) for c in np.unique(self.channel)]

    def counts(self) -> dict[int, int]:
        """Messages per channel id."""
        ids, n = np.unique(self.channel, return_counts=True)
        return {int(c): int(k) for c, k in zip(ids, n, strict=True)}

    def payloads(self, buf: bytes, select: NDArray[np.bool_]) -> list[bytes]:
        """The payloads of the selected messages, in file order."""
        off = self.offset[select]
        start = (off + MESSAGE_HEADER_SIZE).tolist()
        end = (off + RECORD_HEADER_SIZE + self.length[select]).tolist()
        return list(map(buf.__getitem__, map(slice, start, end)))

    def index_pairs(self) -> dict[int, NDArray[np.uint64]]:
        """The (log_time, offset) pairs of a MessageIndex per channel, in file order."""
        out = {}
        for cid in self.channels():
            sel = self.channel == cid
            pairs = np.empty((int(sel.sum()), 2), dtype=np.uint64)
            pairs[:, 0] = self.log_time[sel]
            pairs[:, 1] = self.offset[sel]
            out[cid] = pairs
        return out


def messages_of(buf: bytes, index: dict[int, NDArray[np.uint64]] | None, where: str) -> Messages:
    """The Message records of a chunk's records.

    When the message indexes account for every byte of the records (the recorder's chunks), the
    headers are gathered with numpy from the indexed offsets, after checking that the indexed
    records tile the buffer exactly; otherwise the records are walked one by one.

    Raises
    ------
    LogError
        A record runs past the end of the records or a Message is shorter than its header.
    """
    n = len(buf)
    if index:
        offsets = np.sort(np.concatenate([p[:, 1] for p in index.values()]).astype(np.int64))
        if offsets.size and offsets[0] == 0 and int(offsets[-1]) <= n - MESSAGE_HEADER_SIZE:
            msgs = Messages.of(buf, offsets, [])
            ends = msgs.offset + RECORD_HEADER_SIZE + msgs.length
            if (
                bool(np.all(np.frombuffer(buf, dtype=np.uint8)[offsets] == Opcode.MESSAGE))
                and bool(np.all(msgs.length >= MESSAGE_MIN_BODY))
                and bool(np.all(ends[:-1] == offsets[1:]))
                and int(ends[-1]) == n
            ):
                return msgs
    return walk_messages(buf, where)


def walk_messages(buf: bytes, where: str) -> Messages:
    """The Message records of a records buffer, found by walking every record."""
    offsets: list[int] = []
    others: list[tuple[int, int, int]] = []
    for opcode, body, length in walk_records(buf, where):
        if opcode == Opcode.MESSAGE:
            if length < MESSAGE_MIN_BODY:
                raise LogError(
                    f"{where} holds a Message record at byte {body - RECORD_HEADER_SIZE} shorter than its header"
                )
            offsets.append(body - RECORD_HEADER_SIZE)
        else:
            others.append((opcode, body, length))
    return Messages.of(buf, np.asarray(offsets, dtype=np.int64), others)


def index_mismatch(index: dict[int, NDArray[np.uint64]], msgs: Messages) -> str | None:
    """Why a chunk's message indexes do not describe its messages exactly, or None."""
    actual = msgs.index_pairs()
    empty = np.zeros((0, 2), dtype=np.uint64)
    for cid in sorted(set(index) | set(actual)):
        listed = index.get(cid, empty)
        held = actual.get(cid, empty)
        if len(listed) != len(held):
            return f"the index of channel {cid} lists {len(listed)} messages, the chunk holds {len(held)} on it"
        order = np.argsort(listed[:, 1], kind="stable")
        if not np.array_equal(listed[order, 1], held[:, 1]):
            return f"the index of channel {cid} points at offsets that are not its messages"
        if not np.array_equal(listed[order, 0], held[:, 0]):
            return f"the index of channel {cid} gives log times that differ from its messages'"
    return None


__all__ = [
    "CHUNK_COMPRESSION_NAME",
    "COMPRESSIONS",
    "ZSTD_LEVEL",
    "ZSTD_LEVELS",
    "Compression",
    "Messages",
    "compress_chunk",
    "crc32",
    "crc_mismatch",
    "decompress_chunk",
    "index_mismatch",
    "load_chunk",
    "load_chunk_into",
    "loose_batches",
    "messages_of",
    "parse_compression",
    "read_index",
    "walk_messages",
]
