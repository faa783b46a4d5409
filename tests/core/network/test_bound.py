"""The Lagrangian lower bound of a network (aoi_trace.network.bound, DESIGN §11) against independent solutions.

Independent: the optimal schedule's bracket (aoi_trace.network.optimal), the single-loop optimum
(aoi_trace.policies), and the single-loop problem with a charge per slot of airtime solved as a
dense linear program over every policy (scipy), which checks that threshold policies suffice.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import linprog

from aoi_trace.channels import parse_channel
from aoi_trace.model import System
from aoi_trace.network.bound import lower_bound
from aoi_trace.network.index import loop_thresholds
from aoi_trace.network.model import Loop, Network
from aoi_trace.network.optimal import optimal_schedule
from aoi_trace.network.theory import network_theory
from aoi_trace.policies import optimal as single_loop_optimum
from aoi_trace.theory import ef_delta, renewal


def _loop(a: float, channel: str, weight: float = 1.0) -> Loop:
    return Loop(system=System.build(A=a, sigma=1.0), channel=parse_channel(channel), name=f"a={a}", weight=weight)


NETWORKS = [
    [_loop(1.08, "pmf:1=0.5,2=0.3,4=0.2"), _loop(0.9, "geometric:p=0.6")],
    [_loop(1.05, "pmf:1=0.8,6=0.2"), _loop(1.0, "pmf:1=0.8,6=0.2", 0.2)],
    [_loop(1.1, "pmf:1=0.7,3=0.3"), _loop(0.8, "geometric:p=0.5", 2.0), _loop(0.95, "deterministic:y=2")],
]


@pytest.mark.parametrize("loops", NETWORKS)
def test_the_bound_is_below_the_optimum_and_every_fixed_schedule_and_binds_the_channel(loops: list[Loop]) -> None:
    net = Network.build(loops, "round-robin")
    b = lower_bound(net)
    opt = optimal_schedule(net, rtol=1e-4)
    assert b.value <= opt.lower
    rr = network_theory(net).ef_delta
    assert rr is not None and b.value < rr
    assert b.lam > 0.0
    assert b.usage == pytest.approx(1.0, abs=0.12)  # thresholds are integers: Σu jumps across 1 at λ*
    # λ = 0 alone gives the trivial bound, each loop at its single-loop optimum as if alone: below
    trivial = math.fsum(lp.weight * float(np.min(loop_thresholds(lp, top=100)[0])) for lp in net.loops)
    assert trivial < b.value


@pytest.mark.parametrize("channel", ["geometric:p=0.3", "pmf:1=0.8,6=0.2"])
def test_for_one_loop_the_bound_is_the_single_loop_optimum_and_the_optimal_schedule(channel: str) -> None:
    loop = _loop(1.05, channel)
    net = Network.build([loop], "round-robin")
    b = lower_bound(net)
    terms = renewal(loop.system, loop.channel, 60)
    want = ef_delta(terms, single_loop_optimum(terms).waits)
    assert b.lam == 0.0 and b.usage < 1.0
    assert b.value == pytest.approx(want, rel=1e-9)
    opt = optimal_schedule(net, rtol=1e-5)
    assert opt.lower <= b.value * (1 + 1e-9) and b.value <= opt.upper * (1 + 1e-9)


def _charged_lp(a: float, law: dict[int, float], weight: float, lam: float, cap: int) -> float:
    """min over all policies of w·J + λ·u for one loop: its age SMDP (idle or send) as a linear program."""
    f = [math.fsum(a ** (2 * m) for m in range(d)) for d in range(cap + max(law) + 1)]
    fc = [f[min(m, cap)] for m in range(len(f))]
    S = cap
    c, tau, P = np.zeros((S, 2)), np.zeros((S, 2)), np.zeros((S, 2, S))
    for s in range(1, cap + 1):
        c[s - 1, 0] = weight * fc[s]
        tau[s - 1, 0] = 1.0
        P[s - 1, 0, min(s + 1, cap) - 1] = 1.0
        for y, p in law.items():
            c[s - 1, 1] += p * (
                weight * math.fsum(fc[s + t] if s + t < len(fc) else fc[cap] for t in range(y)) + lam * y
            )
            tau[s - 1, 1] += p * y
            P[s - 1, 1, min(y, cap) - 1] += p
    balance = np.zeros((S, 2 * S))
    for s in range(S):
        for act in range(2):
            balance[s, 2 * s + act] += 1.0
            balance[:, 2 * s + act] -= P[s, act]
    res = linprog(c.ravel(), A_eq=np.vstack((balance, tau.reshape(1, -1))), b_eq=np.concatenate((np.zeros(S), [1.0])),
                  bounds=(0, None), method="highs")  # fmt: skip
    assert res.status == 0
    return float(res.fun)


@pytest.mark.parametrize("lam", [0.0, 0.7, 3.0, 12.0])
def test_threshold_policies_reach_the_charged_single_loop_optimum_over_all_policies(lam: float) -> None:
    law = {1: 0.5, 2: 0.3, 5: 0.2}
    loop = _loop(1.06, "pmf:1=0.5,2=0.3,5=0.2", 1.5)
    J, u, _ = loop_thresholds(loop, top=80)
    best = float(np.min(1.5 * J + lam * u))
    want = _charged_lp(1.06, law, 1.5, lam, 60)
    assert want <= best * (1 + 1e-9)  # the LP's cap lumps ages past 60: a lower value
    assert best == pytest.approx(want, rel=1e-6)


def test_a_threshold_grid_too_short_for_the_channel_still_gives_a_lower_bound() -> None:
    # eight loops whose zero-wait shares sum far past 1: on thresholds 0 .. 7 no charge fits them into the
    # channel; waits past the grid (never sending, for these stable plants) count at the grid's last cost and no
    # share, so the short grid's bound stays below the long grid's (a charge found, not λ → ∞)
    loops = [_loop(0.5 + 0.5 * i / 8, f"geometric:p={0.3 + 0.05 * i:.2f}") for i in range(8)]
    net = Network.build(loops, "round-robin")
    short, long = lower_bound(net, top=6), lower_bound(net, top=3000)
    assert math.isfinite(short.value) and short.lam < 1e3
    assert short.value <= long.value
    assert long.value <= network_theory(net).ef_delta
