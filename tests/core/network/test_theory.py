"""The exact per-loop theory of a network (aoi_trace.network.theory, DESIGN §10) against independent evaluations.

The independent evaluations enumerate the joint delays of a cyclic period explicitly (F by explicit
matrix powers), or convolve the pmf of a randomized schedule's S term by term; a one-loop network
is checked against the single-loop renewal formula.
"""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest
from conftest import f_by_powers

from aoi_trace.channels import parse_channel
from aoi_trace.control import cost_renewal, lq_cost
from aoi_trace.model import System
from aoi_trace.network.model import Loop, Network
from aoi_trace.network.theory import excited_basis, loop_theory, network_theory, open_loop_error
from aoi_trace.theory import e_delta, ef_delta, renewal

A2 = [[1.05, 0.2], [0.0, 0.7]]
A2_STABLE = [[0.6, 0.3], [-0.2, 0.8]]


def _loop(A: object, channel: str, **kw: object) -> Loop:
    return Loop(system=System.build(A=A, **kw), channel=parse_channel(channel), name="x")  # type: ignore[arg-type]


def _f_weighted(A: np.ndarray, Sigma: np.ndarray, W: np.ndarray, top: int) -> list[float]:
    """f_W(j) = Σ_{i<j} tr(A^iᵀ W A^i Σ) for j = 0 .. top, by explicit matrix powers."""
    out, total, Ai = [0.0], 0.0, np.eye(A.shape[0])
    for _ in range(top):
        total += float(np.trace(Ai.T @ W @ Ai @ Sigma))
        Ai = A @ Ai
        out.append(total)
    return out


def _F(f: list[float]) -> list[float]:
    return [math.fsum(f[:m]) for m in range(len(f) + 1)]


def _law(channel: str) -> tuple[list[int], list[float]]:
    pmf = parse_channel(channel).pmf()
    return pmf.support.tolist(), pmf.prob.tolist()


# ------------------------------------------------------------------ one loop = the single-loop theory
@pytest.mark.parametrize("channel", ["geometric:p=0.3", "geometric:p=0.8", "uniform:low=1,high=4", "poisson:mean=2.5",
                                     "negbin:r=2,p=0.5", "pmf:1=0.2,3=0.5,7=0.3", "deterministic:y=3"])  # fmt: skip
@pytest.mark.parametrize("A", [0.5, 1.0, 1.1, A2, A2_STABLE])
def test_one_loop_network_equals_the_single_loop_zero_wait_theory(A: object, channel: str) -> None:
    loop = _loop(A, channel)
    if not loop.channel.moment_finite(max(1.0, 1.1**2)) and A in (1.1, A2):
        pytest.skip("infinite here; the finiteness tests cover it")
    got = loop_theory(Network.build([loop], "round-robin"), 1)
    terms = renewal(loop.system, loop.channel, 0)
    zero = np.zeros(1, dtype=np.int64)
    assert got.ef_delta == pytest.approx(ef_delta(terms, zero), rel=1e-12)
    assert got.e_delta == pytest.approx(e_delta(terms.law, zero), rel=1e-12)
    cost = lq_cost(loop.system, cost_renewal(loop.system, loop.channel, 0), zero)
    assert got.lq_cost == pytest.approx(cost, rel=1e-12)
    assert got.finite and got.note == ""


@pytest.mark.parametrize("schedule", ["cyclic:1", "cyclic:1,1,1", "random:1=1", "max-age"])
def test_every_fixed_schedule_of_one_loop_is_the_single_loop(schedule: str) -> None:
    loop = _loop(A2, "pmf:1=0.2,3=0.5,7=0.3")
    want = loop_theory(Network.build([loop], "round-robin"), 1)
    got = loop_theory(Network.build([loop], schedule), 1)
    assert (got.ef_delta, got.e_delta, got.lq_cost) == pytest.approx((want.ef_delta, want.e_delta, want.lq_cost),
                                                                      rel=1e-13)  # fmt: skip


