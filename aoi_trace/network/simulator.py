"""Network simulator: N loops on one channel, one packet in flight, block by block (DESIGN §10).

When the channel frees at slot n (the previous packet's departure, or 0), the schedule picks loop i;
loop i's sample is generated at n and departs Y slots later, Y from loop i's law. Each loop is then
the single loop of docs/theory.md §Slot conventions with its own departures: per block, its slots go
through the same compiled loop (:func:`aoi_trace.kernel.run_slots`). From loop i's side, the
"wait" G_k before its sample k is the other loops' airtime since its previous departure, so each
loop's block is an ordinary :class:`aoi_trace.block.Block`.

Random streams: loop i's noise and delays come from ``SeedSequence([seed, i]).spawn(2)``, and a
randomized schedule's choices from ``SeedSequence([seed, 0])``, so adding a loop changes no other
loop's draws. Delays are drawn in fixed batches of ``DELAY_BATCH``: loop i's k-th packet takes its
stream's k-th delay whatever the schedule. A :class:`NetworkDraws` source (replay's: a log's noise and
delays, :mod:`aoi_trace.analysis.network_replay`) replaces every loop's two streams.

Decisions: ``max-age`` serves the largest Δ_i, ``max-error`` the largest ``weight_i · f_i(Δ_i)`` (or
``f_{W_i}`` for the control objective); ties go to the loop served least recently, never-served
loops first by number. ``optimal`` looks the ages up in its decision table
(:class:`aoi_trace.network.optimal.DecisionTable`, ages past its cap clipped) and may idle the
channel one slot, after which it decides again. ``index`` serves the largest index
(:mod:`aoi_trace.network.index`) at the loops' ages, ties as above, and idles one slot when every
index is below 0 (unless ``index:idle=false``). ``max-error`` and ``index`` are decided by a C loop
(:func:`aoi_trace.kernel.c_decide`) where the extension was built, and otherwise in Python: the same
decisions either way (tests/core/network/test_decide_compiled.py). ``max-error-state`` serves the largest actual error
``weight_i · ||x_i - x̂_i||²`` (``weight_i · e_iᵀ W_i e_i`` for the control objective), ties as
``max-error``: the sensors know x_i and, by the delivery feedback, x̂_i. The decisions of a block are
taken before the loops' kernels run, so :class:`_StateErrors` follows the errors on the block's own
noise (drawn first, and then handed to the kernels): the estimation error does not depend on the
control, ``e_i(n+1) = A_i e_i(n) + W_i(n)``, and at loop i's delivery of the sample generated at T
it becomes the error accumulated since T. With one packet in flight every loop's newest sample has
arrived when the channel frees, so at a decision ``e_i(n) = Σ_{m=T_i}^{n-1} A_i^{n-1-m} W_i(m)``,
T_i the generation slot of loop i's newest sample (0 before its first).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from functools import partial
from typing import Protocol

import numpy as np

from aoi_trace import kernel
from aoi_trace.arrays import FloatArray, IntArray
from aoi_trace.block import Block
from aoi_trace.control import Objective, parse_objective
from aoi_trace.errors import ConfigError, SimulationError
from aoi_trace.kernel import Carry, c_decide, run_slots
from aoi_trace.model import FTable, noise_factor, spectral_radius
from aoi_trace.network.index import network_index
from aoi_trace.network.model import Loop, Network
from aoi_trace.network.optimal import IDLE, DecisionTable, optimal_schedule
from aoi_trace.simulator import Packets

BLOCK_SLOTS = 1 << 16
DELAY_BATCH = 1024
CHOICE_BATCH = 4096
#: from this many loops on, max-error and index compare the loops' values in numpy rather than a Python loop
NUMPY_LOOPS = 32
#: whether max-error and index are decided by the C loop (aoi_trace/_kernel.c's ``decide``) where it was built
#: (``aoi_trace.kernel.compiled_c``); the Python path decides the same loops (tests set this False to compare)
COMPILED_DECISIONS = True


class NetworkDraws(Protocol):
    """Every loop's random inputs, in the order the simulator consumes them (loops numbered from 1)."""

    def noise(self, loop: int, n: int) -> FloatArray:
        """Loop ``loop``'s next n noise vectors w[n] (n × d, already scaled by Σ's factor)."""
        ...

    def delays(self, loop: int, n: int) -> IntArray:
        """Loop ``loop``'s next n transmission times: its k-th packet takes its k-th value."""
        ...


