"""Record → MCAP: the summary section, written once for the recorder and ``recover``, and read back for ``info``.

:func:`summary_section` is what follows a finished data section: DataEnd (with the data-section
CRC), the summary's groups (Schemas, Channels, Statistics, ChunkIndexes, MetadataIndexes, each
only when it has a record), their SummaryOffsets, the Footer (with the summary CRC) and the
closing magic. :func:`read_summary` parses the summary records a walk found, with the ``mcap``
package's classes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    McapRecord,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

from .records import MAGIC, Malformed, parse, record_bytes
from .walk import LogFile, Scan, crc32


def summary_section(
    offset: int,
    data_crc: int,
    *,
    schemas: Sequence[Schema],
    channels: Sequence[Channel],
    statistics: Statistics,
    chunk_indexes: bytes,
    metadata_indexes: Sequence[MetadataIndex],
) -> bytes:
    """The bytes that end an MCAP file whose data section ends at byte ``offset``.

    Parameters
    ----------
    offset : int
        File offset where DataEnd goes.
    data_crc : int
        CRC-32 of the data section (magic included), stored in DataEnd.
    schemas, channels : sequence of Schema, Channel
        The file's schemas (ids from 1) and channels.
    statistics : Statistics
    chunk_indexes : bytes
        The ChunkIndex records, already encoded (the recorder collects them chunk by chunk).
    metadata_indexes : sequence of MetadataIndex

    Returns
    -------
    bytes
        DataEnd, the summary, its offsets, the Footer and the magic.
    """
    data_end = record_bytes(DataEnd(data_section_crc=data_crc))
    summary_start = offset + len(data_end)
    groups: list[tuple[Opcode, bytes]] = []
    for opcode, records in (
        (Opcode.SCHEMA, schemas),
        (Opcode.CHANNEL, channels),
        (Opcode.STATISTICS, [statistics]),
    ):
        if records:
            groups.append((opcode, record_bytes(*records)))
    if chunk_indexes:
        groups.append((Opcode.CHUNK_INDEX, chunk_indexes))
    if metadata_indexes:
        groups.append((Opcode.METADATA_INDEX, record_bytes(*metadata_indexes)))

    offsets: list[McapRecord] = []
    position = summary_start
    for opcode, group in groups:
        offsets.append(SummaryOffset(group_opcode=opcode, group_start=position, group_length=len(group)))
        position += len(group)
    summary = b"".join(g for _, g in groups) + record_bytes(*offsets)
    footer = record_bytes(Footer(summary_start=summary_start, summary_offset_start=position, summary_crc=0))
    # The summary CRC covers the summary section up to the Footer's own crc field.
    crc = crc32(footer[:-4], crc32(summary))
    return data_end + summary + footer[:-4] + crc.to_bytes(4, "little") + MAGIC


@dataclass
class Summary:
    """The summary records of a finished file, as the ``mcap`` package parses them."""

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


def _parse(cls: Any, f: LogFile, offset: int, length: int) -> Any:
    """One record body parsed by the mcap package's record class (None if it does not parse)."""
    try:
        return parse(cls.read, f.read(offset + 9, length))
    except Malformed:
        return None


def read_summary(f: LogFile, scan: Scan) -> Summary:
    """The summary records the walk found after DataEnd, and the Footer."""
    out = Summary()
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


__all__ = ["Summary", "read_summary", "summary_section"]
