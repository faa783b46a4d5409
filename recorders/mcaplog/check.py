"""MCAP → check: ``aoi-trace info --check``, every inconsistency of a log in one sentence each.

:func:`check` is in the spirit of ``mcap doctor``: it walks the whole file (:func:`.walk.scan_file`,
which checks every length against the file size before it reads) and lists every inconsistency
it finds, in file order (a damaged file may have several): the record structure, the CRCs of the
chunks (:func:`.chunks.load_chunk`), of the data section and of the summary, the summary offsets,
the chunk and metadata indexes, the statistics and the message indexes against the messages, the
order of the messages of each channel, and the topic contract (docs/log-format.md): the required
topics and schemas, one message per slot per per-slot topic, contiguous slots,
``log_time = slot × slot_ns``, the publish time and the sequence number. The topic contract is
checked only in a file that claims to be an aoi-trace log (:meth:`.walk.Scan.claims_aoi_trace`);
any other MCAP file, a ROS 2 bag for one, is checked as MCAP. A network log (docs/log-format.md
§Network logs) is held to the same rules on every loop's topics and on ``/channel/schedule``, and
read through :func:`.network_reader.open_network_log`.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from mcap.opcode import Opcode
from numpy.typing import NDArray

from aoi_trace.errors import LogError

from . import schema as sc
from .chunks import (
    Messages,
    crc_mismatch,
    index_mismatch,
    load_chunk,
    loose_batches,
    messages_of,
    read_index,
    walk_messages,
)
from .decoding import Columns, Decoder, decoder
from .fast import fast_columns
from .logconfig import slot_ns_of
from .network_reader import is_network_log, open_network_log
from .reader import open_log
from .records import Malformed, MessageLayout, message_layout, opcode_name
from .summary import read_summary
from .walk import LogFile, Progress, Scan, about_the_log, plural, scan_file

_SEQUENCE_MOD = 1 << 32


class _Decoding:
    """Decodes the contract channels of one log's chunks into columns, for the header checks."""

    def __init__(
        self,
        scan: Scan,
        d: int | None,
        q: int | None,
        fast: bool,
        loop_dims: tuple[tuple[int, int], ...] | None = None,
    ) -> None:
        self.scan = scan
        self.layouts: dict[int, MessageLayout] = {}
        if fast and loop_dims is not None:  # a network log: each loop's own dimensions
            for cid, t in scan.contract_channels().items():
                split = sc.split_loop_topic(t)
                dims = (1, 0) if split is None else loop_dims[split[0] - 1] if split[0] <= len(loop_dims) else None
                if dims is not None:
                    self.layouts[cid] = message_layout(t, cid, *dims)
        elif fast and d is not None and q is not None:
            self.layouts = {cid: message_layout(t, cid, d, q) for cid, t in scan.contract_channels().items()}
        self.decoders: dict[int, Decoder | None] = {}
        self.failed: dict[int, str] = {}

    def decoder(self, cid: int) -> Decoder | None:
        if cid not in self.decoders:
            channel = self.scan.channels.get(cid)
            dec = None
            if channel is not None and sc.is_contract_topic(channel.topic):
                try:
                    dec = decoder(channel, self.scan.schemas)
                except LogError as exc:
                    self.failed[cid] = str(exc)
            self.decoders[cid] = dec
        return self.decoders[cid]

    def columns(self, buf: bytes, msgs: Messages) -> dict[int, tuple[Columns, NDArray[np.bool_]]]:
        """Columns per contract channel, with the mask of its messages in ``msgs``."""
        contract = self.scan.contract_channels()
        masks = {cid: msgs.channel == cid for cid in msgs.channels() if cid in contract}
        if self.layouts and set(masks) <= set(self.layouts):
            fast = fast_columns(buf, {cid: msgs.offset[m] for cid, m in masks.items()}, self.layouts)
            if fast is not None:
                return {cid: (fast[self.layouts[cid].topic], m) for cid, m in masks.items()}
        out = {}
        for cid, m in masks.items():
            dec = self.decoder(cid)
            if dec is None:
                continue
            out[cid] = (dec.decode_messages(buf, msgs, m), m)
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
            out.append(f"{topic}: {plural(n, 'message')} {kind} (the first: {first})")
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
    f = LogFile(path)
    try:
        return _check(f, progress)
    finally:
        f.close()


