"""Look inside, check and repair MCAP logs: ``aoi-trace info``, ``info --check`` and ``recover``.

Everything here stands on the reader's record walk (:func:`.mcap_reader._scan`, which checks
every length against the file size before it reads) and on its chunk loading (decompression
bounded by the chunk's stated size, CRC check), so a damaged file is walked the same way
whichever command reads it; the ``mcap`` package supplies the record classes that parse the
summary and write the repaired file.

:func:`check` is in the spirit of ``mcap doctor``: it walks the whole file and lists every
inconsistency it finds, in one sentence each, in file order (a damaged file may have several):
the record structure, the CRCs of the chunks, of the data section and of the summary, the
summary offsets, the chunk and metadata indexes, the statistics and the message indexes against
the messages, the order of the messages of each channel, and the topic contract (docs/log-format.md):
the required topics and schemas, one message per slot per per-slot topic, contiguous slots,
``log_time = slot × slot_ns``, the publish time and the sequence number.

:func:`recover` rewrites a log that a crash, a cut or damage left unreadable into a valid one: it
keeps every chunk from the first one on that is complete, decompresses and passes its CRC check,
up to the first that does not (or, in a recorder log, up to a gap in the slots), copying their
bytes as they are with their message indexes (rebuilt from the chunk's records where they are
missing or do not match), and writes a fresh summary. The kept slots are then a contiguous
prefix of the original run, which is what ``analyze`` and ``replay`` need; what follows the first
damaged chunk is dropped, and the report says what it was. The input is only read.
"""

from __future__ import annotations

import io
import json
import os
import struct
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from mcap.data_stream import ReadDataStream, RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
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
from numpy.typing import NDArray

from aoi_trace.errors import LogError, RecordError

from . import schema as sc
from .mcap_reader import (
    MAGIC,
    RECORDER_LIBRARY_PREFIX,
    Columns,
    _channel_layout,
    _ChannelLayout,
    _Chunk,
    _Decoder,
    _decoder,
    _fast_columns,
    _File,
    _gather_records,
    _load_chunk,
    _Malformed,
    _parse_channel,
    _parse_schema,
    _Scan,
    _scan,
    _walk,
    open_log,
)
from .mcap_writer import McapRecorder, check_output_path
from .schema import DEFAULT_SLOT_NS

#: The name of the Metadata record ``recover`` adds: what it kept and dropped, from which file.
RECOVERY_METADATA_NAME = "aoi_trace.recovery"
Progress = Callable[[int, int], None]  # progress(done_bytes, total_bytes), called as a walk over the chunks goes on

_HEADER = np.dtype(
    [
        ("opcode", "u1"),
        ("length", "<u8"),
        ("channel", "<u2"),
        ("sequence", "<u4"),
        ("log_time", "<u8"),
        ("publish_time", "<u8"),
    ]
)  # the 31 bytes of a Message record before its payload, packed
_MESSAGE_MIN_BODY = 22  # channel id, sequence, log time, publish time
_CRC_READ = 8 << 20
_LOOSE_BATCH = 1 << 16
_SEQUENCE_MOD = 1 << 32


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
        head = _gather_records(np.frombuffer(buf, dtype=np.uint8), offset, _HEADER.itemsize).view(_HEADER)
        return Messages(
            offset=offset,
            length=head["length"].astype(np.int64),
            channel=head["channel"].astype(np.int64),
            sequence=head["sequence"].astype(np.int64),
            log_time=head["log_time"].copy(),
            publish_time=head["publish_time"].copy(),
            others=others,
        )

    def index_pairs(self) -> dict[int, NDArray[np.uint64]]:
        """The (log_time, offset) pairs of a MessageIndex per channel, in file order."""
        out = {}
        for cid in np.unique(self.channel).tolist():
            sel = self.channel == cid
            pairs = np.empty((int(sel.sum()), 2), dtype=np.uint64)
            pairs[:, 0] = self.log_time[sel]
            pairs[:, 1] = self.offset[sel]
            out[int(cid)] = pairs
        return out


def _read_index(f: _File, chunk: _Chunk) -> dict[int, NDArray[np.uint64]]:
    """The chunk's MessageIndex records as (log_time, offset) pairs per channel."""
    return {
        cid: np.frombuffer(f.read(pos, 16 * count), dtype="<u8").reshape(count, 2)
        for cid, (pos, count) in chunk.message_indexes.items()
    }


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
        if offsets.size and offsets[0] == 0 and int(offsets[-1]) <= n - _HEADER.itemsize:
            msgs = Messages.of(buf, offsets, [])
            ends = msgs.offset + 9 + msgs.length
            if (
                bool(np.all(np.frombuffer(buf, dtype=np.uint8)[offsets] == Opcode.MESSAGE))
                and bool(np.all(msgs.length >= _MESSAGE_MIN_BODY))
                and bool(np.all(ends[:-1] == offsets[1:]))
                and int(ends[-1]) == n
            ):
                return msgs
    return walk_messages(buf, where)


def walk_messages(buf: bytes, where: str) -> Messages:
    """The Message records of a records buffer, found by walking every record."""
    offsets: list[int] = []
    others: list[tuple[int, int, int]] = []
    for opcode, body, length in _walk(buf, where):
        if opcode == Opcode.MESSAGE:
            if length < _MESSAGE_MIN_BODY:
                raise LogError(f"{where} holds a Message record at byte {body - 9} shorter than its header")
            offsets.append(body - 9)
        else:
            others.append((opcode, body, length))
    return Messages.of(buf, np.asarray(offsets, dtype=np.int64), others)


