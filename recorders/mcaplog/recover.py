"""MCAP → recover: ``aoi-trace recover``, a log that a crash, a cut or damage left unreadable made valid.

:func:`recover` keeps every chunk from the first one on that is complete, decompresses and passes
its CRC check (:func:`.chunks.load_chunk`), up to the first that does not (or, in a recorder log,
up to a gap in the slots), copying their bytes as they are with their message indexes (rebuilt
from the chunk's records where they are missing or do not match), and writes a fresh summary
with the recorder's summary writer (:func:`.summary.summary_section`). The kept slots are then a
contiguous prefix of the original run, which is what ``analyze`` and ``replay`` need; what
follows the first damaged chunk is dropped, and the report says what it was. The input is only
read.
"""

from __future__ import annotations

import contextlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, ChunkIndex, Header, Metadata, MetadataIndex, Schema, Statistics

from aoi_trace.errors import LogError, RecordError
from aoi_trace.recorders.output import Output, OutputError, check_output, os_reason, partial_path, same_file

from . import schema as sc
from .chunks import Messages, index_mismatch, load_chunk, loose_batches, messages_of, read_index, walk_messages
from .logconfig import slot_ns_of
from .network_reader import is_network_file, open_network_log
from .reader import RECORDER_LIBRARY_PREFIX, open_log
from .records import MAGIC, Malformed, message_index_records, record_bytes
from .summary import summary_section
from .walk import ChunkInfo, LogFile, Progress, Scan, about_the_log, crc32, plural, scan_file
from .writer import McapRecorder

SAME = "the output {out} is the input; recover never modifies its input"


@dataclass(frozen=True, kw_only=True)
class RecoverResult:
    """What :func:`recover` wrote and what it left out.

    Attributes
    ----------
    path : Path
        The recovered log.
    slots : int
        Slots in it (a contiguous range from ``first_slot``).
    first_slot : int or None
    chunks_kept, chunks_found : int
        Chunks copied, of the chunks the walk found in the input.
    dropped : list of str
        One sentence per thing left out, in file order.
    reencoded : bool
        Whether the slots had to be re-encoded (a writer whose chunks split slots), instead of
        copied chunk by chunk.
    bytes : int
        Size of the recovered log.
    """

    path: Path
    slots: int
    first_slot: int | None
    chunks_kept: int
    chunks_found: int
    dropped: list[str]
    reencoded: bool
    bytes: int


class _Out:
    """The recovered file as it is written: offset, data-section CRC, the summary's records."""

    def __init__(self, path: Path, force: bool) -> None:
        self.path = path
        try:
            self.fh = open(path, "wb" if force else "xb")  # noqa: SIM115 - closed by close()
        except FileExistsError:
            raise RecordError(f"{path} already exists; use --force to overwrite it") from None
        except OSError as exc:
            raise RecordError(f"cannot create {path}: {os_reason(exc)}") from None
        self.offset = 0
        self.crc = 0
        self.chunk_indexes: list[ChunkIndex] = []
        self.metadata_indexes: list[MetadataIndex] = []
        self.counts: dict[int, int] = {}
        self.start: int | None = None
        self.end: int | None = None

    def write(self, data: bytes, *, data_section: bool = True) -> int:
        at = self.offset
        try:
            self.fh.write(data)
        except OSError as exc:
            raise RecordError(f"cannot write {self.path}: {os_reason(exc)}") from None
        self.offset += len(data)
        if data_section:
            self.crc = crc32(data, self.crc)
        return at

    def close(self) -> None:
        try:
            self.fh.close()
        except OSError as exc:
            raise RecordError(f"cannot write {self.path}: {os_reason(exc)}") from None


