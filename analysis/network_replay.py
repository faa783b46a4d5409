"""Read → analyze: a network log's random inputs, loop by loop, in the order the network simulator consumes them.

A network log (docs/log-format.md §Network logs) holds each loop's two random inputs: its plant
noise ``w_i[n]``, slot by slot (``/loop/i/plant/noise``, or recovered as ``w[n-1] = x[n] - A x[n-1]
- B u[n-1]`` as for one loop), and its transmission times, packet by packet: loop i's entries of
``/channel/schedule``, which names every packet put on the channel before the log's end (the one
in flight at the end too). :class:`NetworkLogDraws` feeds them to the simulator (the
:class:`~aoi_trace.network.simulator.NetworkDraws` protocol), so that a run under another
schedule sees loop i's noise in slot n and gives loop i's k-th packet the log's k-th delay of
loop i (common random numbers, loop by loop).

Packets past the log. A schedule that serves loop i more often than the log's needs more of its
delays than the log holds. As the single-loop replay draws those from the logged channel, seeded
by the log's seed, a network replay continues loop i's own delay stream of the log's seed
(:func:`aoi_trace.network.simulator.loop_streams`): packet k past the log takes the delay the
simulator drew for loop i's packet k, so that the replay is the run that ``record`` with that
seed gives under the other schedule. That holds only if the stream reproduces the log's delays of
loop i; when it does not (a log not simulated with its seed), or the log names no seed, the
replay is refused with a sentence at the first packet it cannot give a delay (and writes nothing).

From Python::

    with open_network_log("cell.mcap") as log:
        network, why = logged_network(log.config)
        draws = network_log_draws(log, network)
        for block in simulate_network(network.with_schedule("cyclic:1,2,3,2"), slots=log.slots,
                                      seed=draws.seed or 0, draws=draws): ...
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from aoi_trace.analysis.draws import recovered_noise
from aoi_trace.arrays import FloatArray, IntArray
from aoi_trace.errors import LogError
from aoi_trace.network.model import Network
from aoi_trace.network.simulator import DELAY_BATCH, NetworkBlock, loop_streams
from aoi_trace.recorders.mcaplog.network_reader import NetworkLogReader


class _NoiseFanout:
    """Each loop's noise rows from one pass over the log's network blocks (recovered where not recorded).

    Loop i's rows are buffered until the simulator asks for them; the loops ask block by block, so
    the buffers hold about one block.
    """

    def __init__(self, log: NetworkLogReader, network: Network) -> None:
        self._path = log.path
        self._blocks = iter(log.blocks())
        self._head: NetworkBlock | None = next(self._blocks, None)
        self._AB = [(lp.system.A, lp.system.B) for lp in network.loops]
        self._parts: list[list[FloatArray]] = [[] for _ in network.loops]
        self._buffered = [0] * network.size

    def _pull(self) -> bool:
        nb = self._head
        if nb is None:
            return False
        following = next(self._blocks, None)
        for i, (block, (A, B)) in enumerate(zip(nb.loops, self._AB, strict=True)):
            nxt = None if following is None else following.loops[i].x[0]
            w = block.w if block.w is not None else recovered_noise(block, nxt, A, B, 0.0)
            self._parts[i].append(np.asarray(w, dtype=np.float64))
            self._buffered[i] += len(w)
        self._head = following
        return True

    def take(self, loop: int, n: int) -> FloatArray:
        i = loop - 1
        while self._buffered[i] < n and self._pull():
            pass
        if self._buffered[i] < n:
            raise LogError(f"the noise of loop {loop} in {self._path} ran out: {n} more slots were asked for")
        rows = np.concatenate(self._parts[i]) if len(self._parts[i]) > 1 else self._parts[i][0]
        out, rest = rows[:n], rows[n:]
        self._parts[i] = [rest] if len(rest) else []
        self._buffered[i] = len(rest)
        return np.array(out)


@dataclass
class _LoopDelays:
    """Loop i's delays: the log's, then its own stream of the log's seed (see the module docstring).

    The simulator draws delays in batches ahead of their use, so a value past the log that cannot
    be given (no seed, or a seed that does not draw the logged ones) is a placeholder longer than
    the run, and ``unavailable`` says why; :meth:`NetworkLogDraws.checked` refuses the run if a
    packet ever takes one.
    """

    loop: int
    logged: IntArray
    network: Network
    seed: int | None
    placeholder: int
    handed: int = 0
    unavailable: str | None = None
    _values: IntArray | None = None  # the stream's values drawn so far
    _rng: np.random.Generator | None = None

    def take(self, n: int) -> IntArray:
        start = self.handed
        out = self.logged[start : start + n]
        if out.size < n:
            out = np.concatenate((out, self._past(start + out.size, n - out.size)))
        self.handed += n
        return np.asarray(out, dtype=np.int64)

    def _past(self, start: int, n: int) -> IntArray:
        """The stream's values ``start .. start + n - 1`` (0-based, ``start`` >= the logged count)."""
        if self.seed is None:
            self.unavailable = "names no seed to continue its delay stream from"
        if self.unavailable is not None:
            return np.full(n, self.placeholder, dtype=np.int64)
        channel = self.network.loops[self.loop - 1].channel
        first = self._rng is None
        if self._rng is None:
            assert self.seed is not None
            self._rng = loop_streams(self.seed, self.loop)[1]
        parts = [] if self._values is None else [self._values]
        drawn = 0 if self._values is None else self._values.size
        while drawn < start + n:
            parts.append(np.asarray(channel.sample(self._rng, DELAY_BATCH), dtype=np.int64))
            drawn += parts[-1].size
        values = self._values = np.concatenate(parts)
        if first and not np.array_equal(values[: self.logged.size], self.logged):
            self.unavailable = (
                f"its seed {self.seed} does not draw them (the log was not simulated with it), so there is no "
                "stream to continue"
            )
            return np.full(n, self.placeholder, dtype=np.int64)
        return values[start : start + n]


