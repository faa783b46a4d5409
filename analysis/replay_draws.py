"""Read → analyze: replay's draw model, a recorded log's random inputs in the order the simulator consumes them.

A log holds the two random inputs of its run (docs/theory.md, and :mod:`aoi_trace.commands.replay`):
the plant noise ``w[n]``, slot by slot (recorded, or recovered from the state and control, see
:func:`aoi_trace.analysis.draws.slot_noise`), and the transmission times ``Y_k``, packet by packet,
from ``/channel/departure``. :class:`LogDraws` feeds them to the simulator (the
:class:`~aoi_trace.simulator.Draws` protocol), so that a run under another policy sees the same
noise in slot n and the same time for packet k (common random numbers).

Packets past the log: the log knows ``Y_1 .. Y_K`` and that packet K + 1, if it was sampled at
``S_{K+1}``, takes at least ``N - S_{K+1}`` slots. :func:`survey` says, before any run, whether a
wait table needs a time the log does not hold (:attr:`Survey.needs_fresh`); such times are drawn
(seeded) from a channel, packet K + 1 conditioned on what the log knows of it (the censored draw),
and a trace channel continues its sequence instead (packet k takes delay k).

From Python::

    with open_log("run.mcap") as log:
        info = survey(log, policy)
        draws = log_draws(log, A, B, info, fresh=None, seed=0)
        for block in simulate(cfg, slots=info.slots, draws=draws): ...
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from aoi_trace.analysis.draws import RowQueue, slot_noise
from aoi_trace.arrays import FloatArray, IntArray
from aoi_trace.channels import Channel, Trace
from aoi_trace.errors import LogError
from aoi_trace.policies import Policy
from aoi_trace.recorders.mcaplog.reader import LogReader

Columns = tuple[NDArray[Any], ...]

FRESH_SEED_TAG = 0x7265706C  # "repl": fresh draws are a stream of their own, apart from the run's seed


# --------------------------------------------------------------------------- the pre-pass
@dataclass(frozen=True, kw_only=True)
class Survey:
    """What one pass over the log says about replaying it under a wait table.

    Attributes
    ----------
    slots : int
        N, the log's slot count.
    packets : int
        K, the departures recorded (``Y_1 .. Y_K`` are known).
    in_flight_sample : int
        ``S_{K+1}`` in the log: the slot the packet in flight at the end was sampled at (N when
        the log sampled no packet K + 1).
    replay_next_sample : int
        ``S'_{K+1}`` under the new waits, from the recorded ``Y_k`` alone.
    first_state_norm : float
        ``||x[0]||``: the simulator starts from ``X[0] = 0``.
    """

    slots: int
    packets: int
    in_flight_sample: int
    replay_next_sample: int
    first_state_norm: float

    @property
    def needs_fresh(self) -> bool:
        """Whether the replay depends on a transmission time the log does not hold.

        Packet K + 1 sampled no earlier than in the log is still in flight at the end whatever
        its time (the log says it takes at least ``N - S_{K+1}`` slots); sampled earlier, its
        time decides what happens before the end.
        """
        return self.replay_next_sample < min(self.in_flight_sample, self.slots)


def survey(log: LogReader, policy: Policy) -> Survey:
    """One pass over the log: its size, its packets, and the replayed schedule under ``policy``."""
    slots = packets = 0
    last_y = 0
    replay_departure = 0  # D'_k of the last recorded packet under the new waits
    last_sample_packet, last_sample_slot = 0, -1
    first_norm = 0.0
    for block in log.blocks():
        if slots == 0:
            if block.first_slot != 0:
                raise LogError(
                    f"{log.path} starts at slot {block.first_slot}, not 0: replay needs the run from its start"
                )
            first_norm = float(np.linalg.norm(block.x[0]))
        slots += len(block)
        dep = block.departures
        if len(dep):
            expected = packets + 1 + np.arange(len(dep), dtype=np.int64)
            if not np.array_equal(dep.packet, expected):
                bad = int(np.argmax(dep.packet != expected))
                raise LogError(
                    f"{log.path}: departure {packets + bad + 1} is numbered {int(dep.packet[bad])}; replay needs "
                    f"the packets numbered 1, 2, ... in order"
                )
            y = dep.transmission
            if np.any(y < 1):
                bad = int(np.argmax(y < 1))
                raise LogError(
                    f"{log.path}: packet {int(dep.packet[bad])} has a transmission time of {int(y[bad])} slots "
                    f"(Y >= 1 is required)"
                )
            prev_y = np.concatenate(([last_y], y[:-1]))
            departures = replay_departure + np.cumsum(policy(prev_y) + y)
            replay_departure, last_y = int(departures[-1]), int(y[-1])
            packets += len(dep)
        if len(block.samples):
            last_sample_packet, last_sample_slot = int(block.samples.packet[-1]), int(block.samples.slot[-1])
    if slots == 0:
        raise LogError(f"{log.path} has no slots")
    if packets == 0:
        raise LogError(f"{log.path} has no departures on /channel/departure: there are no transmission times to replay")
    if last_sample_packet < packets:
        raise LogError(
            f"{log.path} has {packets} departures but samples only up to packet {last_sample_packet} on "
            f"/sampler/sample: replay needs both topics"
        )
    in_flight = last_sample_slot if last_sample_packet == packets + 1 else slots
    return Survey(
        slots=slots,
        packets=packets,
        in_flight_sample=in_flight,
        replay_next_sample=replay_departure + int(policy(np.array([last_y]))[0]),
        first_state_norm=first_norm,
    )


# --------------------------------------------------------------------------- the draws
@dataclass
class LogDraws:
    """The draws of a recorded log, in the order the simulator consumes them (the ``Draws`` protocol).

    Parameters
    ----------
    noise_rows : iterator of (w,)
        The noise, slot by slot (see :func:`slot_noise`).
    transmission_rows : iterator of (Y,)
        The recorded transmission times, packet by packet.
    recorded : int
        K, the number of recorded transmission times.
    censor : int
        What the log knows of ``Y_{K+1}``: at least this many slots.
    fresh : Channel or None
        The channel to draw packets past the log from; None: such a packet gets a placeholder
        longer than the run (the caller has made sure none can matter).
    seed : int
        Seed of the fresh draws.
    slots : int
        N (the placeholder's length).
    """

    noise_rows: Iterator[Columns]
    transmission_rows: Iterator[Columns]
    recorded: int
    censor: int
    fresh: Channel | None
    seed: int
    slots: int
    handed: int = field(default=0, init=False)  # transmission times handed out so far

    def __post_init__(self) -> None:
        self._noise = RowQueue(self.noise_rows)
        self._transmissions = RowQueue(self.transmission_rows)
        self._rng = np.random.default_rng(np.random.SeedSequence([self.seed, FRESH_SEED_TAG]))

    def noise(self, n: int) -> FloatArray:
        got = self._noise.take(n)
        if got is None or len(got[0]) != n:
            raise LogError(f"the log's noise ran out: {n} more slots were asked for")
        return got[0]

    def transmissions(self, n: int) -> IntArray:
        got = self._transmissions.take(n) if self.handed < self.recorded else None
        recorded = np.zeros(0, dtype=np.int64) if got is None else got[0].astype(np.int64)
        parts = [recorded]
        if recorded.size < n:
            parts.append(self._past_the_log(self.handed + recorded.size, n - recorded.size))
        self.handed += n
        return np.concatenate(parts)

    def _past_the_log(self, start: int, n: int) -> IntArray:
        """Transmission times of packets ``start + 1 .. start + n`` (0-based ``start`` >= K)."""

        if self.fresh is None:
            return np.full(n, self.slots + 1, dtype=np.int64)
        if isinstance(self.fresh, Trace):
            return self.fresh.take(start, n)  # packet k takes the trace's delay k
        out = []
        if start == self.recorded:  # packet K + 1: its time given what the log knows of it
            out.append(np.array([self._censored()], dtype=np.int64))
            n -= 1
        if n:
            out.append(self.fresh.sample(self._rng, n).astype(np.int64))
        return np.concatenate(out)

    def _censored(self) -> int:
        assert self.fresh is not None
        pmf = self.fresh.pmf()
        keep = pmf.support >= self.censor
        if not np.any(keep):  # the channel cannot take that long: the least time consistent with the log
            return self.censor
        prob = pmf.prob[keep] / pmf.prob[keep].sum()
        return int(pmf.support[keep][self._rng.choice(prob.size, p=prob)])


def log_draws(
    log: LogReader, A: FloatArray, B: FloatArray, info: Survey, *, fresh: Channel | None, seed: int
) -> LogDraws:
    """The draws of ``log`` (surveyed as ``info``): its noise (recovered with A and B where not recorded),
    its transmission times, and packets past it from ``fresh`` (seeded by ``seed``; None: none may matter)."""
    return LogDraws(
        noise_rows=((w,) for _, w in slot_noise(log, A, B, last=0.0) if w is not None),  # never None: A, B given
        transmission_rows=((b.departures.transmission,) for b in log.blocks()),
        recorded=info.packets,
        censor=max(1, info.slots - info.in_flight_sample),
        fresh=fresh,
        seed=seed,
        slots=info.slots,
    )
