"""Read → channel: the delays of a recorded log, as the delay sequence of a ``trace:`` (or ``empirical:``) channel.

Two kinds of log:

- a log of this toolkit: the transmission times Y_k of its ``/channel/departure`` topic, in
  packet order;
- any other MCAP log (a ROS 2 bag, ...), with ``topic=T[,stamp=FIELD],slot_ns=NS``: the delays of
  that topic, Y_k = max(1, ceil((r_k − g_k)/slot_ns)) in reception order, with g_k its stamp and
  r_k its log time (docs/theory.md §The age of foreign logs; the stamp as in
  :func:`aoi_trace.recorders.bags.stamps.read_stamps`).
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from aoi_trace.arrays import IntArray
from aoi_trace.channels import ChannelWarning
from aoi_trace.errors import ConfigError
from aoi_trace.recorders.bags.stamps import read_stamps
from aoi_trace.recorders.mcaplog.reader import open_log


def logged_transmissions(path: Path, params: Mapping[str, str] | None = None) -> IntArray:
    """The delays of an MCAP log: its departures' transmission times, or with ``params["topic"]`` a topic's.

    ``params`` are the channel's log keys: ``topic``, ``stamp`` and ``slot_ns`` (a string, as parsed).
    """
    params = params or {}
    if "topic" in params:
        if "slot_ns" not in params:
            raise ConfigError(
                f"trace: topic={params['topic']} needs slot_ns=NS, the slot length in nanoseconds that the "
                "delays are counted in"
            )
        return topic_delays(path, topic=params["topic"], stamp=params.get("stamp"), slot_ns=int(params["slot_ns"]))
    with open_log(path) as log:
        parts = [(b.departures.packet, b.departures.transmission) for b in log.blocks()]
    if not parts or sum(p.size for p, _ in parts) == 0:
        raise ConfigError(f"trace: the log {path} has no departures on /channel/departure: no delays to replay")
    packet = np.concatenate([p for p, _ in parts])
    delays = np.concatenate([y for _, y in parts])
    bad = np.flatnonzero(delays < 1)
    if bad.size:
        raise ConfigError(
            f"trace: packet {int(packet[bad[0]])} of {path} has a transmission time of {int(delays[bad[0]])} "
            f"slots; transmission times must be >= 1"
        )
    return delays


def slotted_delays(generation_ns: IntArray, reception_ns: IntArray, slot_ns: int) -> IntArray:
    """Y_k = max(1, ceil((r_k − g_k)/slot_ns)) in reception order (ties in their file order).

    Parameters
    ----------
    generation_ns, reception_ns : (n,) int64
        g_k and r_k, in ns.
    slot_ns : int
        The slot length, ns.
    """
    if slot_ns < 1:
        raise ConfigError(f"trace: slot_ns must be >= 1 (nanoseconds per slot), got {slot_ns}")
    order = np.argsort(reception_ns, kind="stable")
    delay = reception_ns[order] - generation_ns[order]
    out: IntArray = np.maximum(1, -(-delay // slot_ns)).astype(np.int64)
    return out


def topic_delays(path: Path, *, topic: str, stamp: str | None, slot_ns: int) -> IntArray:
    """The delays of one topic of a foreign log, in slots of ``slot_ns`` (see :func:`slotted_delays`)."""
    rec = read_stamps(path, topics=[topic], stamp=stamp)
    for w in rec.warnings:
        warnings.warn(w, ChannelWarning, stacklevel=2)
    t = rec.topic(topic)
    if t.stamp is None:
        raise ConfigError(
            f"trace: {topic} in {path} has no stamp ({t.reason}); name its field with stamp=FIELD (or publish_time)"
        )
    if t.generation_ns.size == 0:
        raise ConfigError(f"trace: {topic} in {path} has no messages: no delays to replay")
    negative = int(np.count_nonzero(t.reception_ns < t.generation_ns))
    if negative:
        warnings.warn(
            f"trace: {negative:,} of {t.generation_ns.size:,} messages of {topic} are stamped after they were "
            "received (clock skew); their delays count as 1 slot",
            ChannelWarning,
            stacklevel=2,
        )
    return slotted_delays(t.generation_ns, t.reception_ns, slot_ns)
