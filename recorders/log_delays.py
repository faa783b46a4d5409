"""Read → channel: the delays of a recorded log, as the delay sequence of a ``trace:`` (or ``empirical:``) channel.

The one place where a channel spec that names a log or a bag is resolved: every command and
analysis builds its channels with :func:`channel_of`, its configurations with :func:`run_config`
and a network's loops with :func:`read_network` (the core's ``parse_channel``, ``RunConfig.build``
and ``read_network`` refuse a log, naming these), and the channel of a logged configuration with
:func:`logged_channel`, which finds the delays from the working directory or beside the log and
checks their logged digest.

Two kinds of log:

- a log of this toolkit: the transmission times Y_k of its ``/channel/departure`` topic, in
  packet order;
- any other MCAP log (a ROS 2 bag, ...), a rosbag2 ``.db3`` bag or a ROS 1 bag, with
  ``topic=T[,stamp=FIELD],slot_ns=NS``: the delays of that topic,
  Y_k = max(1, ceil((r_k − g_k)/slot_ns)) in reception order, with g_k its stamp and r_k its log time
  (docs/theory.md §The age of foreign logs; the stamp as in
  :func:`aoi_trace.recorders.bags.stamps.read_stamps`).
"""

from __future__ import annotations

import re
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from aoi_trace.arrays import IntArray
from aoi_trace.channels import Channel, ChannelWarning, Trace, channel_sha256, parse_channel, trace
from aoi_trace.config import RunConfig
from aoi_trace.errors import ConfigError
from aoi_trace.network.model import Network
from aoi_trace.network.model import read_network as model_read_network
from aoi_trace.recorders.bags.stamps import read_stamps, recording_format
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
    kind = recording_format([path])
    if kind != "mcap":
        what = "a rosbag2 .db3 bag" if kind == "db3" else "a ROS 1 bag"
        raise ConfigError(
            f"trace: {path} is {what}, which has no departures: name the topic whose delays to take, with "
            "topic=T,slot_ns=NS"
        )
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


def channel_of(spec: str | Channel, *, root: Path | None = None) -> Channel:
    """The channel of a ``--channel`` spec, a ``trace:``/``empirical:`` over an MCAP log or bag read here.

    A :class:`Channel` is returned as it is. ``root``: the directory a relative path is read from
    (the spec keeps the path as typed).
    """
    if isinstance(spec, Channel):
        return spec
    return parse_channel(spec, log_delays=logged_transmissions, root=root)


def read_network(data: Mapping[str, Any]) -> Network:
    """:func:`aoi_trace.network.model.read_network` of a network file's tables, a loop's channel over an MCAP
    log or bag read here (each loop's channel is built on its own, so loops never share a trace's position)."""
    tables = data.get("loop")
    if not isinstance(tables, list):
        return model_read_network(data)
    loops: list[Any] = []
    for number, table in enumerate(tables, start=1):
        spec = table.get("channel", data.get("channel")) if isinstance(table, Mapping) else None
        if isinstance(spec, str):
            try:
                table = {**table, "channel": channel_of(spec)}
            except ConfigError as exc:
                raise ConfigError(f"loop {number}: {exc}") from exc
        loops.append(table)
    return model_read_network({**data, "loop": loops})


def log_trace(path: str | Path) -> Trace:
    """``trace:path=LOG``: the transmission times of a log of this toolkit, in packet order."""
    return trace(str(path), log_delays=logged_transmissions)


def run_config(values: Mapping[str, Any]) -> RunConfig:
    """:meth:`RunConfig.build` of a config's values, a channel over an MCAP log or bag read here."""
    return RunConfig.build(dict(values), log_delays=logged_transmissions)


def logged_channel(config: Mapping[str, Any], log: str | Path | None = None) -> Channel:
    """The channel of a logged configuration, its measured delays found again and checked by their digest.

    The logged ``channel`` keeps its path as typed, relative to where the run was made. It is
    read from the working directory, then (a relative path) from the directory of ``log``, and a
    file is taken only when its delays have the logged ``delays_sha256`` (a configuration without
    one, from before the digest, is read from the working directory alone, unchecked). Raises
    :class:`ConfigError` saying why when none fits.
    """
    spec = config["channel"]
    if not isinstance(spec, str):
        raise ConfigError(f"the logged channel {spec!r} is not a channel spec")
    digest = config.get("delays_sha256")
    if not isinstance(digest, str):
        return channel_of(spec)
    typed = re.search(r"(?:^|[:,])path=([^,]*)", spec)
    roots: list[Path | None] = [None]
    if log is not None and typed is not None and not Path(typed.group(1)).is_absolute():
        beside = Path(log).parent
        if beside.resolve() != Path.cwd().resolve():
            roots.append(beside)
    mismatched: list[str] = []
    errors: list[ConfigError] = []
    for root in roots:
        try:
            channel = channel_of(spec, root=root)
        except ConfigError as exc:
            errors.append(exc)
            continue
        if channel_sha256(channel) == digest:
            return channel
        mismatched.append("the working directory" if root is None else str(root))
    if mismatched:
        raise ConfigError(
            f"the delays of {spec} in {' and in '.join(mismatched)} are not those the log was recorded with "
            f"(their SHA-256 is not the logged delays_sha256 {digest[:12]}…)"
        )
    if len(roots) > 1:
        raise ConfigError(f"{errors[0]}; nor are they beside the log, in {roots[1]}")
    raise errors[0]
