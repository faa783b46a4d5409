"""Bags → read: ``aoi-trace info`` of a rosbag2 ``.db3`` bag or a ROS 1 bag — its topics, types, counts, stamps.

The bag is read whole by :func:`.stamps.read_stamps` (each topic's stamps by its fast path), so
what is listed is what ``aoi-trace age`` reads: every topic with its type, encoding and message
count, the stamp it carries (or why none), and the span of its reception times.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from aoi_trace.defaults import DEFAULT_ROS_DISTRO

from .stamps import read_stamps, recording_format

#: The name ``info`` gives each format.
FORMAT_NAMES = {"db3": "rosbag2 SQLite3 bag", "ros1": "ROS 1 bag (2.0)", "mcap": "MCAP"}


def is_bag(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` is a rosbag2 ``.db3`` bag (or its directory) or a ROS 1 bag, rather than MCAP."""
    return recording_format([Path(path)]) != "mcap"


def describe_bag(
    path: str | os.PathLike[str],
    *,
    ros_distro: str = DEFAULT_ROS_DISTRO,
    msg_dir: str | os.PathLike[str] | None = None,
) -> dict[str, Any]:
    """What a bag holds, as ``aoi-trace info --json`` prints it (``bag_format`` marks it as a bag)."""
    path = Path(path)
    kind = recording_format([path])
    rec = read_stamps([path], ros_distro=ros_distro, msg_dir=msg_dir)
    topics = []
    for t in rec.topics:
        r = t.reception_ns
        topics.append(
            {
                "topic": t.topic,
                "type": t.schema,
                "message_encoding": t.encoding,
                "messages": t.messages,
                "stamp": t.stamp,
                "reason": t.reason or None,
                "first_log_time_ns": int(r.min()) if r.size else None,
                "last_log_time_ns": int(r.max()) if r.size else None,
            }
        )
    files: Sequence[Path] = rec.paths
    return {
        "path": str(path),
        "bag_format": kind,
        "format": FORMAT_NAMES[kind],
        "files": [str(f) for f in files],
        "bytes": sum(f.stat().st_size for f in files),
        "messages": sum(t.messages for t in rec.topics),
        "chunks": rec.chunks if kind == "ros1" else None,
        "topics": topics,
        "warnings": list(rec.warnings),
    }


__all__ = ["FORMAT_NAMES", "describe_bag", "is_bag"]
