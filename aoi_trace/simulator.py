"""Simulate: the closed loop of docs/theory.md §Slot conventions, block by block.

Per block of slots the work is:

1. the packet schedule: ``G_k = g(Y_{k-1})``, ``S_k = D_{k-1} + G_k``, ``D_k = S_k + Y_k``
   (cumulative sums over a batch of packets, in numpy), and the sample and departure slots of
   the block;
2. one compiled loop over the slots (:mod:`aoi_trace.kernel`): the AoI, the estimation error
   ``e[n] = Σ_{i=1..Δ} A^{i-1} W[n-i]`` (which does not depend on the control), the state under
   certainty-equivalence control, ``X[n] = (A - BK) X[n-1] + BK e[n-1] + W[n-1]`` (as
   ``X̂ = X - e``), then ``X̂`` and ``U = -K X̂``.

A state-aware policy (``error-threshold``, :attr:`aoi_trace.policies.Policy.state_aware`) decides
step 1 on the block's noise instead, slot by slot (:class:`aoi_trace.triggered.ErrorTrigger`); step
2 is the same. Memory is O(block) whatever the horizon. Draws come from a :class:`Draws` source: seeded by
default, or given (the oracle tests and replay feed recorded noise and transmission times).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Protocol, cast

import numpy as np

from aoi_trace.arrays import FloatArray, IntArray
from aoi_trace.block import Block, Departures, Samples
from aoi_trace.channels import Channel
from aoi_trace.config import RunConfig
from aoi_trace.errors import ConfigError, SimulationError
from aoi_trace.kernel import Carry, run_slots
from aoi_trace.model import excited_spectral_radius, noise_factor, spectral_radius
from aoi_trace.triggered import ErrorTrigger

BLOCK_SLOTS = 1 << 17
PACKET_BATCH = 4096



class Draws(Protocol):
    """A source of the two random inputs, consumed in order."""

    def noise(self, n: int) -> FloatArray:
        """The next n plant-noise vectors W, shape (n, d)."""
        ...

    def transmissions(self, n: int) -> IntArray:
        """The next n transmission times Y_k (>= 1), shape (n,)."""
        ...


@dataclass
class SeededDraws:
    """Independent noise and channel streams from one seed (``SeedSequence(seed).spawn(2)``).

    The two streams are separate so that changing the policy changes neither the noise of a
    slot nor the transmission time of a packet (common random numbers across policies).
    """

    channel: Channel
    noise_factor: FloatArray  # L with L Lᵀ = Σ
    seed: int

    def __post_init__(self) -> None:
        if not isinstance(self.seed, int | np.integer) or self.seed < 0:
            raise ConfigError(f"the seed must be an integer >= 0, got {self.seed!r}")
        noise_seq, channel_seq = np.random.SeedSequence(self.seed).spawn(2)
        self._noise_rng = np.random.Generator(np.random.PCG64(noise_seq))
        self._channel_rng = np.random.Generator(np.random.PCG64(channel_seq))

    def noise(self, n: int) -> FloatArray:
        z = self._noise_rng.standard_normal((n, self.noise_factor.shape[0]))
        L = self.noise_factor
        if np.count_nonzero(L - np.diag(np.diag(L))) == 0:  # diagonal Σ: scale the columns
            return z * np.diag(L)
        return z @ L.T

    def transmissions(self, n: int) -> IntArray:
        return self.channel.sample(self._channel_rng, n)


def seeded_draws(cfg: RunConfig, seed: int) -> SeededDraws:
    return SeededDraws(channel=cfg.channel, noise_factor=noise_factor(cfg.system.Sigma), seed=seed)


@dataclass
class Packets:
    """The packets generated so far that still matter: k, S_k, D_k, Y_k, G_k (packet 0 is the start).
    One loop's, in the single-loop simulator and in each loop of :mod:`aoi_trace.network.simulator`."""

    packet: IntArray
    generated: IntArray
    departed: IntArray
    transmission: IntArray
    wait: IntArray

    def events(self, s_lo: int, s_hi: int, ev: slice | IntArray) -> tuple[Samples, Departures]:
        """The samples ``s_lo..s_hi-1`` and the departures ``ev`` of a block, as the block holds them."""
        samples = Samples(
            packet=self.packet[s_lo:s_hi],
            slot=self.generated[s_lo:s_hi],
            wait=self.wait[s_lo:s_hi],
            prev_transmission=self.transmission[s_lo - 1 : s_hi - 1],
        )
        departures = Departures(
            packet=self.packet[ev],
            generated_slot=self.generated[ev],
            slot=self.departed[ev],
            transmission=self.transmission[ev],
        )
        return samples, departures

    def after(self, s1: int) -> Packets:
        """What matters to the block that starts at slot ``s1``: the last departure before it, and later packets."""
        keep = max(0, int(np.searchsorted(self.departed, s1, side="right")) - 1)
        return Packets(
            self.packet[keep:], self.generated[keep:], self.departed[keep:], self.transmission[keep:], self.wait[keep:]
        )


