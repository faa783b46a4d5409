"""The index policy of a network (aoi_trace.network.index, DESIGN §11) against closed forms and independent evaluations.

Independent: Kadota et al.'s / Tripathi & Modiano's one-slot closed form λ_a = a(a+1)/2 for
f(Δ) = Δ; the threshold policies' J(t) by explicit enumeration of one renewal cycle; the
single-loop optimum of aoi_trace.policies (the index's sign says wait or send); the exact
round-robin value and the lower bound around a simulated run.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from aoi_trace.channels import parse_channel
from aoi_trace.model import System
from aoi_trace.network.bound import lower_bound
from aoi_trace.network.index import index_table, loop_index, network_index, threshold_figures
from aoi_trace.network.model import Loop, Network, parse_schedule
from aoi_trace.network.optimal import optimal_schedule, table_value
from aoi_trace.network.simulator import simulate_network
from aoi_trace.network.theory import network_theory
from aoi_trace.policies import optimal as single_loop_optimum
from aoi_trace.theory import renewal


def _loop(a: float, channel: str, weight: float = 1.0) -> Loop:
    return Loop(system=System.build(A=a, sigma=1.0), channel=parse_channel(channel), name=f"a={a}", weight=weight)


@pytest.mark.parametrize("weight", [1.0, 2.5])
def test_one_slot_transmissions_give_the_closed_form_index(weight: float) -> None:
    idx = loop_index(_loop(1.0, "deterministic:y=1", weight), top=50)  # f(Δ) = Δ
    a = np.arange(1, 51)
    np.testing.assert_allclose(idx.values[1:], weight * a * (a + 1) / 2, rtol=1e-12)
    assert idx.indexable


def test_the_threshold_figures_equal_an_explicit_cycle_enumeration() -> None:
    support, prob = np.array([1, 2, 5]), np.array([0.5, 0.3, 0.2])
    a = 1.07
    f = np.array([math.fsum(a ** (2 * m) for m in range(d)) for d in range(40)])
    J, u = threshold_figures(f, support, prob, 12)
    for t in (0, 1, 3, 6, 13):
        num = length = 0.0
        for y, p in zip(support.tolist(), prob.tolist(), strict=True):
            g = max(t - y, 0)
            for y2, p2 in zip(support.tolist(), prob.tolist(), strict=True):
                num += p * p2 * math.fsum(f[y : y + g + y2].tolist())  # ages y .. y + g + y2 − 1
                length += p * p2 * (g + y2)
        assert J[t] == pytest.approx(num / length, rel=1e-12)
        assert u[t] == pytest.approx(float(prob @ support) / length, rel=1e-12)


@pytest.mark.parametrize("channel", ["geometric:p=0.3", "pmf:1=0.8,6=0.2", "uniform:low=1,high=4"])
def test_the_index_is_negative_exactly_where_the_single_loop_optimum_waits(channel: str) -> None:
    """At charge 0 the index says send (λ_a >= 0) or wait (λ_a < 0); the single-loop optimum's waits agree."""
    loop = _loop(1.05, channel)
    idx = loop_index(loop, top=60)
    terms = renewal(loop.system, loop.channel, 60)
    waits = single_loop_optimum(terms).waits
    ymin = int(loop.channel.pmf().support[0])
    for y in range(ymin, 12):
        g = int(waits[min(y, waits.size - 1)])
        # the optimum waits g slots after a delivery of delay y: ages y .. y + g − 1 wait, y + g sends
        for age in range(y, y + g):
            assert idx.at(age) < 0, (y, age)
        assert idx.at(y + g) >= -1e-9, (y, g)