def test_near_the_boundary_the_geometric_closed_form_is_exact_where_the_single_loop_theory_refuses() -> None:
    # theory --A 1.02 --channel geometric:p=0.0389 needs 482638 support points; here E[M^Y] is closed form
    p, sigma2, a = 0.0389, 1.7, 1.02
    got = loop_theory(Network.build([_loop(a, f"geometric:p={p}", sigma=sigma2)], "round-robin"), 1)
    r = a * a
    m1 = p * r / (1 - (1 - p) * r)  # E[r^Y]
    mean = 1 / p
    # F(m) = σ²[(r^m − 1)/(r − 1) − m]/(r − 1), so E[F(Y + Y')] − E[F(Y)] in terms of m1 = E[r^Y]
    EF2 = sigma2 * ((m1 * m1 - 1) / (r - 1) - 2 * mean) / (r - 1)
    EF1 = sigma2 * ((m1 - 1) / (r - 1) - mean) / (r - 1)
    assert got.ef_delta == pytest.approx((EF2 - EF1) / mean, rel=1e-9)
    assert got.e_delta == pytest.approx((4 - p) / (2 * p) - 0.5, rel=1e-12)


# ------------------------------------------------------------------ symmetry and totals
def test_identical_loops_under_round_robin_have_identical_figures_and_max_age_is_round_robin() -> None:
    loops = [_loop(A2, "uniform:low=1,high=3", sigma=[[1.0, 0.2], [0.2, 0.5]]) for _ in range(4)]
    rr = network_theory(Network.build(loops, "round-robin"))
    values = [(lt.ef_delta, lt.e_delta, lt.lq_cost) for lt in rr.loops]
    for v in values[1:]:
        assert v == pytest.approx(values[0], rel=1e-14)
    assert rr.ef_delta == pytest.approx(4 * values[0][0], rel=1e-14)
    ma = network_theory(Network.build(loops, "max-age"))
    assert [lt.ef_delta for lt in ma.loops] == [lt.ef_delta for lt in rr.loops]
    # a cyclic period that serves loop 1 twice makes it better off than the others
    skew = network_theory(Network.build(loops, "cyclic:1,2,1,3,1,4"))
    assert skew.loops[0].ef_delta < rr.loops[0].ef_delta < skew.loops[1].ef_delta


def test_the_total_weights_each_loop_and_a_weight_zero_loop_does_not_count() -> None:
    loops = [
        Loop(system=System.build(A=0.8), channel=parse_channel("geometric:p=0.5"), name="a", weight=2.0),
        Loop(system=System.build(A=0.9), channel=parse_channel("uniform:low=1,high=3"), name="b", weight=0.5),
        Loop(system=System.build(A=1.5), channel=parse_channel("geometric:p=0.2"), name="c", weight=0.0),
    ]
    th = network_theory(Network.build(loops, "round-robin"))
    assert th.loops[2].ef_delta == math.inf  # (1 - 0.2)·1.5² > 1
    assert th.ef_delta == pytest.approx(2.0 * th.loops[0].ef_delta + 0.5 * th.loops[1].ef_delta, rel=1e-15)
    assert th.lq_cost == pytest.approx(2.0 * th.loops[0].lq_cost + 0.5 * th.loops[1].lq_cost, rel=1e-15)  # type: ignore[operator]
    weighted = Network.build([*loops[:2], dataclasses.replace(loops[2], weight=1.0)], "round-robin")
    assert network_theory(weighted).ef_delta == math.inf


def test_max_error_has_no_closed_form_and_says_why() -> None:
    th = network_theory(Network.build([_loop(0.5, "geometric:p=0.5")] * 2, "max-error"))
    assert th.loops == () and th.ef_delta is None and "max-error" in th.reason


# ------------------------------------------------------------------ cyclic: against explicit enumeration
CELL = [
    (0.9, "pmf:1=0.6,3=0.4", 1.0),
    (1.15, "uniform:low=1,high=2", 0.5),
    (A2, "pmf:1=0.5,2=0.3,4=0.2", 1.0),
]


def _cyclic_brute(period: list[int], loop: int, laws: list[tuple[list[int], list[float]]], F: list[float]) -> float:
    """Σ_a E[F(Y + S_a + Y') − F(Y)] / Σ_a E[S_a + Y'] by enumerating every delay of the cycle."""
    n = len(period)
    where = [t for t, j in enumerate(period) if j == loop]
    num = den = 0.0
    for a, t in enumerate(where):
        nxt = where[a + 1] if a + 1 < len(where) else where[0] + n
        chain = [loop] + [period[u % n] for u in range(t + 1, nxt)] + [loop]
        for combo in itertools.product(*(range(len(laws[j - 1][0])) for j in chain)):
            ys = [laws[j - 1][0][c] for j, c in zip(chain, combo, strict=True)]
            prob = math.prod(laws[j - 1][1][c] for j, c in zip(chain, combo, strict=True))
            num += prob * (F[sum(ys)] - F[ys[0]])
            den += prob * sum(ys[1:])
    return num / den


