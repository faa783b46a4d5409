"""The schedule searches (aoi_trace.network.search) against brute force evaluated by aoi_trace.network.theory.

best-cyclic is compared with every cyclic period of length <= P enumerated here (itertools.product,
no rotation or reversal argument), best-random with a grid over the simplex and with the KKT
conditions checked here by differences of the public network theory.
"""

from __future__ import annotations

import itertools
import math
import re

import pytest

from aoi_trace.channels import parse_channel
from aoi_trace.errors import ConfigError
from aoi_trace.model import System
from aoi_trace.network.model import Loop, Network, parse_schedule
from aoi_trace.network.search import (
    KKT_TOL,
    MAX_CANDIDATES,
    best_cyclic,
    best_random,
    lyndon_count,
    lyndon_words,
    parse_search,
)
from aoi_trace.network.theory import network_theory


def _loop(A: object, channel: str, weight: float = 1.0, **kw: object) -> Loop:
    system = System.build(A=A, **kw)  # type: ignore[arg-type]
    return Loop(system=system, channel=parse_channel(channel), name="x", weight=weight)


CELL = [
    _loop(0.9, "pmf:1=0.6,3=0.4"),
    _loop(1.15, "uniform:low=1,high=2", weight=2.0),
    _loop([[1.0, 0.2], [0.0, 0.7]], "pmf:1=0.5,2=0.3,4=0.2"),
]


def _total(loops: list[Loop], spec: str, objective: str = "error") -> float:
    th = network_theory(Network.build(loops, spec))
    value = th.ef_delta if objective == "error" else th.lq_cost
    assert value is not None
    return value


@pytest.mark.parametrize(("loops", "period"), [(1, 5), (2, 6), (3, 5), (4, 4)])
def test_lyndon_words_are_the_aperiodic_sequences_up_to_rotation(loops: int, period: int) -> None:
    classes = set()
    for n in range(1, period + 1):
        for seq in itertools.product(range(1, loops + 1), repeat=n):
            rotations = {seq[k:] + seq[:k] for k in range(n)}
            if len(rotations) == n:  # aperiodic: no rotation but the identity fixes it
                classes.add(min(rotations))
    words = list(lyndon_words(loops, period))
    assert len(words) == len(set(words)) == lyndon_count(loops, period)
    assert set(words) == classes


@pytest.mark.parametrize("objective", ["error", "control"])
@pytest.mark.parametrize("period", [3, 5])
def test_best_cyclic_is_at_most_every_cyclic_schedule_enumerated_by_brute_force(period: int, objective: str) -> None:
    found = best_cyclic(Network.build(CELL, "round-robin"), period, objective)
    brute = [
        _total(CELL, "cyclic:" + ",".join(map(str, seq)), objective)
        for n in range(1, period + 1)
        for seq in itertools.product((1, 2, 3), repeat=n)
    ]
    assert all(found.total <= value * (1 + 1e-12) for value in brute)
    assert found.total == pytest.approx(min(brute), rel=1e-12)
    assert found.total == pytest.approx(_total(CELL, found.schedule.spec, objective), rel=1e-13)
    assert len(found.schedule.period) <= period


def test_best_cyclic_may_leave_out_a_loop_whose_open_loop_error_is_cheap() -> None:
    loops = [_loop(0.1, "deterministic:y=3"), _loop(1.1, "pmf:1=0.5,2=0.5"), _loop(1.1, "pmf:1=0.5,2=0.5")]
    found = best_cyclic(Network.build(loops, "round-robin"), 3)
    assert 1 not in found.schedule.period
    assert found.total < _total(loops, "round-robin")


def test_more_than_a_million_candidate_periods_are_refused_with_the_count() -> None:
    count = lyndon_count(10, 7)
    assert count > MAX_CANDIDATES > lyndon_count(10, 6)
    net = Network.build([_loop(0.5, "geometric:p=0.5")] * 10, "round-robin")
    with pytest.raises(ConfigError, match=f"best-cyclic:period=7 would compare {count:,} cyclic periods of 10 loops"):
        best_cyclic(net, 7)


def _simplex(n: int, steps: int) -> list[tuple[float, ...]]:
    out = []
    for head in itertools.product(range(steps + 1), repeat=n - 1):
        if sum(head) <= steps:
            out.append(tuple(k / steps for k in (*head, steps - sum(head))))
    return out


def _random_spec(pi: tuple[float, ...]) -> str:
    return "random:" + ",".join(f"{j}={p!r}" for j, p in enumerate(pi, start=1) if p > 0)