def test_the_index_policy_lies_between_the_bound_and_round_robin_on_heterogeneous_loops() -> None:
    net = Network.build(
        [_loop(1.1, "pmf:1=0.7,3=0.3"), _loop(0.8, "geometric:p=0.5", 2.0), _loop(0.95, "deterministic:y=2")],
        "index",
    )
    rr = network_theory(net.with_schedule("round-robin")).ef_delta
    bound = lower_bound(net).value
    assert rr is not None
    blocks = list(simulate_network(net, slots=200_000, seed=5, record_noise=False))
    total = 0.0
    half = 0.0
    for i, lp in enumerate(net.loops):
        err = np.concatenate([np.sum((b.loops[i].x - b.loops[i].x_hat) ** 2, axis=1) for b in blocks])[1000:]
        means = err[: err.size // 40 * 40].reshape(40, -1).mean(axis=1)
        total += lp.weight * float(means.mean())
        half += lp.weight * 4 * float(means.std(ddof=1)) / math.sqrt(40)
    assert bound < total - half and total + half < rr


def test_the_index_policy_serves_the_largest_index_at_each_free_channel() -> None:
    net = Network.build([_loop(1.05, "pmf:1=0.8,6=0.2"), _loop(1.0, "pmf:1=0.8,6=0.2", 0.2)], "index")
    idx = network_index(net)
    blocks = list(simulate_network(net, slots=5000, seed=2, record_noise=False))
    slots = np.concatenate([b.decisions.slot for b in blocks]).tolist()
    loops = np.concatenate([b.decisions.loop for b in blocks]).tolist()
    y = np.concatenate([b.decisions.transmission for b in blocks]).tolist()
    last, free, idles = [0, 0], 0, 0
    for s, k, yy in zip(slots, loops, y, strict=True):
        while free < s:
            assert max(idx[i].at(free - last[i]) for i in range(2)) < 0
            free += 1
            idles += 1
        values = [idx[i].at(s - last[i]) for i in range(2)]
        assert values[k - 1] == max(values)
        last[k - 1] = s
        free = s + yy
    assert idles > 0 and set(loops) == {1, 2}


def test_index_idle_false_never_idles() -> None:
    net = Network.build([_loop(1.05, "pmf:1=0.8,6=0.2"), _loop(1.0, "pmf:1=0.8,6=0.2", 0.2)], "index:idle=false")
    blocks = list(simulate_network(net, slots=5000, seed=2, record_noise=False))
    slots = np.concatenate([b.decisions.slot for b in blocks])
    y = np.concatenate([b.decisions.transmission for b in blocks])
    np.testing.assert_array_equal(slots[1:], slots[:-1] + y[:-1])
    assert parse_schedule("index:idle=false").spec == "index:idle=false"


def test_a_few_hundred_loops_get_their_indices() -> None:
    loops = [
        _loop(0.5 + 0.6 * (i % 7) / 7, ["geometric:p=0.5", "pmf:1=0.5,2=0.5"][i % 2], 1.0 + i % 3) for i in range(300)
    ]
    net = Network.build(loops, "index")
    idx = network_index(net, top=200)
    assert len(idx) == 300
    assert all(ix.values.size == 201 and np.all(np.isfinite(ix.values)) for ix in idx)


def test_a_network_of_hundreds_of_loops_runs_under_the_index_and_follows_it() -> None:
    loops = [
        _loop(0.5 + 0.6 * (i % 7) / 7, ["geometric:p=0.5", "pmf:1=0.5,2=0.5"][i % 2], 1.0 + i % 3) for i in range(300)
    ]
    net = Network.build(loops, "index:idle=false")
    idx = network_index(net)
    blocks = list(simulate_network(net, slots=3000, seed=4, record_noise=False))
    slots = np.concatenate([b.decisions.slot for b in blocks]).tolist()
    chosen = np.concatenate([b.decisions.loop for b in blocks]).tolist()
    last = [0] * 300
    for s, k in zip(slots, chosen, strict=True):
        values = [idx[i].at(s - last[i]) for i in range(300)]
        assert values[k - 1] == max(values)
        last[k - 1] = s
    assert len(set(chosen)) > 10


def test_the_index_policys_grid_value_matches_its_run_and_lies_between_the_optimum_and_round_robin() -> None:
    net = Network.build(
        [_loop(1.1, "pmf:1=0.7,3=0.3"), _loop(0.8, "geometric:p=0.5", 2.0), _loop(0.95, "deterministic:y=2")],
        "index",
    )
    tv = table_value(net, lambda cap: index_table(net, cap), rtol=1e-3)
    assert abs(tv.upper - tv.lower) <= 1e-3 * tv.upper
    opt = optimal_schedule(net, rtol=1e-3)
    rr = network_theory(net.with_schedule("round-robin")).ef_delta
    assert rr is not None
    assert lower_bound(net).value <= opt.lower <= tv.upper * (1 + 1e-3) and tv.upper < rr
    blocks = list(simulate_network(net, slots=200_000, seed=8, record_noise=False))
    series = sum(
        lp.weight * np.concatenate([np.sum((b.loops[i].x - b.loops[i].x_hat) ** 2, axis=1) for b in blocks])[1000:]
        for i, lp in enumerate(net.loops)
    )
    means = np.asarray(series)[: series.size // 40 * 40].reshape(40, -1).mean(axis=1)
    assert abs(float(means.mean()) - tv.upper) <= 4 * float(means.std(ddof=1)) / math.sqrt(40)


def test_the_optimal_tables_grid_value_is_the_optimal_bracket() -> None:
    net = Network.build([_loop(1.08, "pmf:1=0.5,2=0.3,4=0.2"), _loop(0.9, "geometric:p=0.6")], "optimal")
    opt = optimal_schedule(net, rtol=1e-4)
    tv = table_value(net, lambda cap: opt.table, rtol=1e-4, cap=opt.cap)
    assert opt.lower <= tv.upper * (1 + 1e-5)
    assert tv.upper == pytest.approx(opt.upper, rel=2e-4)