def _register(buf: bytes, msgs: Messages, schemas: dict[int, Schema], channels: dict[int, Channel]) -> None:
    """Add the Schema and Channel records found inside a chunk (the first of each id counts)."""
    for opcode, body, length in msgs.others:
        if opcode == Opcode.CHANNEL:
            c = _parse_channel(memoryview(buf)[body : body + length])
            channels.setdefault(c.id, c)
        elif opcode == Opcode.SCHEMA:
            s = _parse_schema(memoryview(buf)[body : body + length])
            if s.id:
                schemas.setdefault(s.id, s)


def _loose_batches(f: _File, scan: _Scan) -> Iterator[bytes]:
    """Messages outside chunks (an unchunked file), copied into records buffers of bounded size."""
    for start in range(0, len(scan.loose_messages), _LOOSE_BATCH):
        parts = []
        for body, length in scan.loose_messages[start : start + _LOOSE_BATCH]:
            parts.append(f.read(body - 9, 9 + length))
        yield b"".join(parts)


def _index_mismatch(index: dict[int, NDArray[np.uint64]], msgs: Messages) -> str | None:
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


# --------------------------------------------------------------------------- summary records
def _parse(cls: Any, f: _File, offset: int, length: int) -> Any:
    """One record body parsed by the mcap package's record class (None if it does not parse)."""
    try:
        return cls.read(ReadDataStream(io.BytesIO(f.read(offset + 9, length))))
    except Exception:  # struct.error, EndOfFile, UnicodeDecodeError: a malformed record
        return None


@dataclass
class _Summary:
    schemas: list[Schema] = field(default_factory=list)
    channels: list[Channel] = field(default_factory=list)
    statistics: list[Statistics] = field(default_factory=list)
    chunk_indexes: list[ChunkIndex] = field(default_factory=list)
    metadata_indexes: list[MetadataIndex] = field(default_factory=list)
    offsets: list[SummaryOffset] = field(default_factory=list)
    attachment_indexes: int = 0
    malformed: list[str] = field(default_factory=list)
    footer: Footer | None = None


_SUMMARY_CLASSES: dict[int, tuple[str, Any]] = {
    Opcode.SCHEMA: ("schemas", Schema),
    Opcode.CHANNEL: ("channels", Channel),
    Opcode.STATISTICS: ("statistics", Statistics),
    Opcode.CHUNK_INDEX: ("chunk_indexes", ChunkIndex),
    Opcode.METADATA_INDEX: ("metadata_indexes", MetadataIndex),
    Opcode.SUMMARY_OFFSET: ("offsets", SummaryOffset),
}


def _read_summary(f: _File, scan: _Scan) -> _Summary:
    out = _Summary()
    for opcode, offset, length in scan.summary:
        if opcode == Opcode.ATTACHMENT_INDEX:
            out.attachment_indexes += 1
        entry = _SUMMARY_CLASSES.get(opcode)
        if entry is None:
            continue
        rec = _parse(entry[1], f, offset, length)
        if rec is None:
            out.malformed.append(f"the {entry[1].__name__} record at byte {offset} in the summary is malformed")
        else:
            getattr(out, entry[0]).append(rec)
    if scan.footer_offset is not None:
        out.footer = _parse(Footer, f, scan.footer_offset, 20)
    return out


# --------------------------------------------------------------------------- helpers
def _slot_ns(config: dict[str, str] | None) -> int | None:
    if not config or "slot_ns" not in config:
        return None
    try:
        value = json.loads(config["slot_ns"])
    except ValueError:
        return None
    return value if isinstance(value, int) and not isinstance(value, bool) and 1 <= value < 1 << 63 else None


def _file_crc(f: _File, start: int, end: int) -> int:
    crc = 0
    for pos in range(start, end, _CRC_READ):
        crc = zlib.crc32(f.read(pos, min(_CRC_READ, end - pos)), crc)
    return crc


def _contract_channels(scan: _Scan) -> dict[int, str]:
    return {cid: c.topic for cid, c in scan.channels.items() if c.topic in sc.TOPIC_SCHEMAS}


def _sentence(exc: Exception, path: Path) -> str:
    """A reader error as a sentence about "the log" rather than about its path."""
    text = str(exc)
    if text.startswith(f"{path} does not follow the topic contract: "):
        return text.split(": ", 1)[1]  # the check says "the topic contract:" itself
    if text.startswith(f"{path}: "):
        return text[len(str(path)) + 2 :]
    if text.startswith(f"{path} "):
        return "the log " + text[len(str(path)) + 1 :]
    return text


def _plural(n: int, word: str) -> str:
    return f"{n:,} {word}" if n == 1 else f"{n:,} {word}s"


class _Decoding:
    """Decodes the contract channels of one log's chunks into columns, for the header checks."""

    def __init__(self, scan: _Scan, d: int | None, q: int | None, fast: bool) -> None:
        self.scan = scan
        self.layouts: dict[int, _ChannelLayout] = {}
        if fast and d is not None and q is not None:
            self.layouts = {cid: _channel_layout(t, cid, d, q) for cid, t in _contract_channels(scan).items()}
        self.decoders: dict[int, _Decoder | None] = {}
        self.failed: dict[int, str] = {}

    def decoder(self, cid: int) -> _Decoder | None:
        if cid not in self.decoders:
            channel = self.scan.channels.get(cid)
            dec = None
            if channel is not None and channel.topic in sc.TOPIC_SCHEMAS:
                try:
                    dec = _decoder(channel, self.scan.schemas)
                except LogError as exc:
                    self.failed[cid] = str(exc)
            self.decoders[cid] = dec
        return self.decoders[cid]

    def columns(self, buf: bytes, msgs: Messages) -> dict[int, tuple[Columns, NDArray[np.bool_]]]:
        """Columns per contract channel, with the mask of its messages in ``msgs``."""
        contract = _contract_channels(self.scan)
        masks = {int(cid): msgs.channel == cid for cid in np.unique(msgs.channel).tolist() if cid in contract}
        if self.layouts and set(masks) <= set(self.layouts):
            fast = _fast_columns(buf, {cid: msgs.offset[m] for cid, m in masks.items()}, self.layouts)
            if fast is not None:
                return {cid: (fast[self.layouts[cid].topic], m) for cid, m in masks.items()}
        out = {}
        for cid, m in masks.items():
            dec = self.decoder(cid)
            if dec is None:
                continue
            off, length = msgs.offset[m].tolist(), msgs.length[m].tolist()
            payloads = [buf[o + _HEADER.itemsize : o + 9 + n] for o, n in zip(off, length, strict=True)]
            out[cid] = (dec.decode(payloads, msgs.log_time[m].tolist()), m)
        return out


