"""Record → MCAP: a network's blocks in, one MCAP log of every loop and the channel's decisions out.

A network log (docs/log-format.md §Network logs, DESIGN §10) holds, for each loop i, the contract
topics under ``/loop/i`` (``/loop/1/plant/state``, ``/loop/1/estimator/estimate``, ...) with the
single-loop schemas, so that Foxglove or PlotJuggler plot each loop as they plot one; and the
channel's decisions on ``/channel/schedule`` (``slot``, ``loop``, ``transmission``), one message per
packet put on the channel. The configuration Metadata records every loop and the schedule
(:func:`network_log_config`).

:class:`NetworkRecorder` is :class:`.writer.McapRecorder` with other channels: the same chunking,
compression threads, file lifecycle and summary. Its plan (:class:`NetworkPlan`) lays out each
slot's messages as loop 1's (in topic order), loop 2's, ..., then the slot's decision, every loop's
messages of a range encoded together, whole arrays at a time.

Channel ids: loop i's topics in contract order (``/plant/noise`` only with noise), loop after
loop, then ``/channel/schedule``; schema ids: the contract's messages once each, then the
decision's, shared by every loop's channels.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from mcap.records import Channel, Schema
from numpy.typing import NDArray

import aoi_trace
from aoi_trace.errors import ConfigError
from aoi_trace.network.model import Network
from aoi_trace.network.simulator import NetworkBlock

from . import schema as sc
from .encode import Segment, add_records, ranks, scatter
from .records import MessageLayout, message_layout
from .writer import McapRecorder, check_integer


def network_log_config(
    network: Network, *, seed: int, slots: int, slot_ns: int, objective: str = "error"
) -> dict[str, Any]:
    """The ``aoi_trace.config`` Metadata of a simulated network log (docs/log-format.md §Network logs).

    ``loops`` is one object per loop with the single-loop keys (``A``, ``B``, ``Sigma``, ``K``, and
    ``Q``/``R`` when the gain is LQR's, ``channel``) and its ``name`` and ``weight``; ``schedule``
    is the schedule's spec.
    """
    loops = []
    for loop in network.loops:
        sysm = loop.system
        entry: dict[str, Any] = {
            "name": loop.name,
            "weight": loop.weight,
            "A": sysm.A.tolist(),
            "B": sysm.B.tolist(),
            "Sigma": sysm.Sigma.tolist(),
            "K": sysm.K.tolist(),
            "channel": loop.channel.spec,
        }
        if sysm.is_lqr:
            assert sysm.Q is not None and sysm.R is not None
            entry["Q"], entry["R"] = sysm.Q.tolist(), sysm.R.tolist()
        loops.append(entry)
    return {
        "loops": loops,
        "schedule": network.schedule.spec,
        "objective": objective,
        "seed": seed,
        "slots": slots,
        "slot_ns": slot_ns,
        "tool": {"name": "aoi-trace", "version": aoi_trace.__version__},
    }


def loop_topics(loop: int, with_noise: bool) -> list[str]:
    """Loop ``loop``'s topics in the writer's order (its contract topics under ``/loop/N``)."""
    return [sc.loop_topic(loop, t) for t in sc.TOPICS if t != sc.TOPIC_NOISE or with_noise]


WINDOW_LOOP_SLOTS = 1 << 20
"""Loop-slots of per-slot values a :class:`NetworkPlan` copies side by side at a time (at least one range's)."""


@dataclass
class _Group:
    """Loops of equal dimensions: their per-slot topics' records differ in the channel id and the values only.

    A loop's per-slot messages of a slot (state, estimate, noise) are encoded as one *unit*
    record: the three records side by side, fields named ``topic/field`` (``unit``), so that a
    range's units are scattered with one copy each, not three. The unit is what the log holds
    when the loop has no event in the slot; otherwise the events go between the estimate and
    the noise, and the noise is copied again to its place (:meth:`NetworkPlan.encode`).
    """

    loops: NDArray[np.int64]  # 0-based loop indexes, increasing
    layouts: dict[str, MessageLayout]  # the first loop's, by topic
    channel_ids: dict[str, NDArray[np.uint16]]  # every loop's channel of the topic, by topic
    unit: np.dtype[np.void]  # a loop's per-slot records of a slot, in topic order
    unit_template: NDArray[np.uint8]  # (loops, unit size): every loop's constant bytes, channel ids included
    stamps: dict[str, tuple[np.dtype[np.void], int, int]]  # by topic: :func:`_stamp` of the first loop's layout


_STAMP_FIELDS = ("sequence", "log_time", "publish_time", "_tag1", "slot")
"""A per-slot record's fields that every loop's records of a slot share, side by side in each record."""


def _stamp(layout: MessageLayout) -> tuple[np.dtype[np.void], int, int]:
    """The packed dtype of :data:`_STAMP_FIELDS`, their byte position in a record of ``layout`` and the tag byte."""
    fields = layout.dtype.fields
    assert fields is not None
    stamp = np.dtype([(name, fields[name][0]) for name in _STAMP_FIELDS])
    at = int(fields[_STAMP_FIELDS[0]][1])
    for name in _STAMP_FIELDS:  # the writer relies on it: the fields are adjacent, in this order
        if int(fields[name][1]) != at + int(stamp.fields[name][1]):  # type: ignore[index]
            raise AssertionError(f"{layout.topic}: the per-slot fields are not adjacent")
    tag = int(layout.template[at + int(stamp.fields["_tag1"][1])])  # type: ignore[index]
    return stamp, at, tag


def _unit(topics: list[str], layouts: list[dict[str, MessageLayout]]) -> tuple[np.dtype[np.void], NDArray[np.uint8]]:
    """The unit dtype of ``topics``' records (fields ``topic/field``) and the loops' unit templates."""
    names: list[str] = []
    formats: list[Any] = []
    offsets: list[int] = []
    at = 0
    for topic in topics:
        dtype = layouts[0][topic].dtype
        for name in dtype.names or ():
            field_dtype, position = dtype.fields[name][:2]  # type: ignore[index]
            names.append(f"{topic}/{name}")
            formats.append(field_dtype)
            offsets.append(at + position)
        at += dtype.itemsize
    unit = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": at})
    template = np.stack([np.concatenate([lay[t].template for t in topics]) for lay in layouts])
    return unit, template


@dataclass
class _Events:
    """One event topic's events of every loop, sorted by (slot, loop); within a loop's slot in table order."""

    layout: MessageLayout  # loop 1's (every loop's records have the same length)
    channel_id: NDArray[np.uint16]  # each event's channel
    loop: NDArray[np.int64]
    rel: NDArray[np.int64]  # block-relative slot
    offset: NDArray[np.int64]  # block byte offset
    columns: dict[str, NDArray[np.int64]]  # the table's columns, and "sequence", "publish" (slots)


def _event_table(
    tables: list[Any], layouts: list[dict[str, MessageLayout]], topic: str, publish: str, first: int
) -> _Events:
    """The events of every loop's table (``tables[i]`` is loop i + 1's) as one :class:`_Events`, offsets unset."""
    layout = layouts[0][topic]
    names = [name for name, _, _ in layout.fields]
    for lay in layouts:
        if lay[topic].dtype != layout.dtype:
            raise AssertionError(f"{topic} records differ in length between loops")  # they do not depend on d, q
    counts = np.array([len(t) for t in tables], dtype=np.int64)
    loop = np.repeat(np.arange(len(tables), dtype=np.int64), counts)

    def column(name: str) -> NDArray[np.int64]:
        parts = [np.asarray(getattr(t, name), dtype=np.int64) for t in tables]
        return np.concatenate(parts) if parts else np.zeros(0, dtype=np.int64)

    cols = {name: column(name) for name in names}
    cols["sequence"] = column("packet")
    cols["publish"] = column(publish)
    rel = column("slot") - first
    order = np.lexsort((loop, rel))  # stable: a loop's events of a slot keep their order
    cids = np.array([lay[topic].channel_id for lay in layouts], dtype=np.uint16)
    return _Events(
        layout,
        cids[loop[order]],
        loop[order],
        rel[order],
        np.zeros(order.size, dtype=np.int64),
        {k: v[order] for k, v in cols.items()},
    )


def _channel_pairs(
    index: dict[int, NDArray[np.uint64]],
    channel_ids: NDArray[np.uint16],
    times: NDArray[np.uint64],
    offsets: NDArray[np.int64],
) -> None:
    """Index per-slot messages: ``offsets[t, j]`` is channel ``channel_ids[j]``'s message at ``times[t]``."""
    pairs = np.empty((channel_ids.size, times.size, 2), dtype=np.uint64)
    pairs[:, :, 0] = times
    pairs[:, :, 1] = offsets.T
    for j, cid in enumerate(channel_ids.tolist()):
        index[cid] = pairs[j]


class NetworkPlan:
    """Byte layout of one network block's messages, and their encoding slot range by slot range.

    Slot t's messages start at ``slot_end[t-1]``: loop 1's (as a single loop's: state, estimate,
    the slot's samples, its departures, noise), loop 2's, ..., then the slot's decision (at most
    one: a packet takes at least a slot).

    Every loop is encoded at once, not loop by loop, so that a range costs its bytes and a number
    of numpy calls that does not grow with the loops: the loops of equal dimensions share one
    record array per per-slot topic (:class:`_Group`), and every loop's events of a topic are one
    table sorted by (slot, loop) (:class:`_Events`). ``loop_end[t, i]`` is the block byte where
    loop i + 1's messages of slot t end. The loops' per-slot values are copied side by side a
    window of slots at a time (:data:`WINDOW_LOOP_SLOTS`).
    """

    def __init__(
        self,
        block: NetworkBlock,
        layouts: list[dict[str, MessageLayout]],
        schedule: MessageLayout,
        with_noise: bool,
    ) -> None:
        self.block = block
        self.schedule = schedule
        self.with_noise = with_noise
        self.first = int(block.slot[0])
        n = len(block.slot)
        loops = len(block.loops)
        self.topics = [sc.TOPIC_STATE, sc.TOPIC_ESTIMATE] + ([sc.TOPIC_NOISE] if with_noise else [])
        by_dtype: dict[tuple[np.dtype[np.void], ...], list[int]] = {}
        for i, lay in enumerate(layouts):
            by_dtype.setdefault(tuple(lay[t].dtype for t in self.topics), []).append(i)
        self.groups = [
            _Group(
                np.array(members, dtype=np.int64),
                layouts[members[0]],
                {t: np.array([layouts[i][t].channel_id for i in members], dtype=np.uint16) for t in self.topics},
                *_unit(self.topics, [layouts[i] for i in members]),
                {t: _stamp(layouts[members[0]][t]) for t in self.topics},
            )
            for members in by_dtype.values()
        ]
        ls = np.array([lay[sc.TOPIC_STATE].size for lay in layouts], dtype=np.int64)
        le = np.array([lay[sc.TOPIC_ESTIMATE].size for lay in layouts], dtype=np.int64)
        ln = np.array([lay[sc.TOPIC_NOISE].size if with_noise else 0 for lay in layouts], dtype=np.int64)
        self.state_size, self.noise_size = ls, ln

        self.samples = _event_table(
            [b.samples for b in block.loops], layouts, sc.TOPIC_SAMPLE, "slot", self.first
        )
        self.departures = _event_table(
            [b.departures for b in block.loops], layouts, sc.TOPIC_DEPARTURE, "generated_slot", self.first
        )
        lsa, ldp = self.samples.layout.size, self.departures.layout.size
        # size[t, i]: loop i + 1's bytes in slot t; made loop_end in place.
        size = np.empty((n, loops), dtype=np.int64)
        size[:] = ls + le + ln
        flat = size.reshape(-1)
        skey = self.samples.rel * loops + self.samples.loop
        dkey = self.departures.rel * loops + self.departures.loop
        np.add.at(flat, skey, lsa)
        np.add.at(flat, dkey, ldp)
        total = size.sum(axis=1)
        self.decision_rel = np.asarray(block.decisions.slot, dtype=np.int64) - self.first
        if self.decision_rel.size:
            total += np.bincount(self.decision_rel, minlength=n) * schedule.size
        self.slot_end = np.cumsum(total)
        self.slot_start = self.slot_end - total
        np.cumsum(size, axis=1, out=size)
        size += self.slot_start[:, None]
        self.loop_end = size

        def loop_start(rel: NDArray[np.int64], loop: NDArray[np.int64]) -> NDArray[np.int64]:
            before = self.loop_end.reshape(-1)[np.maximum(rel * loops + loop - 1, 0)]
            return np.where(loop == 0, self.slot_start[rel], before)

        ev = self.samples
        ev.offset = loop_start(ev.rel, ev.loop) + (ls + le)[ev.loop] + ranks(skey) * lsa
        ev = self.departures
        n_samples = np.searchsorted(skey, dkey, side="right") - np.searchsorted(skey, dkey, side="left")
        ev.offset = loop_start(ev.rel, ev.loop) + (ls + le)[ev.loop] + n_samples * lsa + ranks(dkey) * ldp
        self.decision_off = self.loop_end[self.decision_rel, -1] + ranks(self.decision_rel) * schedule.size
        self._window: tuple[int, int, list[dict[str, NDArray[Any]]]] = (0, 0, [])
        self._events: dict[tuple[str, int], tuple[NDArray[np.void], NDArray[np.uint64]]] = {}

    def _values(self, start: int, stop: int) -> tuple[int, list[dict[str, NDArray[Any]]]]:
        """Each group's per-slot values, loops side by side ((slots, loops, ...) arrays), of a window
        of slots holding [start, stop); and the window's first slot."""
        w0, w1, values = self._window
        if not (w0 <= start and stop <= w1):
            w0 = start
            w1 = min(self.slot_end.size, max(stop, start + -(-WINDOW_LOOP_SLOTS // len(self.block.loops))))
            names = ["x", "u", "x_hat", "aoi"] + (["w"] if self.with_noise else [])
            values = []
            for g in self.groups:
                members = [self.block.loops[i] for i in g.loops.tolist()]
                values.append({name: np.stack([getattr(b, name)[w0:w1] for b in members], axis=1) for name in names})
            self._window = (w0, w1, values)
        return w0, values

    def _event_records(self, ev: _Events, slot_ns: int) -> tuple[NDArray[np.void], NDArray[np.uint64]]:
        """The records of every event of a table in the block, and their log times (ns), encoded once.

        The sequence is the packet; a departure's publish_time is its generation time, so that
        log minus publish time is the delay.
        """
        key = (ev.layout.topic, slot_ns)
        if key not in self._events:
            lay, cols = ev.layout, ev.columns
            recs = lay.records(ev.rel.size)
            times = cols["slot"].astype(np.uint64) * np.uint64(slot_ns)
            recs["channel_id"] = ev.channel_id
            recs["sequence"] = cols["sequence"].astype(np.uint64).astype(np.uint32)
            recs["log_time"] = times
            recs["publish_time"] = cols["publish"].astype(np.uint64) * np.uint64(slot_ns)
            for name, _, _ in lay.fields:
                recs[name] = cols[name]
            self._events[key] = (recs, times)
        return self._events[key]

    def encode(self, start: int, stop: int, slot_ns: int) -> Segment:
        """Encode slots [start, stop) (block-relative) of every loop and the decisions into one records buffer."""
        base = int(self.slot_start[start])
        total = int(self.slot_end[stop - 1]) - base
        buf = np.empty(total, dtype=np.uint8)
        index: dict[int, NDArray[np.uint64]] = {}
        n = stop - start
        slot = np.arange(self.first + start, self.first + stop, dtype=np.uint64)
        log_time = slot * np.uint64(slot_ns)
        seq = slot.astype(np.uint32)  # wraps modulo 2**32, as the contract says
        loop_end = self.loop_end[start:stop] - base
        w0, values = self._values(start, stop)
        stamp_of: dict[tuple[np.dtype[np.void], int], NDArray[np.void]] = {}  # the slots' stamps, by layout
        for g, vals in zip(self.groups, values, strict=True):
            m = g.loops.size
            end = loop_end[:, g.loops]
            begin = np.where(g.loops == 0, (self.slot_start[start:stop] - base)[:, None], loop_end[:, g.loops - 1])
            val = {name: v[start - w0 : stop - w0] for name, v in vals.items()}
            offsets = {
                sc.TOPIC_STATE: begin,
                sc.TOPIC_ESTIMATE: begin + self.state_size[g.loops],
                sc.TOPIC_NOISE: end - self.noise_size[g.loops],
            }
            columns = {
                sc.TOPIC_STATE: ("x", "u"),
                sc.TOPIC_ESTIMATE: ("x_hat", "aoi"),
                sc.TOPIC_NOISE: ("w",),
            }
            unit_size = g.unit.itemsize
            units = np.empty((n, m), dtype=g.unit)
            units.view(np.uint8).reshape(n, m, unit_size)[...] = g.unit_template
            topic_at = 0
            for topic in self.topics:
                stamp_dtype, at, tag = g.stamps[topic]
                stamps = stamp_of.get((stamp_dtype, tag))
                if stamps is None:
                    stamps = stamp_of[stamp_dtype, tag] = np.empty(n, dtype=stamp_dtype)
                    stamps["sequence"] = seq
                    stamps["log_time"] = log_time
                    stamps["publish_time"] = log_time
                    stamps["_tag1"] = tag
                    stamps["slot"] = slot
                # Every loop's stamp of the slot at once: a view of the units' stamp bytes.
                void = np.dtype((np.void, stamp_dtype.itemsize))
                where = np.ndarray((n, m), void, units, topic_at + at, (m * unit_size, unit_size))
                where[...] = stamps.view(void)[:, None]
                topic_at += g.layouts[topic].size
                for name in columns[topic]:
                    units[f"{topic}/{name}"] = val[name]
                _channel_pairs(index, g.channel_ids[topic], log_time, offsets[topic])
            flat = units.reshape(-1)
            scatter(buf, begin.reshape(-1), flat)
            if self.with_noise:
                # A loop-slot with events: the unit's noise landed where the events go (they
                # overwrite it below); copy the noise again to its place after them.
                moved = np.flatnonzero((end - begin).reshape(-1) != unit_size)
                if moved.size:
                    noise_size = int(self.noise_size[g.loops[0]])
                    noise = np.ndarray(
                        (flat.size,),
                        dtype=np.dtype((np.void, noise_size)),
                        buffer=flat,
                        offset=unit_size - noise_size,
                        strides=(unit_size,),
                    )
                    scatter(buf, offsets[sc.TOPIC_NOISE].reshape(-1)[moved], noise[moved])
        # Events: encoded once for the block (_event_records), copied range by range.
        for ev in (self.samples, self.departures):
            lo, hi = (int(v) for v in np.searchsorted(ev.rel, (start, stop), side="left"))
            if hi > lo:
                recs, times = self._event_records(ev, slot_ns)
                event_off = ev.offset[lo:hi] - base
                scatter(buf, event_off, recs[lo:hi])
                # Each channel's pairs in time order: the events sorted by channel, stably.
                order = np.argsort(ev.channel_id[lo:hi], kind="stable")
                cids = ev.channel_id[lo:hi][order]
                pairs = np.empty((hi - lo, 2), dtype=np.uint64)
                pairs[:, 0] = times[lo:hi][order]
                pairs[:, 1] = event_off[order]
                cut = np.flatnonzero(np.diff(cids)) + 1
                for cid, part in zip(cids[np.r_[0, cut]].tolist(), np.split(pairs, cut), strict=True):
                    index[cid] = part
        lo, hi = (int(v) for v in np.searchsorted(self.decision_rel, (start, stop), side="left"))
        if hi > lo:
            dec = self.block.decisions
            times = dec.slot[lo:hi].astype(np.uint64) * np.uint64(slot_ns)
            decided: dict[str, NDArray[Any]] = {
                "sequence": dec.slot[lo:hi].astype(np.uint64).astype(np.uint32),  # the slot, as per-slot topics
                "log_time": times,
                "publish_time": times,
                "slot": dec.slot[lo:hi],
                "loop": dec.loop[lo:hi],
                "transmission": dec.transmission[lo:hi],
            }
            add_records(buf, index, self.schedule, decided, self.decision_off[lo:hi] - base, times)
        return Segment(buf, dict(sorted(index.items())), self.first + start, self.first + stop)


class NetworkRecorder(McapRecorder):
    """Write a network's blocks to one MCAP file (module docstring; docs/log-format.md §Network logs).

    Parameters
    ----------
    path : str or os.PathLike
    config : Mapping[str, object]
        The ``aoi_trace.config`` Metadata (:func:`network_log_config`).
    dims : sequence of (d, q)
        Each loop's state and control dimensions, loop 1 first.
    with_noise, slot_ns, compression, chunk_size_bytes, overwrite
        As for :class:`.writer.McapRecorder`.
    """

    __slots__ = ("_dims", "_loop_layouts", "_schedule_layout")

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        config: Mapping[str, object],
        dims: list[tuple[int, int]] | tuple[tuple[int, int], ...],
        with_noise: bool,
        slot_ns: int = sc.DEFAULT_SLOT_NS,
        compression: str = "zstd",
        chunk_size_bytes: int = 1 << 20,
        overwrite: bool = False,
    ) -> None:
        dims = tuple((int(d), int(q)) for d, q in dims)
        if not dims:
            raise ConfigError("a network log needs at least one loop")
        for number, (d, q) in enumerate(dims, start=1):
            check_integer(f"loop {number}: d", d, 1)
            check_integer(f"loop {number}: q", q, 0)
        contract = [t for t in sc.TOPICS if t != sc.TOPIC_NOISE or with_noise]
        schema_ids = {t: i for i, t in enumerate(contract, start=1)}
        schemas = [
            Schema(id=i, name=sc.TOPIC_SCHEMAS[t].schema_name, encoding=sc.SCHEMA_ENCODING, data=sc.schema_data(t))
            for t, i in schema_ids.items()
        ]
        schedule_schema = len(schemas) + 1
        schemas.append(
            Schema(
                id=schedule_schema,
                name=sc.SCHEMA_SCHEDULE,
                encoding=sc.SCHEMA_ENCODING,
                data=sc.schema_data(sc.TOPIC_SCHEDULE),
            )
        )
        channels: list[Channel] = []
        self._loop_layouts: list[dict[str, MessageLayout]] = []
        for number, (d, q) in enumerate(dims, start=1):
            layouts = {}
            for base in contract:
                cid = len(channels) + 1
                topic = sc.loop_topic(number, base)
                channels.append(
                    Channel(
                        id=cid,
                        topic=topic,
                        message_encoding=sc.MESSAGE_ENCODING,
                        metadata={},
                        schema_id=schema_ids[base],
                    )
                )
                layouts[base] = message_layout(topic, cid, d, q)
            self._loop_layouts.append(layouts)
        cid = len(channels) + 1
        channels.append(
            Channel(
                id=cid,
                topic=sc.TOPIC_SCHEDULE,
                message_encoding=sc.MESSAGE_ENCODING,
                metadata={},
                schema_id=schedule_schema,
            )
        )
        self._schedule_layout = message_layout(sc.TOPIC_SCHEDULE, cid, 1, 0)
        self._dims = dims
        self._d, self._q = dims[0]
        self._layouts = self._loop_layouts[0]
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

    @property
    def dims(self) -> tuple[tuple[int, int], ...]:
        """Each loop's (d, q)."""
        return self._dims

    def write(self, block: NetworkBlock) -> None:  # type: ignore[override]  # a network's block, not one loop's
        """Append a network block: its slots must continue the previous block's.

        Raises
        ------
        ConfigError
            A loop's block does not match its dimensions, the loops' slots differ, or a decision is
            outside the block or names no loop.
        RecordError
            The file cannot be written, or the recorder is finished or failed before.
        """
        self._check_writable()
        if len(block.loops) != len(self._dims):
            raise ConfigError(f"the network block has {len(block.loops)} loops, the recorder {len(self._dims)}")
        n = 0
        for number, (loop_block, (d, q)) in enumerate(zip(block.loops, self._dims, strict=True), start=1):
            n = self._check_block(loop_block, d, q, f"loop {number}'s block")
            if loop_block.slot.shape != block.slot.shape or not np.array_equal(loop_block.slot, block.slot):
                raise ConfigError(f"loop {number}'s block does not cover the network block's slots")
        dec = block.decisions
        m = int(dec.slot.shape[0])
        for name in ("slot", "loop", "transmission"):
            if getattr(dec, name).shape != (m,):
                raise ConfigError(f"decision column {name} must have shape ({m},), got {getattr(dec, name).shape}")
        if m:
            if n == 0 or int(dec.slot.min()) < int(block.slot[0]) or int(dec.slot.max()) > int(block.slot[-1]):
                raise ConfigError("the network block has decisions outside its slots")
            if m > 1 and not bool(np.all(np.diff(dec.slot) > 0)):
                raise ConfigError("the network block's decisions are not in increasing slot order")
            if int(dec.loop.min()) < 1 or int(dec.loop.max()) > len(self._dims):
                raise ConfigError(f"a decision names a loop outside 1..{len(self._dims)}")
            if int(dec.transmission.min()) < 1:
                raise ConfigError("a decision has a transmission time below 1 slot")
        if n == 0:
            return
        plan = NetworkPlan(block, self._loop_layouts, self._schedule_layout, self._with_noise)
        self._write_plan(plan, n, int(block.slot[0]))


__all__ = ["NetworkPlan", "NetworkRecorder", "loop_topics", "network_log_config"]
