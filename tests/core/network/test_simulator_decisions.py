"""The network simulator's fast decision paths (aoi_trace.network.simulator): max-age decided a period at a
time as round-robin, and max-error and index looked up in Python lists (few loops) or one numpy array (many),
each checked against the schedule's rule applied decision by decision, and the two lookups against each other.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from aoi_trace.channels import parse_channel
from aoi_trace.model import System
from aoi_trace.network import simulator
from aoi_trace.network.index import network_index
from aoi_trace.network.model import Loop, Network
from aoi_trace.network.simulator import NetworkBlock, simulate_network

CHANNELS = ("pmf:1=0.6,3=0.4", "uniform:low=1,high=4", "geometric:p=0.5", "pmf:2=1")


def _loops(n: int) -> list[Loop]:
    """n loops of different plants, delays and weights (loop i: A = 0.5 .. 1.1, one of four channels)."""
    return [
        Loop(system=System.build(A=0.5 + 0.6 * (i % 7) / 6), channel=parse_channel(CHANNELS[i % 4]),
             name=f"l{i + 1}", weight=1.0 + (i % 3))
        for i in range(n)
    ]  # fmt: skip


def _decisions(blocks: list[NetworkBlock]) -> tuple[list[int], list[int], list[int]]:
    return tuple(  # type: ignore[return-value]
        np.concatenate([getattr(b.decisions, f) for b in blocks]).tolist() for f in ("slot", "loop", "transmission")
    )


def _f(a: float, j: int) -> float:
    """f(j) of a scalar plant x' = a x + w, Var w = 1: the geometric sum Σ_{m<j} a^(2m) in closed form."""
    return float(j) if a == 1.0 else (1.0 - a ** (2 * j)) / (1.0 - a * a)


def _follows(
    blocks: list[NetworkBlock], value: Callable[[int, int], float], idle: bool = False, rtol: float = 0.0
) -> int:
    """Assert every decision serves the loop of largest value(i, Δ_i) (ties: never served by number, then least
    recently served; with ``rtol``, a value within rtol of the largest, for values computed another way) and,
    with ``idle``, that the channel idled exactly where every value was below 0; the number of idle slots."""
    slot, loop, y = _decisions(blocks)
    n = len(blocks[0].loops)
    last_gen, last_dec, free, idles = [0] * n, [-1] * n, 0, 0
    for k, (s, chosen, yy) in enumerate(zip(slot, loop, y, strict=True)):
        while free < s:
            assert idle and max(value(i, free - last_gen[i]) for i in range(n)) < 0
            free, idles = free + 1, idles + 1
        keys = [(value(i, s - last_gen[i]), last_dec[i] < 0, -last_dec[i], -i) for i in range(n)]
        if rtol:
            top = max(key[0] for key in keys)
            assert keys[chosen - 1][0] >= top - rtol * abs(top)
        else:
            assert chosen - 1 == max(range(n), key=lambda i: keys[i])
        last_gen[chosen - 1], last_dec[chosen - 1] = s, k
        free = s + yy
    return idles


def _run(net: Network, slots: int, **kw: object) -> list[NetworkBlock]:
    return list(simulate_network(net, slots=slots, seed=3, **kw))  # type: ignore[arg-type]


def _same(a: list[NetworkBlock], b: list[NetworkBlock]) -> None:
    for x, y in zip(a, b, strict=True):
        for f in ("slot", "loop", "transmission"):
            np.testing.assert_array_equal(getattr(x.decisions, f), getattr(y.decisions, f))
        for lx, ly in zip(x.loops, y.loops, strict=True):
            for f in ("x", "x_hat", "u", "aoi", "w"):
                np.testing.assert_array_equal(getattr(lx, f), getattr(ly, f))


def test_max_age_decided_as_round_robin_serves_the_oldest_loop_at_every_free_channel() -> None:
    # heterogeneous delays: the oldest loop is the one served longest ago, whatever the delays were
    blocks = _run(Network.build(_loops(7), "max-age"), 6_000, block_slots=1_000)
    _follows(blocks, lambda i, age: float(age))
    assert _decisions(blocks)[1][:7] == [1, 2, 3, 4, 5, 6, 7]  # never served first, by number


