"""Record → MCAP: one block's messages encoded into chunk records, whole arrays at a time.

Every message of a channel has the same length for given ``d`` and ``q``
(:class:`.records.MessageLayout`): its constant bytes (MCAP Message record header and protobuf
tags) and its values at fixed positions. Their byte offsets inside a chunk follow from per-slot
sizes by a cumulative sum, and :func:`write_records` writes a channel's messages at them, the
layout's bytes and then each field's column of values, interleaved in (log_time, topic order):
in C (aoi_trace/_kernel.c's ``fill_records``), or, where that was not built, as one structured
numpy array filled column by column and scattered with one fancy-indexed assignment. Message
indexes are numpy (log_time, offset) pairs.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from aoi_trace.block import Block
from aoi_trace.kernel import compiled_c

from . import schema as sc
from .records import MessageLayout, record_view


def write_records(
    buf: NDArray[np.uint8], layout: MessageLayout, offsets: NDArray[np.int64], values: dict[str, NDArray[Any]]
) -> None:
    """Write one channel's records into buf at the given byte offsets: the layout's constant bytes, and
    each named field (``layout.dtype``'s) set from its values, one per record, cast as numpy assigns them.

    The C fill (aoi_trace/_kernel.c's ``fill_records``) writes each record in place; where it was not
    built, the records are laid out in numpy and scattered (:func:`scatter`): the same bytes.
    """
    n = offsets.size
    if n == 0:
        return
    if compiled_c is None:
        recs = layout.records(n)
        for name, column in values.items():
            recs[name] = column
        scatter(buf, offsets, recs)
        return
    columns = []
    for name, column in values.items():
        dtype, position = layout.dtype.fields[name][:2]  # type: ignore[index]  # a structured dtype's fields
        # n values of the field's shape, in its byte order (fill_records refuses any other count)
        columns.append((position, dtype.itemsize, np.ascontiguousarray(column, dtype=dtype.base)))
    compiled_c.fill_records(buf, np.ascontiguousarray(offsets, dtype=np.int64), layout.template, tuple(columns))


def scatter(buf: NDArray[np.uint8], offsets: NDArray[np.int64], recs: NDArray[np.void]) -> None:
    """Copy records of one length into buf at the given byte offsets, with one numpy call."""
    if offsets.size == 0:
        return
    size = recs.dtype.itemsize
    record_view(buf, size)[offsets] = recs.view(np.dtype((np.void, size)))


@dataclass
class Segment:
    """Encoded messages of a contiguous slot range: a chunk, or a part of one.

    ``index`` maps channel id to (log_time, offset-in-buf) pairs, for channels with messages.
    """

    buf: NDArray[np.uint8]
    index: dict[int, NDArray[np.uint64]]
    first_slot: int
    end_slot: int

    @staticmethod
    def join(a: Segment, b: Segment) -> Segment:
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
        return Segment(np.concatenate([a.buf, b.buf]), index, a.first_slot, b.end_slot)


def ranks(rel: NDArray[np.int64]) -> NDArray[np.int64]:
    """Each event's position among the events of its slot (``rel`` in slot order)."""
    return np.arange(rel.size, dtype=np.int64) - np.searchsorted(rel, rel, side="left")


def add_records(
    buf: NDArray[np.uint8],
    index: dict[int, NDArray[np.uint64]],
    layout: MessageLayout,
    values: dict[str, NDArray[Any]],
    offsets: NDArray[np.int64],
    times: NDArray[np.uint64],
) -> None:
    """Write one channel's records into ``buf`` at ``offsets`` (:func:`write_records`) and index them as
    (log_time, offset) pairs."""
    write_records(buf, layout, offsets, values)
    pairs = np.empty((offsets.size, 2), dtype=np.uint64)
    pairs[:, 0] = times
    pairs[:, 1] = offsets
    index[layout.channel_id] = pairs


class BlockPlan:
    """Byte layout of one block's messages, and their encoding slot range by slot range.

    Messages of slot i start at ``slot_end[i-1]`` (block-relative) in topic order: state,
    estimate, the slot's samples, its departures, noise.
    """

    def __init__(self, block: Block, layouts: dict[str, MessageLayout], with_noise: bool) -> None:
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
        self.size = size  # bytes of each slot's messages
        self.slot_end = np.cumsum(size)
        self._n_samples = n_samples
        self.sizes = (ls, le, ln)
        self.place(self.slot_end - size)

    def place(self, slot_start: NDArray[np.int64]) -> None:
        """Put slot i's messages at byte ``slot_start[i]`` (block-relative): by default right after
        slot i - 1's; a network plan puts each loop's messages of a slot after the previous loop's."""
        ls, le, ln = self.sizes
        lsa = self.layouts[sc.TOPIC_SAMPLE].size
        ldp = self.layouts[sc.TOPIC_DEPARTURE].size
        events_start = slot_start + (ls + le)
        self.sample_off = events_start[self.sample_rel] + ranks(self.sample_rel) * lsa
        dep_start = events_start[self.departure_rel]
        if self._n_samples is not None:
            dep_start = dep_start + self._n_samples[self.departure_rel] * lsa
        self.departure_off = dep_start + ranks(self.departure_rel) * ldp
        self.noise_off = slot_start + self.size - ln
        self.slot_start = slot_start

    def encode(self, start: int, stop: int, slot_ns: int) -> Segment:
        """Encode slots [start, stop) (block-relative) into one records buffer."""
        base = int(self.slot_start[start])
        total = int(self.slot_end[stop - 1]) - base
        buf = np.empty(total, dtype=np.uint8)
        index: dict[int, NDArray[np.uint64]] = {}
        self.fill(buf, index, start, stop, base, slot_ns)
        return Segment(buf, index, self.first + start, self.first + stop)

    def fill(
        self,
        buf: NDArray[np.uint8],
        index: dict[int, NDArray[np.uint64]],
        start: int,
        stop: int,
        base: int,
        slot_ns: int,
    ) -> None:
        """Scatter the messages of slots [start, stop) into ``buf``, whose byte 0 is block byte ``base``,
        and add their (log_time, offset) pairs to ``index`` by channel id."""
        b = self.block
        L = self.layouts
        ls, le, ln = self.sizes
        slot = np.arange(self.first + start, self.first + stop, dtype=np.uint64)
        log_time = slot * np.uint64(slot_ns)
        seq = slot.astype(np.uint32)  # wraps modulo 2**32, as the contract says
        off = self.slot_start[start:stop] - base

        def add(
            layout: MessageLayout,
            values: dict[str, NDArray[Any]],
            offsets: NDArray[np.int64],
            times: NDArray[np.uint64],
        ) -> None:
            add_records(buf, index, layout, values, offsets, times)

        per_slot = {"sequence": seq, "log_time": log_time, "publish_time": log_time, "slot": slot}
        add(L[sc.TOPIC_STATE], {**per_slot, "x": b.x[start:stop], "u": b.u[start:stop]}, off, log_time)
        add(
            L[sc.TOPIC_ESTIMATE],
            {**per_slot, "x_hat": b.x_hat[start:stop], "aoi": b.aoi[start:stop]},
            off + ls,
            log_time,
        )

        # Events: the sequence is the packet; a departure's publish_time is its generation time,
        # so that log minus publish time is the delay.
        for topic, table, rel, event_off, publish in (
            (sc.TOPIC_SAMPLE, b.samples, self.sample_rel, self.sample_off, "slot"),
            (sc.TOPIC_DEPARTURE, b.departures, self.departure_rel, self.departure_off, "generated_slot"),
        ):
            lo, hi = np.searchsorted(rel, (start, stop), side="left")
            if hi > lo:
                lay = L[topic]
                times = table.slot[lo:hi].astype(np.uint64) * np.uint64(slot_ns)
                values = {
                    "sequence": table.packet[lo:hi].astype(np.uint64).astype(np.uint32),
                    "log_time": times,
                    "publish_time": getattr(table, publish)[lo:hi].astype(np.uint64) * np.uint64(slot_ns),
                }
                for name, _, _ in lay.fields:
                    values[name] = getattr(table, name)[lo:hi]
                add(lay, values, event_off[lo:hi] - base, times)

        if self.with_noise:
            assert b.w is not None
            add(L[sc.TOPIC_NOISE], {**per_slot, "w": b.w[start:stop]}, self.noise_off[start:stop] - base, log_time)


__all__ = ["BlockPlan", "Segment", "add_records", "ranks", "scatter", "write_records"]
