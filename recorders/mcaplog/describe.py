"""MCAP → read: ``aoi-trace info``, what is in a log, from its records and the reader.

Container facts come from the record walk (:func:`.walk.scan_file`) and the summary
(:func:`.summary.read_summary`), or, without one, the message indexes; the slots, dimensions and
warnings from the reader.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from aoi_trace.errors import LogError

from . import schema as sc
from .chunks import load_chunk, loose_batches, walk_messages
from .logconfig import decode_values, slot_ns_of
from .network_reader import is_network_log, open_network_log
from .reader import open_log
from .summary import Summary, read_summary
from .walk import LogFile, Scan, scan_file


def describe(path: str | os.PathLike[str]) -> dict[str, Any]:
    """What is in a log, as ``aoi-trace info --json`` prints it.

    Container facts come from the record walk and the summary (or, without one, the message
    indexes); the slots, dimensions and warnings from the reader. A log the reader cannot read is
    still described, with the reader's sentence under ``"error"``. A file that does not claim to be
    an aoi-trace log (:meth:`.walk.Scan.claims_aoi_trace`; ``"aoi_trace_log"`` false) is described
    by its records alone, as ``mcap info`` does, its slots null.

    Raises
    ------
    LogError
        The file cannot be opened, is empty or is not MCAP at all.
    """
    path = Path(path)
    f = LogFile(path)
    try:
        scan = scan_file(f, strict=False)
        summary = read_summary(f, scan) if scan.footer_offset is not None and not scan.truncated else Summary()
        counts = _message_counts(f, scan, summary)
    finally:
        f.close()
    config = None if scan.config_raw is None else decode_values(scan.config_raw)
    slot_ns = slot_ns_of(scan.config_raw)
    out: dict[str, Any] = {
        "path": str(path),
        "bytes": f.size,
        "library": scan.library,
        "profile": scan.profile,
        "finished": scan.footer_offset is not None and not scan.truncated and not scan.stop_reason,
        "truncated": scan.truncated,  # no footer and closing magic
        "damage": scan.stop_reason or None,
    }
    reader: dict[str, Any] = {"slots": None, "first_slot": None, "d": None, "q": None, "noise": None}
    warnings: list[str] = list(scan.notes)
    error = None
    loops: list[dict[str, Any]] | None = None
    aoi_trace_log = scan.claims_aoi_trace()
    try:
        if aoi_trace_log and is_network_log(scan):  # every loop's dimensions (docs/log-format.md §Network logs)
            with open_network_log(path) as net:
                reader["slots"] = net.slots
                loops = [
                    {"loop": i, "d": d, "q": q, "noise": noise}
                    for i, ((d, q), noise) in enumerate(zip(net.dims, net.has_noise, strict=True), start=1)
                ]
                warnings = list(net.warnings)
                if net.slots:
                    network_blocks = net.blocks()
                    head = next(network_blocks, None)
                    getattr(network_blocks, "close", lambda: None)()  # a generator: stops the reading threads
                    reader["first_slot"] = None if head is None else int(head.slot[0])
        elif aoi_trace_log:  # any other MCAP file (a ROS 2 bag) is described by its records: it has no slots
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
        split = sc.split_loop_topic(ch.topic)
        base = ch.topic if split is None else split[1]  # a network log: every loop's packets
        by_topic[base] = by_topic.get(base, 0) + (n or 0)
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
            **({} if loops is None else {"loops": loops}),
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
            "aoi_trace_log": aoi_trace_log,
            "config": config,
            "recovery": _recovery_of(scan),
            "warnings": warnings,
            "error": error,
        }
    )
    return out


def _recovery_of(scan: Scan) -> dict[str, Any] | None:
    for _, _, name, values in scan.metadata:
        if name == sc.RECOVERY_METADATA_NAME and values is not None:
            return decode_values(values)
    return None


def _message_counts(f: LogFile, scan: Scan, summary: Summary) -> dict[int, int | None]:
    """Messages per channel: from the statistics, else the message indexes, else by walking chunks."""
    if summary.statistics:
        st = summary.statistics[0]
        return {cid: st.channel_message_counts.get(cid, 0) for cid in scan.channels}
    counts: dict[int, int | None] = {cid: 0 for cid in scan.channels}
    for chunk in scan.chunks:
        if chunk.message_indexes and not scan.torn_index(chunk):
            per = {cid: n for cid, (_, n) in chunk.message_indexes.items()}
        else:
            try:
                per = walk_messages(load_chunk(f, chunk, validate_crc=True), chunk.describe()).counts()
            except LogError:
                continue
        for cid, n in per.items():
            counts[cid] = (counts.get(cid) or 0) + n
    for buf in loose_batches(f, scan):
        try:
            per = walk_messages(buf, "the messages outside chunks").counts()
        except LogError:
            continue
        for cid, n in per.items():
            counts[cid] = (counts.get(cid) or 0) + n
    return counts


__all__ = ["describe"]
