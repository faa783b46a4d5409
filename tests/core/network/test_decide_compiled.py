"""The network simulator's compiled decisions (aoi_trace/_kernel.c's ``decide``, called by
aoi_trace.network.simulator.NetworkSimulator._decide_compiled): ``max-error`` and ``index`` decided in C take
exactly the Python path's decisions (the same loop each time, ties, idle slots and delays included), on the
same networks run both ways, with every loop's slots the same to the bit.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest

from aoi_trace.arrays import FloatArray, IntArray
from aoi_trace.channels import parse_channel
from aoi_trace.kernel import c_decide, compiled_c
from aoi_trace.model import System
from aoi_trace.network import simulator
from aoi_trace.network.model import Loop, Network
from aoi_trace.network.simulator import NetworkBlock, NetworkSimulator

pytestmark = [
    pytest.mark.skipif(
        not hasattr(compiled_c, "decide"), reason="aoi_trace._kernel was not built (or built from an older _kernel.c)"
    ),
    pytest.mark.filterwarnings("ignore:loop .* the closed loop A - BK is unstable"),
    pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning"),  # weight · f of unstable loops
]

CHANNELS = ("pmf:1=0.6,3=0.4", "uniform:low=1,high=4", "geometric:p=0.5", "pmf:2=1")


def _loops(n: int, weights: Callable[[int], float] = lambda i: 1.0 + (i % 3), a_top: float = 1.1) -> list[Loop]:
    """n loops of different plants (A = 0.5 .. a_top, repeating every 7 loops) and delays; weights repeat too,
    so that loops of the same plant, channel and weight tie."""
    return [
        Loop(system=System.build(A=0.5 + (a_top - 0.5) * (i % 7) / 6), channel=parse_channel(CHANNELS[i % 4]),
             name=f"l{i + 1}", weight=weights(i))
        for i in range(n)
    ]  # fmt: skip


def _both(
    monkeypatch: pytest.MonkeyPatch, make: Callable[[], Iterator[NetworkBlock]]
) -> tuple[list[NetworkBlock], list[NetworkBlock], int]:
    """The blocks ``make()`` yields decided by the C loop and by the Python path, and the C loop's calls."""
    calls = [0]
    c_decide = simulator.c_decide

    def counted(*args: Any) -> tuple[int, int, int, int]:
        calls[0] += 1
        return c_decide(*args)

    monkeypatch.setattr(simulator, "c_decide", counted)
    monkeypatch.setattr(simulator, "COMPILED_DECISIONS", True)
    compiled = list(make())
    monkeypatch.setattr(simulator, "COMPILED_DECISIONS", False)
    python = list(make())
    return compiled, python, calls[0]


def _same(a: list[NetworkBlock], b: list[NetworkBlock]) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        for f in ("slot", "loop", "transmission"):
            np.testing.assert_array_equal(getattr(x.decisions, f), getattr(y.decisions, f))
        for lx, ly in zip(x.loops, y.loops, strict=True):
            for f in ("x", "x_hat", "u", "aoi"):
                np.testing.assert_array_equal(getattr(lx, f), getattr(ly, f))


def _run(net: Network, slots: int, block_slots: int, **kw: Any) -> Callable[[], Iterator[NetworkBlock]]:
    return lambda: iter(NetworkSimulator(net, slots=slots, seed=5, block_slots=block_slots, record_noise=False, **kw))


CASES = [(s, n) for s in ("max-error", "index", "index:idle=false") for n in (1, 2, 5, 12, 40)]


@pytest.mark.parametrize(("schedule", "n"), [c for c in CASES if c != ("max-error", 1)])  # 1: decided as a period
def test_the_c_loop_takes_the_python_paths_decisions(schedule: str, n: int, monkeypatch: pytest.MonkeyPatch) -> None:
    # small delay batches: each loop's stream runs out many times inside a block, so the C loop stops for more
    monkeypatch.setattr(simulator, "DELAY_BATCH", 7)
    compiled, python, calls = _both(monkeypatch, _run(Network.build(_loops(n), schedule), 3_000, 700))
    _same(compiled, python)
    assert calls > len(compiled)  # decided by the C loop, stopping for delays
    assert sum(b.decisions.slot.size for b in compiled) > 3_000 // 4