def test_max_error_of_one_loop_always_serves_it() -> None:
    one = _loops(1)
    _same(_run(Network.build(one, "max-error"), 5_000), _run(Network.build(one, "round-robin"), 5_000))


@pytest.mark.parametrize("n", [5, 40])
def test_max_error_serves_the_largest_weighted_expected_error(n: int) -> None:
    # 5 loops take the Python lists, 40 the numpy array (simulator.NUMPY_LOOPS = 32)
    loops = _loops(n)
    a = [float(lp.system.A[0, 0]) for lp in loops]
    blocks = _run(Network.build(loops, "max-error"), 1_500 if n > 10 else 4_000, record_noise=False)
    _follows(blocks, lambda i, age: loops[i].weight * _f(a[i], age), rtol=1e-12)
    assert len(set(_decisions(blocks)[1])) >= 3  # the decisions compare several loops


@pytest.mark.parametrize("schedule", ["max-error", "index", "index:idle=false"])
def test_the_python_and_numpy_lookups_take_the_same_decisions(schedule: str, monkeypatch: pytest.MonkeyPatch) -> None:
    net = Network.build(_loops(6), schedule)
    python = _run(net, 3_000, block_slots=700)
    monkeypatch.setattr(simulator, "NUMPY_LOOPS", 1)
    _same(python, _run(net, 3_000, block_slots=700))


def test_max_error_widens_its_tables_for_ages_past_their_end(monkeypatch: pytest.MonkeyPatch) -> None:
    # a loop of weight 0 is served only when the others' values tie with its 0; here never once the others
    # are served, so its age passes the tables' 256 ages and the lookups must widen them
    loops = _loops(3)
    loops[2] = Loop(system=loops[2].system, channel=loops[2].channel, name="silent", weight=0.0)
    a = [float(lp.system.A[0, 0]) for lp in loops]
    for numpy_loops in (32, 1):
        monkeypatch.setattr(simulator, "NUMPY_LOOPS", numpy_loops)
        blocks = _run(Network.build(loops, "max-error"), 2_000, block_slots=500)
        _follows(blocks, lambda i, age: loops[i].weight * _f(a[i], age), rtol=1e-12)
        aoi = np.concatenate([b.loops[2].aoi for b in blocks])
        assert aoi.max() > 1_000


def test_ties_of_every_value_give_round_robin_in_both_lookups(monkeypatch: pytest.MonkeyPatch) -> None:
    silent = [Loop(system=lp.system, channel=lp.channel, name=lp.name, weight=0.0) for lp in _loops(5)]
    for numpy_loops in (32, 1):
        monkeypatch.setattr(simulator, "NUMPY_LOOPS", numpy_loops)
        loop = _decisions(_run(Network.build(silent, "max-error"), 2_000))[1]
        assert loop == np.resize([1, 2, 3, 4, 5], len(loop)).tolist()


@pytest.mark.parametrize("numpy_loops", [1, 32])
def test_index_idles_exactly_where_every_index_is_below_0(monkeypatch: pytest.MonkeyPatch, numpy_loops: int) -> None:
    monkeypatch.setattr(simulator, "NUMPY_LOOPS", numpy_loops)
    loops = [Loop(system=System.build(A=a), channel=parse_channel("pmf:1=0.8,6=0.2"), name=f"l{k}", weight=w)
             for k, (a, w) in enumerate([(1.05, 1.0), (1.0, 0.2)])]  # fmt: skip
    net = Network.build(loops, "index")
    idx = network_index(net)
    # runs of idle slots are skipped at once, across the blocks' ends too (blocks of 300 slots)
    for block_slots in (4_000, 300):
        blocks = _run(net, 4_000, record_noise=False, block_slots=block_slots)
        assert _follows(blocks, lambda i, age: idx[i].at(age), idle=True) > 0
