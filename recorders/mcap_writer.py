"""The MCAP recorder: blocks of slots in, one MCAP file out (docs/log-format.md).

The bulk path works on whole arrays. Every message of a channel has the same length for given
``d`` and ``q`` (see :func:`aoi_trace.recorders.schema.payload_layout`), so the messages of a
channel, MCAP Message record header included, are one structured numpy array filled column by
column. Their byte offsets inside a chunk follow from per-slot sizes by a cumulative sum, and one
fancy-indexed assignment scatters them into the chunk's records buffer, interleaved in
(log_time, topic order). Message indexes are numpy (log_time, offset) pairs. Everything that is
not per message (header, schemas, channels, metadata, chunk and summary records) goes through
the ``mcap`` package's record classes and ``RecordBuilder``.

A finished chunk is compressed (zstandard / lz4.frame, as the ``mcap`` Writer does) in one
worker thread while the caller goes on; this thread writes chunks in order, so output bytes do
not depend on timing and write errors surface from :meth:`McapRecorder.write`. At most one
finished chunk waits for the file at any time; each one is handed to the OS as it is written.

File layout: magic, Header, Schemas, Channels, the ``aoi_trace.config`` Metadata, then Chunks,
each followed by its MessageIndex records, then DataEnd (with the data-section CRC), the summary
(Schemas, Channels, Statistics, ChunkIndexes, MetadataIndex, SummaryOffsets), Footer (with the
summary CRC) and magic. Schemas and channels sit in the data section before the first chunk, so
streaming readers meet them before any message, and again in the summary for indexed readers.
"""

from __future__ import annotations

import json
import os
import zlib
from collections import deque
from collections.abc import Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Literal, get_args

import lz4.frame
import numpy as np
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.writer import MCAP0_MAGIC
from numpy.typing import NDArray

import aoi_trace
from aoi_trace.block import Block
from aoi_trace.errors import ConfigError, RecordError

from . import schema as sc

Compression = Literal["zstd", "lz4", "none"]
_COMPRESSIONS: tuple[str, ...] = get_args(Compression)
_CHUNK_COMPRESSION_NAME = {"zstd": "zstd", "lz4": "lz4", "none": ""}
_ZSTD_LEVEL = 3  # zstandard's default, the level mcap's Writer gets from zstandard.compress

PROFILE = ""
LIBRARY = f"aoi-trace/{aoi_trace.__version__}"

# The MCAP Message record header: opcode, record length, channel_id, sequence, log_time,
# publish_time (MCAP spec, little endian, no padding).
_MESSAGE_HEADER: list[tuple[str, str]] = [
    ("_op", "u1"),
    ("_record_length", "<u8"),
    ("_channel_id", "<u2"),
    ("_sequence", "<u4"),
    ("_log_time", "<u8"),
    ("_publish_time", "<u8"),
]
_MESSAGE_HEADER_SIZE = 31
_UINT64_LIMIT = 1 << 64


@dataclass(frozen=True)
class _Layout:
    """One channel's message record layout: dtype and constant bytes."""

    channel_id: int
    dtype: np.dtype
    template: NDArray[np.uint8]

    @property
    def size(self) -> int:
        return int(self.dtype.itemsize)


def _layout(topic: str, channel_id: int, d: int, q: int) -> _Layout:
    payload_dtype, payload_template = sc.payload_layout(topic, d, q)
    names = [n for n, _ in _MESSAGE_HEADER] + list(payload_dtype.names or ())
    formats: list[object] = [f for _, f in _MESSAGE_HEADER]
    formats += [payload_dtype.fields[n][0] for n in payload_dtype.names or ()]
    dtype = np.dtype({"names": names, "formats": formats})
    size = dtype.itemsize
    assert size == _MESSAGE_HEADER_SIZE + payload_dtype.itemsize
    head = np.zeros(1, dtype=np.dtype(_MESSAGE_HEADER))
    head["_op"] = Opcode.MESSAGE
    head["_record_length"] = size - 9  # everything after opcode and length
    head["_channel_id"] = channel_id
    template = np.concatenate([head.view(np.uint8), payload_template])
    return _Layout(channel_id, dtype, template)