def loop_streams(seed: int, loop: int) -> tuple[np.random.Generator, np.random.Generator]:
    """Loop ``loop``'s (from 1) noise and delay generators of a run seeded ``seed``."""
    noise_seq, delay_seq = np.random.SeedSequence([int(seed), loop]).spawn(2)
    return np.random.Generator(np.random.PCG64(noise_seq)), np.random.Generator(np.random.PCG64(delay_seq))


@dataclass(frozen=True, kw_only=True)
class Decisions:
    """The channel's decisions inside a block: each packet put on the channel.

    Attributes
    ----------
    slot : (m,) int64
        The slot the channel freed and the chosen loop's sample was generated.
    loop : (m,) int64
        The loop served, from 1.
    transmission : (m,) int64
        The packet's transmission time Y (slots); it departs at ``slot + transmission``.
    """

    slot: IntArray
    loop: IntArray
    transmission: IntArray


@dataclass(frozen=True, kw_only=True)
class NetworkBlock:
    """The slots ``slot[0] .. slot[-1]`` of every loop, and the channel's decisions among them.

    ``loops[i - 1]`` is loop i's :class:`~aoi_trace.block.Block` (its state, estimate, control, AoI,
    samples and departures); a sample's ``wait`` is the slots from the loop's previous departure to
    its generation, the other loops' airtime.
    """

    slot: IntArray
    loops: tuple[Block, ...]
    decisions: Decisions


class _Stream:
    """Draws of one law in fixed batches, so that the k-th value does not depend on when it is asked for."""

    def __init__(self, draw: Callable[[int], IntArray], batch: int) -> None:
        self._draw, self._batch = draw, batch
        self._values = np.zeros(0, dtype=np.int64)
        self._at = 0

    def take(self, n: int) -> IntArray:
        """The next n values."""
        parts = []
        while n > 0:
            if self._at == self._values.size:
                self._values, self._at = np.asarray(self._draw(self._batch), dtype=np.int64), 0
            part = self._values[self._at : self._at + n]
            self._at += part.size
            n -= part.size
            parts.append(part)
        if len(parts) == 1:
            return parts[0]
        return np.concatenate(parts) if parts else np.zeros(0, dtype=np.int64)

    def left(self) -> IntArray:
        """The values drawn and not yet taken (possibly none)."""
        return self._values[self._at :]

    def skip(self, n: int) -> None:
        """Take the next n values of :meth:`left` (taken elsewhere)."""
        self._at += n

    def fill(self) -> None:
        """Draw the next batch if every value drawn is taken (as :meth:`next` would before taking one)."""
        if self._at == self._values.size:
            self._values, self._at = np.asarray(self._draw(self._batch), dtype=np.int64), 0

    def next(self) -> int:
        """The next value (the same sequence as :meth:`take`)."""
        if self._at == self._values.size:
            self._values, self._at = np.asarray(self._draw(self._batch), dtype=np.int64), 0
        self._at += 1
        return int(self._values[self._at - 1])


class _StateErrors:
    """``max-error-state``: every loop's error since its newest sample, ``z_i(n) = Σ_{m=T_i}^{n-1} A_i^{n-1-m} W_i(m)``.

    The loops' states are padded with zeros to the largest dimension, so that one slot of all of
    them is one product; ``weights[i]`` is the matrix of loop i's value ``zᵀ W z`` (the identity for
    the error objective), padded the same way.
    """

    def __init__(self, loops: tuple[Loop, ...], weights: list[FloatArray]) -> None:
        d = max(loop.system.d for loop in loops)
        self.A = np.zeros((len(loops), d, d))
        self.W = np.zeros((len(loops), d, d))
        for i, (loop, W) in enumerate(zip(loops, weights, strict=True)):
            k = loop.system.d
            self.A[i, :k, :k], self.W[i, :k, :k] = loop.system.A, W
        self.z = np.zeros((len(loops), d))  # at slot ``self.slot``
        self.slot = 0
        self.noise = np.zeros((0, len(loops), d))  # W_i(m) for m = noise_from .. noise_from + len - 1
        self.noise_from = 0

    def set_noise(self, s0: int, noise: list[FloatArray]) -> None:
        """The loops' noise of the block that starts at ``s0``: ``noise[i][m] = W_i(s0 + m)``."""
        n = noise[0].shape[0]
        self.noise = np.zeros((n, *self.z.shape))
        for i, w in enumerate(noise):
            self.noise[:, i, : w.shape[1]] = w
        self.noise_from = s0

    def advance(self, slot: int) -> None:
        """Step every loop's error to ``slot`` (at most the end of the block's noise)."""
        A, z = self.A, self.z
        steps = range(self.slot - self.noise_from, slot - self.noise_from)
        if A.shape[1] == 1:  # scalar loops: one product of vectors a slot
            a, w, s = A[:, 0, 0], self.noise[:, :, 0], z[:, 0]
            for m in steps:
                s = a * s + w[m]
            z = s[:, None]
        else:
            for m in steps:
                z = np.einsum("kij,kj->ki", A, z) + self.noise[m]
        self.z, self.slot = z, slot

    def values(self) -> FloatArray:
        """``z_iᵀ W_i z_i`` of every loop at the current slot."""
        return np.asarray(np.einsum("ki,kij,kj->k", self.z, self.W, self.z), dtype=np.float64)

    def squared(self) -> FloatArray:
        """``||z_i||²`` of every loop at the current slot."""
        return np.asarray(np.einsum("ki,ki->k", self.z, self.z), dtype=np.float64)

    def restart(self, i: int) -> None:
        """Loop i (from 0) samples now: its error since its newest sample starts again from 0."""
        self.z[i] = 0.0