def test_delay_batches_longer_than_the_c_loops_first_buffer(monkeypatch: pytest.MonkeyPatch) -> None:
    # the streams draw batches of 50; the C loop's buffer starts with room for DELAY_BATCH = 7 a loop and grows
    net = Network.build(_loops(5), "max-error")

    def make() -> Iterator[NetworkBlock]:
        monkeypatch.setattr(simulator, "DELAY_BATCH", 50)
        sim = NetworkSimulator(net, slots=2_000, seed=4, block_slots=500, record_noise=False)
        monkeypatch.setattr(simulator, "DELAY_BATCH", 7)
        return iter(sim)

    compiled, python, calls = _both(monkeypatch, make)
    _same(compiled, python)
    assert calls > len(compiled)


def test_ties_and_weights_0_go_the_same_way(monkeypatch: pytest.MonkeyPatch) -> None:
    # every weight 0: all values tie at 0 (round-robin by the ties); a mix: identical loops tie, and a loop of
    # weight 0 is never served once the others are, so its age passes the tables' 256 ages (widened)
    for weights in (lambda i: 0.0, lambda i: 0.0 if i == 2 else 1.0):
        net = Network.build(_loops(14, weights, a_top=0.9), "max-error")
        for numpy_loops in (32, 1):
            monkeypatch.setattr(simulator, "NUMPY_LOOPS", numpy_loops)
            compiled, python, calls = _both(monkeypatch, _run(net, 2_000, 500))
            _same(compiled, python)
            assert calls >= len(compiled)
    aoi = np.concatenate([b.loops[2].aoi for b in compiled])
    assert aoi.max() > 1_000  # the silent loop's age passed the first table's end


def test_unstable_loops_go_the_same_way(monkeypatch: pytest.MonkeyPatch) -> None:
    # A up to 1.3: the unstable loops' values grow fast (and the silent one's, of weight 0, are 0 all the same)
    net = Network.build(_loops(9, lambda i: 0.0 if i == 6 else 1.0, a_top=1.3), "max-error")
    for schedule in ("max-error", "index"):
        compiled, python, _ = _both(monkeypatch, _run(Network.build(list(net.loops), schedule), 1_500, 400))
        _same(compiled, python)


@pytest.mark.parametrize("block_slots", [4_000, 300])
def test_index_idles_in_the_same_slots(block_slots: int, monkeypatch: pytest.MonkeyPatch) -> None:
    loops = [Loop(system=System.build(A=a), channel=parse_channel("pmf:1=0.8,6=0.2"), name=f"l{k}", weight=w)
             for k, (a, w) in enumerate([(1.05, 1.0), (1.0, 0.2)])]  # fmt: skip
    compiled, python, _ = _both(monkeypatch, _run(Network.build(loops, "index"), 4_000, block_slots))
    _same(compiled, python)
    slot = np.concatenate([b.decisions.slot for b in compiled])
    y = np.concatenate([b.decisions.transmission for b in compiled])
    assert np.any(slot > np.concatenate(([0], slot[:-1] + y[:-1])))  # the channel idled


