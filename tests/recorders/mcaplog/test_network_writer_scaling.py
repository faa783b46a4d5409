"""The network writer encodes every loop of a range at once; its bytes are the loop-by-loop encoding's.

The oracle is the simpler plan the writer had before: each loop's messages laid out and encoded by
its own single-loop :class:`~aoi_trace.recorders.mcaplog.encode.BlockPlan`, one loop after the
other, then the decisions. Files written with either plan, for several chunk sizes (a chunk of a
slot or two up to the whole log), loops of mixed dimensions (so the loops of equal dimensions are
not contiguous), with and without noise, must be equal byte for byte; and so must each range's
records and message indexes, with the writer's window of copied values smaller than a range.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray

from aoi_trace.network.model import Network, read_network
from aoi_trace.network.simulator import NetworkBlock, simulate_network
from aoi_trace.recorders.mcaplog import network_writer
from aoi_trace.recorders.mcaplog.encode import BlockPlan, Segment, ranks, scatter
from aoi_trace.recorders.mcaplog.network_writer import NetworkPlan, NetworkRecorder, network_log_config
from aoi_trace.recorders.mcaplog.records import MessageLayout

SLOTS = 600
BLOCK = 250  # not a divisor of SLOTS


class LoopByLoopPlan:
    """The oracle: every loop's messages by its own BlockPlan, placed one loop after the other in a slot."""

    def __init__(
        self, block: NetworkBlock, layouts: list[dict[str, MessageLayout]], schedule: MessageLayout, with_noise: bool
    ) -> None:
        self.block = block
        self.schedule = schedule
        self.first = int(block.slot[0])
        n = len(block.slot)
        self.plans = [BlockPlan(b, lay, with_noise) for b, lay in zip(block.loops, layouts, strict=True)]
        self.decision_rel = np.asarray(block.decisions.slot, dtype=np.int64) - self.first
        size = np.zeros(n, dtype=np.int64)
        for plan in self.plans:
            size += plan.size
        if self.decision_rel.size:
            size += np.bincount(self.decision_rel, minlength=n) * schedule.size
        self.slot_end = np.cumsum(size)
        self.slot_start = self.slot_end - size
        at = self.slot_start.copy()
        for plan in self.plans:
            plan.place(at)
            at = at + plan.size
        self.decision_off = at[self.decision_rel] + ranks(self.decision_rel) * schedule.size

    def encode(self, start: int, stop: int, slot_ns: int) -> Segment:
        base = int(self.slot_start[start])
        buf = np.empty(int(self.slot_end[stop - 1]) - base, dtype=np.uint8)
        index: dict[int, NDArray[np.uint64]] = {}
        for plan in self.plans:
            plan.fill(buf, index, start, stop, base, slot_ns)
        lo, hi = (int(v) for v in np.searchsorted(self.decision_rel, (start, stop), side="left"))
        if hi > lo:
            dec = self.block.decisions
            recs = self.schedule.records(hi - lo)
            times = dec.slot[lo:hi].astype(np.uint64) * np.uint64(slot_ns)
            recs["sequence"] = dec.slot[lo:hi].astype(np.uint64).astype(np.uint32)
            recs["log_time"] = times
            recs["publish_time"] = times
            recs["slot"] = dec.slot[lo:hi]
            recs["loop"] = dec.loop[lo:hi]
            recs["transmission"] = dec.transmission[lo:hi]
            offsets = self.decision_off[lo:hi] - base
            scatter(buf, offsets, recs)
            index[self.schedule.channel_id] = np.stack([times, offsets.astype(np.uint64)], axis=1)
        return Segment(buf, dict(sorted(index.items())), self.first + start, self.first + stop)


def mixed_network() -> Network:
    """Five loops: d = 1, 2, 1, 2 (q = 1) and 1, so each dimension's loops are apart."""
    two = {
        "A": [[1.0, 0.1], [0.0, 0.9]],
        "B": [[0.0], [1.0]],
        "Q": [[1.0, 0.0], [0.0, 1.0]],
        "R": [[1.0]],
        "channel": "uniform:low=1,high=3",
    }
    return read_network(
        {
            "loop": [
                {"A": 0.9, "channel": "geometric:p=0.5"},
                two,
                {"A": 1.05, "K": 0.9, "channel": "pmf:1=0.7,2=0.3"},
                two,
                {"A": 0.5, "channel": "geometric:p=0.9"},
            ],
            "schedule": "cyclic:1,2,3,2,4,5",
        }
    )


def blocks_of(network: Network, noise: bool) -> list[NetworkBlock]:
    return list(simulate_network(network, slots=SLOTS, seed=5, block_slots=BLOCK, record_noise=noise))


def write(path: Path, network: Network, blocks: list[NetworkBlock], noise: bool, chunk: int) -> bytes:
    config = network_log_config(network, seed=5, slots=SLOTS, slot_ns=1_000_000)
    dims = [(lp.system.d, lp.system.q) for lp in network.loops]
    with NetworkRecorder(path, config=config, dims=dims, with_noise=noise, chunk_size_bytes=chunk) as rec:
        for block in blocks:
            rec.write(block)
    return path.read_bytes()


@pytest.mark.parametrize("noise", [True, False])
@pytest.mark.parametrize("chunk", [1, 700, 5_000, 40_000, 1 << 24])
def test_file_equals_loop_by_loop(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, noise: bool, chunk: int
) -> None:
    network = mixed_network()
    blocks = blocks_of(network, noise)
    together = write(tmp_path / "together.mcap", network, blocks, noise, chunk)
    monkeypatch.setattr(network_writer, "NetworkPlan", LoopByLoopPlan)
    one_by_one = write(tmp_path / "one_by_one.mcap", network, blocks, noise, chunk)
    assert together == one_by_one


@pytest.mark.parametrize("window", [1, 7, 1 << 20])
def test_ranges_equal_loop_by_loop(monkeypatch: pytest.MonkeyPatch, window: int) -> None:
    """Each range's records and indexes, ranges in order and then out of order, the window smaller or larger."""
    monkeypatch.setattr(network_writer, "WINDOW_LOOP_SLOTS", window)
    network = mixed_network()
    block = blocks_of(network, True)[0]
    recorder_layouts = [
        {t: network_writer.message_layout(network_writer.sc.loop_topic(i, t), 7 * i + k, lp.system.d, lp.system.q)
         for k, t in enumerate(network_writer.sc.TOPICS)}
        for i, lp in enumerate(network.loops, start=1)
    ]  # fmt: skip
    schedule = network_writer.message_layout(network_writer.sc.TOPIC_SCHEDULE, 99, 1, 0)
    plan = NetworkPlan(block, recorder_layouts, schedule, True)
    oracle = LoopByLoopPlan(block, recorder_layouts, schedule, True)
    assert np.array_equal(plan.slot_end, oracle.slot_end)
    n = len(block.slot)
    cuts = [(0, 1), (1, 2), (2, 40), (40, 41), (41, n), (0, n), (100, 250), (3, 9)]
    for start, stop in cuts:
        got, want = plan.encode(start, stop, 1000), oracle.encode(start, stop, 1000)
        assert got.buf.tobytes() == want.buf.tobytes(), (start, stop)
        assert list(got.index) == list(want.index), (start, stop)
        for cid in want.index:
            assert np.array_equal(got.index[cid], want.index[cid]), (start, stop, cid)
        assert (got.first_slot, got.end_slot) == (want.first_slot, want.end_slot)
