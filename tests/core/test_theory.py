"""The exact theory: Table 1, MEAS, the optimum, the corollary and finiteness (docs/theory.md)."""

from __future__ import annotations

import itertools
import json
import math
from typing import Any

import numpy as np
import pytest
from conftest import ef_delta_brute, f_by_powers
from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st
from logs import one_sentence

from aoi_trace.channels import Explicit, Geometric, NegBin, Poisson, Uniform, parse_channel
from aoi_trace.commands.cli import main
from aoi_trace.config import RunConfig
from aoi_trace.errors import ConfigError
from aoi_trace.model import System, excited_spectral_radius, f_table
from aoi_trace.policies import meas_beta, optimal, parse_policy
from aoi_trace.simulator import simulate
from aoi_trace.theory import _correlate_valid, e_delta, ef_delta, renewal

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


# --------------------------------------------------------------------------- theory
@st.composite
def systems(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray, str]:
    """(A, Σ, kind): upper-triangular A, so its eigenvalues are its diagonal; Σ of any rank."""
    d = draw(st.integers(1, 3))
    kind = draw(st.sampled_from(["stable", "marginal", "unstable"]))
    top = {"stable": draw(st.floats(0.0, 0.97)), "marginal": 1.0, "unstable": draw(st.floats(1.02, 1.7))}[kind]
    eig = [top * draw(st.sampled_from([1.0, -1.0]))] + [top * draw(st.floats(-1.0, 1.0)) for _ in range(d - 1)]
    order = draw(st.permutations(range(d)))
    A = np.diag([eig[i] for i in order])
    if draw(st.booleans()):
        for i in range(d):
            for j in range(i + 1, d):
                A[i, j] = draw(st.floats(-0.5, 0.5))
    rank = draw(st.integers(0, d))
    if draw(st.booleans()):  # noise on some coordinates only
        axes = draw(st.permutations(range(d)))[:rank]
        Sigma = np.diag([1.0 if i in axes else 0.0 for i in range(d)])
    else:
        L = np.array([[draw(st.floats(-1.0, 1.0)) for _ in range(rank)] for _ in range(d)]).reshape(d, rank)
        Sigma = L @ L.T
    return A, Sigma, kind


@st.composite
def channels(draw: st.DrawFn) -> tuple[str, float | None]:
    """(spec, p) with p the parameter of the finiteness condition (geometric, negbin), else None."""
    kind = draw(st.sampled_from(["geometric", "poisson", "negbin", "uniform", "pmf"]))
    if kind == "geometric":
        p = draw(st.floats(0.05, 1.0))
        return f"geometric:p={p!r}", p
    if kind == "negbin":
        p = draw(st.floats(0.15, 1.0))
        return f"negbin:r={draw(st.floats(0.3, 4.0))!r},p={p!r}", p
    if kind == "poisson":
        return f"poisson:mean={draw(st.floats(1.0, 12.0))!r}", None
    if kind == "uniform":
        low = draw(st.integers(1, 4))
        return f"uniform:low={low},high={low + draw(st.integers(0, 15))}", None
    values = draw(st.lists(st.integers(1, 20), min_size=1, max_size=5, unique=True))
    counts = [draw(st.integers(1, 9)) for _ in values]
    weights = [c / sum(counts) for c in counts]
    weights[-1] = 1.0 - math.fsum(weights[:-1])
    return "pmf:" + ",".join(f"{v}={w!r}" for v, w in zip(values, weights, strict=True)), None


@st.composite
def policies(draw: st.DrawFn, max_wait: int) -> str:
    kind = draw(st.sampled_from(["zero-wait", "meas", "optimal", "constant", "threshold"]))
    if kind == "constant":
        return f"constant:g={draw(st.integers(0, max_wait))}"
    if kind == "threshold":
        return f"threshold:beta={draw(st.floats(0.0, 30.0))!r}"
    return kind


def _theory_json(argv: list[str]) -> dict[str, Any]:
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main([*argv, "--json"]) == 0
    return json.loads(buf.getvalue())


def geometric_zero_wait(a: float, p: float) -> float:
    """E[f(Δ)], scalar A = a, Σ = 1, geometric(p), zero-wait, in closed form.

    f(j) = (r^j - 1)/(r - 1) with r = a²; F(m) = ((r^m - 1)/(r - 1) - m)/(r - 1); with
    φ = E[r^Y] = p r / (1 - (1-p) r): E[f(Δ)] = p (E[F(Y + Y')] - E[F(Y)]) (Theorem 1, G = 0).
    """
    r = a * a
    phi = p * r / (1.0 - (1.0 - p) * r)
    EF2 = ((phi * phi - 1.0) / (r - 1.0) - 2.0 / p) / (r - 1.0)
    EF1 = ((phi - 1.0) / (r - 1.0) - 1.0 / p) / (r - 1.0)
    return p * (EF2 - EF1)