def _records(layout: _Layout, n: int) -> NDArray[np.void]:
    """n message records holding the layout's constant bytes, ready for their value columns."""
    out = np.empty(n, dtype=layout.dtype)
    out.view(np.uint8).reshape(n, layout.size)[...] = layout.template
    return out


def _scatter(buf: NDArray[np.uint8], offsets: NDArray[np.int64], recs: NDArray[np.void]) -> None:
    """Copy records of one length into buf at the given byte offsets, with one numpy call.

    A view of buf whose items are record-sized and start at every byte (stride 1) turns the
    scatter into one fancy-indexed assignment of opaque items, which numpy copies item by item
    without per-byte index arrays.
    """
    if offsets.size == 0:
        return
    size = recs.dtype.itemsize
    void = np.dtype((np.void, size))
    starts = np.ndarray(shape=(buf.size - size + 1,), dtype=void, buffer=buf, strides=(1,))
    starts[offsets] = recs.view(void)


def _message_index_record(builder: RecordBuilder, channel_id: int, pairs: NDArray) -> None:
    """Append a MessageIndex record whose (log_time, offset) pairs come from a numpy array."""
    builder.start_record(Opcode.MESSAGE_INDEX)
    builder.write2(channel_id)
    builder.write4(pairs.nbytes)
    builder.write(np.ascontiguousarray(pairs, dtype="<u8").tobytes())
    builder.finish_record()


def _pack(data: NDArray[np.uint8], compression: Compression, zstd: zstandard.ZstdCompressor) -> tuple[bytes, int]:
    """A chunk's compressed records and the CRC of the uncompressed ones (worker thread).

    zstandard, lz4 and zlib release the GIL here, so this overlaps the caller's next block.
    """
    crc = zlib.crc32(data)
    if compression == "zstd":
        return zstd.compress(data), crc
    if compression == "lz4":
        return lz4.frame.compress(data), crc
    return data.tobytes(), crc


@dataclass
class _Segment:
    """Encoded messages of a contiguous slot range: a chunk, or a part of one.

    ``index`` maps channel id to (log_time, offset-in-buf) pairs, for channels with messages.
    """

    buf: NDArray[np.uint8]
    index: dict[int, NDArray[np.uint64]]
    first_slot: int
    end_slot: int

    @staticmethod
    def join(a: _Segment, b: _Segment) -> _Segment:
        index: dict[int, NDArray[np.uint64]] = {}
        shift = np.uint64(a.buf.size)
        for cid in sorted(a.index.keys() | b.index.keys()):
            parts = []
            if cid in a.index:
                parts.append(a.index[cid])
            if cid in b.index:
                moved = b.index[cid].copy()
                moved[:, 1] += shift
                parts.append(moved)
            index[cid] = np.concatenate(parts) if len(parts) > 1 else parts[0]
        return _Segment(np.concatenate([a.buf, b.buf]), index, a.first_slot, b.end_slot)


def check_log_time(slots: int, slot_ns: int, *, context: str = "", hint: str = "") -> None:
    """Refuse slots 0 .. slots - 1 of ``slot_ns`` ns whose end is past the largest MCAP log time (u64 ns)."""
    if slots * slot_ns >= _UINT64_LIMIT:
        raise ConfigError(
            f"{context}{slots:,} slots of {slot_ns:,} ns end past the largest MCAP log time "
            f"(2^64 ns, about 584 years){hint}"
        )


def check_output_path(out: Path, *, force: bool, example: str) -> None:
    """Refuse, in one sentence, an output path that names no file or a directory, lies in a missing
    directory, or exists (unless ``force``). ``example`` is a file name the sentence can suggest."""
    if out.name in ("", ".", ".."):
        raise RecordError(f"the output {str(out)!r} names no file; give a path such as {example}")
    try:
        if out.is_dir():
            raise RecordError(f"the output {out} is a directory; give a file path such as {out / example}")
        if not out.parent.is_dir():
            raise RecordError(f"the output directory {str(out.parent)!r} does not exist")
        if out.exists() and not force:
            raise RecordError(f"{out} already exists; use --force to overwrite it")
    except RecordError:
        raise
    except OSError as exc:  # a name too long, a component that is a file
        raise RecordError(f"cannot write {out}: {exc.strerror or exc}") from None


