"""Record → MCAP: a network's blocks in, one MCAP log of every loop and the channel's decisions out.

A network log (docs/log-format.md §Network logs, DESIGN §10) holds, for each loop i, the contract
topics under ``/loop/i`` (``/loop/1/plant/state``, ``/loop/1/estimator/estimate``, ...) with the
single-loop schemas, so that Foxglove or PlotJuggler plot each loop as they plot one; and the
channel's decisions on ``/channel/schedule`` (``slot``, ``loop``, ``transmission``), one message per
packet put on the channel. The configuration Metadata records every loop and the schedule
(:func:`network_log_config`).

:class:`NetworkRecorder` is :class:`.writer.McapRecorder` with other channels: the same chunking,
compression threads, file lifecycle and summary. Its plan (:class:`NetworkPlan`) lays out each
slot's messages as loop 1's (in topic order), loop 2's, ..., then the slot's decision, with every
loop's messages encoded whole arrays at a time by that loop's :class:`.encode.BlockPlan`.

Channel ids: loop i's topics in contract order (``/plant/noise`` only with noise), loop after
loop, then ``/channel/schedule``; schema ids: the contract's messages once each, then the
decision's, shared by every loop's channels.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any

import numpy as np
from mcap.records import Channel, Schema
from numpy.typing import NDArray

import aoi_trace
from aoi_trace.errors import ConfigError
from aoi_trace.network.model import Network
from aoi_trace.network.simulator import NetworkBlock

from . import schema as sc
from .encode import BlockPlan, Segment, add_records, ranks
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


class NetworkPlan:
    """Byte layout of one network block's messages, and their encoding slot range by slot range.

    Slot i's messages start at ``slot_end[i-1]``: loop 1's (as a single loop's), loop 2's, ...,
    then the slot's decision (at most one: a packet takes at least a slot).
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
        self.first = int(block.slot[0])
        n = len(block.slot)
        self.plans = [BlockPlan(b, lay, with_noise) for b, lay in zip(block.loops, layouts, strict=True)]
        self.decision_rel = np.asarray(block.decisions.slot, dtype=np.int64) - self.first
        loops_size = np.zeros(n, dtype=np.int64)
        for plan in self.plans:
            loops_size += plan.size
        size = loops_size.copy()
        if self.decision_rel.size:
            size += np.bincount(self.decision_rel, minlength=n) * schedule.size
        self.slot_end = np.cumsum(size)
        slot_start = self.slot_end - size
        self.slot_start = slot_start
        at = slot_start.copy()
        for plan in self.plans:
            plan.place(at)
            at = at + plan.size
        self.decision_off = at[self.decision_rel] + ranks(self.decision_rel) * schedule.size

    def encode(self, start: int, stop: int, slot_ns: int) -> Segment:
        """Encode slots [start, stop) (block-relative) of every loop and the decisions into one records buffer."""
        base = int(self.slot_start[start])
        total = int(self.slot_end[stop - 1]) - base
        buf = np.empty(total, dtype=np.uint8)
        index: dict[int, NDArray[np.uint64]] = {}
        for plan in self.plans:
            plan.fill(buf, index, start, stop, base, slot_ns)
        lo, hi = (int(v) for v in np.searchsorted(self.decision_rel, (start, stop), side="left"))
        if hi > lo:
            dec = self.block.decisions
            recs = self.schedule.records(hi - lo)
            times = dec.slot[lo:hi].astype(np.uint64) * np.uint64(slot_ns)
            recs["sequence"] = dec.slot[lo:hi].astype(np.uint64).astype(np.uint32)  # the slot, as per-slot topics
            recs["log_time"] = times
            recs["publish_time"] = times
            recs["slot"] = dec.slot[lo:hi]
            recs["loop"] = dec.loop[lo:hi]
            recs["transmission"] = dec.transmission[lo:hi]
            add_records(buf, index, self.schedule, recs, self.decision_off[lo:hi] - base, times)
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
