"""MCAP → read: decoded columns of the topic contract into blocks of contiguous slots.

The reader hands :class:`Assembler` its decoded parts (per-topic columns, in slot order, chunk by
chunk on the fast path, the whole log at once on the general path); it checks that the per-slot
topics have exactly one message per slot over one contiguous range, puts each sample and
departure into the block of its slot, and cuts blocks of the size asked for.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from aoi_trace.block import Block, Departures, Samples
from aoi_trace.errors import LogError

from . import schema as sc
from .decoding import Columns

EVENT_FIELDS = {
    sc.TOPIC_SAMPLE: ("packet", "slot", "wait", "prev_transmission"),
    sc.TOPIC_DEPARTURE: ("packet", "generated_slot", "slot", "transmission"),
}


def empty_events(topic: str) -> Columns:
    return {name: np.zeros(0, dtype=np.int64) for name in EVENT_FIELDS[topic]}


def _first_bad_slot(topic: str, slots: NDArray[np.int64], first: int, n: int) -> str | None:
    """Why ``slots`` is not exactly first .. first + n - 1 (one message per slot), or None."""
    m = slots.size
    common = min(m, n)
    expected = np.arange(first, first + common, dtype=np.int64)
    bad = np.flatnonzero(slots[:common] != expected)
    if bad.size:
        i = int(bad[0])
        s = int(slots[i])
        if i > 0 and s == int(slots[i - 1]):
            return f"{topic} has more than one message for slot {s}"
        if s < int(expected[i]):
            return f"{topic} has a message for slot {s} where slot {int(expected[i])} was due (out of order)"
        return f"{topic} has no message for slot {int(expected[i])} (the first bad slot)"
    if m < n:
        return f"{topic} has no message for slot {first + m} (the first bad slot)"
    if m > n:
        return f"{topic} has a message for slot {int(slots[n])}, past the last slot {first + n - 1} of {sc.TOPIC_STATE}"
    return None


class Assembler:
    """Turns decoded parts (per-topic columns, slot-ordered) into blocks of contiguous slots."""

    def __init__(
        self, path: Path, d: int, q: int, has_noise: bool, block_slots: int | None, *, copy: bool = False
    ) -> None:
        self.path, self.d, self.q, self.has_noise, self.block_slots = path, d, q, has_noise, block_slots
        self.copy = copy  # blocks get their own arrays (when the parts are kept by the reader)
        self.first_slot: int | None = None  # the log's first slot
        self.next_slot: int | None = None  # first slot not received yet
        self.emitted: int | None = None  # first slot not yet in a block
        self.pending: list[Columns] = []  # per-slot columns (slot, x, u, x_hat, aoi[, w])
        self.pending_slots = 0
        self.events: dict[str, list[Columns]] = {t: [] for t in EVENT_FIELDS}

    def _fail(self, why: str) -> LogError:
        return LogError(f"{self.path} does not follow the topic contract: {why}")

    def add(self, part: dict[str, Columns]) -> Iterator[Block]:
        state = part.get(sc.TOPIC_STATE)
        n = 0 if state is None else int(state["slot"].size)
        first = self.next_slot
        if n:
            assert state is not None
            if first is None:
                first = self.first_slot = self.emitted = int(state["slot"][0])
            topics = [sc.TOPIC_STATE, sc.TOPIC_ESTIMATE] + ([sc.TOPIC_NOISE] if self.has_noise else [])
            for topic in topics:
                cols = part.get(topic)
                slots = cols["slot"] if cols is not None else np.zeros(0, dtype=np.int64)
                if cols is not None and slots.size > 1 and not bool(np.all(slots[1:] > slots[:-1])):
                    order = np.argsort(slots, kind="stable")  # out of order inside the part
                    cols = part[topic] = {k: v[order] for k, v in cols.items()}
                    slots = cols["slot"]
                why = _first_bad_slot(topic, slots, first, n)
                if why:
                    raise self._fail(why)
            est = part[sc.TOPIC_ESTIMATE]
            cols = {"slot": state["slot"], "x": state["x"], "u": state["u"], "x_hat": est["x_hat"], "aoi": est["aoi"]}
            if self.has_noise:
                cols["w"] = part[sc.TOPIC_NOISE]["w"]
            self.pending.append(cols)
            self.pending_slots += n
            self.next_slot = first + n
        else:
            for topic in (sc.TOPIC_ESTIMATE, sc.TOPIC_NOISE):
                cols = part.get(topic)
                if cols is not None and cols["slot"].size:
                    raise self._fail(f"{topic} has a message for slot {int(cols['slot'][0])}, "
                                     f"which has no {sc.TOPIC_STATE} message")  # fmt: skip
        for topic in EVENT_FIELDS:
            cols = part.get(topic)
            if cols is None or cols["slot"].size == 0:
                continue
            slot = cols["slot"]
            if slot.size > 1 and not bool(np.all(slot[1:] >= slot[:-1])):
                order = np.lexsort((cols["packet"], slot))
                cols = {k: v[order] for k, v in cols.items()}
                slot = cols["slot"]
            low = int(slot[0])
            if self.first_slot is None or low < self.first_slot:
                raise self._fail(f"{topic} has a message for slot {low}, before the first slot of {sc.TOPIC_STATE}")
            if self.emitted is not None and low < self.emitted:
                raise self._fail(
                    f"{topic} has a message for slot {low}, after the blocks of that slot were finished "
                    "(its messages are out of order across chunks)"
                )
            self.events[topic].append(cols)
        return self._emit(final=False)

    def finish(self) -> Iterator[Block]:
        yield from self._emit(final=True)
        for topic, parts in self.events.items():
            if parts:
                raise self._fail(
                    f"{topic} has a message for slot {int(parts[0]['slot'][0])}, past the last slot of {sc.TOPIC_STATE}"
                )

    def _emit(self, final: bool) -> Iterator[Block]:
        size = self.block_slots
        while self.pending_slots and (final or size is None or self.pending_slots >= size):
            take = self.pending_slots if size is None else min(size, self.pending_slots)
            if len(self.pending) > 1 and self.pending[0]["slot"].size < take:
                # Join the pending parts once, then cut blocks off the front as views.
                self.pending = [{k: np.concatenate([p[k] for p in self.pending]) for k in self.pending[0]}]
            head = self.pending[0]
            if head["slot"].size == take:
                cols = self.pending.pop(0)
            else:
                cols = {k: v[:take] for k, v in head.items()}
                self.pending[0] = {k: v[take:] for k, v in head.items()}
            self.pending_slots -= take
            yield self._block(cols)

    def _block(self, cols: Columns) -> Block:
        slot = cols["slot"]
        end = int(slot[-1]) + 1
        tables: dict[str, Columns] = {}
        for topic, parts in self.events.items():
            taken: list[Columns] = []
            while parts:
                s = parts[0]["slot"]
                k = int(np.searchsorted(s, end, side="left"))
                if k == s.size:
                    taken.append(parts.pop(0))
                    continue
                if k:
                    taken.append({f: v[:k] for f, v in parts[0].items()})
                    parts[0] = {f: v[k:] for f, v in parts[0].items()}
                break
            if not taken:
                tables[topic] = empty_events(topic)
            elif len(taken) == 1:
                tables[topic] = taken[0]
            else:
                tables[topic] = {f: np.concatenate([t[f] for t in taken]) for f in EVENT_FIELDS[topic]}
        self.emitted = end
        if self.copy:
            cols = {k: v.copy() for k, v in cols.items()}
            tables = {t: {k: v.copy() for k, v in table.items()} for t, table in tables.items()}
        return Block(
            slot=slot,
            x=cols["x"],
            u=cols["u"],
            x_hat=cols["x_hat"],
            aoi=cols["aoi"],
            w=cols.get("w"),
            samples=Samples(**tables[sc.TOPIC_SAMPLE]),
            departures=Departures(**tables[sc.TOPIC_DEPARTURE]),
        )




__all__ = ["EVENT_FIELDS", "Assembler", "empty_events"]