class _LoopRun:
    """One loop's per-slot state across blocks: its packets, the kernel's carry and its noise stream."""

    def __init__(
        self, loop: Loop, noise_rng: np.random.Generator, noise: Callable[[int], FloatArray] | None = None
    ) -> None:
        sysm = loop.system
        self.A, self.K = sysm.A, sysm.K
        self.BK = sysm.B @ sysm.K
        self.A_cl = sysm.A - self.BK
        self.L = noise_factor(sysm.Sigma)
        self.rng = noise_rng
        self.source = noise  # replaces the noise stream when given
        zero = np.zeros(1, dtype=np.int64)
        self.packets = Packets(packet=zero, generated=zero, departed=zero, transmission=zero, wait=zero)
        self.pending: list[tuple[IntArray, IntArray, IntArray]] = []  # (generated, transmission, wait) to add
        self.last_departure = 0
        self.carry = Carry(z=np.zeros(sysm.d), e=np.zeros(sysm.d), x=np.zeros(sysm.d), aoi=0)
        self.w_last = np.zeros(sysm.d)
        self.prev_was_sample = False
        self.informed_at: int | None = None
        self.ahead: FloatArray | None = None  # the next block's noise, drawn before its decisions (max-error-state)

    def add(self, generated: IntArray, transmission: IntArray) -> None:
        """Packets of this loop put on the channel at slots ``generated`` (increasing), with their delays."""
        if generated.size == 0:
            return
        departed = generated + transmission
        previous = np.concatenate(([self.last_departure], departed[:-1]))
        self.pending.append((generated, transmission, generated - previous))
        self.last_departure = int(departed[-1])

    def noise(self, n: int) -> FloatArray:
        if self.source is not None:
            return self.source(n)
        z = self.rng.standard_normal((n, self.L.shape[0]))
        if np.count_nonzero(self.L - np.diag(np.diag(self.L))) == 0:  # diagonal Σ: scale the columns
            return np.asarray(z * np.diag(self.L), dtype=np.float64)
        return np.asarray(z @ self.L.T, dtype=np.float64)

    def flush(self) -> None:
        if not self.pending:
            return
        gen, y, wait = (np.concatenate(col) for col in zip(*self.pending, strict=True))
        first = int(self.packets.packet[-1]) + 1
        new = Packets(
            packet=first + np.arange(gen.size, dtype=np.int64),
            generated=gen,
            departed=gen + y,
            transmission=y,
            wait=wait,
        )
        p = self.packets
        self.packets = Packets(
            *(
                np.concatenate((getattr(p, f), getattr(new, f)))
                for f in ("packet", "generated", "departed", "transmission", "wait")
            )
        )
        self.pending = []

    def block(self, s0: int, s1: int, record_noise: bool) -> Block:
        """The loop's slots s0 .. s1 - 1 (every packet generated before s1 is known)."""
        self.flush()
        n = s1 - s0
        sc = self.packets
        s_lo, s_hi = (int(v) for v in np.searchsorted(sc.generated, (s0, s1), side="left"))
        first, d_hi = (int(v) for v in np.searchsorted(sc.departed, (s0, s1), side="left"))
        s_lo = max(s_lo, 1)  # index 0 is generated before s0, or is packet 0
        ev = slice(first + int(first < sc.packet.size and sc.packet[first] == 0), d_hi)
        is_sample = np.zeros(n + 1, dtype=bool)  # is_sample[m]: slot s0 + m - 1 is a sample slot
        is_sample[sc.generated[s_lo:s_hi] - s0 + 1] = True
        is_sample[0] = self.prev_was_sample
        is_departure = np.zeros(n, dtype=bool)
        is_departure[sc.departed[first:d_hi] - s0] = True  # packet 0 "departs" at slot 0: Δ[0] = 0
        w = self.noise(n) if self.ahead is None else self.ahead
        self.ahead = None
        w_prev = np.concatenate((self.w_last[None, :], w[:-1]))
        if self.informed_at is None:
            informative = np.flatnonzero((sc.packet >= 1) & (sc.generated > 0))  # a sample at slot 0 holds X[0] = 0
            if informative.size:
                self.informed_at = int(sc.departed[informative[0]])
        informed_at = s1 if self.informed_at is None else self.informed_at
        x, x_hat, u, aoi, carry = run_slots(
            self.A,
            self.A_cl,
            self.BK,
            self.K,
            w_prev,
            is_sample[:n],
            is_departure,
            sc.transmission[first:d_hi],
            self.carry,
        )
        if not np.all(np.isfinite(x)):
            bad = s0 + int(np.argmin(np.all(np.isfinite(x), axis=1)))
            raise SimulationError(
                f"a plant state left the floating-point range at slot {bad}: its closed loop is unstable"
            )
        if s0 < informed_at:
            # as for one loop: until a sample taken after slot 0 arrives, X̂ = U = 0 exactly
            x_hat[: informed_at - s0] = 0.0
            u[: informed_at - s0] = 0.0
        samples, departures = sc.events(s_lo, s_hi, ev)
        self.carry, self.w_last = carry, w[-1]
        self.prev_was_sample = bool(is_sample[n])
        self.packets = sc.after(s1)
        return Block(
            slot=np.arange(s0, s1, dtype=np.int64),
            x=x,
            u=u,
            x_hat=x_hat,
            aoi=aoi,
            w=w if record_noise else None,
            samples=samples,
            departures=departures,
        )