class _Tally:
    """Counts of one kind of message-level problem, with the first example."""

    def __init__(self) -> None:
        self.counts: dict[tuple[str, str], tuple[int, str]] = {}

    def add(self, topic: str, kind: str, bad: NDArray[np.bool_], example: Callable[[int], str]) -> None:
        n = int(bad.sum())
        if n:
            count, first = self.counts.get((topic, kind), (0, ""))
            self.counts[(topic, kind)] = (count + n, first or example(int(np.argmax(bad))))

    def sentences(self) -> list[str]:
        out = []
        for (topic, kind), (n, first) in self.counts.items():
            if n == 1:  # the kinds are written for the plural
                kind = kind.replace("have ", "has ", 1).replace("are ", "is ", 1)
            out.append(f"{topic}: {_plural(n, 'message')} {kind} (the first: {first})")
        return out


# --------------------------------------------------------------------------- check
@dataclass(frozen=True, kw_only=True)
class CheckResult:
    """What :func:`check` found: ``problems`` (exit status 1 when any) and ``notes``."""

    problems: list[str]
    notes: list[str]

    @property
    def ok(self) -> bool:
        return not self.problems


def check(path: str | os.PathLike[str], *, progress: Progress | None = None) -> CheckResult:
    """Validate a log like ``mcap doctor``, plus the topic contract (docs/log-format.md).

    ``progress(done_bytes, total_bytes)``, if given, is called as the chunks are checked.

    Returns
    -------
    CheckResult
        Every problem found, one sentence each, in file order; notes for what is allowed but
        worth knowing (no message indexes, missing event channels).

    Raises
    ------
    LogError
        The file cannot be opened, is empty or is not MCAP at all.
    """
    path = Path(path)
    f = _File(path)
    try:
        return _check(f, progress)
    finally:
        f.close()


