"""Record → MCAP: blocks of slots in, one MCAP file out (:class:`McapRecorder`, docs/log-format.md).

The messages are encoded whole arrays at a time (:mod:`.encode`); everything that is not per
message (header, schemas, channels, metadata and summary records) goes through the ``mcap``
package's record classes (:mod:`.records`), the summary through the one summary writer
:func:`.summary.summary_section`. A chunk's records are packed at once, the bytes the ``mcap`` classes
write (:func:`.records.chunk_head`, :func:`.records.chunk_index_record`; the tests compare them): a
Chunk record is its head and the compressed records, handed to the OS as they are.

Finished chunks are compressed (:func:`.chunks.compress_chunk`: zstandard / lz4.frame, as the
``mcap`` Writer does) on a pool of one thread per core while the caller goes on (zstandard
releases the GIL), and one writer thread writes them in order as they come out, so output bytes
do not depend on timing or on the number of threads, and the caller does not wait for the file
(here, handing a chunk to the OS's page cache costs about a third of what encoding it does).
Write errors surface from :meth:`McapRecorder.write`. At most one finished chunk per compressing
thread, plus one, waits for the file at any time; each one is handed to the OS as it is written.

File layout: magic, Header, Schemas, Channels, the ``aoi_trace.config`` Metadata, then Chunks,
each followed by its MessageIndex records, then DataEnd (with the data-section CRC), the summary
(Schemas, Channels, Statistics, ChunkIndexes, MetadataIndex, SummaryOffsets), Footer (with the
summary CRC) and magic. Schemas and channels sit in the data section before the first chunk, so
streaming readers meet them before any message, and again in the summary for indexed readers.
"""

from __future__ import annotations

import json
import os
from collections import deque
from collections.abc import Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from types import TracebackType
from typing import Any, Protocol

import numpy as np
from mcap.records import Channel, Header, Metadata, MetadataIndex, Schema, Statistics
from numpy.typing import NDArray

import aoi_trace
from aoi_trace.block import Block
from aoi_trace.errors import ConfigError, RecordError
from aoi_trace.recorders.output import check_output, os_reason

from . import schema as sc
from .chunks import CHUNK_COMPRESSION_NAME, Compression, compress_chunk, crc32, parse_compression
from .encode import BlockPlan, Segment
from .records import MAGIC, chunk_head, chunk_index_record, message_index_records, message_layout, record_bytes
from .summary import summary_section

PROFILE = ""
LIBRARY = f"aoi-trace/{aoi_trace.__version__}"

_UINT64_LIMIT = 1 << 64


class Plan(Protocol):
    """The byte layout of a block's messages (:class:`.encode.BlockPlan`, or a network's), encoded range by range."""

    slot_end: NDArray[np.int64]

    def encode(self, start: int, stop: int, slot_ns: int) -> Segment: ...


