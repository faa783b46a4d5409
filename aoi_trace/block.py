"""Simulate → record → read → analyze: the block of slots, the one data type that flows through them all.

From simulator to recorder to reader to analyzers (docs/log-format.md §Blocks).

A block covers the contiguous slot range ``slot[0] .. slot[-1]``. Its event tables hold the
samples generated (``S_k``) and the departures received (``D_k``) at slots inside that range.
"""

from __future__ import annotations

from dataclasses import dataclass

from aoi_trace.arrays import FloatArray, IntArray


@dataclass(frozen=True, kw_only=True)
class Samples:
    """Samples generated inside a block (topic ``/sampler/sample``).

    Attributes
    ----------
    packet : (m,) int64
        Packet index k, from 1.
    slot : (m,) int64
        Generation slot S_k.
    wait : (m,) int64
        Wait G_k = g(Y_{k-1}) before the sample, in slots.
    prev_transmission : (m,) int64
        Y_{k-1}, the transmission time the wait was chosen from (0 for k = 1).
    """

    packet: IntArray
    slot: IntArray
    wait: IntArray
    prev_transmission: IntArray

    def __len__(self) -> int:
        return int(self.packet.shape[0])


@dataclass(frozen=True, kw_only=True)
class Departures:
    """Departures (receptions) inside a block (topic ``/channel/departure``).

    Attributes
    ----------
    packet : (m,) int64
        Packet index k, from 1.
    generated_slot : (m,) int64
        S_k.
    slot : (m,) int64
        Departure slot D_k = S_k + Y_k.
    transmission : (m,) int64
        Transmission time Y_k >= 1, in slots.
    """

    packet: IntArray
    generated_slot: IntArray
    slot: IntArray
    transmission: IntArray

    def __len__(self) -> int:
        return int(self.packet.shape[0])


@dataclass(frozen=True, kw_only=True)
class Block:
    """A contiguous range of slots with their per-slot columns and their events.

    Attributes
    ----------
    slot : (n,) int64
        Slot indices, contiguous and increasing.
    x : (n, d) float64
        Plant state X[n].
    u : (n, q) float64
        Control U[n] = -K X̂[n].
    x_hat : (n, d) float64
        Estimate X̂[n].
    aoi : (n,) int64
        Age of information Δ[n] = n - T[n], in slots.
    w : (n, d) float64 or None
        Plant noise W[n] (it enters X[n+1]); None when not recorded.
    samples : Samples
        Samples generated in this slot range.
    departures : Departures
        Departures received in this slot range.
    """

    slot: IntArray
    x: FloatArray
    u: FloatArray
    x_hat: FloatArray
    aoi: IntArray
    w: FloatArray | None
    samples: Samples
    departures: Departures

    def __len__(self) -> int:
        return int(self.slot.shape[0])

    @property
    def first_slot(self) -> int:
        return int(self.slot[0])

    @property
    def end_slot(self) -> int:
        """One past the last slot of the block."""
        return int(self.slot[-1]) + 1

    def window(self, start: int, end: int) -> Block:
        """The slots ``start <= slot < end`` of this block, with the events inside them (views, not copies)."""
        lo = min(max(start - self.first_slot, 0), len(self))
        hi = max(min(end - self.first_slot, len(self)), lo)
        s, d = self.samples, self.departures
        in_s = (s.slot >= start) & (s.slot < end)
        in_d = (d.slot >= start) & (d.slot < end)
        return Block(
            slot=self.slot[lo:hi],
            x=self.x[lo:hi],
            u=self.u[lo:hi],
            x_hat=self.x_hat[lo:hi],
            aoi=self.aoi[lo:hi],
            w=None if self.w is None else self.w[lo:hi],
            samples=Samples(
                packet=s.packet[in_s], slot=s.slot[in_s], wait=s.wait[in_s], prev_transmission=s.prev_transmission[in_s]
            ),
            departures=Departures(
                packet=d.packet[in_d],
                generated_slot=d.generated_slot[in_d],
                slot=d.slot[in_d],
                transmission=d.transmission[in_d],
            ),
        )