def _check(f: _File, progress: Progress | None) -> CheckResult:
    scan = _scan(f, strict=False)
    problems: list[str] = []
    notes: list[str] = list(scan.notes)
    finished = scan.footer_offset is not None and not scan.truncated
    if scan.stop_reason:
        if scan.truncated:
            problems.append(
                f"the file is truncated: {scan.stop_reason}; it has no summary or footer "
                f"(aoi-trace recover rebuilds a valid log of its complete chunks)"
            )
        else:
            problems.append(
                f"the file is damaged: {scan.stop_reason}; the records from byte {scan.stop_offset} on cannot be walked"
            )
    elif not finished:
        problems.append("the file has no footer and closing magic: it is truncated")
    for cid, ch in sorted(scan.channels.items()):
        if ch.schema_id != 0 and ch.schema_id not in scan.schemas:
            problems.append(f"the channel {cid} ({ch.topic}) refers to schema {ch.schema_id}, which is not defined")
    for offset, _length, name, values in scan.metadata:
        if values is None:
            problems.append(f"the Metadata record {name!r} at byte {offset} has a malformed map")

    # the topic contract, read by the reader (its dimensions drive the fast decoding below)
    config = scan.config_raw
    slot_ns = _slot_ns(config)
    d = q = None
    fast = False
    contract_error: str | None = None
    try:
        with open_log(f.path, validate_crc=False) as log:
            d, q, fast = log.d, log.q, log.fast_path
            notes.extend(w for w in log.warnings if "truncated" not in w)
    except LogError as exc:
        contract_error = _sentence(exc, f.path)
        if scan.stop_reason and not scan.truncated:  # the walk's own problem, said above
            contract_error = None
            notes.append("the topic contract is not checked: the reader stops at the damage too")
    decoding = _Decoding(scan, d, q, fast)

    # chunks: CRC, structure, indexes, times, order, the contract of every message
    damaged = bool(scan.stop_reason) and not scan.truncated  # the walk stopped inside a finished file
    counts: dict[int, int] = {}
    first_time: int | None = None
    last_time: int | None = None
    last_per_channel: dict[int, int] = {}
    order = _Tally()
    contract = _Tally()
    unindexed = 0
    topics = _contract_channels(scan)

    def messages(buf: bytes, msgs: Messages, where: str) -> None:
        nonlocal first_time, last_time, slot_ns
        try:
            _register(buf, msgs, scan.schemas, scan.channels)
        except _Malformed as exc:
            problems.append(f"{where} holds a malformed Schema or Channel record ({exc})")
        topics.update(_contract_channels(scan))
        if not len(msgs):
            return
        lo, hi = int(msgs.log_time.min()), int(msgs.log_time.max())
        first_time = lo if first_time is None else min(first_time, lo)
        last_time = hi if last_time is None else max(last_time, hi)
        for cid in np.unique(msgs.channel).tolist():
            sel = msgs.channel == cid
            counts[cid] = counts.get(cid, 0) + int(sel.sum())
            if cid not in scan.channels:
                problems.append(f"{where} holds messages on channel {cid}, which no Channel record defines")
                continue
            times = msgs.log_time[sel].astype(np.int64)
            prev = last_per_channel.get(cid)
            steps = np.diff(times, prepend=times[0] if prev is None else prev)

            def at(i: int, t: NDArray[np.int64] = times) -> str:
                return f"log time {int(t[i])} ns in {where}"

            order.add(
                scan.channels[cid].topic, "are older than the message before them on their channel", steps < 0, at
            )
            last_per_channel[cid] = int(times[-1])
        if contract_error is not None:
            return
        try:
            decoded = decoding.columns(buf, msgs)
        except LogError as exc:
            problems.append(f"{where}: {exc}")
            return
        for cid, (cols, mask) in decoded.items():
            topic = topics[cid]
            slot = cols["slot"]
            if slot_ns is None:
                slot_ns = _infer_slot_ns(slot, msgs.log_time[mask], notes)
            _contract_headers(contract, topic, cols, msgs, mask, slot_ns, where)

    for chunk in scan.chunks:
        if progress is not None:
            progress(chunk.offset, f.size)
        where = chunk.describe()
        try:
            buf = _load_chunk(f, chunk, validate_crc=False)
        except LogError as exc:
            problems.append(_sentence(exc, f.path))
            damaged = True
            continue
        crc = zlib.crc32(buf)
        if chunk.crc != 0 and crc != chunk.crc:
            problems.append(f"{where} fails its CRC check (stored {chunk.crc:#010x}, computed {crc:#010x})")
            damaged = True
            continue
        index = _read_index(f, chunk)
        try:
            msgs = messages_of(buf, index, where)
        except LogError as exc:
            problems.append(str(exc))
            damaged = True
            continue
        torn_index = scan.truncated and chunk is scan.chunks[-1] and chunk.index_end == scan.stop_offset
        if index and not torn_index:  # a cut inside the last chunk's indexes is the truncation itself
            why = _index_mismatch(index, msgs)
            if why:
                problems.append(f"the message indexes of {where} do not match its messages: {why}")
        elif not index and len(msgs):
            unindexed += 1
        if len(msgs) and (chunk.start_time, chunk.end_time) != (int(msgs.log_time.min()), int(msgs.log_time.max())):
            problems.append(
                f"{where} states the log times {chunk.start_time}..{chunk.end_time} ns, but its messages span "
                f"{int(msgs.log_time.min())}..{int(msgs.log_time.max())} ns"
            )
        messages(buf, msgs, where)
    for buf in _loose_batches(f, scan):
        try:
            msgs = walk_messages(buf, "the messages outside chunks")
        except LogError as exc:
            problems.append(str(exc))
            continue
        messages(buf, msgs, "the messages outside chunks")
    if unindexed:
        have = "has" if unindexed == 1 else "have"
        notes.append(f"{_plural(unindexed, 'chunk')} {have} no message indexes (readers then scan them)")
    problems.extend(order.sentences())
    for cid, why in decoding.failed.items():
        problems.append(f"the topic contract: channel {cid}: {why}")
    if contract_error is not None:
        problems.append(f"the topic contract: {contract_error}")
    elif damaged:
        notes.append("the slots of the topic contract are not checked across the damaged chunks")
    else:
        problems.extend(f"the topic contract: {s}" for s in contract.sentences())
        try:
            with open_log(f.path) as log:
                for _block in log.blocks():
                    pass
        except LogError as exc:
            problems.append(f"the topic contract: {_sentence(exc, f.path)}")

    if finished and not scan.stop_reason:
        _check_summary(f, scan, problems, notes, counts, None if damaged else (first_time, last_time))
    return CheckResult(problems=problems, notes=notes)


def _infer_slot_ns(slot: NDArray[np.int64], log_time: NDArray[np.uint64], notes: list[str]) -> int:
    """slot_ns from the first message with slot > 0 (a log without it in its configuration)."""
    k = np.flatnonzero(slot > 0)
    if k.size:
        i = int(k[0])
        ns, rest = divmod(int(log_time[i]), int(slot[i]))
        if rest == 0 and ns >= 1:
            notes.append(f"the configuration has no slot_ns; {ns:,} ns per slot is taken from the first message")
            return ns
    notes.append(f"the configuration has no slot_ns; {DEFAULT_SLOT_NS:,} ns (1 ms) per slot is assumed")
    return DEFAULT_SLOT_NS


def _contract_headers(
    tally: _Tally, topic: str, cols: Columns, msgs: Messages, mask: NDArray[np.bool_], slot_ns: int, where: str
) -> None:
    """log_time = slot × slot_ns, publish_time and sequence as docs/log-format.md §Time says, for one channel."""
    slot = cols["slot"].astype(np.int64)
    log_time = msgs.log_time[mask]
    want = slot.astype(np.uint64) * np.uint64(slot_ns)

    def example(i: int) -> str:
        return f"slot {int(slot[i])} in {where}"

    tally.add(topic, f"have a log time that is not slot × {slot_ns:,} ns", (slot < 0) | (log_time != want), example)
    if topic == sc.TOPIC_DEPARTURE:
        publish = cols["generated_slot"].astype(np.uint64) * np.uint64(slot_ns)
        kind = "have a publish time that is not generated_slot × slot_ns"
    else:
        publish = log_time
        kind = "have a publish time that differs from the log time"
    tally.add(topic, kind, msgs.publish_time[mask] != publish, example)
    key = "packet" if topic in sc.EVENT_TOPICS else "slot"
    sequence = (cols[key].astype(np.int64) % _SEQUENCE_MOD).astype(np.int64)
    kind = f"have a sequence number that is not the {key} (mod 2^32)"
    tally.add(topic, kind, msgs.sequence[mask] != sequence, example)