def recover(
    src: str | os.PathLike[str], dst: str | os.PathLike[str], *, force: bool = False, progress: Progress | None = None
) -> RecoverResult:
    """Rewrite a truncated or damaged log into a valid one holding its complete, CRC-valid chunks.

    The chunks are taken in file order from the first one, as long as each is complete,
    decompresses to its stated size and passes its CRC check, and (in a log of this toolkit's
    recorder, whose chunks hold whole slots) continues the slots of the one before; the first that
    fails ends the recovered log, so its slots are a contiguous prefix of the original. Their bytes
    are copied as they are, with their message indexes (rebuilt from the records where they are
    missing, as after a crash, or wrong). Schemas, channels and metadata are kept; a
    ``aoi_trace.recovery`` Metadata record says what was kept and dropped. A log of another writer
    whose chunks split a slot is re-encoded by this toolkit's recorder instead, up to the last slot
    all of whose messages survived.

    The output is written to ``dst`` + ``.partial`` and renamed when it has been read back
    whole; the input is only read. ``progress(done_bytes, total_bytes)``, if given, is called as
    the chunks are copied.

    Raises
    ------
    LogError
        The input is not MCAP, or holds no complete chunk of slots.
    RecordError
        The output exists (and not ``force``), is the input, or cannot be written.
    """
    src, dst = Path(src), Path(dst)
    f = LogFile(src)  # a LogError if it cannot be opened
    try:
        part = _output_paths(src, dst, force)
        scan = scan_file(f, strict=False)
        with Output(dst, partial=part):  # renamed once read back whole; removed on any error or interrupt
            out = _Out(part, force)
            try:
                kept, dropped = _copy(f, scan, out, progress)
            except BaseException:
                with contextlib.suppress(OSError):  # a full disk fails the flush too: the first error is the one
                    out.fh.close()
                raise
            out.close()
            slots, first, reencoded = _verify(src, part, dropped)
    finally:
        f.close()
    return RecoverResult(
        path=dst,
        slots=slots,
        first_slot=first,
        chunks_kept=kept,
        chunks_found=len(scan.chunks),
        dropped=dropped,
        reencoded=reencoded,
        bytes=dst.stat().st_size,
    )


def _output_paths(src: Path, dst: Path, force: bool) -> Path:
    """Check the output and choose the name it is written under (never the input's)."""
    check_output(dst, force=force, example="fixed.mcap", inputs=[src], same=SAME)
    part = partial_path(dst)
    if same_file(src, part):  # recover run.mcap.partial -o run.mcap
        part = dst.with_name(dst.name + ".recover.partial")
    if part.exists() and not force:
        raise OutputError(f"{part} exists (left by an interrupted recover?); remove it, or use --force")
    return part


def _slot_range(times: tuple[int, int], slot_ns: int | None) -> str:
    if slot_ns is None:
        return f"log times {times[0]:,}..{times[1]:,} ns"
    return f"slots {times[0] // slot_ns:,}..{times[1] // slot_ns:,}"