class Simulator:
    """Simulate ``slots`` slots of the loop, yielding :class:`Block` objects.

    Parameters
    ----------
    cfg : RunConfig
        System, channel and policy.
    slots : int
        Number of slots, n = 0 .. slots - 1.
    draws : Draws
        The noise and transmission-time source.
    block_slots : int
        Slots per block (memory is proportional to it).
    record_noise : bool
        Whether blocks carry W (``Block.w``).
    """

    def __init__(
        self, cfg: RunConfig, *, slots: int, draws: Draws, block_slots: int = BLOCK_SLOTS, record_noise: bool = True
    ) -> None:
        if slots < 1:
            raise ConfigError(f"slots must be >= 1, got {slots}")
        if block_slots < 2:
            raise ConfigError(f"block_slots must be >= 2, got {block_slots}")
        self.cfg, self.slots, self.draws = cfg, slots, draws
        self.block_slots, self.record_noise = block_slots, record_noise
        sysm = cfg.system
        self._A, self._K = sysm.A, sysm.K
        self._BK = sysm.B @ sysm.K
        self._A_cl = sysm.A - self._BK
        rho = spectral_radius(self._A_cl)
        if rho > 1 + 1e-9:
            # |X| grows like ρ^n: past about 709 / ln ρ slots it leaves the double range (e^709)
            warnings.warn(
                f"the closed loop A - BK is unstable (spectral radius {rho:.6g}): the state grows without "
                f"bound and leaves the floating-point range after about {math.log(1.797e308) / math.log(rho):,.0f} "
                f"slots",
                stacklevel=2,
            )
        if not cfg.terms.finite:
            warnings.warn(
                f"J = E[f(Δ)] is infinite for this system on {cfg.channel.spec} (E[ρ^(2Y)] diverges for "
                f"ρ = {excited_spectral_radius(sysm.A, sysm.Sigma):.6g}; docs/theory.md §Finiteness): the "
                "time-average squared error does not converge and grows with the run's length",
                stacklevel=2,
            )
        d = sysm.d
        zero = np.zeros(1, dtype=np.int64)
        self._sched = Packets(packet=zero, generated=zero, departed=zero, transmission=zero, wait=zero)
        # the values at slot s0 - 1 (zeros before slot 0: X[0] = 0 and the estimator knows it)
        self._carry = Carry(z=np.zeros(d), e=np.zeros(d), x=np.zeros(d), aoi=0)
        self._w_last = np.zeros(d)
        self._prev_was_sample = False
        self._mean_y = cfg.channel.pmf().mean
        self._informed_at: int | None = None  # the slot the first sample taken after slot 0 arrives
        self._trigger: ErrorTrigger | None = None
        self._y_buffer: list[int] = []
        if cfg.policy.state_aware:
            policy = cfg.policy
            assert policy.delta is not None and policy.max_wait is not None  # state_aware: both set
            self._trigger = ErrorTrigger(sysm.A, policy.delta, policy.max_wait, self._next_transmission)

    def _next_transmission(self) -> int:
        """The next packet's transmission time, from the draws in batches of ``PACKET_BATCH``."""
        if not self._y_buffer:
            y = self.draws.transmissions(PACKET_BATCH).astype(np.int64)
            if np.any(y < 1):
                raise ConfigError("a transmission time below 1 slot was drawn; Y >= 1 is required")
            self._y_buffer = y[::-1].tolist()
        return int(self._y_buffer.pop())

    def _extend_by_state(self, s0: int, w: FloatArray) -> None:
        """The packets a state-aware policy samples in the block that starts at ``s0`` with noise ``w``."""
        assert self._trigger is not None
        generated, y = self._trigger.block(s0, w)
        if generated.size == 0:
            return
        s = self._sched
        previous = np.concatenate(([s.departed[-1]], generated[:-1] + y[:-1]))
        packet = int(s.packet[-1]) + 1 + np.arange(generated.size, dtype=np.int64)
        wait = generated - previous
        new = Packets(packet=packet, generated=generated, departed=generated + y, transmission=y, wait=wait)
        self._sched = Packets(
            *(
                np.concatenate((getattr(s, f), getattr(new, f)))
                for f in ("packet", "generated", "departed", "transmission", "wait")
            )
        )

    def __iter__(self) -> Iterator[Block]:
        for s0 in range(0, self.slots, self.block_slots):
            yield self._block(s0, min(s0 + self.block_slots, self.slots))

    def _extend_schedule(self, until: int) -> None:
        """Generate packets until the last departure is at or after slot ``until``."""
        s = self._sched
        parts = [s]
        last_d, last_y, last_k = int(s.departed[-1]), int(s.transmission[-1]), int(s.packet[-1])
        while last_d < until:
            # about the packets this block needs (each cycle is at least one transmission long)
            batch = max(PACKET_BATCH, int((until - last_d) / self._mean_y) + 64)
            y = self.draws.transmissions(batch).astype(np.int64)
            if np.any(y < 1):
                raise ConfigError("a transmission time below 1 slot was drawn; Y >= 1 is required")
            prev_y = np.concatenate(([last_y], y[:-1]))
            g = self.cfg.policy(prev_y)
            departed = last_d + np.cumsum(g + y)
            packet = last_k + 1 + np.arange(batch, dtype=np.int64)
            parts.append(Packets(packet=packet, generated=departed - y, departed=departed, transmission=y, wait=g))
            last_d, last_y, last_k = int(departed[-1]), int(y[-1]), int(packet[-1])
        if len(parts) > 1:
            self._sched = Packets(
                *(
                    np.concatenate([getattr(p, f) for p in parts])
                    for f in ("packet", "generated", "departed", "transmission", "wait")
                )
            )

    def _block(self, s0: int, s1: int) -> Block:
        n = s1 - s0
        # W[n-1] drives slot n: the first row is the carry from the previous block
        w = self.draws.noise(n)
        if self._trigger is None:
            self._extend_schedule(s1)
        else:
            self._extend_by_state(s0, w)
        sc = self._sched
        slots = np.arange(s0, s1, dtype=np.int64)

        # events inside [s0, s1): slices, as S_k and D_k increase with k. The schedule starts with
        # the newest departure at or before s0 (packet 0, the start, at s0 = 0; it is no event)
        s_lo, s_hi = np.searchsorted(sc.generated, (s0, s1), side="left")
        first, d_hi = np.searchsorted(sc.departed, (s0, s1), side="left")  # first: the first departure >= s0
        s_lo = max(int(s_lo), 1)  # index 0 is generated before s0, or is packet 0
        ev = slice(first + int(first < sc.packet.size and sc.packet[first] == 0), d_hi)
        is_sample = np.zeros(n + 1, dtype=bool)  # is_sample[m]: slot s0 + m - 1 is a sample slot
        is_sample[sc.generated[s_lo:s_hi] - s0 + 1] = True
        is_sample[0] = self._prev_was_sample
        departed_here = sc.departed[first:d_hi]  # packet 0 included: it "departs" at slot 0
        is_departure = np.zeros(n, dtype=bool)
        is_departure[departed_here - s0] = True

        w_prev = np.concatenate((self._w_last[None, :], w[:-1]))
        if self._informed_at is None:
            informative = np.flatnonzero((sc.packet >= 1) & (sc.generated > 0))  # a sample at slot 0 holds X[0] = 0
            informed_at = int(sc.departed[informative[0]]) if informative.size else s1
            self._informed_at = informed_at if informative.size else None
        else:
            informed_at = self._informed_at
        x, x_hat, u, aoi, carry = run_slots(
            self._A,
            self._A_cl,
            self._BK,
            self._K,
            w_prev,
            is_sample[:n],
            is_departure,
            sc.transmission[first:d_hi],  # Δ at each departure: its transmission time
            self._carry,
        )
        if not np.all(np.isfinite(x)):
            bad = s0 + int(np.argmin(np.all(np.isfinite(x), axis=1)))
            raise SimulationError(
                f"the plant state left the floating-point range at slot {bad}: the closed loop "
                f"A - BK is unstable (give a stabilising K, or the LQR default)"
            )
        if s0 < informed_at:
            # Until a sample taken after slot 0 arrives, the estimator knows only X[0] = 0 and has sent no
            # control: X̂ = U = 0 exactly. The loop's x̂ = x - e is 0 only to rounding there (x and e take
            # different roundings of the same sums), so the logged values are set; x and e, and so every
            # later slot, are left as computed.
            x_hat[: informed_at - s0] = 0.0
            u[: informed_at - s0] = 0.0

        samples, departures = sc.events(s_lo, s_hi, ev)

        # carry to the next block
        self._carry, self._w_last = carry, w[-1]
        self._prev_was_sample = bool(is_sample[n])
        self._sched = sc.after(s1)
        return Block(
            slot=slots,
            x=x,
            u=u,
            x_hat=x_hat,
            aoi=aoi,
            w=w if self.record_noise else None,
            samples=samples,
            departures=departures,
        )