def _check_summary(
    f: _File,
    scan: _Scan,
    problems: list[str],
    notes: list[str],
    counts: dict[int, int],
    times: tuple[int | None, int | None] | None,
) -> None:
    """DataEnd and its CRC, the footer, the summary CRC and offsets, the indexes and statistics."""
    summary = _read_summary(f, scan)
    problems.extend(summary.malformed)
    if scan.data_end_offset is None:
        problems.append("the file has no DataEnd record after its data section")
    elif scan.data_end_crc:
        crc = _file_crc(f, 0, scan.data_end_offset)
        if crc != scan.data_end_crc:
            problems.append(
                f"the data section fails its CRC check (stored {scan.data_end_crc:#010x}, computed {crc:#010x})"
            )
    footer = summary.footer
    assert scan.footer_offset is not None
    if footer is None:
        problems.append("the Footer record is malformed")
        return
    first_summary = scan.summary[0][1] if scan.summary else None
    if footer.summary_start != (first_summary or 0):
        problems.append(
            f"the footer says the summary starts at byte {footer.summary_start}, but it starts at byte "
            f"{first_summary or 0}"
        )
    elif footer.summary_crc and first_summary is not None:
        crc = _file_crc(f, first_summary, scan.footer_offset + 9 + 16)
        if crc != footer.summary_crc:
            problems.append(
                f"the summary fails its CRC check (stored {footer.summary_crc:#010x}, computed {crc:#010x})"
            )
    offsets_at = [off for op, off, _ in scan.summary if op == Opcode.SUMMARY_OFFSET]
    if footer.summary_offset_start != (offsets_at[0] if offsets_at else 0):
        problems.append(
            f"the footer says the summary offsets start at byte {footer.summary_offset_start}, but they start at "
            f"byte {offsets_at[0] if offsets_at else 0}"
        )
    records = {off: (op, 9 + length) for op, off, length in scan.summary}
    for so in summary.offsets:
        pos, end, bad = so.group_start, so.group_start + so.group_length, False
        while pos < end and not bad:
            op, size = records.get(pos, (None, 0))
            bad = op != so.group_opcode
            pos += size
        group = [off for off, (op, _) in records.items() if op == so.group_opcode]
        if bad or pos != end or any(not so.group_start <= off < end for off in group):
            problems.append(
                f"the summary offset of the {_opcode_label(so.group_opcode)} group (bytes {so.group_start}.."
                f"{end}) does not match the summary's records"
            )

    # the summary's schemas and channels repeat the data section's
    for rec, table, kind in [(s, scan.schemas, "schema") for s in summary.schemas] + [
        (c, scan.channels, "channel") for c in summary.channels
    ]:
        mine = table.get(rec.id)
        if mine is not None and mine != rec:
            problems.append(f"the summary's {kind} {rec.id} differs from the one in the data section")

    # chunk indexes
    if summary.chunk_indexes:
        by_offset = {ci.chunk_start_offset: ci for ci in summary.chunk_indexes}
        for chunk in scan.chunks:
            ci = by_offset.pop(chunk.offset, None)
            if ci is None:
                problems.append(f"{chunk.describe()} has no chunk index in the summary")
                continue
            want = {
                "chunk_length": chunk.record_end - chunk.offset,
                "message_index_offsets": {cid: pos - 15 for cid, (pos, _) in chunk.message_indexes.items()},
                "message_index_length": chunk.index_end - chunk.record_end,
                "compression": chunk.compression,
                "compressed_size": chunk.data_length,
                "uncompressed_size": chunk.uncompressed_size,
                "message_start_time": chunk.start_time,
                "message_end_time": chunk.end_time,
            }
            wrong = [k for k, v in want.items() if getattr(ci, k) != v]
            if wrong:
                problems.append(f"the chunk index of {chunk.describe()} is wrong about its {', '.join(wrong)}")
        for offset in sorted(by_offset):
            problems.append(f"the summary has a chunk index for byte {offset}, where no chunk starts")
    elif scan.chunks:
        notes.append("the summary has no chunk indexes (readers then scan the file)")

    # metadata indexes
    if summary.metadata_indexes or scan.metadata:
        records_at = {offset: (length, name) for offset, length, name, _ in scan.metadata}
        indexed = set()
        for mi in summary.metadata_indexes:
            if records_at.get(mi.offset) != (mi.length, mi.name):
                problems.append(f"the metadata index of {mi.name!r} does not point at its Metadata record")
            indexed.add(mi.offset)
        for offset, (_, name) in records_at.items():
            if summary.metadata_indexes and offset not in indexed:
                problems.append(f"the Metadata record {name!r} at byte {offset} has no metadata index")
        if not summary.metadata_indexes:
            notes.append("the summary has no metadata indexes")

    # statistics
    if not summary.statistics:
        notes.append("the summary has no Statistics record")
        return
    if len(summary.statistics) > 1:
        problems.append("the summary has more than one Statistics record")
    st = summary.statistics[0]
    if times is None:
        notes.append("the statistics are not checked against the damaged chunks")
        return
    first_time, last_time = times
    actual: dict[str, int] = {
        "message_count": sum(counts.values()),
        "chunk_count": len(scan.chunks),
        "schema_count": len(scan.schemas),
        "channel_count": len(scan.channels),
        "metadata_count": len(scan.metadata),
        "attachment_count": scan.attachments,
        "message_start_time": first_time or 0,
        "message_end_time": last_time or 0,
    }
    for key, value in actual.items():
        if getattr(st, key) != value:
            problems.append(f"the statistics give {key} = {getattr(st, key)}, but the file has {value}")
    for cid in sorted(set(st.channel_message_counts) | set(counts)):
        stated, held = st.channel_message_counts.get(cid, 0), counts.get(cid, 0)
        if stated != held:
            topic = scan.channels[cid].topic if cid in scan.channels else f"channel {cid}"
            problems.append(f"the statistics count {stated:,} messages on {topic}, the file holds {held:,}")


