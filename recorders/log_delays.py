"""Read → channel: the transmission times of a recorded log, as the delay sequence of a ``trace:`` channel."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from aoi_trace.channels import IntArray
from aoi_trace.errors import ConfigError

from .mcap_reader import open_log


def logged_transmissions(path: Path) -> IntArray:
    """The transmission times Y_k of an MCAP log's ``/channel/departure`` topic, in packet order."""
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