def _sampler(loop: Loop, rng: np.random.Generator) -> Callable[[int], IntArray]:
    """n draws of the loop's transmission time from its own stream."""
    return lambda n: loop.channel.sample(rng, n)


class NetworkSimulator:
    """Simulate ``slots`` slots of a network from ``seed``, yielding :class:`NetworkBlock` objects.

    Parameters
    ----------
    network : Network
    slots : int
        Slots n = 0 .. slots - 1.
    seed : int
        Loop i's streams are ``SeedSequence([seed, i])``, the schedule's ``SeedSequence([seed, 0])``.
    objective : ``"error"`` or ``"control"``
        What ``max-error`` compares: ``weight · f(Δ)`` or ``weight · f_W(Δ)`` (every loop then needs Q/R).
    block_slots : int
    record_noise : bool
        Whether the loops' blocks carry W.
    table : DecisionTable, optional
        ``optimal``: the decision table to follow; computed by
        :func:`aoi_trace.network.optimal.optimal_schedule` (for ``objective``) when not given.
    draws : NetworkDraws, optional
        Every loop's noise and delays (replay); by default loop i's streams of ``seed``.
    """

    def __init__(
        self,
        network: Network,
        *,
        slots: int,
        seed: int = 0,
        objective: Objective | str = "error",
        block_slots: int = BLOCK_SLOTS,
        record_noise: bool = True,
        table: DecisionTable | None = None,
        draws: NetworkDraws | None = None,
    ) -> None:
        if slots < 1:
            raise ConfigError(f"slots must be >= 1, got {slots}")
        if block_slots < 2:
            raise ConfigError(f"block_slots must be >= 2, got {block_slots}")
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise ConfigError(f"the seed must be an integer >= 0, got {seed!r}")
        self.objective = parse_objective(objective)
        self.network, self.slots, self.block_slots, self.record_noise = network, slots, block_slots, record_noise
        sched = network.schedule
        n_loops = network.size
        self._runs: list[_LoopRun] = []
        self._delays: list[_Stream] = []
        for number, loop in enumerate(network.loops, start=1):
            rho = spectral_radius(loop.system.A - loop.system.B @ loop.system.K)
            if rho > 1 + 1e-9:
                warnings.warn(
                    f"loop {number}: the closed loop A - BK is unstable (spectral radius {rho:.6g}): its state grows "
                    "without bound and leaves the floating-point range",
                    stacklevel=2,
                )
            noise_rng, delay_rng = loop_streams(int(seed), number)
            if draws is None:
                self._runs.append(_LoopRun(loop, noise_rng))
                self._delays.append(_Stream(_sampler(loop, delay_rng), DELAY_BATCH))
            else:
                self._runs.append(_LoopRun(loop, noise_rng, partial(draws.noise, number)))
                self._delays.append(_Stream(partial(draws.delays, number), DELAY_BATCH))
        # max-age is round-robin with one packet in flight (docs/many-loops.md §The other schedules), and max-error
        # with one loop always serves it: both are decided a period at a time, as a cyclic schedule
        self._period: tuple[int, ...] = ()
        if sched.kind in ("round-robin", "cyclic", "max-age"):
            self._period = sched.cyclic_period(n_loops)
        elif sched.kind == "max-error" and n_loops == 1:
            self._period = (1,)
        self._choice: _Stream | None = None
        if sched.kind == "random":
            pi = np.array(sched.pi(n_loops))
            choice_rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([int(seed), 0])))
            self._choice = _Stream(
                lambda n: np.asarray(choice_rng.choice(n_loops, size=n, p=pi / pi.sum()), dtype=np.int64), CHOICE_BATCH
            )
        self._f: list[FTable] = []
        if sched.kind == "max-error":
            for number, loop in enumerate(network.loops, start=1):
                W = None
                if self.objective == "control":
                    if not loop.system.is_lqr:
                        raise ConfigError(
                            f"max-error with the control objective compares the loops' costs f_W(Δ), but loop {number} "
                            "gives K, so no Q and R say which cost it minimizes; give its Q and R instead"
                        )
                    W = loop.system.lq_cost().W
                self._f.append(FTable(loop.system.A, loop.system.Sigma, weight=W))
        self._table: DecisionTable | None = None
        if sched.kind == "optimal":
            if table is None:
                table = optimal_schedule(network, idle=sched.idle, objective=self.objective).table
            if table.loops != n_loops:
                raise ConfigError(f"the decision table is for {table.loops} loops, but the network has {n_loops}")
            if not sched.idle and bool(np.any(table.action == IDLE)):
                raise ConfigError("the decision table idles the channel, but the schedule is optimal:idle=false")
            self._table = table
        self._errors: _StateErrors | None = None
        #: max-error-state: called as ``observe(slot, ||e_i||² of every loop)`` at each decision (tests read it)
        self.observe: Callable[[int, FloatArray], None] | None = None
        if sched.kind == "max-error-state":
            self._errors = _StateErrors(network.loops, self._state_weights())
        self._index = np.zeros((0, 0))  # index: λ_i(a) on rows i, ages 0 .. top (network_index)
        if sched.kind == "index":
            self._index = np.stack([ix.values for ix in network_index(network, objective=self.objective)])
        self._free = 0  # the slot the channel frees next
        self._decided = 0  # decisions taken
        self._last_generated = [0] * n_loops  # T_i: the generation slot of loop i's newest sample (0: X[0])
        self._last_decision = [-1] * n_loops  # the decision that last served loop i (-1: never)
        self._decisions: list[tuple[IntArray, IntArray, IntArray]] = []  # (slot, loop from 1, Y) not yet in a block
        self._mean_y = min(loop.channel.mean for loop in network.loops)
        self._idle_until = 0  # where the decisions one at a time left the channel free

    def __iter__(self) -> Iterator[NetworkBlock]:
        for s0 in range(0, self.slots, self.block_slots):
            yield self._block(s0, min(s0 + self.block_slots, self.slots))

    def _state_weights(self) -> list[FloatArray]:
        """``max-error-state``: the matrix W_i of each loop's value ``eᵀ W_i e`` (I, or its LQ weight)."""
        out: list[FloatArray] = []
        for number, loop in enumerate(self.network.loops, start=1):
            if self.objective == "control":
                if not loop.system.is_lqr:
                    raise ConfigError(
                        f"max-error-state with the control objective compares the loops' costs e'We, but loop {number} "
                        "gives K, so no Q and R say which cost it minimizes; give its Q and R instead"
                    )
                out.append(loop.system.lq_cost().W)
            else:
                out.append(np.eye(loop.system.d))
        return out

    def _pick_state(self, slot: int) -> int:
        """``max-error-state``: the loop (from 0) of largest ``weight · eᵀ W e`` at ``slot``, ties as :meth:`_pick`."""
        assert self._errors is not None
        self._errors.advance(slot)
        if self.observe is not None:
            self.observe(slot, self._errors.squared())
        values = self._errors.values()
        last = self._last_decision
        best, best_key = 0, (-math.inf, False, 0)
        for i, loop in enumerate(self.network.loops):
            value = loop.weight * float(values[i]) if loop.weight > 0.0 else 0.0
            key = (value, last[i] < 0, -last[i])
            if key > best_key:
                best, best_key = i, key
        self._errors.restart(best)
        return best

    def _pick(self, values: list[float]) -> int:
        """The loop (from 0) of largest value, given each loop's value at its age (``max-error``: ``weight_i ·
        f_i(Δ_i)``, ``index``: λ_i(Δ_i)), in Python: the faster below ``NUMPY_LOOPS`` loops.

        Ties go to the loop never served (the lowest number first), then to the loop served least
        recently: ``self._last_decision`` is -1 for a loop never served and otherwise distinct, so that
        is the smallest last decision among the tied (the first, on equal ones).
        """
        best = max(values)
        i = values.index(best)
        if values.count(best) > 1:
            last = self._last_decision
            tied = [j for j, v in enumerate(values) if v == best]
            i = min(tied, key=lambda j: last[j])
        return i

    def _pick_index(self, at: FloatArray, last: IntArray) -> int:
        """:meth:`_pick` in numpy, O(N) with a small constant: ``at`` the loops' values, ``last`` their last
        decisions."""
        best = int(np.argmax(at))
        if np.count_nonzero(at == at[best]) > 1:
            tied = np.flatnonzero(at == at[best])
            best = int(tied[np.argmin(last[tied])])  # never served (-1) first, by number, then least recently
        return best

    def _weighted_f(self, width: int) -> FloatArray:
        """``max-error``: each loop's ``weight_i · f_i(a)`` (0 for weight 0) on ages a < ``width``, (N, width)."""
        rows = []
        for table, loop in zip(self._f, self.network.loops, strict=True):
            if width > table.values.size:
                table(np.array([width - 1], dtype=np.int64))  # extends the table
            rows.append(loop.weight * table.values[:width] if loop.weight > 0.0 else np.zeros(width))  # no 0 · inf
        return np.stack(rows)

    def _decide_by_state(self, until: int) -> tuple[IntArray, IntArray, IntArray]:
        """The schedules that look at the ages: one decision at a time until the channel frees at ``until`` or on.

        Returns the loops chosen (from 0), their delays and the slots their samples are generated
        (an idle slot of ``optimal`` or ``index`` sends nothing); the ages and last decisions are
        updated as they go, and :meth:`_decide_until` updates them again to the same values.
        ``self._free`` is left for :meth:`_decide_until` to set. ``max-error`` and ``index`` look the
        loops' values up in a table of ages (``values[i, a]``: loop i's at age a; ``max-error``'s
        widened when an age passes its end, ``index``'s ages past it read as its last), as Python
        lists below ``NUMPY_LOOPS`` loops and as one numpy array from there on; both by the C loop
        (:meth:`_decide_compiled`) where it was built.
        """
        chosen: list[int] = []
        delays: list[int] = []
        slots: list[int] = []
        free, decided = self._free, self._decided
        gen, last = self._last_generated, self._last_decision
        streams = self._delays
        clip = bool(self._index.size)
        idle = clip and self.network.schedule.idle  # index: idle one slot when every index is below 0
        # index: the first age of each loop whose index is >= 0 (past the table: never), so that a run of idle slots
        # is skipped at once: no loop's index reaches 0 before max(first, age + 1) (the slots in between idle too)
        first = np.zeros(0, dtype=np.int64)
        if idle:
            nonneg = self._index >= 0
            first = np.where(nonneg.any(axis=1), np.argmax(nonneg, axis=1), np.iinfo(np.int64).max // 4)
        n_loops = len(gen)
        # (an extension built from an older _kernel.c has no decide: the Python path decides)
        if self._errors is None and self._table is None and COMPILED_DECISIONS and hasattr(kernel.compiled_c, "decide"):
            compiled = self._decide_compiled(until, first)
            if compiled is not None:
                return compiled
        if self._errors is not None:
            while free < until:
                i = self._pick_state(free)
                y = streams[i].next()
                chosen.append(i)
                delays.append(y)
                slots.append(free)
                gen[i], last[i] = free, decided
                decided += 1
                free += max(y, 1)
        elif self._table is not None:
            table = self._table
            while free < until:
                pick = table.decide([free - g for g in gen])
                if pick == IDLE:
                    free += 1
                    continue
                i = pick - 1
                y = streams[i].next()
                chosen.append(i)
                delays.append(y)
                slots.append(free)
                gen[i], last[i] = free, decided
                decided += 1
                free += max(y, 1)
        elif n_loops >= NUMPY_LOOPS:
            values = self._index if clip else self._weighted_f(min(t.values.size for t in self._f))
            width = values.shape[1]
            flat = values.ravel()
            offsets = width * np.arange(n_loops, dtype=np.int64)
            gen_a, last_a = np.array(gen, dtype=np.int64), np.array(last, dtype=np.int64)
            ages = np.empty(n_loops, dtype=np.int64)
            while free < until:
                np.subtract(free, gen_a, out=ages)
                if free - int(gen_a.min()) >= width:
                    if clip:
                        np.minimum(ages, width - 1, out=ages)
                    else:
                        values = self._weighted_f(max(free - int(gen_a.min()) + 1, 2 * width))
                        width, flat = values.shape[1], values.ravel()
                        offsets = width * np.arange(n_loops, dtype=np.int64)
                at = np.take(flat, ages + offsets)
                i = self._pick_index(at, last_a)
                if idle and at[i] < 0:  # waiting beats sending, even with free airtime
                    now = free - gen_a
                    free += int(min(int((np.maximum(first, now + 1) - now).min()), until - free))
                    continue
                y = streams[i].next()
                chosen.append(i)
                delays.append(y)
                slots.append(free)
                gen_a[i], last_a[i] = free, decided
                decided += 1
                free += max(y, 1)
            gen[:], last[:] = gen_a.tolist(), last_a.tolist()
        else:
            rows = (self._index if clip else self._weighted_f(min(t.values.size for t in self._f))).tolist()
            width = len(rows[0])
            pick_of = self._pick
            while free < until:
                if free - min(gen) < width:
                    at = [row[free - g] for row, g in zip(rows, gen, strict=True)]
                elif clip:
                    at = [row[min(free - g, width - 1)] for row, g in zip(rows, gen, strict=True)]
                else:
                    rows = self._weighted_f(max(free - min(gen) + 1, 2 * width)).tolist()
                    width = len(rows[0])
                    at = [row[free - g] for row, g in zip(rows, gen, strict=True)]
                i = pick_of(at)
                if idle and at[i] < 0:  # waiting beats sending, even with free airtime
                    now = free - np.array(gen, dtype=np.int64)
                    free += int(min(int((np.maximum(first, now + 1) - now).min()), until - free))
                    continue
                y = streams[i].next()
                chosen.append(i)
                delays.append(y)
                slots.append(free)
                gen[i], last[i] = free, decided
                decided += 1
                free += max(y, 1)
        self._idle_until = free
        return tuple(np.array(v, dtype=np.int64) for v in (chosen, delays, slots))  # type: ignore[return-value]

    def _decide_compiled(self, until: int, first: IntArray) -> tuple[IntArray, IntArray, IntArray] | None:
        """:meth:`_decide_by_state` for ``max-error`` and ``index``, by the C loop (:func:`aoi_trace.kernel.c_decide`).

        The same decisions as the Python path, to the loop: the same tables (``max-error``'s widened at
        the same ages, to the same widths), the same comparisons (Python's ``max``: the first value,
        replaced by each greater one; so a NaN first value wins) and the same ties, and each loop's
        delays taken from its stream, a batch drawn exactly when the Python path draws it. None when
        the Python path is to decide from here: a table holding NaN from ``NUMPY_LOOPS`` loops on
        (the numpy lookup there ranks NaN first wherever it is); decisions taken before a widened table held one are
        returned, and the next call goes to the Python path.
        """
        clip = bool(self._index.size)
        idle = clip and self.network.schedule.idle
        values = self._index if clip else self._weighted_f(min(t.values.size for t in self._f))
        n_loops = values.shape[0]
        nan_differs = n_loops >= NUMPY_LOOPS
        if nan_differs and bool(np.isnan(values).any()):
            return None
        if not idle:
            first = np.zeros(n_loops, dtype=np.int64)
        gen = np.array(self._last_generated, dtype=np.int64)
        last = np.array(self._last_decision, dtype=np.int64)
        free, decided, count = self._free, self._decided, 0
        out = np.empty((3, until - free), dtype=np.int64)  # each decision takes a slot of its own
        # loop i's delays not yet taken in row i of one (N, room) array: delays[at[i]:end[i]], taken from start[i] on
        streams = self._delays
        parts = [s.left() for s in streams]
        room = max(DELAY_BATCH, *(p.size for p in parts))
        delays = np.zeros((n_loops, room), dtype=np.int64)
        for i, part in enumerate(parts):
            delays[i, : part.size] = part
        start = room * np.arange(n_loops, dtype=np.int64)
        at = start.copy()
        end = start + np.array([p.size for p in parts], dtype=np.int64)
        while True:
            free, decided, count, status = c_decide(
                values, clip, idle, first, gen, last, delays, at, end, out, count, free, decided, until
            )
            if status == -1:
                break
            if status == -2:  # max-error: an age reached the table's end, widened as the Python path widens it
                values = self._weighted_f(max(free - int(gen.min()) + 1, 2 * values.shape[1]))
                if nan_differs and bool(np.isnan(values).any()):
                    break
                continue
            i, stream = status, streams[status]  # loop i's delays are used up: its stream draws the next batch
            stream.skip(int(at[i] - start[i]))
            stream.fill()
            batch = stream.left()
            if batch.size == 0:
                raise SimulationError(f"loop {i + 1}'s source of transmission times gave none")
            if batch.size > room:
                room = batch.size
                delays = np.concatenate((delays, np.zeros((n_loops, room - delays.shape[1]), dtype=np.int64)), axis=1)
                shift = room * np.arange(n_loops, dtype=np.int64) - start
                start, at, end = start + shift, at + shift, end + shift
            delays[i, : batch.size] = batch
            at[i], end[i] = start[i], start[i] + batch.size
        for stream, n in zip(streams, (at - start).tolist(), strict=True):
            stream.skip(n)
        self._last_generated[:] = gen.tolist()
        self._last_decision[:] = last.tolist()
        self._idle_until = free
        return out[0, :count].copy(), out[1, :count].copy(), out[2, :count].copy()

    def _decide_until(self, until: int) -> None:
        """Put packets on the channel until it frees at or after slot ``until``."""
        n_loops = self.network.size
        while self._free < until:
            # a fixed sequence of loops (cyclic, random) is decided a batch at once
            batch = max(256, int((until - self._free) / self._mean_y) + 64)
            if self._period:
                where = (self._decided + np.arange(batch)) % len(self._period)
                chosen = np.asarray(self._period, dtype=np.int64)[where] - 1
            elif self._choice is not None:
                chosen = self._choice.take(batch)
            else:
                chosen, y, generated = self._decide_by_state(until)
            if self._period or self._choice is not None:
                y = np.empty(chosen.size, dtype=np.int64)
                for i in range(n_loops):
                    mine = chosen == i
                    y[mine] = self._delays[i].take(int(np.count_nonzero(mine)))
            if np.any(y < 1):
                raise ConfigError("a transmission time below 1 slot was drawn; Y >= 1 is required")
            if self._period or self._choice is not None:
                generated = self._free + np.cumsum(y) - y
            departed = generated + y
            for i in range(n_loops):
                mine = chosen == i
                if np.any(mine):
                    self._runs[i].add(generated[mine], y[mine])
                    self._last_generated[i] = int(generated[mine][-1])
                    self._last_decision[i] = self._decided + int(np.flatnonzero(mine)[-1])
            self._decisions.append((generated, chosen + 1, y))
            self._decided += chosen.size
            self._free = int(departed[-1]) if self._period or self._choice is not None else self._idle_until

    def _block(self, s0: int, s1: int) -> NetworkBlock:
        if self._errors is not None:  # the decisions look at the errors: the block's noise is drawn first
            for run in self._runs:
                run.ahead = run.noise(s1 - s0)
            self._errors.set_noise(s0, [run.ahead for run in self._runs if run.ahead is not None])
        self._decide_until(s1)
        if self._errors is not None:
            self._errors.advance(s1)
        slot, loop, y = (np.concatenate(col) for col in zip(*self._decisions, strict=True))
        cut = int(np.searchsorted(slot, s1, side="left"))
        self._decisions = [(slot[cut:], loop[cut:], y[cut:])]
        blocks = tuple(run.block(s0, s1, self.record_noise) for run in self._runs)
        return NetworkBlock(
            slot=np.arange(s0, s1, dtype=np.int64),
            loops=blocks,
            decisions=Decisions(slot=slot[:cut], loop=loop[:cut], transmission=y[:cut]),
        )


def simulate_network(
    network: Network,
    *,
    slots: int,
    seed: int = 0,
    objective: Objective | str = "error",
    block_slots: int = BLOCK_SLOTS,
    record_noise: bool = True,
    table: DecisionTable | None = None,
    draws: NetworkDraws | None = None,
) -> Iterator[NetworkBlock]:
    """Simulate the network for ``slots`` slots from ``seed`` (see :class:`NetworkSimulator`)."""
    return iter(
        NetworkSimulator(
            network,
            slots=slots,
            seed=seed,
            objective=objective,
            block_slots=block_slots,
            record_noise=record_noise,
            table=table,
            draws=draws,
        )
    )