def _opcode_label(opcode: int) -> str:
    try:
        return Opcode(opcode).name.title().replace("_", "")
    except ValueError:
        return f"opcode-{opcode:#x}"


# --------------------------------------------------------------------------- info
def describe(path: str | os.PathLike[str]) -> dict[str, Any]:
    """What is in a log, as ``aoi-trace info --json`` prints it.

    Container facts come from the record walk and the summary (or, without one, the message
    indexes); the slots, dimensions and warnings from the reader. A log the reader cannot read is
    still described, with the reader's sentence under ``"error"``.

    Raises
    ------
    LogError
        The file cannot be opened, is empty or is not MCAP at all.
    """
    path = Path(path)
    f = _File(path)
    try:
        scan = _scan(f, strict=False)
        summary = _read_summary(f, scan) if scan.footer_offset is not None and not scan.truncated else _Summary()
        counts = _message_counts(f, scan, summary)
    finally:
        f.close()
    config: dict[str, Any] | None = None
    if scan.config_raw is not None:
        config = {}
        for key, text in scan.config_raw.items():
            try:
                config[key] = json.loads(text)
            except ValueError:
                config[key] = text
    slot_ns = _slot_ns(scan.config_raw)
    out: dict[str, Any] = {
        "path": str(path),
        "bytes": f.size,
        "library": scan.library,
        "profile": scan.profile,
        "finished": scan.footer_offset is not None and not scan.truncated and not scan.stop_reason,
        "damage": scan.stop_reason or None,
    }
    reader: dict[str, Any] = {"slots": None, "first_slot": None, "d": None, "q": None, "noise": None}
    warnings: list[str] = list(scan.notes)
    error = None
    try:
        with open_log(path) as log:
            reader.update(slots=log.slots, d=log.d, q=log.q, noise=log.has_noise)
            warnings = list(log.warnings)
            if log.slots:
                blocks = log.blocks()
                first = next(blocks, None)
                close = getattr(blocks, "close", None)
                if close is not None:
                    close()  # a generator: stops the reading threads
                reader["first_slot"] = None if first is None else first.first_slot
    except LogError as exc:
        error = str(exc)
    times = [(c.start_time, c.end_time) for c in scan.chunks if c.uncompressed_size]
    start = min((t[0] for t in times), default=None)
    end = max((t[1] for t in times), default=None)
    if summary.statistics and summary.statistics[0].message_count:
        start, end = summary.statistics[0].message_start_time, summary.statistics[0].message_end_time
    by_topic: dict[str, int] = {}
    topics = []
    for cid, ch in sorted(scan.channels.items()):
        schema = scan.schemas.get(ch.schema_id)
        n = counts.get(cid)
        topics.append(
            {
                "topic": ch.topic,
                "channel": cid,
                "messages": n,
                "message_encoding": ch.message_encoding,
                "schema": None if schema is None else schema.name,
                "schema_encoding": None if schema is None else schema.encoding,
            }
        )
        by_topic[ch.topic] = by_topic.get(ch.topic, 0) + (n or 0)
    compressed = [c.data_length for c in scan.chunks]
    uncompressed = [c.uncompressed_size for c in scan.chunks]
    compressions: dict[str, int] = {}
    for c in scan.chunks:
        compressions[c.compression or "none"] = compressions.get(c.compression or "none", 0) + 1
    slots = reader["slots"]
    out.update(
        {
            "slots": slots,
            "first_slot": reader["first_slot"],
            "slot_ns": slot_ns,
            "duration_s": None if slots is None or slot_ns is None else slots * slot_ns / 1e9,
            "log_time_ns": None if start is None else [int(start), int(end or start)],
            "packets": by_topic.get(sc.TOPIC_DEPARTURE, 0) if slots is not None else None,
            "samples": by_topic.get(sc.TOPIC_SAMPLE, 0) if slots is not None else None,
            "d": reader["d"],
            "q": reader["q"],
            "noise": reader["noise"],
            "topics": topics,
            "messages": sum(v for v in counts.values() if v is not None),
            "chunks": {
                "count": len(scan.chunks),
                "compression": compressions,
                "compressed_bytes": sum(compressed),
                "uncompressed_bytes": sum(uncompressed),
                "largest_uncompressed": max(uncompressed, default=0),
                "smallest_uncompressed": min(uncompressed, default=0),
                "message_index_bytes": sum(c.index_end - c.record_end for c in scan.chunks),
            },
            "unchunked_messages": len(scan.loose_messages),
            "metadata": [name for _, _, name, _ in scan.metadata],
            "attachments": scan.attachments,
            "config": config,
            "recovery": _recovery_of(scan),
            "warnings": warnings,
            "error": error,
        }
    )
    return out


def _recovery_of(scan: _Scan) -> dict[str, Any] | None:
    for _, _, name, values in scan.metadata:
        if name == RECOVERY_METADATA_NAME and values is not None:
            out: dict[str, Any] = {}
            for k, v in values.items():
                try:
                    out[k] = json.loads(v)
                except ValueError:
                    out[k] = v
            return out
    return None


