"""The exact theory: Table 1, MEAS, the optimum, the corollary and finiteness (docs/theory.md)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from conftest import ef_delta_brute, f_by_powers
from hypothesis import given, settings
from hypothesis import strategies as st

from aoi_trace.channels import Explicit, Geometric, NegBin, Poisson, Uniform, parse_channel
from aoi_trace.config import RunConfig
from aoi_trace.errors import ConfigError
from aoi_trace.model import System, f_table
from aoi_trace.policies import meas_beta, optimal, parse_policy
from aoi_trace.theory import e_delta, ef_delta, renewal

PAPER_TABLE1 = {  # p: (zero-wait, MEAS) as printed in the paper, A = 1, Σ = 1
    0.01: (199, 189.15),
    0.05: (39, 37.22),
    0.1: (19, 18.21),
    0.2: (9, 8.70),
    0.4: (4, 4),
    0.8: (1.5, 1.5),
}


def values(A, sigma, channel, policy, max_wait=200):
    system = System.build(A=A, sigma=sigma, K=0)
    ch = parse_channel(channel) if isinstance(channel, str) else channel
    terms = renewal(system, ch, max_wait)
    pol = parse_policy(policy, terms, ch.pmf())
    return ef_delta(terms, pol.waits), e_delta(ch.pmf(), pol.waits), pol


@pytest.mark.parametrize("p", sorted(PAPER_TABLE1))
def test_zero_wait_matches_paper_table1_exactly(p):
    ef, ed, _ = values(1, 1, f"geometric:p={p}", "zero-wait")
    closed_form = (4 - p) / (2 * p) - 0.5
    assert ef == pytest.approx(PAPER_TABLE1[p][0], abs=1e-9)
    assert ed == pytest.approx(closed_form, abs=1e-9)


@pytest.mark.parametrize("p", sorted(PAPER_TABLE1))
def test_meas_within_0p2_percent_of_paper_table1(p):
    ef, _, _ = values(1, 1, f"geometric:p={p}", "meas")
    assert ef == pytest.approx(PAPER_TABLE1[p][1], rel=2e-3)


def test_meas_beta_and_first_wait_match_paper_for_p_0p1():
    _, _, pol = values(1, 1, "geometric:p=0.1", "meas")
    assert pol.beta == pytest.approx(8.711, abs=5e-4)
    assert pol(np.array([1]))[0] == 7
    # "G_k > 0 for all y <= 8" (the paper's Fig. 2) holds for the continuous wait β - y; floored,
    # the table is positive up to y = 7 and zero from y = 8 on
    assert 8 < pol.beta < 9
    np.testing.assert_array_equal(pol(np.arange(0, 11)), [8, 7, 6, 5, 4, 3, 2, 1, 0, 0, 0])


def test_meas_beta_is_the_root_of_o():
    pmf = Geometric(p=0.2).pmf()
    beta = meas_beta(pmf)
    y = pmf.support.astype(float)

    def o(b):
        s = np.maximum(y, b)
        return pmf.prob @ s**2 - 2 * b * (pmf.prob @ s)

    assert abs(o(beta)) < 1e-9
    assert o(beta - 0.01) > 0 > o(beta + 0.01)


def test_default_max_wait_does_not_bind_on_paper_cases():
    for p in PAPER_TABLE1:
        for policy in ("meas", "optimal"):
            ef200, _, pol = values(1, 1, f"geometric:p={p}", policy, max_wait=200)
            ef400, _, _ = values(1, 1, f"geometric:p={p}", policy, max_wait=400)
            assert pol.waits.max() < 200
            assert ef200 == pytest.approx(ef400, rel=1e-12)


CASES = [
    (a, ch)
    for a in (0.5, 0.7, 0.9, 1.0, -1.0, 1.05)
    for ch in (
        "geometric:p=0.05",
        "geometric:p=0.2",
        "geometric:p=0.8",
        "poisson:mean=4",
        "negbin:r=2,p=0.3",
        "uniform:low=1,high=9",
        "pmf:1=0.9,20=0.1",
    )
]


@pytest.mark.parametrize(("A", "channel"), CASES)
def test_optimal_never_worse_than_meas_or_zero_wait(A, channel):
    opt, _, _ = values(A, 1, channel, "optimal")
    for other in ("meas", "zero-wait", "constant:g=3", "threshold:beta=6.5"):
        ef, _, _ = values(A, 1, channel, other)
        assert opt <= ef * (1 + 1e-12)


def test_meas_loses_to_zero_wait_for_some_stable_A_but_optimal_never_does():
    # docs/theory.md §MEAS: MEAS targets E[Δ]; with A < 1 waiting costs less than it gains, and MEAS can lose
    found = False
    for a, p in itertools.product((0.3, 0.5, 0.7), (0.05, 0.1, 0.3, 0.5)):
        meas, _, _ = values(a, 1, f"geometric:p={p}", "meas")
        zw, _, _ = values(a, 1, f"geometric:p={p}", "zero-wait")
        opt, _, _ = values(a, 1, f"geometric:p={p}", "optimal")
        found |= meas > zw
        assert opt <= min(meas, zw) * (1 + 1e-12)
    assert found


small_pmfs = st.lists(
    st.tuples(st.integers(1, 6), st.floats(0.05, 1.0)), min_size=1, max_size=3, unique_by=lambda t: t[0]
)


@settings(max_examples=60, deadline=None)
@given(
    pmf=small_pmfs,
    a=st.floats(-1.3, 1.3),
    max_wait=st.integers(0, 3),
)
def test_optimal_equals_brute_force_enumeration(pmf, a, max_wait):
    support = [y for y, _ in pmf]
    total = sum(w for _, w in pmf)
    prob = [w / total for _, w in pmf]
    ch = Explicit(values=tuple(support), weights=tuple(prob))
    system = System.build(A=a, sigma=1.0, K=0)
    terms = renewal(system, ch, max_wait)
    best = math.inf
    for choice in itertools.product(range(max_wait + 1), repeat=len(support)):
        waits = np.zeros(max(support) + 1, dtype=np.int64)
        waits[support] = choice
        best = min(best, ef_delta(terms, waits))
    opt = optimal(terms)
    assert ef_delta(terms, opt.waits) == pytest.approx(best, rel=1e-10)


@settings(max_examples=30, deadline=None)
@given(pmf=small_pmfs, max_wait=st.integers(0, 3), data=st.data())
def test_renewal_formula_matches_the_papers_double_sum(pmf, max_wait, data):
    support = [y for y, _ in pmf]
    total = sum(w for _, w in pmf)
    prob = [w / total for _, w in pmf]
    A = np.array(data.draw(st.lists(st.floats(-1.2, 1.2), min_size=4, max_size=4))).reshape(2, 2)
    L = np.array(data.draw(st.lists(st.floats(-1, 1), min_size=4, max_size=4))).reshape(2, 2)
    Sigma = L @ L.T  # any PSD, possibly singular
    waits = {y: data.draw(st.integers(0, max_wait)) for y in support}
    ch = Explicit(values=tuple(support), weights=tuple(prob))
    table = np.zeros(max(support) + 1, dtype=np.int64)
    for y, g in waits.items():
        table[y] = g
    terms = renewal(System.build(A=A, sigma=Sigma, K=0), ch, max_wait)
    expected = ef_delta_brute(A, Sigma, support, prob, waits)
    assert ef_delta(terms, table) == pytest.approx(expected, rel=1e-9, abs=1e-12)


def test_f_table_matches_matrix_power_formula():
    rng = np.random.default_rng(3)
    A = rng.normal(size=(3, 3)) * 0.5
    L = rng.normal(size=(3, 3))
    Sigma = L @ L.T
    f = f_table(A, Sigma, 25)
    assert f[0] == 0.0
    for j in (1, 2, 7, 25):
        assert f[j] == pytest.approx(f_by_powers(A, Sigma, j), rel=1e-12)
    # the scaled table is f(Δ) / r^Δ
    fs = f_table(A, Sigma, 25, scale=1.7)
    np.testing.assert_allclose(fs * 1.7 ** np.arange(26), f, rtol=1e-12)


@pytest.mark.parametrize("policy", ["zero-wait", "meas", "optimal", "constant:g=2"])
@pytest.mark.parametrize("channel", ["geometric:p=0.3", "uniform:low=2,high=7", "negbin:r=3,p=0.5"])
def test_orthogonal_A_corollary_ef_is_trace_sigma_times_e_delta(policy, channel):
    theta = 0.7
    rot = [[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]]
    Sigma = [[2.0, 0.3], [0.3, 0.5]]
    ef, ed, _ = values(rot, Sigma, channel, policy)
    assert ef == pytest.approx(2.5 * ed, rel=1e-10)


@pytest.mark.parametrize("p", [0.2, 0.5, 0.8])
def test_finiteness_on_both_sides_of_the_geometric_boundary(p):
    rho_crit = 1 / math.sqrt(1 - p)  # (1-p) ρ² = 1
    below, _, _ = values(rho_crit * 0.995, 1, f"geometric:p={p}", "zero-wait")
    above, _, _ = values(rho_crit * 1.005, 1, f"geometric:p={p}", "zero-wait")
    at_2x, _, _ = values(rho_crit * 2, 1, f"geometric:p={p}", "optimal")
    assert math.isfinite(below) and below > 0
    assert above == math.inf and at_2x == math.inf


def test_paper_closing_remark_is_wrong_A_1p05_p_0p8_is_finite():
    ef, _, _ = values(1.05, 1, "geometric:p=0.8", "zero-wait")
    # independent check: truncate the double sum by hand (geometric tail beyond 60 is < 1e-40)
    support = list(range(1, 60))
    prob = [0.8 * 0.2 ** (y - 1) for y in support]
    expected = ef_delta_brute(1.05, 1, support, prob, {y: 0 for y in support})
    assert ef == pytest.approx(expected, rel=1e-10)


def test_mode_not_excited_by_the_noise_does_not_make_J_infinite():
    # A = diag(3, 0.5) with noise only on the stable mode: f is bounded, J finite on any channel
    ef, _, _ = values([[3, 0], [0, 0.5]], [[0, 0], [0, 1]], "geometric:p=0.1", "zero-wait")
    assert math.isfinite(ef)
    # and the same noise on the unstable mode makes it infinite
    inf, _, _ = values([[3, 0], [0, 0.5]], [[1, 0], [0, 0]], "geometric:p=0.1", "zero-wait")
    assert inf == math.inf


@pytest.mark.parametrize(
    "channel", [Geometric(p=0.3), Poisson(mean_slots=3.5), NegBin(r=2.5, p=0.4), Uniform(low=2, high=5)]
)
def test_channel_pmf_moments_and_sampler_agree(channel):
    pmf = channel.pmf()
    assert pmf.prob.sum() == pytest.approx(1.0, abs=1e-12)
    assert pmf.support.min() >= 1
    rng = np.random.default_rng(0)
    draws = channel.sample(rng, 200_000)
    assert draws.min() >= 1
    assert draws.mean() == pytest.approx(pmf.mean, rel=0.01)
    assert (draws.astype(float) ** 2).mean() == pytest.approx(pmf.second_moment, rel=0.02)


def test_channel_means_have_their_closed_forms():
    assert Geometric(p=0.25).pmf().mean == pytest.approx(4.0, abs=1e-12)
    assert Poisson(mean_slots=3.5).pmf().mean == pytest.approx(3.5, abs=1e-12)
    assert NegBin(r=2.5, p=0.4).pmf().mean == pytest.approx(1 + 2.5 * 0.6 / 0.4, abs=1e-12)
    assert Uniform(low=2, high=5).pmf().mean == pytest.approx(3.5)


def test_optimal_for_p_0p01_is_fast_enough_to_vectorise():
    # correctness on the large support the performance target names (thousands of points)
    ef, _, pol = values(1, 1, "geometric:p=0.01", "optimal")
    meas, _, _ = values(1, 1, "geometric:p=0.01", "meas")
    assert pol.waits.size > 3000
    assert ef < meas < 199


def test_the_optimum_does_not_depend_on_how_its_argmin_is_split(monkeypatch: pytest.MonkeyPatch) -> None:
    """The (y, G) search runs in row blocks so that memory is bounded for any M: one row at a time
    and one block for everything give the same table."""
    import aoi_trace.policies as policies

    cfg = RunConfig.build({"A": 1.0, "channel": "geometric:p=0.05", "policy": "zero-wait", "max_wait": 300})
    whole = policies.optimal(cfg.terms).waits
    monkeypatch.setattr(policies, "_ARGMIN_ELEMENTS", 1)  # one row of y per step
    np.testing.assert_array_equal(policies.optimal(cfg.terms).waits, whole)
    assert whole.max() > 0  # the optimum waits somewhere, so the comparison means something


@pytest.mark.parametrize("value", [float("inf"), 2**63 - 1, 1e308, True, 0.5, -1, 100_001])
def test_max_wait_out_of_range_is_a_config_error(value: object) -> None:
    with pytest.raises(ConfigError, match="max_wait must be an integer"):
        RunConfig.build({"max_wait": value})


@pytest.mark.parametrize(
    "spec",
    [
        "deterministic:y=200001",
        "uniform:low=1,high=1000000000",
        "pmf:1=0.5,300000=0.5",
        "deterministic:y=9223372036854775807",
    ],
)
def test_a_bounded_support_past_the_longest_evaluated_time_is_one_sentence(spec: str) -> None:
    """Without the bound these built tables of 10^9 points (a MemoryError) or ran for ever."""
    with pytest.raises(ConfigError, match="is longer than the longest this toolkit evaluates exactly"):
        RunConfig.build({"channel": spec})


def test_the_longest_evaluated_time_itself_is_evaluated() -> None:
    from aoi_trace.channels import MAX_SUPPORT

    cfg = RunConfig.build({"A": 0.9, "channel": f"deterministic:y={MAX_SUPPORT}", "policy": "zero-wait"})
    # zero-wait on Y = y: Δ runs y .. 2y-1 in every cycle, so E[f(Δ)] is the mean of f over them
    f = f_table(cfg.system.A, cfg.system.Sigma, 2 * MAX_SUPPORT)
    assert ef_delta(cfg.terms, cfg.policy.waits) == pytest.approx(
        float(np.mean(f[MAX_SUPPORT : 2 * MAX_SUPPORT])), rel=1e-9
    )


def test_f_table_overflows_to_inf_never_raises() -> None:
    """A logged A of 1e308 (a hostile log) squared is past the double range: inf, not OverflowError or nan."""
    for A in (np.array([[1e308]]), np.diag([1e308, 0.5])):
        f = f_table(A, np.eye(A.shape[0]), 5)
        assert f[0] == 0 and f[1] == A.shape[0] and np.all(np.isposinf(f[2:]))
