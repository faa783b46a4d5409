"""Bags → read: what a reader of a recording gives — every topic, its message count and its (g_i, r_i)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from aoi_trace.arrays import IntArray


@dataclass(frozen=True, kw_only=True)
class TopicStamps:
    """One topic of a recording: what it holds and, when selected and stamped, its times.

    Attributes
    ----------
    topic : str
    schema : str
        The schema name (``demo_msgs/msg/Reading``); several, joined by ``, ``, for a topic whose
        channels differ.
    encoding : str
        The message encoding (``cdr``, ``ros1``, ``protobuf``, ``json``).
    messages : int
        Messages on the topic in the recording.
    stamp : str or None
        The stamp used (``header.stamp``, ``publish_time``, ...); None when the topic has none or
        was not selected.
    reason : str
        Why there is no stamp ("" when there is one).
    generation_ns : (messages,) int64
        g_i, the stamp of each message in file order (empty when there is no stamp).
    reception_ns : (messages,) int64
        r_i, the log time of each message in file order (empty when there is no stamp).
    decoded : int
        Messages whose stamp was decoded one by one (the others took the fast path).
    """

    topic: str
    schema: str
    encoding: str
    messages: int
    stamp: str | None
    reason: str
    generation_ns: IntArray = field(repr=False)
    reception_ns: IntArray = field(repr=False)
    decoded: int = 0


@dataclass(frozen=True, kw_only=True)
class Recording:
    """What :func:`read_stamps` read: every topic, in order of first appearance, and the warnings."""

    paths: tuple[Path, ...]
    topics: tuple[TopicStamps, ...]
    warnings: tuple[str, ...]
    chunks: int

    def topic(self, name: str) -> TopicStamps:
        for t in self.topics:
            if t.topic == name:
                return t
        raise KeyError(name)


__all__ = ["Recording", "TopicStamps"]