@pytest.mark.parametrize("period", [[1, 2, 3], [2, 1, 3, 1], [1, 1, 2, 3, 3], [3, 2, 1, 2]])
def test_cyclic_figures_match_an_explicit_enumeration_of_the_period(period: list[int]) -> None:
    loops = [_loop(A, ch, sigma=s) for A, ch, s in CELL]
    net = Network.build(loops, "cyclic:" + ",".join(map(str, period)))
    laws = [_law(ch) for _, ch, _ in CELL]
    top = 4 * len(period) + 8
    for i, lp in enumerate(loops, start=1):
        got = loop_theory(net, i)
        A, S = lp.system.A, lp.system.Sigma
        F = _F([f_by_powers(A, S, j) for j in range(top)])
        assert got.ef_delta == pytest.approx(_cyclic_brute(period, i, laws, F), rel=1e-11)
        F_age = _F([float(j) for j in range(top)])
        assert got.e_delta == pytest.approx(_cyclic_brute(period, i, laws, F_age), rel=1e-12)
        W = lp.system.lq_cost().W
        F_W = _F(_f_weighted(A, S, W, top - 1))
        expected_cost = lp.system.lq_cost().offset + _cyclic_brute(period, i, laws, F_W)
        assert got.lq_cost == pytest.approx(expected_cost, rel=1e-11)


# ------------------------------------------------------------------ randomized: against a convolution of S
def _randomized_brute(pi: list[float], loop: int, laws: list[tuple[list[int], list[float]]], f: list[float],
                      draws: int) -> float:  # fmt: skip
    """J from the pmf of S = Z_1 + … + Z_K, convolved term by term for K < draws."""
    p = pi[loop - 1]
    top = max(max(s) for s, _ in laws)
    mix = np.zeros(top + 1)
    for j, (s, q) in enumerate(laws, start=1):
        if j != loop:
            for y, w in zip(s, q, strict=True):
                mix[y] += pi[j - 1] / (1 - p) * w
    pmf_s = np.zeros(top * draws + 1)
    conv = np.zeros(1)
    conv[0] = 1.0
    for k in range(draws):
        pmf_s[: conv.size] += p * (1 - p) ** k * conv
        conv = np.convolve(conv, mix)
    F = _F(f)
    s_y, q_y = laws[loop - 1]
    num = 0.0
    for y, py in zip(s_y, q_y, strict=True):
        for y2, py2 in zip(s_y, q_y, strict=True):
            for s_val in np.flatnonzero(pmf_s).tolist():
                num += py * py2 * pmf_s[s_val] * (F[y + s_val + y2] - F[y])
    mean_s = float(np.arange(pmf_s.size) @ pmf_s)
    return num / (mean_s + float(np.dot(s_y, q_y)))


def test_randomized_figures_match_a_term_by_term_convolution_of_the_other_loops_airtime() -> None:
    pi = [0.2, 0.5, 0.3]
    loops = [_loop(A, ch, sigma=s) for A, ch, s in CELL]
    net = Network.build(loops, "random:1=0.2,2=0.5,3=0.3")
    laws = [_law(ch) for _, ch, _ in CELL]
    # Σ_{j≠i} π_j E[r^{Y_j}] is at most 0.89 for these loops: past K = 320 draws the terms are below 1e-16
    draws = 320
    top = 4 * draws + 10
    for i, lp in enumerate(loops, start=1):
        got = loop_theory(net, i)
        assert got.finite
        f = _f_weighted(lp.system.A, lp.system.Sigma, np.eye(lp.system.d), top)
        assert got.ef_delta == pytest.approx(_randomized_brute(pi, i, laws, f, draws), rel=1e-10)
        assert got.e_delta == pytest.approx(_randomized_brute(pi, i, laws, [float(j) for j in range(top)], draws),
                                            rel=1e-10)  # fmt: skip


