"""The optimal schedule of a network (aoi_trace.network.optimal, DESIGN §11) against independent derivations.

The independent derivations: the truncated SMDP built densely state by state (f by the scalar
formula), solved by enumerating every stationary deterministic policy and by the linear program of
average-cost SMDPs (scipy); the exact fixed-schedule values of aoi_trace.network.theory; the
single-loop optimum of aoi_trace.policies (a one-loop network that may idle is that problem); and
a simulation under the decision table.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy.optimize import linprog

from aoi_trace.channels import parse_channel
from aoi_trace.control import cost_renewal
from aoi_trace.errors import ConfigError
from aoi_trace.model import System
from aoi_trace.network.model import Loop, Network, parse_schedule
from aoi_trace.network.optimal import (
    IDLE,
    CappedModel,
    DecisionTable,
    evaluate_capped,
    optimal_schedule,
    solve_capped,
)
from aoi_trace.network.simulator import simulate_network
from aoi_trace.network.theory import network_theory
from aoi_trace.policies import optimal as single_loop_optimum
from aoi_trace.theory import ef_delta, renewal


def _loop(a: float, channel: str, weight: float = 1.0) -> Loop:
    return Loop(system=System.build(A=a, sigma=1.0), channel=parse_channel(channel), name=f"a={a}", weight=weight)


def _f(a: float, top: int) -> np.ndarray:
    """f(Δ) = Σ_{m<Δ} a^{2m} for a scalar plant with σ² = 1, Δ = 0 .. top."""
    return np.array([math.fsum(a ** (2 * m) for m in range(d)) for d in range(top + 1)])


def _dense(fs: list[np.ndarray], laws: list[dict[int, float]], cap: int, idle: bool):  # type: ignore[no-untyped-def]
    """The capped SMDP state by state: states, actions, costs c(s, a), sojourns τ(s, a), transitions p(s' | s, a)."""
    N = len(fs)
    states = list(itertools.product(range(1, cap + 1), repeat=N))
    where = {s: n for n, s in enumerate(states)}
    actions = list(range(1, N + 1)) + ([0] if idle else [])
    S, A = len(states), len(actions)
    c, tau, P = np.zeros((S, A)), np.zeros((S, A)), np.zeros((S, A, S))

    def fc(i: int, m: int) -> float:
        return float(fs[i][min(m, cap)])

    for n, s in enumerate(states):
        for a_n, act in enumerate(actions):
            if act == 0:
                c[n, a_n] = sum(fc(i, s[i]) for i in range(N))
                tau[n, a_n] = 1.0
                P[n, a_n, where[tuple(min(x + 1, cap) for x in s)]] = 1.0
                continue
            k = act - 1
            for y, p in laws[k].items():
                c[n, a_n] += p * sum(fc(i, s[i] + t) for i in range(N) for t in range(y))
                tau[n, a_n] += p * y
                nxt = tuple(min(y, cap) if i == k else min(s[i] + y, cap) for i in range(N))
                P[n, a_n, where[nxt]] += p
    return states, actions, c, tau, P


def _policy_value(c: np.ndarray, tau: np.ndarray, P: np.ndarray) -> float:
    """Σπc / Σπτ for a policy's chain (π any stationary law: a mixture of its classes' laws)."""
    S = c.size
    M = np.vstack((P.T - np.eye(S), np.ones((1, S))))
    pi = np.linalg.lstsq(M, np.concatenate((np.zeros(S), [1.0])), rcond=None)[0]
    return float(pi @ c / (pi @ tau))


def _lp_value(c: np.ndarray, tau: np.ndarray, P: np.ndarray) -> float:
    """The average-cost SMDP's linear program: min Σ c x, x ≥ 0, flow balance, Σ τ x = 1."""
    S, A = c.shape
    balance = np.zeros((S, S * A))
    for s in range(S):
        for a in range(A):
            balance[s, s * A + a] += 1.0
            balance[:, s * A + a] -= P[s, a]
    A_eq = np.vstack((balance, tau.reshape(1, -1)))
    b_eq = np.concatenate((np.zeros(S), [1.0]))
    res = linprog(c.ravel(), A_eq=A_eq, b_eq=b_eq, bounds=(0, None), method="highs")
    assert res.status == 0
    return float(res.fun)


LAWS = [{1: 0.6, 2: 0.4}, {1: 0.3, 3: 0.7}]
CHANNELS = ["pmf:1=0.6,2=0.4", "pmf:1=0.3,3=0.7"]


def _model(a: tuple[float, float], w: tuple[float, float], cap: int, idle: bool) -> CappedModel:
    fs = [wi * _f(ai, cap) for ai, wi in zip(a, w, strict=True)]
    laws = [(np.array(sorted(law)), np.array([law[y] for y in sorted(law)])) for law in LAWS]
    return CappedModel(fs, laws, cap, idle)


# ------------------------------------------------------------------ the capped SMDP against brute force
@pytest.mark.parametrize("idle", [False, True])
def test_rvi_equals_the_best_of_every_stationary_deterministic_policy_on_a_tiny_grid(idle: bool) -> None:
    a, w, cap = (1.1, 0.7), (1.0, 3.0), 3
    fs = [wi * _f(ai, cap) for ai, wi in zip(a, w, strict=True)]
    states, actions, c, tau, P = _dense(fs, LAWS, cap, idle)
    S = len(states)
    best = math.inf
    for choice in itertools.product(range(len(actions)), repeat=S):
        rows = np.arange(S)
        pick = np.array(choice)
        best = min(best, _policy_value(c[rows, pick], tau[rows, pick], P[rows, pick]))
    sol = solve_capped(_model(a, w, cap, idle), rtol=1e-10)
    assert sol.low - 1e-9 <= best <= sol.high + 1e-9
    assert sol.high - sol.low <= 1e-8 * best
    # the table's own value on the dense chain is the optimum
    rows = np.arange(S)
    pick = np.array([actions.index(int(sol.action[tuple(x - 1 for x in s)])) for s in states])
    assert _policy_value(c[rows, pick], tau[rows, pick], P[rows, pick]) == pytest.approx(best, rel=1e-9)


@pytest.mark.parametrize("idle", [False, True])
def test_rvi_equals_the_linear_program_of_the_same_truncated_smdp(idle: bool) -> None:
    a, w, cap = (1.05, 0.9), (2.0, 1.0), 7
    fs = [wi * _f(ai, cap) for ai, wi in zip(a, w, strict=True)]
    _, _, c, tau, P = _dense(fs, LAWS, cap, idle)
    want = _lp_value(c, tau, P)
    sol = solve_capped(_model(a, w, cap, idle), rtol=1e-10)
    assert sol.low - 1e-9 * want <= want <= sol.high + 1e-9 * want


def test_policy_evaluation_equals_the_dense_chain_of_that_policy_on_a_larger_grid() -> None:
    a, w = (1.05, 0.9), (2.0, 1.0)
    small = solve_capped(_model(a, w, 4, True), rtol=1e-10)
    table = DecisionTable(cap=4, action=small.action)
    ev = evaluate_capped(_model(a, w, 8, True), table, rtol=1e-10)
    fs = [wi * _f(ai, 8) for ai, wi in zip(a, w, strict=True)]
    states, actions, c, tau, P = _dense(fs, LAWS, 8, True)
    rows = np.arange(len(states))
    pick = np.array([actions.index(table.decide(s)) for s in states])
    want = _policy_value(c[rows, pick], tau[rows, pick], P[rows, pick])
    assert ev.low - 1e-9 * want <= want <= ev.high + 1e-9 * want


# ------------------------------------------------------------------ the bracket
def _hetero(idle_weight: float = 1.0) -> Network:
    return Network.build(
        [_loop(1.08, "pmf:1=0.5,2=0.3,4=0.2"), _loop(0.9, "geometric:p=0.6", weight=idle_weight)], "round-robin"
    )


def test_the_bracket_is_ordered_and_narrows_as_the_cap_grows() -> None:
    net = _hetero()
    pmfs = [lp.channel.pmf() for lp in net.loops]
    laws = [(p.support, p.prob) for p in pmfs]
    widths, lowers = [], []
    for cap in (3, 6, 12, 24):
        fs = [_f(1.08, 2 * cap), _f(0.9, 2 * cap)]
        sol = solve_capped(CappedModel(fs, laws, cap, True), rtol=1e-9)
        up = evaluate_capped(CappedModel(fs, laws, 2 * cap, True), DecisionTable(cap=cap, action=sol.action), rtol=1e-9)
        assert sol.low <= up.high
        widths.append(up.high - sol.low)
        lowers.append(sol.low)
    assert all(b <= a for a, b in zip(widths, widths[1:], strict=False))
    assert all(b >= a - 1e-9 * a for a, b in zip(lowers, lowers[1:], strict=False))
    assert widths[-1] < 0.01 * widths[0]


def test_the_result_meets_its_tolerance_and_its_loops_add_up_to_the_total() -> None:
    net = _hetero(2.0)
    res = optimal_schedule(net, rtol=1e-4)
    assert res.lower <= res.upper <= res.lower * (1 + 1e-4)
    lo = math.fsum(lp.weight * lp.lower for lp in res.loops)
    hi = math.fsum(lp.weight * lp.upper for lp in res.loops)
    assert lo <= res.upper * (1 + 1e-5) and hi >= res.lower * (1 - 1e-5)
    assert res.states == (2 * res.cap) ** 2


# ------------------------------------------------------------------ against the fixed schedules' exact values
def test_the_optimum_is_at_most_every_fixed_schedules_exact_value_on_heterogeneous_loops() -> None:
    net = Network.build(
        [_loop(1.1, "pmf:1=0.7,3=0.3"), _loop(0.8, "geometric:p=0.5", 2.0), _loop(0.95, "deterministic:y=2")],
        "round-robin",
    )
    for idle in (False, True):
        res = optimal_schedule(net, idle=idle, rtol=1e-3)
        for spec in ("round-robin", "cyclic:1,2,1,3", "cyclic:1,1,2,3", "random:1=0.4,2=0.3,3=0.3",
                     "random:1=0.5,2=0.2,3=0.3"):  # fmt: skip
            exact = network_theory(net.with_schedule(spec)).ef_delta
            assert exact is not None
            assert res.lower <= exact, spec
    # and it does strictly better than round-robin here
    rr = network_theory(net).ef_delta
    assert rr is not None and res.upper < rr


@pytest.mark.parametrize("channel", ["pmf:1=0.5,3=0.5", "geometric:p=0.4"])
def test_identical_loops_without_idling_reach_round_robins_exact_value(channel: str) -> None:
    """Max-age-first (= round-robin with one packet in flight) is optimal for identical loops (Bedewy et al.)."""
    net = Network.build([_loop(1.02, channel), _loop(1.02, channel)], "round-robin")
    rr = network_theory(net).ef_delta
    assert rr is not None
    strict = optimal_schedule(net, idle=False, rtol=1e-4)
    assert strict.lower <= rr * (1 + 1e-6)
    assert abs(strict.value - rr) <= 1e-4 * rr
    free = optimal_schedule(net, idle=True, rtol=1e-4)
    assert free.lower <= rr * (1 + 1e-6)
    C = free.table.cap
    for a1, a2 in itertools.product(range(1, C + 1), repeat=2):
        act = free.table.decide((a1, a2))
        if act != IDLE and a1 != a2 and max(a1, a2) < C:
            assert act == (1 if a1 > a2 else 2), (a1, a2)


@pytest.mark.parametrize("channel", ["pmf:1=0.8,6=0.2", "geometric:p=0.3"])
def test_one_loop_that_may_idle_is_the_single_loop_optimum(channel: str) -> None:
    loop = _loop(1.05, channel)
    net = Network.build([loop], "round-robin")
    res = optimal_schedule(net, idle=True, rtol=1e-5)
    terms = renewal(loop.system, loop.channel, 60)
    want = ef_delta(terms, single_loop_optimum(terms).waits)
    assert res.lower <= want * (1 + 1e-7)
    assert abs(res.value - want) <= 1e-5 * want
    assert res.table.loops == 1


# ------------------------------------------------------------------ the decision table
def test_the_table_round_trips_through_json_and_reads_as_a_grid() -> None:
    res = optimal_schedule(_hetero(), rtol=1e-3)
    again = DecisionTable.from_json(res.table.to_json())
    assert again.cap == res.table.cap
    np.testing.assert_array_equal(again.action, res.table.action)
    lines = res.table.text().splitlines()
    assert len(lines) == 2 + res.table.cap
    assert lines[2].split()[1:] == [("." if v == IDLE else str(v)) for v in res.table.action[0]]
    assert res.table.decide((10**6, 0)) == int(res.table.action[-1, 0])


@pytest.mark.parametrize("text", ["{}", '{"cap": 2, "loops": 2, "action": [[1, 2]]}', "not json",
                                  '{"cap": 1, "loops": 1, "action": [3]}'])  # fmt: skip
def test_a_bad_table_file_is_one_sentence(text: str) -> None:
    with pytest.raises(ConfigError, match="decision table"):
        DecisionTable.from_json(text)


def test_the_schedule_specs_read_back() -> None:
    assert parse_schedule("optimal").idle is True
    assert parse_schedule("optimal:idle=false").idle is False
    assert parse_schedule("optimal:idle=false").spec == "optimal:idle=false"
    assert parse_schedule("optimal").spec == "optimal"
    with pytest.raises(ConfigError, match="idle=true or idle=false"):
        parse_schedule("optimal:idle=maybe")


def test_a_state_space_past_the_limit_is_refused_in_one_sentence_with_its_size() -> None:
    net = Network.build([_loop(0.9, "geometric:p=0.05")] * 3, "round-robin")  # first cap 120: (240)^3 states
    with pytest.raises(ConfigError, match=r"needs 13,824,000 states \(3 loops, ages capped at 240") as info:
        optimal_schedule(net)
    assert str(info.value).count(". ") == 0


# ------------------------------------------------------------------ a run under the table
def _covers(series: np.ndarray, value: float, batches: int = 40, z: float = 4.0) -> bool:
    means = series[: series.size // batches * batches].reshape(batches, -1).mean(axis=1)
    half = z * float(means.std(ddof=1)) / math.sqrt(batches)
    return abs(float(means.mean()) - value) <= half


def _idler() -> Network:
    """Two loops whose optimum idles the channel at some ages and serves both loops."""
    return Network.build([_loop(1.05, "pmf:1=0.8,6=0.2"), _loop(1.0, "pmf:1=0.8,6=0.2", 0.2)], "optimal")


@pytest.mark.parametrize("idle", [False, True])
def test_a_run_under_the_optimal_table_matches_its_value_loop_by_loop(idle: bool) -> None:
    net = _idler() if idle else _hetero(3.0).with_schedule("optimal:idle=false")
    res = optimal_schedule(net, idle=idle, rtol=1e-4)
    blocks = list(simulate_network(net, slots=200_000, seed=3, table=res.table, record_noise=False))
    for i, lp in enumerate(res.loops):
        err = np.concatenate([np.sum((b.loops[i].x - b.loops[i].x_hat) ** 2, axis=1) for b in blocks])[1000:]
        assert _covers(err, 0.5 * (lp.lower + lp.upper)), i
    # the decisions follow the table: each packet's loop is the table's choice at the ages then
    slots = np.concatenate([b.decisions.slot for b in blocks])
    loops = np.concatenate([b.decisions.loop for b in blocks])
    y = np.concatenate([b.decisions.transmission for b in blocks])
    last = [0, 0]
    free = idles = 0
    for s, k, yy in zip(slots[:2000].tolist(), loops[:2000].tolist(), y[:2000].tolist(), strict=True):
        while free < s:  # idle slots
            assert res.table.decide([free - g for g in last]) == IDLE
            free += 1
            idles += 1
        assert res.table.decide([s - g for g in last]) == k
        last[k - 1] = s
        free = s + yy
    assert (idles > 0) == idle
    assert set(loops.tolist()) == {1, 2}


def test_the_simulator_computes_the_table_itself_when_not_given() -> None:
    net = _hetero().with_schedule("optimal:idle=false")
    a = list(simulate_network(net, slots=3000, seed=1, record_noise=False))
    table = optimal_schedule(net, idle=False).table
    b = list(simulate_network(net, slots=3000, seed=1, record_noise=False, table=table))
    np.testing.assert_array_equal(np.concatenate([x.decisions.loop for x in a]),
                                  np.concatenate([x.decisions.loop for x in b]))  # fmt: skip


def test_the_control_objective_for_one_loop_is_the_single_loop_cost_optimum() -> None:
    loop = Loop(system=System.build(A=1.05, sigma=1.0, Q=2.0, R=0.5), channel=parse_channel("geometric:p=0.3"),
                name="x")  # fmt: skip
    net = Network.build([loop], "optimal")
    res = optimal_schedule(net, objective="control", rtol=1e-5)
    terms = cost_renewal(loop.system, loop.channel, 60)
    want = loop.system.lq_cost().offset + ef_delta(terms, single_loop_optimum(terms).waits)
    assert res.objective == "control"
    assert abs(res.value - want) <= 1e-5 * want
    assert res.loops[0].lower <= want * (1 + 1e-7)


def test_the_control_objective_needs_every_loops_lqr_weights() -> None:
    net = Network.build([_loop(0.9, "geometric:p=0.5"), Loop(system=System.build(A=0.9, K=0.5), channel=parse_channel(
        "geometric:p=0.5"), name="k")], "optimal")  # fmt: skip
    with pytest.raises(ConfigError, match="loop 2 gives K"):
        optimal_schedule(net, objective="control")
