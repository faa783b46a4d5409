"""The pair law (issue 12): Theorem 1 and the optimum under the law of consecutive delays.

The oracles: the renewal double sum over (Y_{k-1}, Y_k) with f by matrix powers, on pair laws the
tests build themselves (a Markov chain's ``Σ π_s p_s(y) T[s,s'] p_{s'}(y')`` by einsum, a trace's
cyclic pairs counted in a Python loop); brute force over every wait table; the per-slot AoI of a
simulated run summed cycle by cycle; and, for i.i.d. channels, the closed forms and the paper's
double sum, which the pair-law code must still meet to 1e-12.
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from aoi_trace.channels import Explicit, Markov, PairLaw, Trace, parse_channel, stationary_law
from aoi_trace.config import RunConfig
from aoi_trace.errors import ConfigError
from aoi_trace.model import System, f_table
from aoi_trace.policies import optimal, parse_policy, table_spec
from aoi_trace.simulator import simulate
from aoi_trace.theory import e_delta, ef_delta, renewal

ROOT = Path(__file__).resolve().parents[2]
WIFI = ROOT / "sample_logs" / "wifi_delays.txt"


# --------------------------------------------------------------------------- independent oracles
def markov_pairs(T: np.ndarray, states: list[dict[int, float]]) -> tuple[list[int], np.ndarray]:
    """Σ_{s,s'} π_s p_s(y) T[s,s'] p_{s'}(y') on the union support, π solved here by eigenvectors."""
    support = sorted({y for s in states for y in s})
    p = np.array([[s.get(y, 0.0) for y in support] for s in states])  # (S, n)
    w, v = np.linalg.eig(T.T)
    pi = np.real(v[:, np.argmin(np.abs(w - 1.0))])
    pi = pi / pi.sum()
    return support, np.einsum("s,sy,st,tz->yz", pi, p, T, p)


def trace_pairs(delays: list[int]) -> tuple[list[int], np.ndarray]:
    """The n cyclic pairs (d[k-1 mod n], d[k]) counted one by one, each of mass 1/n."""
    support = sorted(set(delays))
    index = {y: i for i, y in enumerate(support)}
    P = np.zeros((len(support), len(support)))
    for k in range(len(delays)):
        P[index[delays[k - 1]], index[delays[k]]] += 1.0 / len(delays)
    return support, P


def f_powers(A, Sigma, top: int) -> list[float]:
    """f(j) = Σ_{i<j} tr(A^iᵀ A^i Σ) for j = 0 .. top - 1, by explicit matrix powers (conftest's, incrementally)."""
    A, Sigma = np.atleast_2d(np.asarray(A, float)), np.atleast_2d(np.asarray(Sigma, float))
    out, total, Ai = [], 0.0, np.eye(A.shape[0])
    for _ in range(top):
        out.append(total)
        total += float(np.trace(Ai.T @ Ai @ Sigma))
        Ai = A @ Ai
    return out


def ratio_brute(
    A, Sigma, support: list[int], P: np.ndarray, waits: dict[int, int], f: list[float] | None = None
) -> float:
    """Σ P(y,y') Σ_{j=y}^{y+g+y'-1} f(j) / Σ P(y,y') (g + y'), f by explicit matrix powers."""
    top = 2 * max(support) + max(waits.values()) + 1
    f = f if f is not None else f_powers(A, Sigma, top)
    num = den = 0.0
    for (i, y), (j, y2) in itertools.product(enumerate(support), repeat=2):
        g = waits[y]
        num += P[i, j] * sum(f[y : y + g + y2])
        den += P[i, j] * (g + y2)
    return num / den


def e_delta_brute(support: list[int], P: np.ndarray, waits: dict[int, int]) -> float:
    """E[Δ]: the same ratio with f(j) = j."""
    num = den = 0.0
    for (i, y), (j, y2) in itertools.product(enumerate(support), repeat=2):
        g = waits[y]
        num += P[i, j] * sum(range(y, y + g + y2))
        den += P[i, j] * (g + y2)
    return num / den


def table(waits: dict[int, int]) -> np.ndarray:
    out = np.zeros(max(waits) + 1, dtype=np.int64)
    for y, g in waits.items():
        out[y] = g
    return out


def markov(T, states: list[dict[int, float]]) -> Markov:
    chans = [Explicit(values=tuple(s), weights=tuple(s.values())) for s in states]
    return Markov(path="test", transition=np.asarray(T, float), states=tuple(chans))


small_state = st.dictionaries(st.integers(1, 5), st.floats(0.05, 1.0), min_size=1, max_size=3).map(
    lambda d: {y: w / sum(d.values()) for y, w in d.items()}
)


@st.composite
def chains(draw: st.DrawFn) -> tuple[np.ndarray, list[dict[int, float]]]:
    size = draw(st.integers(1, 3))
    rows = [draw(st.lists(st.floats(0.05, 1.0), min_size=size, max_size=size)) for _ in range(size)]
    T = np.array(rows)
    return T / T.sum(axis=1, keepdims=True), [draw(small_state) for _ in range(size)]


# --------------------------------------------------------------------------- i.i.d.: nothing changes
IID_CASES = [
    (a, ch, pol)
    for a in (0.7, 1.0, -1.0, 1.05, [[1.1, 0.3], [0.0, 0.6]])
    for ch in ("geometric:p=0.3", "poisson:mean=3", "uniform:low=1,high=6", "pmf:1=0.9,12=0.1", "deterministic:y=4")
    for pol in ("zero-wait", "meas", "optimal", "constant:g=2")
]


@pytest.mark.parametrize(("A", "channel", "policy"), IID_CASES)
def test_iid_channels_give_the_papers_double_sum_and_closed_form_to_1e_12(A, channel, policy):
    """The i.i.d. results of the pair-law code against routes that know nothing of it: the paper's
    (ExpfDelta) double sum with f by matrix powers, and E[Δ] = E[(Y+G)²]/(2E[Y+G]) + E[Y] - 1/2."""
    system = System.build(A=A, sigma=1.0, K=0)
    ch = parse_channel(channel)
    assert ch.pair_law().kind == "i.i.d." and ch.pair_law().is_product
    terms = renewal(system, ch, 20)
    pol = parse_policy(policy, terms, ch.pmf())
    support, prob = terms.pmf.support, terms.pmf.prob
    g_of = pol(support)
    top = 2 * int(support[-1]) + int(g_of.max()) + 1
    A2 = np.atleast_2d(np.asarray(A, float))
    F = np.concatenate(([0.0], np.cumsum(f_powers(A2, np.eye(A2.shape[0]), top))))
    # the paper's (ExpfDelta): Σ_y Σ_y' p(y) p(y') [F(y + g(y) + y') - F(y)] / (E[g(Y)] + E[Y])
    num = prob @ (F[(support + g_of)[:, None] + support[None, :]] @ prob - F[support])
    expected = num / (prob @ g_of + prob @ support)
    assert ef_delta(terms, pol.waits) == pytest.approx(expected, rel=1e-12)
    y = ch.pmf().support.astype(float)
    g = pol(ch.pmf().support).astype(float)
    p = ch.pmf().prob
    closed = (p @ (y + g) ** 2) / (2 * (p @ (y + g))) + p @ y - 0.5
    assert e_delta(ch.pair_law(), pol.waits) == pytest.approx(closed, rel=1e-12)
    assert e_delta(ch.pmf(), pol.waits) == pytest.approx(closed, rel=1e-12)


@settings(max_examples=40, deadline=None)
@given(state=small_state, rows=st.integers(1, 3), a=st.floats(-1.3, 1.3), max_wait=st.integers(0, 3), data=st.data())
def test_a_markov_channel_with_equal_rows_gives_the_iid_figures(state, rows, a, max_wait, data):
    """Equal rows: the next state does not depend on the last, so the delays are i.i.d. with the mixture pmf."""
    states = [state] + [data.draw(small_state) for _ in range(rows - 1)]
    row = np.array(data.draw(st.lists(st.floats(0.05, 1.0), min_size=rows, max_size=rows)))
    row /= row.sum()
    ch = markov(np.tile(row, (rows, 1)), states)
    mixture: dict[int, float] = {}
    for w, s in zip(row, states, strict=True):
        for y, p in s.items():
            mixture[y] = mixture.get(y, 0.0) + w * p
    iid = Explicit(values=tuple(mixture), weights=tuple(v / sum(mixture.values()) for v in mixture.values()))
    system = System.build(A=a, sigma=1.0, K=0)
    t_m, t_i = renewal(system, ch, max_wait), renewal(system, iid, max_wait)
    assert ch.pair_law().kind.startswith("pair (Markov")
    for policy in ("zero-wait", "meas", "optimal", f"constant:g={max_wait}"):
        p_m, p_i = parse_policy(policy, t_m, ch.pmf()), parse_policy(policy, t_i, iid.pmf())
        assert ef_delta(t_m, p_m.waits) == pytest.approx(ef_delta(t_i, p_i.waits), rel=1e-12)
        assert e_delta(ch.pair_law(), p_i.waits) == pytest.approx(e_delta(iid.pmf(), p_i.waits), rel=1e-12)
        if policy != "optimal":  # the optimum's table may differ where two waits tie
            np.testing.assert_array_equal(p_m.waits[1 : max(mixture) + 1], p_i.waits[1 : max(mixture) + 1])


# --------------------------------------------------------------------------- the pair law itself
@settings(max_examples=40, deadline=None)
@given(chain=chains())
def test_markov_pair_law_is_the_chains_joint_law(chain):
    T, states = chain
    ch = markov(T, states)
    support, P = markov_pairs(T, states)
    law = ch.pair_law()
    keep = [i for i, y in enumerate(support) if y in set(law.marginal.support.tolist())]
    np.testing.assert_allclose(law.joint(), P[np.ix_(keep, keep)], atol=1e-14)
    np.testing.assert_allclose(law.marginal.prob, P.sum(axis=1)[keep], atol=1e-14)
    np.testing.assert_allclose(ch.stationary @ T, ch.stationary, atol=1e-14)


@settings(max_examples=40, deadline=None)
@given(delays=st.lists(st.integers(1, 9), min_size=1, max_size=40))
def test_trace_pair_law_is_the_law_of_its_cyclic_pairs(delays):
    ch = Trace(path="test", delays=np.array(delays))
    support, P = trace_pairs(delays)
    law = ch.pair_law()
    assert law.kind == "pair (cyclic trace)"
    np.testing.assert_array_equal(law.marginal.support, support)
    np.testing.assert_allclose(law.joint(), P, atol=1e-15)


# --------------------------------------------------------------------------- Theorem 1 and the optimum
@settings(max_examples=60, deadline=None)
@given(chain=chains(), a=st.floats(-1.3, 1.3), max_wait=st.integers(0, 3))
def test_markov_optimum_equals_brute_force_over_every_wait_table(chain, a, max_wait):
    """Brute force: every table g on the support, each evaluated by the independent double sum."""
    T, states = chain
    ch = markov(T, states)
    support, P = markov_pairs(T, states)
    terms = renewal(System.build(A=a, sigma=1.0, K=0), ch, max_wait)
    f = f_powers(a, 1.0, 2 * max(support) + max_wait + 1)
    best = math.inf
    for choice in itertools.product(range(max_wait + 1), repeat=len(support)):
        waits = dict(zip(support, choice, strict=True))
        value = ratio_brute(a, 1.0, support, P, waits, f)
        assert ef_delta(terms, table(waits)) == pytest.approx(value, rel=1e-10)
        assert e_delta(ch.pair_law(), table(waits)) == pytest.approx(e_delta_brute(support, P, waits), rel=1e-12)
        best = min(best, value)
    assert ef_delta(terms, optimal(terms).waits) == pytest.approx(best, rel=1e-10)


@settings(max_examples=40, deadline=None)
@given(delays=st.lists(st.integers(1, 5), min_size=2, max_size=30), max_wait=st.integers(0, 3), data=st.data())
def test_trace_optimum_equals_brute_force_over_every_wait_table(delays, max_wait, data):
    A = np.array(data.draw(st.lists(st.floats(-1.2, 1.2), min_size=4, max_size=4))).reshape(2, 2)
    L = np.array(data.draw(st.lists(st.floats(-1, 1), min_size=4, max_size=4))).reshape(2, 2)
    Sigma = L @ L.T
    ch = Trace(path="test", delays=np.array(delays))
    support, P = trace_pairs(delays)
    terms = renewal(System.build(A=A, sigma=Sigma, K=0), ch, max_wait)
    f = f_powers(A, Sigma, 2 * max(support) + max_wait + 1)
    values = {}
    for choice in itertools.product(range(max_wait + 1), repeat=len(support)):
        waits = dict(zip(support, choice, strict=True))
        values[choice] = ratio_brute(A, Sigma, support, P, waits, f)
        assert ef_delta(terms, table(waits)) == pytest.approx(values[choice], rel=1e-9, abs=1e-12)
    assert ef_delta(terms, optimal(terms).waits) == pytest.approx(min(values.values()), rel=1e-9, abs=1e-12)


def cycle_sums(cfg: RunConfig, slots: int) -> tuple[np.ndarray, np.ndarray]:
    """ζ_k = Σ f(Δ) over cycle k (slots D_{k-1} .. D_k - 1) and L_k = D_k - D_{k-1}, from a simulated run."""
    blocks = list(simulate(cfg, slots=slots, seed=3, record_noise=False))
    aoi = np.concatenate([b.aoi for b in blocks])
    departed = np.concatenate([[0]] + [b.departures.slot for b in blocks])
    f = f_table(cfg.system.A, cfg.system.Sigma, int(aoi.max()))
    cum = np.concatenate(([0.0], np.cumsum(f[aoi])))
    return cum[departed[1:]] - cum[departed[:-1]], np.diff(departed)


@pytest.mark.parametrize("policy", ["zero-wait", "optimal", "table:0=2,1=4,3=1,9=0"])
@pytest.mark.parametrize("A", [0.9, 1.0, [[1.02, 0.2], [0.0, 0.5]]])
def test_renewal_estimate_over_whole_periods_of_a_cyclic_trace_is_the_pair_law_theory(A, policy):
    """Cycles 2 .. m·n + 1 of a run over an n-delay trace see each cyclic pair exactly m times, so
    Σζ_k / ΣL_k over them is the pair-law theory to rounding; the i.i.d. theory of the same delays is not."""
    ch = parse_channel(f"trace:path={WIFI},start=300,end=420")  # 120 delays, a burst among them
    cfg = RunConfig.build({"A": A, "sigma": 1.0, "channel": ch, "policy": policy, "max_wait": 12})
    n, periods = ch.delays.size, 40
    with pytest.warns(UserWarning, match="cycled"):
        zeta, length = cycle_sums(cfg, slots=periods * n * 40)
    assert zeta.size > periods * n + 1
    estimate = zeta[1 : periods * n + 1].sum() / length[1 : periods * n + 1].sum()
    theory = ef_delta(cfg.terms, cfg.policy.waits)
    assert estimate == pytest.approx(theory, rel=1e-9)
    iid = RunConfig.build({"A": A, "sigma": 1.0, "channel": f"iid:{ch.spec}", "policy": cfg.policy.spec,
                           "max_wait": 12})  # fmt: skip
    assert abs(ef_delta(iid.terms, iid.policy.waits) / theory - 1) > 1e-3


def test_wifi_trace_theory_is_the_replays_and_its_optimum_beats_the_iid_optimum():
    """docs/theory.md §Delays with memory: zero-wait 3.14582 on the cyclic pair law (2.95832 i.i.d.); the
    i.i.d.-optimal table loses to the pair-law optimum on the trace."""
    base = {"A": 0.9, "sigma": 1.0, "K": 0}
    pair = RunConfig.build({**base, "channel": f"trace:path={WIFI}", "policy": "zero-wait"})
    iid = RunConfig.build({**base, "channel": f"empirical:path={WIFI}", "policy": "zero-wait"})
    assert ef_delta(pair.terms, pair.policy.waits) == pytest.approx(3.14582, abs=5e-6)
    assert ef_delta(iid.terms, iid.policy.waits) == pytest.approx(2.95832, abs=5e-6)
    iid_opt = optimal(iid.terms).waits
    pair_opt = optimal(pair.terms).waits
    assert ef_delta(pair.terms, pair_opt) < ef_delta(pair.terms, iid_opt) * (1 - 0.01)
    support, P = trace_pairs([int(v) for v in pair.channel.delays])
    waits = {y: int(pair_opt[min(y, pair_opt.size - 1)]) for y in support}
    assert ef_delta(pair.terms, pair_opt) == pytest.approx(ratio_brute(0.9, 1.0, support, P, waits), rel=1e-10)


# --------------------------------------------------------------------------- trace parts, tables
def test_trace_parts_are_slices_and_their_spec_round_trips():
    whole = parse_channel(f"trace:path={WIFI}")
    first = parse_channel(f"trace:path={WIFI},end=1000")
    second = parse_channel(f"trace:path={WIFI},start=1000")
    assert isinstance(first, Trace) and isinstance(second, Trace)
    np.testing.assert_array_equal(np.concatenate((first.delays, second.delays)), whole.delays)
    assert first.spec == f"trace:path={WIFI},end=1000" and second.spec == f"trace:path={WIFI},start=1000"
    again = parse_channel(second.spec)
    assert isinstance(again, Trace)
    np.testing.assert_array_equal(again.delays, second.delays)
    part = parse_channel(f"empirical:path={WIFI},start=1000")
    np.testing.assert_allclose(part.pmf().prob, second.pmf().prob, rtol=1e-14)
    assert part.pair_law().is_product and not second.pair_law().is_product


@pytest.mark.parametrize(
    ("spec", "match"),
    [
        ("start=5,end=5", "must be below end"),
        ("end=2001", "past the end of the sequence, which holds 2,000 delays"),
        ("start=-1", "must be >= 0"),
        ("start=x", "start must be an integer"),
    ],
)
def test_a_bad_part_of_a_trace_is_one_sentence(spec, match):
    for name in ("trace", "empirical"):
        with pytest.raises(ConfigError, match=match):
            parse_channel(f"{name}:path={WIFI},{spec}")


def test_a_table_policy_reads_back_the_table_it_prints():
    cfg = RunConfig.build({"A": 1.0, "channel": "markov:path=sample_logs/gilbert_elliott.toml", "policy": "optimal"})
    spec = table_spec(cfg.policy.waits)
    again = RunConfig.build({"A": 1.0, "channel": "geometric:p=0.3", "policy": spec})
    n = min(again.policy.waits.size, cfg.policy.waits.size)
    np.testing.assert_array_equal(again.policy.waits[:n], cfg.policy.waits[:n])
    assert again.policy.spec == spec
    steps = RunConfig.build({"channel": "uniform:low=1,high=9", "policy": "table:2=5,0=3,6=0", "max_wait": 5})
    np.testing.assert_array_equal(steps.policy.waits, [3, 3, 5, 5, 5, 5, 0, 0, 0, 0])
    assert steps.policy.spec == "table:0=3,2=5,6=0"
    for bad, match in (("table:0=9", "not in 0 .. max_wait"), ("table:1=2,1=3", "listed once"), ("table:a", "y=g")):
        with pytest.raises(ConfigError, match=match):
            RunConfig.build({"policy": bad, "max_wait": 5})


def test_an_unseen_delay_takes_the_law_of_the_nearest_seen_one():
    law = parse_channel(f"trace:path={WIFI},start=5,end=20").pair_law()  # delays {1, 2, 4, 33}
    assert law.row_of.tolist()[:6] == [0, 1, 2, 2, 3, 3]  # y = 3: a tie between 2 and 4 goes down
    assert law.row_of[18] == 3 and law.row_of[19] == 4 and law.row_of[33] == 4


def test_pair_law_rows_are_laws() -> None:
    for spec in (f"trace:path={WIFI}", "markov:path=sample_logs/gilbert_elliott.toml", "poisson:mean=3"):
        law: PairLaw = parse_channel(spec).pair_law()
        sums = np.add.reduceat(law.weight, law.row_start[:-1])
        np.testing.assert_allclose(sums, 1.0, atol=1e-12)
        joint = law.joint()
        np.testing.assert_allclose(joint.sum(axis=0), joint.sum(axis=1), atol=1e-12)  # stationary
    T = np.array([[0.5, 0.5, 0.0], [0.0, 0.1, 0.9], [1.0, 0.0, 0.0]])
    np.testing.assert_allclose(stationary_law(T) @ T, stationary_law(T), atol=1e-15)