def _json_config(config: Mapping[str, object]) -> dict[str, str]:
    def plain(value: object) -> object:
        # Matrices and scalars often arrive as numpy objects; store them as plain JSON.
        if isinstance(value, np.ndarray):
            return value.tolist()
        if isinstance(value, np.generic):
            return value.item()
        raise TypeError(type(value).__name__)

    out: dict[str, str] = {}
    for key, value in config.items():
        if not isinstance(key, str):
            raise ConfigError(f"config keys must be strings, got {key!r}")
        try:
            out[key] = json.dumps(value, default=plain, allow_nan=False, sort_keys=True)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"config value {key!r} cannot be stored as JSON text: {exc}") from None
    return out


class McapRecorder:
    """Write blocks of slots to one MCAP file following the topic contract (docs/log-format.md).

    Parameters
    ----------
    path : str or os.PathLike
        The file to write, exactly this path.
    config : Mapping[str, object]
        Stored as the ``aoi_trace.config`` Metadata record, each value as JSON text.
    d, q : int
        State and control dimensions of every block.
    with_noise : bool
        Record ``/plant/noise`` (blocks must then carry ``w``).
    slot_ns : int
        Nanoseconds per slot: ``log_time = slot * slot_ns``.
    compression : {"zstd", "lz4", "none"}
        Chunk compression.
    chunk_size_bytes : int
        Target uncompressed chunk size; a chunk is closed at the first slot boundary at or past
        it, so every message of a slot is in one chunk.
    overwrite : bool
        Replace an existing file instead of refusing.

    Raises
    ------
    ConfigError
        A parameter or config value is invalid (nothing is created then).
    RecordError
        The file exists (and not overwrite) or cannot be created or written.

    Notes
    -----
    Use as a context manager: on leaving, even through an exception, the file is finished
    validly and keeps every slot written before. The output depends on the inputs only. A hard
    crash loses the chunk being compressed and the one being filled; everything before is in
    the file (without a summary: ``mcap recover`` or a summary-less reader gets it back).
    """

    __slots__ = (
        "_path",
        "_d",
        "_q",
        "_with_noise",
        "_slot_ns",
        "_compression",
        "_chunk_size",
        "_file",
        "_offset",
        "_data_crc",
        "_zstd",
        "_layouts",
        "_channels",
        "_schemas",
        "_metadata_index",
        "_chunk_index_records",
        "_chunk_count",
        "_message_counts",
        "_first_slot",
        "_next_slot",
        "_committed_end_slot",
        "_pending",
        "_pool",
        "_in_flight",
        "_failed",
        "_finished",
    )

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        config: Mapping[str, object],
        d: int,
        q: int,
        with_noise: bool,
        slot_ns: int = sc.DEFAULT_SLOT_NS,
        compression: Compression = "zstd",
        chunk_size_bytes: int = 1 << 20,
        overwrite: bool = False,
    ) -> None:
        for name, value, low in (("d", d, 1), ("q", q, 0), ("slot_ns", slot_ns, 1)):
            if not isinstance(value, int | np.integer) or isinstance(value, bool) or value < low:
                raise ConfigError(f"{name} must be an integer >= {low}, got {value!r}")
        if compression not in _COMPRESSIONS:
            raise ConfigError(f"compression must be one of {', '.join(_COMPRESSIONS)}, got {compression!r}")
        if not isinstance(chunk_size_bytes, int | np.integer) or chunk_size_bytes < 1:
            raise ConfigError(f"chunk_size_bytes must be a positive integer, got {chunk_size_bytes!r}")
        metadata = _json_config(config)

        self._path = Path(path)
        self._d, self._q = int(d), int(q)
        self._with_noise = bool(with_noise)
        self._slot_ns = int(slot_ns)
        self._compression: Compression = compression
        self._chunk_size = int(chunk_size_bytes)
        self._zstd = zstandard.ZstdCompressor(level=_ZSTD_LEVEL)

        topics = [t for t in sc.TOPICS if t != sc.TOPIC_NOISE or self._with_noise]
        self._schemas = [
            Schema(
                id=i,
                name=sc.TOPIC_SCHEMAS[t].schema_name,
                encoding=sc.SCHEMA_ENCODING,
                data=sc.schema_data(t),
            )
            for i, t in enumerate(topics, start=1)
        ]
        self._channels = [
            Channel(id=i, topic=t, message_encoding=sc.MESSAGE_ENCODING, metadata={}, schema_id=i)
            for i, t in enumerate(topics, start=1)
        ]
        self._layouts = {t: _layout(t, i, self._d, self._q) for i, t in enumerate(topics, start=1)}
        self._message_counts = {c.id: 0 for c in self._channels}
        self._chunk_index_records = bytearray()
        self._chunk_count = 0
        self._first_slot: int | None = None
        self._next_slot: int | None = None
        self._committed_end_slot: int | None = None
        self._pending: _Segment | None = None
        self._in_flight: deque[tuple[_Segment, Future[tuple[bytes, int]]]] = deque()
        self._failed = False
        self._finished = False
        self._offset = 0
        self._data_crc = 0

        try:
            # "x": exclusive creation, so an existing file is never truncated by accident.
            self._file = open(self._path, "wb" if overwrite else "xb", buffering=0)
        except FileExistsError:
            raise RecordError(f"{self._path} already exists; refusing to overwrite it") from None
        except OSError as exc:
            raise RecordError(f"cannot create {self._path}: {exc.strerror or exc}") from exc

        builder = RecordBuilder()
        Header(profile=PROFILE, library=LIBRARY).write(builder)
        for s in self._schemas:
            s.write(builder)
        for c in self._channels:
            c.write(builder)
        start = bytes(MCAP0_MAGIC) + builder.end()
        Metadata(name=sc.CONFIG_METADATA_NAME, metadata=metadata).write(builder)
        meta = builder.end()
        self._metadata_index = MetadataIndex(offset=len(start), length=len(meta), name=sc.CONFIG_METADATA_NAME)
        try:
            self._write(start + meta, data_section=True)
        except RecordError:
            self._finished = True
            self._file.close()
            raise
        # One worker compresses chunk k while this thread encodes chunk k+1 and writes chunk
        # k-1: at most one finished chunk is ever waiting to reach the file.
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="aoi-trace-mcap")

    # ----------------------------------------------------------------- read-only attributes
    @property
    def path(self) -> Path:
        return self._path

    @property
    def d(self) -> int:
        return self._d

    @property
    def q(self) -> int:
        return self._q

    @property
    def with_noise(self) -> bool:
        return self._with_noise

    @property
    def slot_ns(self) -> int:
        return self._slot_ns

    @property
    def compression(self) -> Compression:
        return self._compression

    @property
    def chunk_size_bytes(self) -> int:
        return self._chunk_size

    @property
    def slots_written(self) -> int:
        """Slots accepted so far: in the file or in the chunk in progress (finish writes it)."""
        end = self._accepted_end()
        if self._first_slot is None or end is None:
            return 0
        return end - self._first_slot

    @property
    def finished(self) -> bool:
        return self._finished

    # ----------------------------------------------------------------- context manager
    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc is None:
            self.finish()
            return
        # Keep what was recorded before the error, and let the original error propagate.
        try:
            self.finish()
        except RecordError as finish_exc:
            exc.add_note(str(finish_exc))

    # ----------------------------------------------------------------- writing
    def write(self, block: Block) -> None:
        """Append a block: its slots must continue the previous block's.

        Raises
        ------
        ConfigError
            The block does not match d, q, with_noise, or its slots do not continue.
        RecordError
            The file cannot be written, or the recorder is finished or failed before.
        """
        if self._finished:
            raise RecordError(f"{self._path} is already finished; cannot write more slots")
        if self._failed:
            raise RecordError(f"{self._path} failed to write earlier; cannot write more slots")
        n = self._validate(block)
        if n == 0:
            return
        first = int(block.slot[0])
        if self._first_slot is None:
            self._first_slot = first
            self._committed_end_slot = first
        plan = _BlockPlan(block, self._layouts, self._with_noise)
        try:
            start = 0  # first slot (block-relative) not yet in a segment
            while start < n:
                pending_size = self._pending.buf.size if self._pending is not None else 0
                base = int(plan.slot_end[start - 1]) if start else 0
                # Close the chunk at the first slot boundary that reaches the target size.
                target = base + max(self._chunk_size - pending_size, 1)
                stop = int(np.searchsorted(plan.slot_end, target, side="left")) + 1
                segment = plan.encode(start, min(stop, n), self._slot_ns)
                if self._pending is not None:
                    # The segment owns the pending slots from here on, so that an interrupted
                    # chunk write can never leave them to be written a second time.
                    segment, self._pending = _Segment.join(self._pending, segment), None
                if stop > n:
                    self._pending = segment
                    break
                self._queue_chunk(segment)
                start = stop
        finally:
            # Even after an error or interrupt mid-block, the next block must start where the
            # accepted slots (in the file, or pending) end.
            self._next_slot = self._accepted_end()

    def _accepted_end(self) -> int | None:
        if self._pending is not None:
            return self._pending.end_slot
        if self._in_flight:
            return self._in_flight[-1][0].end_slot
        return self._committed_end_slot

    def _validate(self, block: Block) -> int:
        n = len(block)
        d, q = self._d, self._q
        if block.slot.ndim != 1:
            raise ConfigError("block.slot must be one-dimensional")

        def check_shape(name: str, arr: NDArray | None, shape: tuple[int, ...]) -> None:
            if arr is None or arr.shape != shape:
                got = None if arr is None else arr.shape
                raise ConfigError(f"block.{name} must have shape {shape} for d={d}, q={q}, got {got}")

        check_shape("x", block.x, (n, d))
        check_shape("u", block.u, (n, q))
        check_shape("x_hat", block.x_hat, (n, d))
        check_shape("aoi", block.aoi, (n,))
        if self._with_noise:
            if block.w is None:
                raise ConfigError("the recorder was opened with_noise, but block.w is None")
            check_shape("w", block.w, (n, d))
        for table, fields in (
            (block.samples, ("packet", "slot", "wait", "prev_transmission")),
            (block.departures, ("packet", "generated_slot", "slot", "transmission")),
        ):
            m = len(table)
            for f in fields:
                col = getattr(table, f)
                if col.shape != (m,):
                    raise ConfigError(f"event column {f} must have shape ({m},), got {col.shape}")
                if m and int(col.min()) < 0:
                    raise ConfigError(f"event column {f} has a negative value")
        if n == 0:
            if len(block.samples) or len(block.departures):
                raise ConfigError("an empty block cannot hold events")
            return 0
        first, last = int(block.slot[0]), int(block.slot[-1])
        expected = self._next_slot
        if expected is not None and first != expected:
            raise ConfigError(f"block starts at slot {first}, but the previous block ended before slot {expected}")
        if first < 0:
            raise ConfigError(f"slots must be >= 0, got {first}")
        if last - first != n - 1 or (n > 1 and not bool(np.all(np.diff(block.slot) == 1))):
            raise ConfigError(f"block slots {first}..{last} are not contiguous and increasing")
        check_log_time(last + 1, self._slot_ns, context=f"a block ending at slot {last}: ")
        if int(block.aoi.min()) < 0:
            raise ConfigError("block.aoi has a negative value")
        for name, col in (("samples", block.samples.slot), ("departures", block.departures.slot)):
            if col.size == 0:
                continue
            if int(col.min()) < first or int(col.max()) > last:
                raise ConfigError(f"block.{name} has slots outside the block's {first}..{last}")
            if col.size > 1 and not bool(np.all(np.diff(col) >= 0)):
                raise ConfigError(f"block.{name} are not in slot order")
        return n

    def _queue_chunk(self, seg: _Segment) -> None:
        job = self._pool.submit(_pack, seg.buf, self._compression, self._zstd)
        self._in_flight.append((seg, job))
        while len(self._in_flight) > 1:
            self._commit_oldest()

    def _commit_oldest(self) -> None:
        """Write the oldest queued chunk and its message indexes, once it is compressed."""
        seg, job = self._in_flight[0]
        try:
            compressed, crc = job.result()
        except BaseException:
            # An interrupt while waiting leaves the chunk queued (finish writes it); a failed
            # job means that chunk can never be written, so nothing after it may be either.
            if job.done() and not job.cancelled() and job.exception() is not None:
                self._failed = True
                self._in_flight.clear()
                self._pending = None
            raise
        data = seg.buf
        start_time = seg.first_slot * self._slot_ns
        end_time = (seg.end_slot - 1) * self._slot_ns
        chunk = Chunk(
            compression=_CHUNK_COMPRESSION_NAME[self._compression],
            data=compressed,
            message_start_time=start_time,
            message_end_time=end_time,
            uncompressed_crc=crc,
            uncompressed_size=int(data.size),
        )
        builder = RecordBuilder()
        chunk.write(builder)
        chunk_length = builder.count
        offsets: dict[int, int] = {}
        for cid in sorted(seg.index):
            offsets[cid] = self._offset + builder.count
            _message_index_record(builder, cid, seg.index[cid])
        record_bytes = builder.end()
        index = ChunkIndex(
            message_start_time=start_time,
            message_end_time=end_time,
            chunk_start_offset=self._offset,
            chunk_length=chunk_length,
            message_index_offsets=offsets,
            message_index_length=len(record_bytes) - chunk_length,
            compression=chunk.compression,
            compressed_size=len(compressed),
            uncompressed_size=chunk.uncompressed_size,
        )
        index.write(builder)
        index_bytes = builder.end()

        self._write(record_bytes, data_section=True)  # unbuffered: in the OS at once
        # Book-keeping only after the chunk is in the file.
        self._in_flight.popleft()
        self._chunk_index_records += index_bytes
        self._chunk_count += 1
        for cid, pairs in seg.index.items():
            self._message_counts[cid] += int(pairs.shape[0])
        self._committed_end_slot = seg.end_slot

    def finish(self) -> None:
        """Write the chunk in progress, DataEnd, the summary and the footer; close the file.

        Calling it again does nothing. After an earlier write error it drops the chunk that
        failed and still tries to close the file validly with every chunk written before.
        """
        if self._finished:
            return
        self._finished = True
        error: RecordError | None = None
        try:
            if not self._failed:
                try:
                    if self._pending is not None:
                        self._queue_chunk(self._pending)
                        self._pending = None
                    while self._in_flight:
                        self._commit_oldest()
                except RecordError as exc:
                    error = exc  # the chunk that failed is lost; still close the file validly
            self._pending = None
            self._in_flight.clear()
            try:
                self._write_summary()
            except RecordError as exc:
                error = error or exc
        finally:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._file.close()
        if error is not None:
            raise error

    def _write_summary(self) -> None:
        try:
            # Drop any partial record a failed or interrupted write left behind.
            if self._file.tell() != self._offset:
                self._file.truncate(self._offset)
                self._file.seek(self._offset)
        except OSError as exc:
            raise RecordError(f"cannot finish {self._path}: {exc.strerror or exc}; the file has no summary") from exc
        builder = RecordBuilder()
        DataEnd(data_section_crc=self._data_crc).write(builder)
        data_end = builder.end()
        summary_start = self._offset + len(data_end)

        groups: list[tuple[Opcode, bytes]] = []
        for s in self._schemas:
            s.write(builder)
        groups.append((Opcode.SCHEMA, builder.end()))
        for c in self._channels:
            c.write(builder)
        groups.append((Opcode.CHANNEL, builder.end()))
        total = sum(self._message_counts.values())
        if total:
            start_time = (self._first_slot or 0) * self._slot_ns
            end_time = ((self._committed_end_slot or 0) - 1) * self._slot_ns
        else:
            start_time = end_time = 0
        Statistics(
            message_count=total,
            schema_count=len(self._schemas),
            channel_count=len(self._channels),
            attachment_count=0,
            metadata_count=1,
            chunk_count=self._chunk_count,
            message_start_time=start_time,
            message_end_time=end_time,
            channel_message_counts=dict(self._message_counts),
        ).write(builder)
        groups.append((Opcode.STATISTICS, builder.end()))
        if self._chunk_index_records:
            groups.append((Opcode.CHUNK_INDEX, bytes(self._chunk_index_records)))
        self._metadata_index.write(builder)
        groups.append((Opcode.METADATA_INDEX, builder.end()))

        position = summary_start
        for opcode, group in groups:
            SummaryOffset(group_opcode=opcode, group_start=position, group_length=len(group)).write(builder)
            position += len(group)
        summary_offset_start = position
        summary = b"".join(g for _, g in groups) + builder.end()
        footer = Footer(
            summary_start=summary_start,
            summary_offset_start=summary_offset_start,
            summary_crc=0,
        )
        footer.write(builder)
        footer_bytes = builder.end()
        # The summary CRC covers the summary section up to the Footer's own crc field.
        footer.summary_crc = zlib.crc32(footer_bytes[:-4], zlib.crc32(summary))
        footer.write(builder)
        end = self._offset
        try:
            self._write(data_end + summary + builder.end() + bytes(MCAP0_MAGIC), data_section=False)
        except RecordError as exc:
            # A partial summary is worse than none: readers that recover a summary-less file
            # scan the chunks, so end the file after the last whole chunk.
            try:
                self._file.truncate(end)
            except OSError:
                pass
            raise RecordError(f"{exc}; the file has no summary") from exc.__cause__

    # ----------------------------------------------------------------- file I/O
    def _write(self, data: bytes | bytearray | memoryview, *, data_section: bool) -> None:
        view = memoryview(data)
        try:
            while view:
                written = self._file.write(view)
                if written is None:  # pragma: no cover - only for non-blocking files
                    continue
                view = view[written:]
        except OSError as exc:
            self._failed = True
            self._pending = None
            self._in_flight.clear()
            raise RecordError(
                f"cannot write {self._path}: {exc.strerror or exc}; the slots written before are kept"
            ) from exc
        # Offset and CRC move only once the whole record is in the file.
        self._offset += len(data)
        if data_section:
            self._data_crc = zlib.crc32(data, self._data_crc)


