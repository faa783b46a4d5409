"""MCAP → read: the recorder's chunks decoded with no Python step per message (the reader's fast path).

Every message of a channel the recorder writes has the same length (:class:`.records.MessageLayout`),
so a chunk is decoded from its message offsets: per channel, every record's opcode, length and
channel id are checked and each field copied out into its column (:meth:`.records.MessageLayout.gather`:
in C, or with numpy where that was not built).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from . import schema as sc
from .chunks import Messages
from .decoding import Columns
from .records import MessageLayout
from .walk import LogFile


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


def dimensions_from_payloads(state: int, estimate: int) -> tuple[int, int] | None:
    """(d, q) from the payload lengths of the first state and estimate messages, if the recorder's."""
    d = _vector_count(estimate - 18)  # slot and aoi: tag + 8 bytes each
    if d is None:
        return None
    q = _vector_count(state - 9 - _vector_bytes(d))
    return None if q is None else (d, q)


def fast_columns(
    buf: bytes | memoryview, offsets: dict[int, NDArray[np.int64]], layouts: dict[int, MessageLayout]
) -> dict[str, Columns] | None:
    """Decode a recorder chunk from its message offsets per channel; None if they do not fit it exactly."""
    if set(offsets) - set(layouts):
        return None
    total = sum(int(offsets[cid].size) * lay.size for cid, lay in layouts.items() if cid in offsets)
    if total != len(buf):
        return None  # some messages are not indexed (or other records are there): walk instead
    arr = np.frombuffer(buf, dtype=np.uint8)
    out: dict[str, Columns] = {}
    for cid, lay in layouts.items():
        off = offsets.get(cid)
        if off is None or off.size == 0:
            continue
        cols = lay.gather(arr, off)  # None unless every offset holds a Message record of this channel and length
        if cols is None:
            return None
        out[lay.topic] = cols
    return out


def indexed_offsets(f: LogFile, indexes: dict[int, tuple[int, int]]) -> dict[int, NDArray[np.int64]]:
    """Each channel's message offsets from its MessageIndex pairs (file offset, count), as views of
    the (log_time, offset) pairs: one read of the span that holds them all when it is little more
    than they are (the recorder's), else one read a channel."""
    if not indexes:
        return {}
    lo = min(offset for offset, _ in indexes.values())
    hi = max(offset + 16 * count for offset, count in indexes.values())
    needed = sum(16 * count for _, count in indexes.values())
    if hi - lo > 2 * needed + 64 * len(indexes):
        return {
            cid: np.frombuffer(f.read(offset, 16 * count), dtype="<i8")[1::2]
            for cid, (offset, count) in indexes.items()
        }
    span = f.read(lo, hi - lo)
    return {
        cid: np.frombuffer(span, dtype="<i8", count=2 * count, offset=offset - lo)[1::2]
        for cid, (offset, count) in indexes.items()
    }


def message_offsets(msgs: Messages) -> dict[int, NDArray[np.int64]] | None:
    """Record offsets per channel id of walked messages; None if the chunk holds other records too."""
    if msgs.others:
        return None
    return {cid: msgs.offset[msgs.channel == cid] for cid in msgs.channels()}


__all__ = ["dimensions_from_payloads", "fast_columns", "indexed_offsets", "message_offsets"]