def _kkt(loops: list[Loop], pi: tuple[float, ...], objective: str, h: float = 1e-6) -> float:
    """The largest descent rate along an edge of the simplex, e_k - e_j from a served loop j, relative to the total."""
    f0 = _total(loops, _random_spec(pi), objective)
    worst = 0.0
    for j, k in itertools.permutations(range(len(pi)), 2):
        if pi[j] <= h:
            continue
        moved = list(pi)
        moved[j] -= h
        moved[k] += h
        worst = max(worst, (f0 - _total(loops, _random_spec(tuple(moved)), objective)) / h)
    return worst / f0


@pytest.mark.parametrize(
    ("loops", "steps"),
    [
        (CELL[:2], 200),
        ([_loop(0.95, "geometric:p=0.3"), _loop(1.1, "poisson:mean=2", Q=2.0)], 200),
        (CELL, 25),
        ([_loop(0.1, "deterministic:y=3"), _loop(1.1, "pmf:1=0.5,2=0.5"), _loop(0.8, "pmf:1=0.5,2=0.5")], 25),
    ],
)
@pytest.mark.parametrize("objective", ["error", "control"])
def test_best_random_is_at_most_a_fine_grid_and_meets_the_kkt_conditions(
    loops: list[Loop], steps: int, objective: str
) -> None:
    found = best_random(Network.build(loops, "round-robin"), objective)
    pi = found.schedule.pi(len(loops))
    assert math.fsum(pi) == pytest.approx(1.0, abs=1e-15)
    assert found.total == pytest.approx(_total(loops, found.schedule.spec, objective), rel=1e-13)
    grid = []
    for point in _simplex(len(loops), steps):
        try:
            grid.append(_total(loops, _random_spec(point), objective))
        except ConfigError:
            continue
    assert all(found.total <= value * (1 + 1e-9) for value in grid if math.isfinite(value))
    assert found.kkt_residual is not None and found.kkt_residual <= KKT_TOL
    assert _kkt(loops, pi, objective) <= 1e-5


def test_best_random_leaves_out_a_loop_whose_open_loop_error_is_cheap() -> None:
    loops = [_loop(0.1, "deterministic:y=3"), _loop(1.1, "pmf:1=0.5,2=0.5"), _loop(0.8, "pmf:1=0.5,2=0.5")]
    found = best_random(Network.build(loops, "round-robin"))
    assert found.schedule.pi(3)[0] == 0.0


def test_best_random_keeps_an_unstable_loop_inside_its_finiteness_region() -> None:
    # loop 1 (r = 1.3² = 1.69) stays finite only while π_2 E[r^{Y_2}] = π_2 1.69² < 1
    loops = [_loop(1.3, "geometric:p=0.9"), _loop(0.5, "deterministic:y=2")]
    assert _total(loops, "random:1=0.5,2=0.5") == math.inf
    found = best_random(Network.build(loops, "round-robin"))
    pi2 = found.schedule.pi(2)[1]
    assert math.isfinite(found.total) and 0.0 <= pi2 * 1.69**2 < 1.0


def test_searches_that_cannot_be_finite_are_refused_in_a_sentence() -> None:
    hopeless = Network.build([_loop(2.0, "geometric:p=0.5"), _loop(0.5, "geometric:p=0.5")], "round-robin")
    with pytest.raises(ConfigError, match="best-random: loop 1's error is infinite under every randomized schedule"):
        best_random(hopeless)
    with pytest.raises(ConfigError, match="best-cyclic:period=3: every cyclic schedule of period <= 3 leaves"):
        best_cyclic(hopeless, 3)


def test_one_loop_searches_serve_it_always() -> None:
    net = Network.build([_loop(1.1, "uniform:low=1,high=3")], "round-robin")
    assert best_cyclic(net, 4).schedule.spec == "cyclic:1"
    assert best_random(net).schedule.spec == "random:1=1.0"
    assert best_random(net).total == pytest.approx(_total(net.loops, "round-robin"), rel=1e-14)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("best-cyclic", "best-cyclic: expected period=P"),
        ("best-cyclic:period=0", "best-cyclic: period must be a whole number >= 1, got 0"),
        ("best-cyclic:period=x", "best-cyclic: period must be a whole number >= 1, got 'x'"),
        ("best-random:1", "best-random: takes no parameters"),
    ],
)
def test_a_bad_search_spec_is_one_sentence(text: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        parse_search(text)
    assert parse_search("round-robin") is None
    assert parse_search("best-cyclic:period=6") is not None


def test_best_random_prints_twelve_decimals_that_parse_back_to_the_schedule_it_evaluated() -> None:
    found = best_random(Network.build(CELL, "round-robin"))
    assert re.fullmatch(r"random:([123]=0\.[0-9]{1,12},?)+", found.schedule.spec), found.schedule.spec
    assert parse_schedule(found.schedule.spec) == found.schedule
    assert math.fsum(p for _, p in found.schedule.probabilities) == 1.0