class _BlockPlan:
    """Byte layout of one block's messages, and their encoding slot range by slot range.

    Messages of slot i start at ``slot_end[i-1]`` (block-relative) in topic order: state,
    estimate, the slot's samples, its departures, noise.
    """

    def __init__(self, block: Block, layouts: dict[str, _Layout], with_noise: bool) -> None:
        self.block = block
        self.layouts = layouts
        self.with_noise = with_noise
        n = len(block)
        first = int(block.slot[0])
        self.first = first
        ls = layouts[sc.TOPIC_STATE].size
        le = layouts[sc.TOPIC_ESTIMATE].size
        lsa = layouts[sc.TOPIC_SAMPLE].size
        ldp = layouts[sc.TOPIC_DEPARTURE].size
        ln = layouts[sc.TOPIC_NOISE].size if with_noise else 0

        self.sample_rel = np.asarray(block.samples.slot, dtype=np.int64) - first
        self.departure_rel = np.asarray(block.departures.slot, dtype=np.int64) - first
        size = np.full(n, ls + le + ln, dtype=np.int64)
        n_samples = np.bincount(self.sample_rel, minlength=n) if self.sample_rel.size else None
        if n_samples is not None:
            size += n_samples * lsa
        if self.departure_rel.size:
            size += np.bincount(self.departure_rel, minlength=n) * ldp
        self.slot_end = np.cumsum(size)
        slot_start = self.slot_end - size

        # Events of one slot follow each other; rank = position among the slot's events.
        def ranks(rel: NDArray[np.int64]) -> NDArray[np.int64]:
            return np.arange(rel.size, dtype=np.int64) - np.searchsorted(rel, rel, side="left")

        events_start = slot_start + (ls + le)
        self.sample_off = events_start[self.sample_rel] + ranks(self.sample_rel) * lsa
        dep_start = events_start[self.departure_rel]
        if n_samples is not None:
            dep_start = dep_start + n_samples[self.departure_rel] * lsa
        self.departure_off = dep_start + ranks(self.departure_rel) * ldp
        self.slot_start = slot_start
        self.sizes = (ls, le, ln)

    def encode(self, start: int, stop: int, slot_ns: int) -> _Segment:
        """Encode slots [start, stop) (block-relative) into one records buffer."""
        b = self.block
        L = self.layouts
        ls, le, ln = self.sizes
        base = int(self.slot_start[start])
        total = int(self.slot_end[stop - 1]) - base
        buf = np.empty(total, dtype=np.uint8)
        n = stop - start
        slot = np.arange(self.first + start, self.first + stop, dtype=np.uint64)
        log_time = slot * np.uint64(slot_ns)
        seq = slot.astype(np.uint32)  # wraps modulo 2**32, as the contract says
        off = self.slot_start[start:stop] - base
        index: dict[int, NDArray[np.uint64]] = {}

        def add(
            layout: _Layout,
            recs: NDArray[np.void],
            offsets: NDArray[np.int64],
            times: NDArray[np.uint64],
        ) -> None:
            _scatter(buf, offsets, recs)
            pairs = np.empty((offsets.size, 2), dtype=np.uint64)
            pairs[:, 0] = times
            pairs[:, 1] = offsets
            index[layout.channel_id] = pairs

        def per_slot(layout: _Layout) -> NDArray[np.void]:
            recs = _records(layout, n)
            recs["_sequence"] = seq
            recs["_log_time"] = log_time
            recs["_publish_time"] = log_time
            recs["slot"] = slot
            return recs

        lay = L[sc.TOPIC_STATE]
        recs = per_slot(lay)
        recs["x"] = b.x[start:stop]
        recs["u"] = b.u[start:stop]
        add(lay, recs, off, log_time)

        lay = L[sc.TOPIC_ESTIMATE]
        recs = per_slot(lay)
        recs["x_hat"] = b.x_hat[start:stop]
        recs["aoi"] = b.aoi[start:stop]
        add(lay, recs, off + ls, log_time)

        lo, hi = np.searchsorted(self.sample_rel, (start, stop), side="left")
        if hi > lo:
            s = b.samples
            lay = L[sc.TOPIC_SAMPLE]
            recs = _records(lay, int(hi - lo))
            times = s.slot[lo:hi].astype(np.uint64) * np.uint64(slot_ns)
            recs["_sequence"] = s.packet[lo:hi].astype(np.uint64).astype(np.uint32)
            recs["_log_time"] = times
            recs["_publish_time"] = times
            recs["packet"] = s.packet[lo:hi]
            recs["slot"] = s.slot[lo:hi]
            recs["wait"] = s.wait[lo:hi]
            recs["prev_transmission"] = s.prev_transmission[lo:hi]
            add(lay, recs, self.sample_off[lo:hi] - base, times)

        lo, hi = np.searchsorted(self.departure_rel, (start, stop), side="left")
        if hi > lo:
            p = b.departures
            lay = L[sc.TOPIC_DEPARTURE]
            recs = _records(lay, int(hi - lo))
            times = p.slot[lo:hi].astype(np.uint64) * np.uint64(slot_ns)
            recs["_sequence"] = p.packet[lo:hi].astype(np.uint64).astype(np.uint32)
            recs["_log_time"] = times
            # publish_time is the generation time: log minus publish time is the delay.
            recs["_publish_time"] = p.generated_slot[lo:hi].astype(np.uint64) * np.uint64(slot_ns)
            recs["packet"] = p.packet[lo:hi]
            recs["generated_slot"] = p.generated_slot[lo:hi]
            recs["slot"] = p.slot[lo:hi]
            recs["transmission"] = p.transmission[lo:hi]
            add(lay, recs, self.departure_off[lo:hi] - base, times)

        if self.with_noise:
            assert b.w is not None
            lay = L[sc.TOPIC_NOISE]
            recs = per_slot(lay)
            recs["w"] = b.w[start:stop]
            add(lay, recs, self.slot_end[start:stop] - base - ln, log_time)

        return _Segment(buf, index, self.first + start, self.first + stop)


__all__ = ["LIBRARY", "PROFILE", "Compression", "McapRecorder"]