class NetworkLogDraws:
    """The draws of a network log, loop by loop (the :class:`~aoi_trace.network.simulator.NetworkDraws` protocol).

    Parameters
    ----------
    log : NetworkLogReader
        The open log; its noise is read in one pass as the run asks for it, its decisions once here.
    network : Network
        The logged loops (their A and B recover the noise where it is not recorded; their channels
        continue the delay streams).
    seed : int or None
        The log's seed (None: no packet past the log can be given a delay).
    """

    def __init__(self, log: NetworkLogReader, network: Network, seed: int | None) -> None:
        if network.size != log.loops:
            raise LogError(f"{log.path} has {log.loops} loops, but its configuration describes {network.size}")
        self.path = str(log.path)
        self.seed = seed
        decisions = log.decisions()
        bad = (decisions.loop < 1) | (decisions.loop > log.loops)
        if np.any(bad):
            k = int(np.argmax(bad))
            raise LogError(
                f"{log.path}: the decision at slot {int(decisions.slot[k])} names loop {int(decisions.loop[k])}, "
                f"but the log has loops 1..{log.loops}"
            )
        if np.any(decisions.transmission < 1):
            k = int(np.argmax(decisions.transmission < 1))
            raise LogError(
                f"{log.path}: the decision at slot {int(decisions.slot[k])} has a transmission time of "
                f"{int(decisions.transmission[k])} slots (Y >= 1 is required)"
            )
        if decisions.slot.size == 0:
            raise LogError(
                f"{log.path} has no decisions on /channel/schedule: there are no transmission times to replay"
            )
        self.logged = tuple(
            np.asarray(decisions.transmission[decisions.loop == i], dtype=np.int64) for i in range(1, log.loops + 1)
        )
        self._delays = [
            _LoopDelays(loop=i, logged=y, network=network, seed=seed, placeholder=log.slots + 1)
            for i, y in enumerate(self.logged, start=1)
        ]
        self._noise = _NoiseFanout(log, network)
        self.sent = [0] * log.loops  # packets per loop of the blocks :meth:`checked` has passed

    def noise(self, loop: int, n: int) -> FloatArray:
        return self._noise.take(loop, n)

    def delays(self, loop: int, n: int) -> IntArray:
        return self._delays[loop - 1].take(n)

    def checked(self, blocks: Iterator[NetworkBlock]) -> Iterator[NetworkBlock]:
        """The replay's blocks, counting each loop's packets (:attr:`sent`); a block in which a loop sends a
        packet past the log's delays that cannot be given one is refused in a sentence, before it is seen."""
        self.sent = [0] * len(self._delays)
        for nb in blocks:
            for i, run in enumerate(self._delays):
                mine = nb.decisions.loop == i + 1
                count = int(np.count_nonzero(mine))
                held = run.logged.size
                if run.unavailable is not None and self.sent[i] + count > held:
                    slot = int(nb.decisions.slot[mine][held - self.sent[i]])
                    raise LogError(
                        f"the replay sends loop {i + 1} its packet {held + 1:,} at slot {slot:,}, but {self.path} "
                        f"holds {held:,} transmission times of loop {i + 1} and {run.unavailable}"
                    )
                self.sent[i] += count
            yield nb


def network_log_draws(log: NetworkLogReader, network: Network) -> NetworkLogDraws:
    """The draws of ``log`` for the loops of ``network`` (the log's own), continued from the log's seed."""
    seed = (log.config or {}).get("seed")
    ok = isinstance(seed, int) and not isinstance(seed, bool) and seed >= 0
    return NetworkLogDraws(log, network, seed if ok else None)


__all__ = ["NetworkLogDraws", "network_log_draws"]