def _check(f: LogFile, progress: Progress | None) -> CheckResult:
    scan = scan_file(f, strict=False)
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
    slot_ns = slot_ns_of(config)
    d = q = None
    fast = False
    contract_error: str | None = None
    aoi_trace_log = scan.claims_aoi_trace()
    if not aoi_trace_log:  # a ROS 2 bag, another tool's recording: checked as MCAP only
        notes.append("not an aoi-trace log (no aoi_trace.config, no contract topic): the topic contract is not checked")
    network = aoi_trace_log and is_network_log(scan)
    loop_dims: tuple[tuple[int, int], ...] | None = None
    try:
        if network:  # the per-loop contract (docs/log-format.md §Network logs)
            with open_network_log(f.path, validate_crc=False) as net:
                loop_dims, fast = net.dims, net.fast_path
                notes.extend(w for w in net.warnings if "truncated" not in w)
        elif aoi_trace_log:
            with open_log(f.path, validate_crc=False) as log:
                d, q, fast = log.d, log.q, log.fast_path
                notes.extend(w for w in log.warnings if "truncated" not in w)
    except LogError as exc:
        contract_error = about_the_log(exc, f.path)
        if scan.stop_reason and not scan.truncated:  # the walk's own problem, said above
            contract_error = None
            notes.append("the topic contract is not checked: the reader stops at the damage too")
    decoding = _Decoding(scan, d, q, fast, loop_dims)

    # chunks: CRC, structure, indexes, times, order, the contract of every message
    damaged = bool(scan.stop_reason) and not scan.truncated  # the walk stopped inside a finished file
    counts: dict[int, int] = {}
    first_time: int | None = None
    last_time: int | None = None
    last_per_channel: dict[int, int] = {}
    order = _Tally()
    contract = _Tally()
    unindexed = 0
    topics = scan.contract_channels()

    def messages(buf: bytes, msgs: Messages, where: str) -> None:
        nonlocal first_time, last_time, slot_ns
        try:
            for opcode, body, length in msgs.others:  # records defined inside the chunk
                scan.register(opcode, buf[body : body + length])
        except Malformed as exc:
            problems.append(f"{where} holds a malformed Schema or Channel record ({exc})")
        topics.update(scan.contract_channels())
        if not len(msgs):
            return
        lo, hi = int(msgs.log_time.min()), int(msgs.log_time.max())
        first_time = lo if first_time is None else min(first_time, lo)
        last_time = hi if last_time is None else max(last_time, hi)
        for cid in msgs.channels():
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
        if contract_error is not None or not aoi_trace_log:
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
            buf = load_chunk(f, chunk, validate_crc=False)
        except LogError as exc:
            problems.append(about_the_log(exc, f.path))
            damaged = True
            continue
        bad = crc_mismatch(chunk, buf)
        if bad is not None:
            problems.append(f"{where} fails its CRC check (stored {bad[0]:#010x}, computed {bad[1]:#010x})")
            damaged = True
            continue
        index = read_index(f, chunk)
        try:
            msgs = messages_of(buf, index, where)
        except LogError as exc:
            problems.append(str(exc))
            damaged = True
            continue
        if index and not scan.torn_index(chunk):  # a cut inside the last chunk's indexes is the truncation itself
            why = index_mismatch(index, msgs)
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
    for buf in loose_batches(f, scan):
        try:
            msgs = walk_messages(buf, "the messages outside chunks")
        except LogError as exc:
            problems.append(str(exc))
            continue
        messages(buf, msgs, "the messages outside chunks")
    if unindexed:
        have = "has" if unindexed == 1 else "have"
        notes.append(f"{plural(unindexed, 'chunk')} {have} no message indexes (readers then scan them)")
    problems.extend(order.sentences())
    for cid, why in decoding.failed.items():
        problems.append(f"the topic contract: channel {cid}: {why}")
    if contract_error is not None:
        problems.append(f"the topic contract: {contract_error}")
    elif damaged and aoi_trace_log:
        notes.append("the slots of the topic contract are not checked across the damaged chunks")
    elif aoi_trace_log:
        problems.extend(f"the topic contract: {s}" for s in contract.sentences())
        try:
            if network:
                with open_network_log(f.path) as net:
                    for _network_block in net.blocks():
                        pass
            else:
                with open_log(f.path) as log:
                    for _block in log.blocks():
                        pass
        except LogError as exc:
            problems.append(f"the topic contract: {about_the_log(exc, f.path)}")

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
    notes.append(f"the configuration has no slot_ns; {sc.DEFAULT_SLOT_NS:,} ns (1 ms) per slot is assumed")
    return sc.DEFAULT_SLOT_NS


def _contract_headers(
    tally: _Tally, topic: str, cols: Columns, msgs: Messages, mask: NDArray[np.bool_], slot_ns: int, where: str
) -> None:
    """log_time = slot × slot_ns, publish_time and sequence as docs/log-format.md §Time says, for one channel."""
    split = sc.split_loop_topic(topic)
    base = topic if split is None else split[1]  # a loop's topic follows its contract topic's rules
    slot = cols["slot"].astype(np.int64)
    log_time = msgs.log_time[mask]
    want = slot.astype(np.uint64) * np.uint64(slot_ns)

    def example(i: int) -> str:
        return f"slot {int(slot[i])} in {where}"

    tally.add(topic, f"have a log time that is not slot × {slot_ns:,} ns", (slot < 0) | (log_time != want), example)
    if base == sc.TOPIC_DEPARTURE:
        publish = cols["generated_slot"].astype(np.uint64) * np.uint64(slot_ns)
        kind = "have a publish time that is not generated_slot × slot_ns"
    else:
        publish = log_time
        kind = "have a publish time that differs from the log time"
    tally.add(topic, kind, msgs.publish_time[mask] != publish, example)
    key = "packet" if base in sc.EVENT_TOPICS else "slot"
    sequence = (cols[key].astype(np.int64) % _SEQUENCE_MOD).astype(np.int64)
    kind = f"have a sequence number that is not the {key} (mod 2^32)"
    tally.add(topic, kind, msgs.sequence[mask] != sequence, example)


def _check_summary(
    f: LogFile,
    scan: Scan,
    problems: list[str],
    notes: list[str],
    counts: dict[int, int],
    times: tuple[int | None, int | None] | None,
) -> None:
    """DataEnd and its CRC, the footer, the summary CRC and offsets, the indexes and statistics."""
    summary = read_summary(f, scan)
    problems.extend(summary.malformed)
    if scan.data_end_offset is None:
        problems.append("the file has no DataEnd record after its data section")
    elif scan.data_end_crc:
        crc = f.crc(0, scan.data_end_offset)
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
        crc = f.crc(first_summary, scan.footer_offset + 9 + 16)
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
                f"the summary offset of the {opcode_name(so.group_opcode)} group (bytes {so.group_start}.."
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


__all__ = ["CheckResult", "check"]