def _message_counts(f: _File, scan: _Scan, summary: _Summary) -> dict[int, int | None]:
    """Messages per channel: from the statistics, else the message indexes, else by walking chunks."""
    if summary.statistics:
        st = summary.statistics[0]
        return {cid: st.channel_message_counts.get(cid, 0) for cid in scan.channels}
    counts: dict[int, int | None] = {cid: 0 for cid in scan.channels}
    for chunk in scan.chunks:
        torn = scan.truncated and chunk is scan.chunks[-1] and chunk.index_end == scan.stop_offset
        if chunk.message_indexes and not torn:
            per = {cid: n for cid, (_, n) in chunk.message_indexes.items()}
        else:
            try:
                msgs = walk_messages(_load_chunk(f, chunk, validate_crc=True), chunk.describe())
            except LogError:
                continue
            per = {int(c): int(n) for c, n in zip(*np.unique(msgs.channel, return_counts=True), strict=True)}
        for cid, n in per.items():
            counts[cid] = (counts.get(cid) or 0) + n
    for buf in _loose_batches(f, scan):
        try:
            msgs = walk_messages(buf, "the messages outside chunks")
        except LogError:
            continue
        for c, n in zip(*np.unique(msgs.channel, return_counts=True), strict=True):
            counts[int(c)] = (counts.get(int(c)) or 0) + int(n)
    return counts


# --------------------------------------------------------------------------- recover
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
            raise RecordError(f"cannot create {path}: {exc.strerror or exc}") from None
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
            raise RecordError(f"cannot write {self.path}: {exc.strerror or exc}") from None
        self.offset += len(data)
        if data_section:
            self.crc = zlib.crc32(data, self.crc)
        return at

    def close(self) -> None:
        try:
            self.fh.close()
        except OSError as exc:
            raise RecordError(f"cannot write {self.path}: {exc.strerror or exc}") from None


def _record(write: Callable[[RecordBuilder], None]) -> bytes:
    builder = RecordBuilder()
    write(builder)
    return bytes(builder.end())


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
    f = _File(src)  # a LogError if it cannot be opened
    try:
        part = _output_paths(src, dst, force)
        scan = _scan(f, strict=False)
        out = _Out(part, force)
        try:
            kept, dropped = _copy(f, scan, out, progress)
            out.close()
        except BaseException:
            out.fh.close()
            part.unlink(missing_ok=True)
            raise
    finally:
        f.close()
    try:
        slots, first, reencoded = _verify(src, part, dropped)
        part.replace(dst)
    except BaseException:
        part.unlink(missing_ok=True)
        raise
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


def _same_file(a: Path, b: Path) -> bool:
    try:
        return a.exists() and b.exists() and a.samefile(b)
    except OSError:
        return False


def _output_paths(src: Path, dst: Path, force: bool) -> Path:
    """Check the output and choose the name it is written under (never the input's)."""
    if _same_file(src, dst):
        raise RecordError(f"the output {dst} is the input; recover never modifies its input")
    check_output_path(dst, force=force, example="fixed.mcap")
    part = dst.with_name(dst.name + ".partial")
    if _same_file(src, part):  # recover run.mcap.partial -o run.mcap
        part = dst.with_name(dst.name + ".recover.partial")
    if part.exists() and not force:
        raise RecordError(f"{part} exists (left by an interrupted recover?); remove it, or use --force")
    return part


def _slot_range(times: tuple[int, int], slot_ns: int | None) -> str:
    if slot_ns is None:
        return f"log times {times[0]:,}..{times[1]:,} ns"
    return f"slots {times[0] // slot_ns:,}..{times[1] // slot_ns:,}"


def _copy(f: _File, scan: _Scan, out: _Out, progress: Progress | None) -> tuple[int, list[str]]:
    """Write the recoverable part of the input into ``out``; (chunks kept, what was dropped)."""
    slot_ns = _slot_ns(scan.config_raw)
    recorder = scan.library.startswith(RECORDER_LIBRARY_PREFIX)
    dropped: list[str] = []
    channels: dict[int, Channel] = dict(scan.channels)
    schemas: dict[int, Schema] = dict(scan.schemas)

    # the records before the chunks: magic, Header, Schemas, Channels, Metadata
    head = bytearray(MAGIC)
    head += _record(Header(profile=scan.profile, library=scan.library).write)
    for s in schemas.values():
        head += _record(s.write)
    for c in channels.values():
        head += _record(c.write)
    out.write(bytes(head))
    for _, _, name, values in scan.metadata:
        if values is None:
            dropped.append(f"the Metadata record {name!r} (its map is malformed)")
            continue
        data = _record(Metadata(name=name, metadata=values).write)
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
            buf = _load_chunk(f, chunk, validate_crc=True)
            msgs = messages_of(buf, _read_index(f, chunk), chunk.describe())
        except LogError as exc:
            reason = _sentence(exc, f.path).split("; the file is damaged")[0]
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
            _register(buf, msgs, schemas, channels)
        except _Malformed:
            pass  # the reader, reading the output back, says what is wrong with it
        kept += 1
        if chunk.uncompressed_size:
            prev_end = chunk.end_time
    if stop_at is not None:
        rest = scan.chunks[stop_at + 1 :]
        if rest:
            times = (min(c.start_time for c in rest), max(c.end_time for c in rest))
            dropped.append(
                f"the {_plural(len(rest), 'chunk')} after it ({_slot_range(times, slot_ns)}), so that the "
                "recovered slots stay contiguous; they are still in the input"
            )
    if scan.loose_messages:
        if scan.chunks:
            dropped.append(f"{_plural(len(scan.loose_messages), 'message')} outside chunks")
        else:
            for buf in _loose_batches(f, scan):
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
        dropped.append(f"{_plural(scan.attachments, 'attachment')} (recover does not copy attachments)")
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
    data = _record(Metadata(name=RECOVERY_METADATA_NAME, metadata=values).write)
    # a Metadata record after the chunks is valid MCAP; the index tells readers where it is
    at = out.write(data)
    out.metadata_indexes.append(MetadataIndex(offset=at, length=len(data), name=RECOVERY_METADATA_NAME))
    _write_summary(out, schemas, channels, kept, len(out.metadata_indexes))
    return kept, dropped