SIM_CASES = {
    "stable-2d-singular-optimal": {
        "A": "[[0.9, 0.2], [0.0, 0.5]]", "sigma": "[[1, 0], [0, 0]]", "channel": "geometric:p=0.3",
        "policy": "optimal", "max_wait": 20,
    },
    "marginal-uniform-meas": {"A": 1.0, "channel": "uniform:low=1,high=6", "policy": "meas"},
    "unstable-geometric-zero-wait": {"A": 1.05, "channel": "geometric:p=0.8", "policy": "zero-wait"},
    "unexcited-unstable-mode-negbin": {
        "A": "[[1.5, 0, 0], [0, 0.8, 0.3], [0, 0, 0.6]]", "sigma": "[[0, 0, 0], [0, 1, 0], [0, 0, 1]]",
        "channel": "negbin:r=2,p=0.4", "policy": "threshold:beta=5",
    },
    "unstable-poisson-constant": {"A": 1.2, "channel": "poisson:mean=3", "policy": "constant:g=2"},
}  # fmt: skip


@settings(max_examples=200, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(system=systems(), channel=channels(), data=st.data())
def test_theory_is_finite_exactly_when_design_says(
    system: tuple[np.ndarray, np.ndarray, str], channel: tuple[str, float | None], data: st.DataObject
) -> None:
    A, Sigma, kind = system
    spec, p = channel
    rho = excited_spectral_radius(A, Sigma)
    finite = p is None or (1.0 - p) * max(1.0, rho * rho) < 1.0  # docs/theory.md §Finiteness: bounded, Poisson always
    if p is not None:
        assume(abs((1.0 - p) * rho * rho - 1.0) > 1e-3)  # the near-boundary cases: their own tests below
    max_wait = data.draw(st.integers(0, 40))
    policy = data.draw(policies(max_wait))
    event(f"{kind} A, {spec.split(':')[0]}, {'finite' if finite else 'infinite'}")
    values = {"A": json.dumps(A.tolist()), "sigma": json.dumps(Sigma.tolist()), "channel": spec}
    cfg = RunConfig.build({**values, "policy": policy, "max_wait": max_wait})
    ef = ef_delta(cfg.terms, cfg.policy.waits)
    assert cfg.terms.finite == finite and math.isfinite(ef) == finite
    ed = e_delta(cfg.channel.pmf(), cfg.policy.waits)
    assert math.isfinite(ed) and ed >= 1.0  # Δ >= Y >= 1 at departures, and grows between
    if finite:
        assert ef >= -1e-12 * max(1.0, abs(ef))
        zero = ef_delta(cfg.terms, np.zeros_like(cfg.policy.waits))
        if policy == "optimal":  # the exact optimum never loses to zero-wait (docs/theory.md §The exact optimum)
            assert ef <= zero * (1 + 1e-9) + 1e-12
        pmf = cfg.channel.pmf()
        if spec.startswith(("uniform", "pmf")):  # small supports: the paper's double sum, by matrix powers
            waits = {int(y): int(cfg.policy(np.array([y]))[0]) for y in pmf.support}
            brute = ef_delta_brute(A, Sigma, pmf.support.tolist(), pmf.prob.tolist(), waits)
            assert ef == pytest.approx(brute, rel=1e-9, abs=1e-12)
    # the command prints the same, and never a traceback
    argv = ["theory", "--A", values["A"], "--sigma", values["sigma"], "--channel", spec]
    report = _theory_json([*argv, "--policy", policy, "--max-wait", str(max_wait)])
    assert report["finite"] == finite
    assert (report["ef_delta"] is None) == (not finite)
    if finite:
        assert report["ef_delta"] == pytest.approx(ef, rel=1e-12)


@pytest.mark.parametrize("gap", [1e-1, 1e-2, 1e-3, 3e-4])
def test_near_the_boundary_the_theory_matches_the_closed_form(gap: float) -> None:
    """(1-p)ρ² = 1 - gap: the support grows like 1/gap; at 3e-4 it is 115,000 points (the FFT path)."""
    p = 0.2
    a = math.sqrt((1.0 - gap) / (1.0 - p))
    cfg = RunConfig.build({"A": a, "K": 0, "channel": f"geometric:p={p}", "policy": "zero-wait"})
    assert cfg.terms.finite
    assert ef_delta(cfg.terms, cfg.policy.waits) == pytest.approx(geometric_zero_wait(a, p), rel=1e-9)


def test_past_the_supported_length_a_clear_config_error() -> None:
    """(1-p)ρ² = 1 - 1e-4: 345,000 support points, past MAX_SUPPORT (channels.py): one sentence."""
    a = math.sqrt((1.0 - 1e-4) / 0.8)
    with pytest.raises(ConfigError, match="too close to the finiteness boundary"):
        RunConfig.build({"A": a, "channel": "geometric:p=0.2"})
    # on the other side of the boundary, infinite, at once
    cfg = RunConfig.build({"A": math.sqrt(1.0001 / 0.8), "channel": "geometric:p=0.2"})
    assert not cfg.terms.finite and ef_delta(cfg.terms, cfg.policy.waits) == math.inf


def test_fft_correlation_matches_the_direct_one() -> None:
    rng = np.random.default_rng(3)
    F = np.cumsum(rng.random(60_000)) ** 2  # grows like the F tables
    w = rng.random(20_000) * np.exp(-np.arange(20_000) / 3_000.0)
    direct = np.correlate(F, w, mode="valid")
    from scipy.signal import fftconvolve

    assert np.allclose(fftconvolve(F, w[::-1], mode="valid"), direct, rtol=1e-11, atol=0)
    assert np.array_equal(_correlate_valid(F[:500], w[:50]), np.correlate(F[:500], w[:50], mode="valid"))


def test_strongly_unstable_plants_over_bounded_channels_have_a_value(capsys: pytest.CaptureFixture[str]) -> None:
    """ρ = 10: r^M leaves double range for M = 200, yet zero-wait and the optimum wait little."""
    for policy in ("zero-wait", "optimal"):
        report = _theory_json(["theory", "--A", "10", "--channel", "deterministic:y=1", "--policy", policy])
        assert report["ef_delta"] == pytest.approx(1.0)  # Δ = 1 at every slot: f(1) = tr Σ
    assert main(["theory", "--A", "10", "--channel", "deterministic:y=1", "--policy", "constant:g=200"]) == 2
    one_sentence(capsys.readouterr().err)


@pytest.mark.parametrize("case", list(SIM_CASES))
def test_theory_agrees_with_long_simulations(case: str) -> None:
    """400,000 slots: the time average of ||x - x̂||² within 5 batch-means standard errors of E[f(Δ)]."""
    cfg = RunConfig.build(SIM_CASES[case])
    theory = ef_delta(cfg.terms, cfg.policy.waits)
    assert math.isfinite(theory)
    sq = np.concatenate(
        [np.sum((b.x - b.x_hat) ** 2, axis=1) for b in simulate(cfg, slots=400_000, seed=2019, record_noise=False)]
    )
    batches = sq[: sq.size // 50 * 50].reshape(50, -1).mean(axis=1)
    se = batches.std(ddof=1) / math.sqrt(batches.size)
    assert abs(sq.mean() - theory) < 5 * se, (sq.mean(), theory, se)
    assert se < 0.05 * theory  # the comparison has teeth


def test_singular_sigma_decides_finiteness_by_the_excited_modes() -> None:
    """(1-p) ρ(A)² = 1.52 > 1 for A = diag(1.3, 0.2), p = 0.1; what the noise excites decides."""
    A2 = "[[1.3, 0], [0, 0.2]]"
    none = _theory_json(["theory", "--A", "1.3", "--sigma", "0", "--channel", "geometric:p=0.1"])
    assert none["finite"] and none["ef_delta"] == 0.0  # no noise, no error
    stable = _theory_json(["theory", "--A", A2, "--sigma", "[[0, 0], [0, 1]]", "--channel", "geometric:p=0.1"])
    scalar = _theory_json(["theory", "--A", "0.2", "--channel", "geometric:p=0.1"])
    assert stable["finite"] and stable["rho_excited"] == pytest.approx(0.2)
    assert stable["ef_delta"] == pytest.approx(scalar["ef_delta"], rel=1e-12)  # only the 0.2 mode is excited
    both = _theory_json(["theory", "--A", A2, "--sigma", "[[1, 1], [1, 1]]", "--channel", "geometric:p=0.1"])
    assert not both["finite"] and both["ef_delta"] is None