def _copy(f: LogFile, scan: Scan, out: _Out, progress: Progress | None) -> tuple[int, list[str]]:
    """Write the recoverable part of the input into ``out``; (chunks kept, what was dropped)."""
    slot_ns = slot_ns_of(scan.config_raw)
    recorder = scan.library.startswith(RECORDER_LIBRARY_PREFIX)
    dropped: list[str] = []
    registry = Scan(schemas=dict(scan.schemas), channels=dict(scan.channels))  # the input's, and the chunks'
    schemas, channels = registry.schemas, registry.channels

    # the records before the chunks: magic, Header, Schemas, Channels, Metadata
    header = Header(profile=scan.profile, library=scan.library)
    out.write(MAGIC + record_bytes(header, *schemas.values(), *channels.values()))
    for _, _, name, values in scan.metadata:
        if values is None:
            dropped.append(f"the Metadata record {name!r} (its map is malformed)")
            continue
        data = record_bytes(Metadata(name=name, metadata=values))
        at = out.write(data)
        out.metadata_indexes.append(MetadataIndex(offset=at, length=len(data), name=name))

    # the chunks, while they are sound
    kept = 0
    prev_end: int | None = None
    stop_at: int | None = None
    for chunk in scan.chunks:
        if progress is not None:
            progress(chunk.offset, f.size)
        reason = None
        try:
            buf = load_chunk(f, chunk, validate_crc=True)
            msgs = messages_of(buf, read_index(f, chunk), chunk.describe())
        except LogError as exc:
            reason = about_the_log(exc, f.path).split("; the file is damaged")[0]
        if reason is None and recorder and slot_ns and prev_end is not None and chunk.uncompressed_size:
            if chunk.start_time != prev_end + slot_ns:
                reason = (
                    f"{chunk.describe()} starts at slot {chunk.start_time // slot_ns:,}, not at slot "
                    f"{prev_end // slot_ns + 1:,} after the chunk before it (a chunk is missing)"
                )
        if reason is not None:
            times = (chunk.start_time, chunk.end_time)
            dropped.append(f"{reason}; it held {_slot_range(times, slot_ns)}")
            stop_at = chunk.number
            break
        _write_chunk(f, chunk, buf, msgs, out)
        try:  # records defined inside the chunk, for the summary
            for opcode, body, length in msgs.others:
                registry.register(opcode, buf[body : body + length])
        except Malformed:
            pass  # the reader, reading the output back, says what is wrong with it
        kept += 1
        if chunk.uncompressed_size:
            prev_end = chunk.end_time
    if stop_at is not None:
        rest = scan.chunks[stop_at + 1 :]
        if rest:
            times = (min(c.start_time for c in rest), max(c.end_time for c in rest))
            dropped.append(
                f"the {plural(len(rest), 'chunk')} after it ({_slot_range(times, slot_ns)}), so that the "
                "recovered slots stay contiguous; they are still in the input"
            )
    if scan.loose_messages:
        if scan.chunks:
            dropped.append(f"{plural(len(scan.loose_messages), 'message')} outside chunks")
        else:
            for buf in loose_batches(f, scan):
                msgs = walk_messages(buf, "the messages outside chunks")
                out.write(buf)
                _account(out, msgs)
    if scan.stop_reason and scan.data_end:
        dropped.append(f"the torn summary after the data ({scan.stop_reason}); no data is lost, the summary is rebuilt")
    elif scan.stop_reason and f.size > scan.stop_offset:  # (a cut right after a record loses nothing)
        dropped.append(
            f"the last {f.size - scan.stop_offset:,} bytes, from byte {scan.stop_offset:,}: {_torn(f, scan)}"
        )
    if scan.attachments:
        dropped.append(f"{plural(scan.attachments, 'attachment')} (recover does not copy attachments)")
    if kept == 0 and not scan.loose_messages:
        why = dropped[0] if dropped else "it holds no chunk"
        raise LogError(f"{f.path} holds no complete chunk that can be recovered: {why}")

    recovery = {
        "source": f.path.name,
        "source_bytes": f.size,
        "chunks_kept": kept,
        "chunks_found": len(scan.chunks),
        "dropped": dropped,
        "tool": "aoi-trace recover",
    }
    values = {k: json.dumps(v) for k, v in recovery.items()}
    data = record_bytes(Metadata(name=sc.RECOVERY_METADATA_NAME, metadata=values))
    # a Metadata record after the chunks is valid MCAP; the index tells readers where it is
    at = out.write(data)
    out.metadata_indexes.append(MetadataIndex(offset=at, length=len(data), name=sc.RECOVERY_METADATA_NAME))
    _write_summary(out, schemas, channels, kept, len(out.metadata_indexes))
    return kept, dropped


def _torn(f: LogFile, scan: Scan) -> str:
    """What the unreadable end of a file is, in words."""
    if not scan.truncated:  # a finished file whose walk broke in the middle
        return f"damaged records ({scan.stop_reason}); nothing after them can be walked"
    opcode = f.read(scan.stop_offset, 1)[0] if scan.stop_offset < f.size else None
    last = scan.chunks[-1] if scan.chunks else None
    if opcode == Opcode.MESSAGE_INDEX and last is not None and last.index_end == scan.stop_offset:
        return f"a torn message index of {last.describe()}, rebuilt from its records"
    if opcode == Opcode.CHUNK:
        return f"a chunk the file ends inside ({scan.stop_reason.removeprefix('it ')})"
    return scan.stop_reason.removeprefix("it ")


def _account(out: _Out, msgs: Messages) -> None:
    if not len(msgs):
        return
    for cid, n in msgs.counts().items():
        out.counts[cid] = out.counts.get(cid, 0) + n
    lo, hi = int(msgs.log_time.min()), int(msgs.log_time.max())
    out.start = lo if out.start is None else min(out.start, lo)
    out.end = hi if out.end is None else max(out.end, hi)


def _write_chunk(f: LogFile, chunk: ChunkInfo, buf: bytes, msgs: Messages, out: _Out) -> None:
    """One chunk and its message indexes: the input's bytes, with indexes rebuilt if they do not fit."""
    times = (int(msgs.log_time.min()), int(msgs.log_time.max())) if len(msgs) else (0, 0)
    if (chunk.start_time, chunk.end_time) == times:
        record = f.read(chunk.offset, chunk.record_end - chunk.offset)
    else:  # the header's times are not covered by the CRC: write them as the messages say
        header = Chunk(
            compression=chunk.compression,
            data=f.read(chunk.data_offset, chunk.data_length),
            message_start_time=times[0],
            message_end_time=times[1],
            uncompressed_crc=chunk.crc,
            uncompressed_size=chunk.uncompressed_size,
        )
        record = record_bytes(header)
    index = read_index(f, chunk)
    offsets: dict[int, int] = {}
    start = out.offset
    if index and index_mismatch(index, msgs) is None:
        records = f.read(chunk.record_end, chunk.index_end - chunk.record_end)
        for cid, (pos, _) in chunk.message_indexes.items():
            offsets[cid] = start + len(record) + (pos - 15 - chunk.record_end)
    else:
        records, offsets = message_index_records(msgs.index_pairs(), start + len(record))
    out.write(record + records)
    out.chunk_indexes.append(
        ChunkIndex(
            message_start_time=times[0],
            message_end_time=times[1],
            chunk_start_offset=start,
            chunk_length=len(record),
            message_index_offsets=offsets,
            message_index_length=len(records),
            compression=chunk.compression,
            compressed_size=chunk.data_length,
            uncompressed_size=chunk.uncompressed_size,
        )
    )
    _account(out, msgs)