def test_randomized_finiteness_follows_the_sum_of_the_other_loops_growth_moments() -> None:
    # loop 1 unstable (r = 1.21) shares with loop 2's long packets (geometric p = 0.25):
    # finite iff π_2 E[r^{Y_2}] < 1, E[r^Y] = p r / (1 - (1 - p) r) = 1.0994...
    r, p2 = 1.21, 0.25
    m2 = p2 * r / (1 - (1 - p2) * r)
    boundary = 1 / m2
    loops = [_loop(1.1, "geometric:p=0.9"), _loop(0.5, f"geometric:p={p2}")]
    below = loop_theory(Network.build(loops, f"random:1={1 - 0.99 * boundary},2={0.99 * boundary}"), 1)
    above = loop_theory(Network.build(loops, f"random:1={1 - 1.01 * boundary},2={1.01 * boundary}"), 1)
    assert below.finite and math.isfinite(below.ef_delta) and below.ef_delta > 0
    assert not above.finite and above.ef_delta == math.inf and "infinite" in above.note
    assert math.isfinite(above.e_delta)
    # the stable loop sharing the same channel stays finite on both sides
    stable = loop_theory(Network.build(loops, f"random:1={1 - 1.01 * boundary},2={1.01 * boundary}"), 2)
    assert stable.finite and math.isfinite(stable.ef_delta)
    # under round-robin the unstable loop only needs E[r^{Y_2}] < ∞: finite
    assert loop_theory(Network.build(loops, "round-robin"), 1).finite


def test_a_cyclic_schedule_diverges_for_a_loop_when_another_loops_delays_have_no_growth_moment() -> None:
    loops = [_loop(1.2, "deterministic:y=1"), _loop(0.5, "geometric:p=0.2")]  # (1 - 0.2)·1.44 > 1
    th = network_theory(Network.build(loops, "cyclic:1,2"))
    assert not th.loops[0].finite and th.loops[1].finite and th.ef_delta == math.inf


# ------------------------------------------------------------------ a loop the schedule never serves
def test_a_loop_absent_from_a_cyclic_schedule_keeps_its_open_loop_error() -> None:
    Sigma = np.array([[1.0, 0.3], [0.3, 0.5]])
    loops = [_loop(0.9, "geometric:p=0.5"), _loop(1.3, "geometric:p=0.5"), _loop(A2_STABLE, "geometric:p=0.5",
                                                                               sigma=Sigma)]  # fmt: skip
    th = network_theory(Network.build(loops, "cyclic:1,1,2"))
    absent = th.loops[2]
    # tr P, P = A P Aᵀ + Σ, by summing the series explicitly
    A = np.array(A2_STABLE)
    expected = sum(float(np.trace(np.linalg.matrix_power(A, k) @ Sigma @ np.linalg.matrix_power(A, k).T))
                   for k in range(400))  # fmt: skip
    assert absent.ef_delta == pytest.approx(expected, rel=1e-12)
    assert absent.finite and absent.e_delta == math.inf
    assert "never served" in absent.note and "open-loop" in absent.note
    W = loops[2].system.lq_cost().W
    expected_w = sum(float(np.trace(W @ np.linalg.matrix_power(A, k) @ Sigma @ np.linalg.matrix_power(A, k).T))
                     for k in range(400))  # fmt: skip
    assert absent.lq_cost == pytest.approx(loops[2].system.lq_cost().offset + expected_w, rel=1e-12)
    # an unstable plant left out diverges; a zero probability is the same as being left out
    unstable = network_theory(Network.build(loops, "cyclic:1,3")).loops[1]
    assert not unstable.finite and unstable.ef_delta == math.inf and "never served" in unstable.note
    zero = network_theory(Network.build(loops, "random:1=0.5,2=0.5,3=0")).loops[2]
    assert zero.ef_delta == pytest.approx(expected, rel=1e-12) and zero.e_delta == math.inf


def test_only_the_excited_subspace_counts() -> None:
    # an unstable mode the noise never reaches adds nothing: the error is that of the stable mode alone
    A = np.array([[3.0, 0.0], [0.0, 0.5]])
    Sigma = np.diag([0.0, 1.0])
    assert excited_basis(A, Sigma).shape == (2, 1)
    assert open_loop_error(A, Sigma) == pytest.approx(1 / (1 - 0.25), rel=1e-14)
    two = loop_theory(Network.build([Loop(system=System.build(A=A, sigma=Sigma), channel=parse_channel(
        "geometric:p=0.3"), name="a")], "round-robin"), 1)  # fmt: skip
    one = loop_theory(Network.build([_loop(0.5, "geometric:p=0.3")], "round-robin"), 1)
    assert two.ef_delta == pytest.approx(one.ef_delta, rel=1e-13)