@pytest.mark.parametrize("n", [4, 33])
def test_tables_of_nan_inf_and_ties_give_the_same_decisions(n: int, monkeypatch: pytest.MonkeyPatch) -> None:
    # index tables replaced by values of few levels (ties), inf, -inf and NaN (a NaN first value wins in Python's
    # max; from NUMPY_LOOPS loops on numpy's argmax differs, and the Python path decides)
    rng = np.random.default_rng(2)
    levels = np.array([0.0, 1.0, 2.0, np.inf, -np.inf, np.nan, -1.0])
    table = levels[rng.integers(0, levels.size, size=(n, 40))]

    def make() -> Iterator[NetworkBlock]:
        sim = NetworkSimulator(Network.build(_loops(n), "index:idle=false"), slots=2_000, seed=1, block_slots=600)
        sim._index = table
        return iter(sim)

    compiled, python, calls = _both(monkeypatch, make)
    _same(compiled, python)
    assert (calls > 0) == (n < simulator.NUMPY_LOOPS)  # NaN from NUMPY_LOOPS loops on: the Python path decides


class _Draws:
    """Replay-like draws: loop i's noise and delays from arrays of their own (the NetworkDraws protocol)."""

    def __init__(self, n: int) -> None:
        rng = np.random.default_rng(9)
        self.w = [rng.standard_normal((10_000, 1)) for _ in range(n)]
        self.y = [rng.integers(1, 5, size=10_000) for _ in range(n)]
        self.at_w, self.at_y = [0] * n, [0] * n

    def noise(self, loop: int, n: int) -> FloatArray:
        k = self.at_w[loop - 1]
        self.at_w[loop - 1] += n
        return self.w[loop - 1][k : k + n]

    def delays(self, loop: int, n: int) -> IntArray:
        k = self.at_y[loop - 1]
        self.at_y[loop - 1] += n
        return self.y[loop - 1][k : k + n]


def test_replayed_draws_give_the_same_decisions(monkeypatch: pytest.MonkeyPatch) -> None:
    net = Network.build(_loops(6), "max-error")
    draws: list[_Draws] = []

    def make() -> Iterator[NetworkBlock]:
        draws.append(_Draws(6))
        return iter(NetworkSimulator(net, slots=3_000, seed=0, block_slots=800, draws=draws[-1]))

    compiled, python, _ = _both(monkeypatch, make)
    _same(compiled, python)
    assert draws[0].at_y == draws[1].at_y  # the same delay batches were asked for


def test_max_error_state_is_not_decided_by_the_c_loop(monkeypatch: pytest.MonkeyPatch) -> None:
    compiled, python, calls = _both(monkeypatch, _run(Network.build(_loops(4), "max-error-state"), 1_000, 300))
    _same(compiled, python)
    assert calls == 0 and sum(b.decisions.slot.size for b in compiled) > 100


def test_the_c_loop_refuses_buffers_that_disagree() -> None:
    values, zeros = np.zeros((2, 4)), np.zeros(2, dtype=np.int64)
    out = np.zeros((3, 10), dtype=np.int64)
    y, end = np.ones(3, dtype=np.int64), np.array([1, 3], dtype=np.int64)
    with pytest.raises(ValueError, match="sizes do not agree"):  # three generation slots for two loops
        c_decide(values, False, False, zeros, np.zeros(3, dtype=np.int64), zeros - 1, y, zeros.copy(), end, out, 0, 0,
                 0, 10)  # fmt: skip
    with pytest.raises(ValueError, match="out of range"):  # loop 2's delays end past the buffer
        c_decide(values, False, False, zeros, zeros.copy(), zeros - 1, y, zeros.copy(), end + 1, out, 0, 0, 0, 10)
    # and the same arguments, right, decide: two loops of equal values alternate (never served first, by number)
    at = np.array([0, 1], dtype=np.int64)
    free, decided, count, status = c_decide(values, True, False, zeros, zeros.copy(), zeros - 1, y, at, end, out, 0,
                                            0, 0, 10)  # fmt: skip
    # loop 1 (index 0), then loop 2; then loop 1 again, whose one delay is used up: it stops before that decision
    assert (status, count, free, decided) == (0, 2, 2, 2)
    assert out[:, :2].tolist() == [[0, 1], [1, 1], [0, 1]]  # loops from 0, delays, slots
    assert at.tolist() == [1, 2]