def _write_summary(
    out: _Out, schemas: dict[int, Schema], channels: dict[int, Channel], chunks: int, metadata: int
) -> None:
    """DataEnd, the summary (as the recorder writes it), the footer with the summary CRC, magic."""
    schema_list = [s for s in schemas.values() if s.id]
    statistics = Statistics(
        message_count=sum(out.counts.values()),
        schema_count=len(schema_list),
        channel_count=len(channels),
        attachment_count=0,
        metadata_count=metadata,
        chunk_count=chunks,
        message_start_time=out.start or 0,
        message_end_time=out.end or 0,
        channel_message_counts=dict(sorted(out.counts.items())),
    )
    tail = summary_section(
        out.offset,
        out.crc,
        schemas=schema_list,
        channels=list(channels.values()),
        statistics=statistics,
        chunk_indexes=record_bytes(*out.chunk_indexes),
        metadata_indexes=out.metadata_indexes,
    )
    out.write(tail, data_section=False)


def _verify(src: Path, part: Path, dropped: list[str]) -> tuple[int, int | None, bool]:
    """Read the recovered file back whole; re-encode it when another writer's chunks split slots."""
    try:
        if is_network_file(part):  # every loop's topics (docs/log-format.md §Network logs)
            with open_network_log(part) as net:
                start = None
                for network_block in net.blocks():
                    start = int(network_block.slot[0]) if start is None else start
                return net.slots, start, False
        with open_log(part) as log:
            first = None
            for block in log.blocks():
                first = block.first_slot if first is None else first
            return log.slots, first, False
    except LogError as exc:
        why = about_the_log(exc, part)
    return _reencode(src, part, dropped, why)


def _reencode(src: Path, part: Path, dropped: list[str], why: str) -> tuple[int, int | None, bool]:
    """Re-encode the copied chunks' complete slots with the recorder (their chunks split slots).

    The copied data section alone (no summary) is what the reader recovers from a truncated file:
    it keeps the slots all of whose messages are there, up to the first gap.
    """

    f = LogFile(part)
    try:
        data_end = scan_file(f).data_end_offset
        data = f.read(0, data_end if data_end is not None else f.size)
    finally:
        f.close()
    body = part.with_name(part.name + ".data")
    try:
        body.write_bytes(data)
        try:
            log = open_log(body, fast=False)
        except LogError as exc:
            raise LogError(
                f"{src}: the recovered chunks do not follow the topic contract ({why}), and their complete "
                f"slots cannot be re-encoded either ({about_the_log(exc, body)})"
            ) from None
        with log:
            config = dict(log.config or {})
            slot_ns = config.get("slot_ns", sc.DEFAULT_SLOT_NS)
            if not isinstance(slot_ns, int) or isinstance(slot_ns, bool) or slot_ns < 1:
                slot_ns = sc.DEFAULT_SLOT_NS
            notes = [w for w in log.warnings if "truncated" not in w]
            first = None
            with McapRecorder(
                part, config=config, d=log.d, q=log.q, with_noise=log.has_noise, slot_ns=slot_ns, overwrite=True
            ) as rec:
                for block in log.blocks():
                    first = block.first_slot if first is None else first
                    rec.write(block)
            slots = log.slots
    except OSError as exc:
        raise RecordError(f"cannot write {body}: {os_reason(exc)}") from None
    finally:
        body.unlink(missing_ok=True)
    dropped.append(
        f"the messages of the slots the cut left incomplete ({why}); the {slots:,} complete slots are re-encoded"
        + (f" ({'; '.join(notes)})" if notes else "")
    )
    return slots, first, True


__all__ = ["RecoverResult", "recover"]