def _torn(f: _File, scan: _Scan) -> str:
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
    for cid, n in zip(*np.unique(msgs.channel, return_counts=True), strict=True):
        out.counts[int(cid)] = out.counts.get(int(cid), 0) + int(n)
    lo, hi = int(msgs.log_time.min()), int(msgs.log_time.max())
    out.start = lo if out.start is None else min(out.start, lo)
    out.end = hi if out.end is None else max(out.end, hi)


def _write_chunk(f: _File, chunk: _Chunk, buf: bytes, msgs: Messages, out: _Out) -> None:
    """One chunk and its message indexes: the input's bytes, with indexes rebuilt if they do not fit."""
    times = (int(msgs.log_time.min()), int(msgs.log_time.max())) if len(msgs) else (0, 0)
    if (chunk.start_time, chunk.end_time) == times:
        record = f.read(chunk.offset, chunk.record_end - chunk.offset)
    else:  # the header's times are not covered by the CRC: write them as the messages say
        builder = RecordBuilder()
        builder.start_record(Opcode.CHUNK)
        builder.write8(times[0])
        builder.write8(times[1])
        builder.write8(chunk.uncompressed_size)
        builder.write4(chunk.crc)
        builder.write_prefixed_string(chunk.compression)
        builder.write8(chunk.data_length)
        builder.write(f.read(chunk.data_offset, chunk.data_length))
        builder.finish_record()
        record = bytes(builder.end())
    index = _read_index(f, chunk)
    offsets: dict[int, int] = {}
    start = out.offset
    if index and _index_mismatch(index, msgs) is None:
        records = f.read(chunk.record_end, chunk.index_end - chunk.record_end)
        for cid, (pos, _) in chunk.message_indexes.items():
            offsets[cid] = start + len(record) + (pos - 15 - chunk.record_end)
    else:
        builder = RecordBuilder()
        for cid, pairs in sorted(msgs.index_pairs().items()):
            offsets[cid] = start + len(record) + builder.count
            builder.start_record(Opcode.MESSAGE_INDEX)
            builder.write2(cid)
            builder.write4(pairs.nbytes)
            builder.write(np.ascontiguousarray(pairs, dtype="<u8").tobytes())
            builder.finish_record()
        records = bytes(builder.end())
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
    data_end = _record(DataEnd(data_section_crc=out.crc).write)
    summary_start = out.offset + len(data_end)
    groups: list[tuple[int, bytes]] = []

    def group(opcode: int, records: list[Any]) -> None:
        if records:
            builder = RecordBuilder()
            for r in records:
                r.write(builder)
            groups.append((opcode, bytes(builder.end())))

    group(Opcode.SCHEMA, [s for s in schemas.values() if s.id])
    group(Opcode.CHANNEL, list(channels.values()))
    stats = Statistics(
        message_count=sum(out.counts.values()),
        schema_count=len([s for s in schemas.values() if s.id]),
        channel_count=len(channels),
        attachment_count=0,
        metadata_count=metadata,
        chunk_count=chunks,
        message_start_time=out.start or 0,
        message_end_time=out.end or 0,
        channel_message_counts=dict(sorted(out.counts.items())),
    )
    group(Opcode.STATISTICS, [stats])
    group(Opcode.CHUNK_INDEX, out.chunk_indexes)
    group(Opcode.METADATA_INDEX, out.metadata_indexes)
    builder = RecordBuilder()
    position = summary_start
    for opcode, data in groups:
        SummaryOffset(group_opcode=opcode, group_start=position, group_length=len(data)).write(builder)
        position += len(data)
    summary = b"".join(g for _, g in groups) + bytes(builder.end())
    footer = _record(Footer(summary_start=summary_start, summary_offset_start=position, summary_crc=0).write)
    crc = zlib.crc32(footer[:-4], zlib.crc32(summary))
    footer = footer[:-4] + struct.pack("<I", crc)
    out.write(data_end, data_section=False)
    out.write(summary + footer + MAGIC, data_section=False)


def _verify(src: Path, part: Path, dropped: list[str]) -> tuple[int, int | None, bool]:
    """Read the recovered file back whole; re-encode it when another writer's chunks split slots."""
    try:
        with open_log(part) as log:
            first = None
            for block in log.blocks():
                first = block.first_slot if first is None else first
            return log.slots, first, False
    except LogError as exc:
        why = _sentence(exc, part)
    return _reencode(src, part, dropped, why)


def _reencode(src: Path, part: Path, dropped: list[str], why: str) -> tuple[int, int | None, bool]:
    """Re-encode the copied chunks' complete slots with the recorder (their chunks split slots).

    The copied data section alone (no summary) is what the reader recovers from a truncated file:
    it keeps the slots all of whose messages are there, up to the first gap.
    """

    f = _File(part)
    try:
        data_end = _scan(f).data_end_offset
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
                f"slots cannot be re-encoded either ({_sentence(exc, body)})"
            ) from None
        with log:
            config = dict(log.config or {})
            slot_ns = config.get("slot_ns", DEFAULT_SLOT_NS)
            if not isinstance(slot_ns, int) or isinstance(slot_ns, bool) or slot_ns < 1:
                slot_ns = DEFAULT_SLOT_NS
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
        raise RecordError(f"cannot write {body}: {exc.strerror or exc}") from None
    finally:
        body.unlink(missing_ok=True)
    dropped.append(
        f"the messages of the slots the cut left incomplete ({why}); the {slots:,} complete slots are re-encoded"
        + (f" ({'; '.join(notes)})" if notes else "")
    )
    return slots, first, True


__all__ = ["RECOVERY_METADATA_NAME", "CheckResult", "RecoverResult", "check", "describe", "messages_of", "recover"]