def simulate(
    cfg: RunConfig,
    *,
    slots: int,
    seed: int = 0,
    block_slots: int = BLOCK_SLOTS,
    record_noise: bool = True,
    draws: Draws | None = None,
) -> Iterator[Block]:
    """Simulate the loop for ``slots`` slots from ``seed`` (or from the given ``draws``)."""
    source = draws if draws is not None else seeded_draws(cfg, seed)
    return iter(Simulator(cfg, slots=slots, draws=source, block_slots=block_slots, record_noise=record_noise))


def concat_blocks(blocks: list[Block]) -> Block:
    """One block from consecutive blocks (for data that fits in memory)."""
    if not blocks:
        raise ConfigError("no blocks to concatenate")

    def cat(items: list[FloatArray | None]) -> FloatArray | None:
        return None if items[0] is None else np.concatenate(cast(list[FloatArray], items))

    return Block(
        slot=np.concatenate([b.slot for b in blocks]),
        x=np.concatenate([b.x for b in blocks]),
        u=np.concatenate([b.u for b in blocks]),
        x_hat=np.concatenate([b.x_hat for b in blocks]),
        aoi=np.concatenate([b.aoi for b in blocks]),
        w=cat([b.w for b in blocks]),
        samples=Samples(
            **{
                f: np.concatenate([getattr(b.samples, f) for b in blocks])
                for f in ("packet", "slot", "wait", "prev_transmission")
            }
        ),
        departures=Departures(
            **{
                f: np.concatenate([getattr(b.departures, f) for b in blocks])
                for f in ("packet", "generated_slot", "slot", "transmission")
            }
        ),
    )