def compression_threads() -> int:
    """Threads that compress chunks: one per core this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def check_log_time(slots: int, slot_ns: int, *, context: str = "", hint: str = "") -> None:
    """Refuse slots 0 .. slots - 1 of ``slot_ns`` ns whose end is past the largest MCAP log time (u64 ns)."""
    if slots * slot_ns >= _UINT64_LIMIT:
        raise ConfigError(
            f"{context}{slots:,} slots of {slot_ns:,} ns end past the largest MCAP log time "
            f"(2^64 ns, about 584 years){hint}"
        )


def check_output_path(out: Path, *, force: bool, example: str) -> None:
    """Refuse, in one sentence, an output path that names no file or a directory, lies in a missing
    directory, or exists (unless ``force``): :func:`aoi_trace.recorders.output.check_output`."""
    check_output(out, force=force, example=example)


def check_integer(name: str, value: object, low: int) -> None:
    """Refuse a parameter that is not an integer >= ``low``."""
    if not isinstance(value, int | np.integer) or isinstance(value, bool) or value < low:
        raise ConfigError(f"{name} must be an integer >= {low}, got {value!r}")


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
    compression : str
        Chunk compression: ``zstd`` (at :data:`.chunks.ZSTD_LEVEL`), ``zstd:LEVEL``, ``lz4`` or
        ``none``.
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
    validly and keeps every slot written before. The output depends on the inputs only (not on
    the number of compressing threads). A hard crash loses the chunks being compressed or written
    (one per core, plus one) and the one being filled; everything before is in the file (without
    a summary: ``mcap recover`` or a summary-less reader gets it back).
    """

    __slots__ = (
        "_path",
        "_d",
        "_q",
        "_with_noise",
        "_slot_ns",
        "_compression",
        "_zstd_level",
        "_chunk_size",
        "_file",
        "_offset",
        "_data_crc",
        "_threads",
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
        "_writer",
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
        compression: str = "zstd",
        chunk_size_bytes: int = 1 << 20,
        overwrite: bool = False,
    ) -> None:
        for name, value, low in (("d", d, 1), ("q", q, 0), ("slot_ns", slot_ns, 1)):
            check_integer(name, value, low)
        topics = [t for t in sc.TOPICS if t != sc.TOPIC_NOISE or with_noise]
        schemas = [
            Schema(
                id=i,
                name=sc.TOPIC_SCHEMAS[t].schema_name,
                encoding=sc.SCHEMA_ENCODING,
                data=sc.schema_data(t),
            )
            for i, t in enumerate(topics, start=1)
        ]
        channels = [
            Channel(id=i, topic=t, message_encoding=sc.MESSAGE_ENCODING, metadata={}, schema_id=i)
            for i, t in enumerate(topics, start=1)
        ]
        self._d, self._q = int(d), int(q)
        self._layouts = {t: message_layout(t, i, self._d, self._q) for i, t in enumerate(topics, start=1)}
        self._start(
            path,
            config=config,
            with_noise=with_noise,
            slot_ns=slot_ns,
            compression=compression,
            chunk_size_bytes=chunk_size_bytes,
            overwrite=overwrite,
            schemas=schemas,
            channels=channels,
        )

    def _start(
        self,
        path: str | os.PathLike[str],
        *,
        config: Mapping[str, object],
        with_noise: bool,
        slot_ns: int,
        compression: str,
        chunk_size_bytes: int,
        overwrite: bool,
        schemas: list[Schema],
        channels: list[Channel],
    ) -> None:
        """Check the parameters and write the file's start: the part every log of the recorder shares."""
        check_integer("slot_ns", slot_ns, 1)
        name, level = parse_compression(compression)
        if not isinstance(chunk_size_bytes, int | np.integer) or chunk_size_bytes < 1:
            raise ConfigError(f"chunk_size_bytes must be a positive integer, got {chunk_size_bytes!r}")
        metadata = _json_config(config)

        self._path = Path(path)
        self._with_noise = bool(with_noise)
        self._slot_ns = int(slot_ns)
        self._compression: Compression = name
        self._zstd_level = level
        self._chunk_size = int(chunk_size_bytes)
        self._threads = compression_threads()
        self._schemas = schemas
        self._channels = channels
        self._message_counts = {c.id: 0 for c in self._channels}
        self._chunk_index_records = bytearray()
        self._chunk_count = 0
        self._first_slot: int | None = None
        self._next_slot: int | None = None
        self._committed_end_slot: int | None = None
        self._pending: Segment | None = None
        self._in_flight: deque[tuple[Segment, Future[None]]] = deque()  # chunks queued for the file, in file order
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
            raise RecordError(f"cannot create {self._path}: {os_reason(exc)}") from exc

        start = MAGIC + record_bytes(Header(profile=PROFILE, library=LIBRARY), *self._schemas, *self._channels)
        meta = record_bytes(Metadata(name=sc.CONFIG_METADATA_NAME, metadata=metadata))
        self._metadata_index = MetadataIndex(offset=len(start), length=len(meta), name=sc.CONFIG_METADATA_NAME)
        try:
            self._write(start + meta, data_section=True)
        except RecordError:
            self._finished = True
            self._file.close()
            raise
        # The threads compress chunks k .. k+threads-1 while this thread encodes the next one and
        # the writer thread writes chunk k-1 once it is compressed: one writer, so file order.
        self._pool = ThreadPoolExecutor(max_workers=self._threads, thread_name_prefix="aoi-trace-mcap")
        self._writer = ThreadPoolExecutor(max_workers=1, thread_name_prefix="aoi-trace-mcap-write")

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
    def zstd_level(self) -> int:
        """The zstd level of the chunks (meaningful when ``compression`` is zstd)."""
        return self._zstd_level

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
        self._check_writable()
        n = self._validate(block)
        if n == 0:
            return
        self._write_plan(BlockPlan(block, self._layouts, self._with_noise), n, int(block.slot[0]))

    def _check_writable(self) -> None:
        if self._finished:
            raise RecordError(f"{self._path} is already finished; cannot write more slots")
        if self._failed:
            while self._in_flight:  # the writer thread's error, if it is not surfaced yet
                self._reap_oldest()
            raise RecordError(f"{self._path} failed to write earlier; cannot write more slots")

    def _write_plan(self, plan: Plan, n: int, first: int) -> None:
        """Encode the n slots from ``first`` of a plan into chunks (validated, continuing the file)."""
        if self._first_slot is None:
            self._first_slot = first
            self._committed_end_slot = first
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
                    segment, self._pending = Segment.join(self._pending, segment), None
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
        return self._check_block(block, self._d, self._q, "block")

    def _check_block(self, block: Block, d: int, q: int, what: str) -> int:
        """Check a block of dimensions d, q against the recorder (``what`` names it in a sentence); its slots."""
        n = len(block)
        if block.slot.ndim != 1:
            raise ConfigError(f"{what}.slot must be one-dimensional")

        def check_shape(name: str, arr: NDArray[Any] | None, shape: tuple[int, ...]) -> None:
            if arr is None or arr.shape != shape:
                got = None if arr is None else arr.shape
                raise ConfigError(f"{what}.{name} must have shape {shape} for d={d}, q={q}, got {got}")

        check_shape("x", block.x, (n, d))
        check_shape("u", block.u, (n, q))
        check_shape("x_hat", block.x_hat, (n, d))
        check_shape("aoi", block.aoi, (n,))
        if self._with_noise:
            if block.w is None:
                raise ConfigError(f"the recorder was opened with_noise, but {what}.w is None")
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
            raise ConfigError(f"{what} starts at slot {first}, but the previous block ended before slot {expected}")
        if first < 0:
            raise ConfigError(f"slots must be >= 0, got {first}")
        if last - first != n - 1 or (n > 1 and not bool(np.all(np.diff(block.slot) == 1))):
            raise ConfigError(f"{what} slots {first}..{last} are not contiguous and increasing")
        check_log_time(last + 1, self._slot_ns, context=f"a block ending at slot {last}: ")
        if int(block.aoi.min()) < 0:
            raise ConfigError(f"{what}.aoi has a negative value")
        for name, col in (("samples", block.samples.slot), ("departures", block.departures.slot)):
            if col.size == 0:
                continue
            if int(col.min()) < first or int(col.max()) > last:
                raise ConfigError(f"{what}.{name} has slots outside the block's {first}..{last}")
            if col.size > 1 and not bool(np.all(np.diff(col) >= 0)):
                raise ConfigError(f"{what}.{name} are not in slot order")
        return n

    def _queue_chunk(self, seg: Segment) -> None:
        job = self._pool.submit(compress_chunk, seg.buf, self._compression, self._zstd_level)
        self._in_flight.append((seg, self._writer.submit(self._commit, seg, job)))
        while len(self._in_flight) > self._threads + 1:
            self._reap_oldest()

    def _reap_oldest(self) -> None:
        """Wait until the oldest queued chunk is in the file (this thread)."""
        seg, written = self._in_flight[0]
        try:
            written.result()
        except BaseException:
            # An interrupt while waiting leaves the chunk queued (finish waits for it); a chunk
            # that failed can never be written, so nothing after it is either (the writer skips
            # them).
            if written.done() and not written.cancelled() and written.exception() is not None:
                self._failed = True
                self._in_flight.clear()
                self._pending = None
            raise
        self._in_flight.popleft()

    def _commit(self, seg: Segment, job: Future[tuple[bytes, int]]) -> None:
        """Write a chunk and its message indexes once it is compressed (the writer thread, in file order)."""
        if self._failed:
            raise RecordError(
                f"{self._path}: a chunk before this one failed to write; the slots written before are kept"
            )
        try:
            self._write_chunk(seg, *job.result())
        except BaseException:
            self._failed = True  # no later chunk may follow a chunk that is not in the file
            raise

    def _write_chunk(self, seg: Segment, compressed: bytes, crc: int) -> None:
        data = seg.buf
        start_time = seg.first_slot * self._slot_ns
        end_time = (seg.end_slot - 1) * self._slot_ns
        compression = CHUNK_COMPRESSION_NAME[self._compression]
        head = chunk_head(
            message_start_time=start_time,
            message_end_time=end_time,
            uncompressed_size=int(data.size),
            uncompressed_crc=crc,
            compression=compression,
            data_length=len(compressed),
        )
        chunk_length = len(head) + len(compressed)
        indexes, offsets = message_index_records(seg.index, self._offset + chunk_length)
        index_bytes = chunk_index_record(
            message_start_time=start_time,
            message_end_time=end_time,
            chunk_start_offset=self._offset,
            chunk_length=chunk_length,
            message_index_offsets=offsets,
            message_index_length=len(indexes),
            compression=compression,
            compressed_size=len(compressed),
            uncompressed_size=int(data.size),
        )

        self._write(head, compressed, indexes, data_section=True)  # unbuffered: in the OS at once
        # Book-keeping only after the chunk is in the file.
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
            try:
                if self._pending is not None and not self._failed:
                    self._queue_chunk(self._pending)
                self._pending = None
                while self._in_flight:
                    self._reap_oldest()
            except RecordError as exc:
                error = exc  # the chunk that failed is lost; still close the file validly
            self._writer.shutdown(wait=True, cancel_futures=True)  # no chunk write runs past here
            self._pending = None
            self._in_flight.clear()
            try:
                self._write_summary()
            except RecordError as exc:
                error = error or exc
        finally:
            self._writer.shutdown(wait=True, cancel_futures=True)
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
        total = sum(self._message_counts.values())
        if total:
            start_time = (self._first_slot or 0) * self._slot_ns
            end_time = ((self._committed_end_slot or 0) - 1) * self._slot_ns
        else:
            start_time = end_time = 0
        statistics = Statistics(
            message_count=total,
            schema_count=len(self._schemas),
            channel_count=len(self._channels),
            attachment_count=0,
            metadata_count=1,
            chunk_count=self._chunk_count,
            message_start_time=start_time,
            message_end_time=end_time,
            channel_message_counts=dict(self._message_counts),
        )
        tail = summary_section(
            self._offset,
            self._data_crc,
            schemas=self._schemas,
            channels=self._channels,
            statistics=statistics,
            chunk_indexes=bytes(self._chunk_index_records),
            metadata_indexes=[self._metadata_index],
        )
        end = self._offset
        try:
            self._write(tail, data_section=False)
        except RecordError as exc:
            # A partial summary is worse than none: readers that recover a summary-less file
            # scan the chunks, so end the file after the last whole chunk.
            try:
                self._file.truncate(end)
            except OSError:
                pass
            raise RecordError(f"{exc}; the file has no summary") from exc.__cause__

    # ----------------------------------------------------------------- file I/O
    def _write(self, *parts: bytes | bytearray | memoryview, data_section: bool) -> None:
        """Write the parts one after the other: one record, or a chunk's records, as a whole."""
        try:
            for part in parts:
                view = memoryview(part)
                while view:
                    written = self._file.write(view)
                    if written is None:  # pragma: no cover - only for non-blocking files
                        continue
                    view = view[written:]
        except OSError as exc:
            self._failed = True  # the caller (this thread or the writer's) drops what is queued
            raise RecordError(
                f"cannot write {self._path}: {exc.strerror or exc}; the slots written before are kept"
            ) from exc
        # Offset and CRC move only once every part is in the file.
        for part in parts:
            self._offset += len(part)
            if data_section:
                self._data_crc = crc32(part, self._data_crc)


__all__ = [
    "LIBRARY",
    "PROFILE",
    "Compression",
    "McapRecorder",
    "Plan",
    "check_integer",
    "check_log_time",
    "check_output_path",
]
