"""The LQG control cost (issue 16): E[x'Qx + u'Ru] = tr(PΣ) + E[f_W(Δ)], its optimum, and the logs.

Every figure is checked against an independent derivation: the scalar DARE in closed form, the
Riccati recursion iterated to its fixed point, f_W by explicit matrix powers, the renewal formula
summed pair by pair, brute force over every wait table of a small support, and the time average of
the cost recomputed from MCAP logs.
"""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import cli
from logs import CASES, read_rrd
from numpy.typing import NDArray

from aoi_trace.analysis.report import analyze_log
from aoi_trace.channels import parse_channel
from aoi_trace.commands.record import record
from aoi_trace.commands.replay import replay_log
from aoi_trace.commands.view import save_rrd
from aoi_trace.config import RunConfig
from aoi_trace.control import cost_renewal, lq_cost, parse_objective
from aoi_trace.errors import ConfigError
from aoi_trace.model import System, f_table
from aoi_trace.policies import zero_wait
from aoi_trace.recorders.mcaplog.reader import open_log
from aoi_trace.recorders.viewer import sink as rs
from aoi_trace.theory import ef_delta, renewal

Matrix = NDArray[np.float64]

# d = 2 with one input: a cross-coupled A, a non-diagonal Σ, q = 1 < d, and a Q that makes the
# cost-optimal policy differ from the error-optimal one on a three-point support
D2 = {
    "A": "[[1.0, 0.3], [-0.2, 0.8]]",
    "B": "[[0], [1]]",
    "sigma": "[[1, 0.4], [0.4, 0.5]]",
    "Q": "[[0.1, 0], [0, 5]]",
}
SMALL_CHANNEL = "pmf:1=0.3,2=0.4,4=0.3"


def riccati_by_iteration(A: Matrix, B: Matrix, Q: Matrix, R: Matrix) -> Matrix:
    """The DARE solution as the fixed point of the Riccati recursion (value iteration), not scipy's solver."""
    P = Q.copy()
    for _ in range(20_000):
        S = R + B.T @ P @ B
        nxt = Q + A.T @ P @ A - A.T @ P @ B @ np.linalg.solve(S, B.T @ P @ A)
        if np.max(np.abs(nxt - P)) < 1e-14 * max(1.0, float(np.max(np.abs(P)))):
            return nxt
        P = nxt
    raise AssertionError("the Riccati recursion did not converge")


def f_w_by_powers(A: Matrix, Sigma: Matrix, W: Matrix, aoi: int) -> float:
    """f_W(Δ) = Σ_{i<Δ} tr(A^iᵀ W A^i Σ), by explicit matrix powers."""
    return float(
        sum(np.trace(np.linalg.matrix_power(A, i).T @ W @ np.linalg.matrix_power(A, i) @ Sigma) for i in range(aoi))
    )


class PairSum:
    """tr(PΣ) + E[f_W(Δ)] by the renewal formula summed over every pair (y, y'), with P by iteration, f_W by powers.

    E[f_W(Δ)] = E[Σ_{j=Y}^{Y+g(Y)+Y'-1} f_W(j)] / E[g(Y) + Y'] (Theorem 1 with f_W for f).
    """

    def __init__(self, system: System, support: list[int], prob: list[float], max_wait: int) -> None:
        R = np.asarray(system.R)
        P = riccati_by_iteration(system.A, system.B, np.asarray(system.Q), R)
        W = system.K.T @ (R + system.B.T @ P @ system.B) @ system.K
        self.offset = float(np.trace(P @ system.Sigma))
        # f_W(j) = Σ_{i<j} tr(A^iᵀ W A^i Σ): the terms by explicit products A^i, then their running sums
        terms, power = [], np.eye(system.d)
        for _ in range(2 * max(support) + max_wait):
            terms.append(float(np.trace(power.T @ W @ power @ system.Sigma)))
            power = power @ system.A
        self.f = [0.0, *itertools.accumulate(terms)]
        self.pairs = [
            (y, py, z, pz) for y, py in zip(support, prob, strict=True) for z, pz in zip(support, prob, strict=True)
        ]
        self.marginal = list(zip(support, prob, strict=True))
        self.mean_y = sum(z * pz for z, pz in self.marginal)

    def cost(self, waits: dict[int, int]) -> float:
        num = sum(py * pz * sum(self.f[y : y + waits[y] + z]) for y, py, z, pz in self.pairs)
        den = sum(py * waits[y] for y, py in self.marginal) + self.mean_y
        return self.offset + num / den


# --------------------------------------------------------------------------- the issue's check
def test_issue_check_scalar_closed_form_is_4_2749() -> None:
    """d = 1, A = 0.9, Q = R = 1, geometric p = 0.2, zero-wait: tr(PΣ) + E[f_W(Δ)] = 4.2749.

    Scalar DARE: P = 1 + a²P - a²P²/(1 + P), i.e. P² - a²P - 1 = 0, so P = (a² + √(a⁴ + 4)) / 2;
    K = aP / (1 + P), W = K²(1 + P). Zero-wait over geometric(p), f(j) = (1 - b^j)/(1 - b), b = a²:
    E[f(Δ)] = E[Σ_{j=Y}^{Y+Y'-1} f(j)] / E[Y] = 1/(1 - b) - p φ(1 - φ)/(1 - b)², φ = E[b^Y] = pb/(1 - (1-p)b).
    """
    a, p = 0.9, 0.2
    b = a * a
    P = (b + math.sqrt(b * b + 4.0)) / 2.0
    K = a * P / (1.0 + P)
    W = K * K * (1.0 + P)
    phi = p * b / (1.0 - (1.0 - p) * b)
    ef = 1.0 / (1.0 - b) - p * phi * (1.0 - phi) / (1.0 - b) ** 2
    want = P + W * ef
    assert round(want, 4) == 4.2749

    system = System.build(A=a)
    lq = system.lq_cost()
    assert lq.P[0, 0] == pytest.approx(P, rel=1e-12)
    assert system.K[0, 0] == pytest.approx(K, rel=1e-12)
    assert lq.W[0, 0] == pytest.approx(W, rel=1e-12)
    terms = cost_renewal(system, parse_channel("geometric:p=0.2"), 200)
    assert lq_cost(system, terms, zero_wait(terms.max_y).waits) == pytest.approx(want, rel=1e-10)


# --------------------------------------------------------------------------- the pieces
def test_riccati_and_weight_match_the_riccati_recursion_d2() -> None:
    cfg = RunConfig.build(D2)
    s = cfg.system
    P = riccati_by_iteration(s.A, s.B, np.asarray(s.Q), np.asarray(s.R))
    lq = s.lq_cost()
    np.testing.assert_allclose(lq.P, P, rtol=1e-9)
    K = np.linalg.solve(np.asarray(s.R) + s.B.T @ P @ s.B, s.B.T @ P @ s.A)
    np.testing.assert_allclose(s.K, K, rtol=1e-9)
    np.testing.assert_allclose(lq.W, K.T @ (np.asarray(s.R) + s.B.T @ P @ s.B) @ K, rtol=1e-9)
    assert lq.offset == pytest.approx(float(np.trace(P @ s.Sigma)), rel=1e-9)
    assert np.linalg.matrix_rank(lq.W) == 1  # q = 1 < d: W is singular, no change of coordinates makes f_W an f


@pytest.mark.parametrize("scale", [1.0, 1.3])
def test_f_w_table_matches_matrix_powers(scale: float) -> None:
    s = RunConfig.build(D2).system
    W = s.lq_cost().W
    table = f_table(s.A, s.Sigma, 30, scale=scale, weight=W)
    want = [f_w_by_powers(s.A, s.Sigma, W, j) / scale**j for j in range(31)]
    np.testing.assert_allclose(table, want, rtol=1e-11, atol=1e-14)


def test_f_w_with_zero_weight_is_zero_even_past_double_range() -> None:
    table = f_table(np.array([[1e200]]), np.eye(1), 4, weight=np.zeros((1, 1)))
    np.testing.assert_array_equal(table, np.zeros(5))


# --------------------------------------------------------------------------- the optimum
def test_cost_optimal_policy_is_the_brute_force_optimum_d2() -> None:
    """Every wait table g(1), g(2), g(4) in 0..6 (343 tables) by the pair sum: Dinkelbach on f_W finds the best."""
    values = {**D2, "channel": SMALL_CHANNEL, "max_wait": 6}
    control = RunConfig.build({**values, "policy": "optimal", "objective": "control"})
    error = RunConfig.build({**values, "policy": "optimal"})
    support, prob = [1, 2, 4], [0.3, 0.4, 0.3]
    pairs = PairSum(control.system, support, prob, 6)
    best = min((pairs.cost(dict(zip(support, g, strict=True))), g) for g in itertools.product(range(7), repeat=3))
    found = tuple(int(control.policy.waits[y]) for y in support)
    assert found == best[1]
    assert control.cost_terms is not None
    assert lq_cost(control.system, control.cost_terms, control.policy.waits) == pytest.approx(best[0], rel=1e-10)
    # the error-optimal table differs here, and costs more
    error_waits = tuple(int(error.policy.waits[y]) for y in support)
    assert error_waits != found
    assert pairs.cost(dict(zip(support, error_waits, strict=True))) > best[0] + 1e-6


def test_every_policy_cost_matches_the_pair_sum_d2() -> None:
    values = {**D2, "channel": SMALL_CHANNEL, "max_wait": 6}
    for policy in ("zero-wait", "constant:g=2", "threshold:beta=3.5", "meas"):
        cfg = RunConfig.build({**values, "policy": policy})
        terms = cost_renewal(cfg.system, cfg.channel, cfg.max_wait)
        waits = {y: int(cfg.policy.waits[y]) for y in (1, 2, 4)}
        want = PairSum(cfg.system, [1, 2, 4], [0.3, 0.4, 0.3], 6).cost(waits)
        assert lq_cost(cfg.system, terms, cfg.policy.waits) == pytest.approx(want, rel=1e-10), policy


@pytest.mark.parametrize(
    ("A", "channel", "Q", "R"),
    [(0.9, "geometric:p=0.2", 1.0, 1.0), (1.0, "geometric:p=0.1", 3.0, 0.5), (1.05, "poisson:mean=3", 0.2, 4.0)],
)
def test_d1_both_objectives_give_the_same_policy(A: float, channel: str, Q: float, R: float) -> None:
    """For d = 1, W is a positive multiple of Σ's weight: f_W = W f, so the optimum is the same."""
    values = {"A": A, "channel": channel, "Q": Q, "R": R, "policy": "optimal"}
    error = RunConfig.build(values)
    control = RunConfig.build({**values, "objective": "control"})
    np.testing.assert_array_equal(error.policy.waits, control.policy.waits)
    assert np.any(error.policy.waits > 0)  # a real optimum, not zero-wait by default


def test_objective_error_is_todays_theory_unchanged() -> None:
    """--objective error: the same tables and waits as without it, and the optimum's E[f(Δ)] to ten digits."""
    values = {"A": 0.9, "channel": "geometric:p=0.2", "policy": "optimal"}
    plain, error = RunConfig.build(values), RunConfig.build({**values, "objective": "error"})
    np.testing.assert_array_equal(plain.policy.waits, error.policy.waits)
    np.testing.assert_array_equal(plain.terms.H_scaled, error.terms.H_scaled)
    assert error.cost_terms is None and error.objective == "error"
    bare = renewal(plain.system, plain.channel, plain.max_wait)
    assert ef_delta(error.terms, error.policy.waits) == ef_delta(bare, plain.policy.waits)
    assert f"{ef_delta(error.terms, error.policy.waits):.10g}" == "3.852021486"


def test_objective_control_without_lqr_weights_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="K was given"):
        RunConfig.build({"A": 0.9, "K": 0.5, "policy": "optimal", "objective": "control"})
    with pytest.raises(ConfigError, match="objective must be one of error, control"):
        parse_objective("cost")


# --------------------------------------------------------------------------- the logs
def cost_of_log(path: Path, Q: Matrix, R: Matrix) -> float:
    """The time average of x'Qx + u'Ru recomputed from the log's slot table (pandas), not from the metrics."""
    with open_log(path) as log:
        slots = log.to_pandas()["slots"]
    x = slots[sorted(c for c in slots.columns if c.startswith("x_") and not c.startswith("x_hat"))].to_numpy()
    u = slots[sorted(c for c in slots.columns if c.startswith("u_"))].to_numpy()
    return float(np.mean(np.einsum("ij,jk,ik->i", x, Q, x) + np.einsum("ij,jk,ik->i", u, R, u)))


@pytest.mark.parametrize(
    ("values", "slots", "seed"),
    [
        ({"A": 0.9, "channel": "geometric:p=0.2", "policy": "zero-wait"}, 400_000, 3),
        ({**D2, "channel": "geometric:p=0.2", "policy": "optimal", "objective": "control", "max_wait": 50}, 400_000, 5),
    ],
    ids=["d1", "d2-cost-optimal"],
)
def test_decomposition_on_logs_cost_interval_covers_the_theory(
    tmp_path: Path, values: dict[str, Any], slots: int, seed: int
) -> None:
    cfg = RunConfig.build(values)
    out = tmp_path / "run.mcap"
    record(cfg, out=out, slots=slots, seed=seed, with_noise=False)
    row = analyze_log(out)
    # the theory, independently: the pair sum over the (truncated) geometric law, P by iteration
    support = list(range(1, 160))
    prob = [0.2 * 0.8 ** (y - 1) for y in support]
    waits = {y: int(cfg.policy.waits[min(y, cfg.policy.waits.size - 1)]) for y in support}
    want = PairSum(cfg.system, support, prob, cfg.max_wait).cost(waits)
    assert row.lq_cost_theory == pytest.approx(want, rel=1e-8)
    assert row.lq_cost is not None and row.lq_cost_from_aoi is not None
    assert row.lq_cost.ci95_low is not None and row.lq_cost.ci95_high is not None
    assert row.lq_cost.ci95_low <= want <= row.lq_cost.ci95_high
    assert row.lq_cost_from_aoi.ci95_low is not None and row.lq_cost_from_aoi.ci95_high is not None
    assert row.lq_cost_from_aoi.ci95_low <= want <= row.lq_cost_from_aoi.ci95_high
    assert row.lq_cost_consistent is True
    assert row.lq_cost.mean == pytest.approx(cost_of_log(out, np.asarray(cfg.system.Q), np.asarray(cfg.system.R)))
    with open_log(out) as log:  # the log says which cost its controller minimizes
        assert log.config is not None
        np.testing.assert_array_equal(log.config["Q"], np.atleast_2d(cfg.system.Q))
        assert log.config["objective"] == values.get("objective", "error")
    keys = row.to_json()
    assert set(keys["lq_cost"]) == {"mean", "ci95_low", "ci95_high"}
    assert {"lq_cost_theory", "lq_cost_consistent"} <= set(keys)


def test_issue_check_on_a_2e6_slot_log(tmp_path: Path) -> None:
    """The issue's figure: 2·10⁶ slots (seed 3) give 4.2781 against the exact 4.2749."""
    cfg = RunConfig.build({"A": 0.9, "channel": "geometric:p=0.2", "policy": "zero-wait"})
    out = tmp_path / "issue.mcap"
    record(cfg, out=out, slots=2_000_000, seed=3, with_noise=False)
    row = analyze_log(out)
    assert row.lq_cost is not None and row.lq_cost.mean is not None
    assert round(row.lq_cost.mean, 4) == 4.2781 and row.lq_cost_theory is not None
    assert round(row.lq_cost_theory, 4) == 4.2749 and row.lq_cost_consistent is True


def test_log_without_q_r_has_no_cost_and_says_why(tmp_path: Path) -> None:
    cfg = RunConfig.build({"A": 0.9, "K": 0.5, "channel": "geometric:p=0.2"})
    out = tmp_path / "k.mcap"
    record(cfg, out=out, slots=20_000, seed=1)
    row = analyze_log(out)
    assert row.lq_cost is None and row.lq_cost_theory is None and row.lq_cost_consistent is None
    assert row.ef_delta_theory is not None  # the rest of the theory is there
    assert any("no LQR weights Q and R" in w for w in row.warnings)


def test_log_whose_k_is_not_the_lqr_gain_of_its_q_r_has_a_cost_but_no_theory(tmp_path: Path) -> None:
    cfg = RunConfig.build({"A": 0.9, "channel": "geometric:p=0.2"})
    out = tmp_path / "edited.mcap"
    record(cfg, out=out, slots=20_000, seed=1, config_extra={"Q": [[5.0]]})  # K is the gain of Q = 1, not 5
    row = analyze_log(out)
    assert row.lq_cost is not None and row.lq_cost.mean == pytest.approx(cost_of_log(out, np.eye(1) * 5, np.eye(1)))
    assert row.lq_cost_theory is None and row.lq_cost_from_aoi is None and row.lq_cost_consistent is None
    assert any("not the LQR gain of the logged Q and R" in w for w in row.warnings)


def test_replay_of_a_cost_optimal_log_reproduces_it_and_keeps_q_r(tmp_path: Path) -> None:
    values = {**D2, "channel": "geometric:p=0.2", "policy": "optimal", "objective": "control", "max_wait": 50}
    src, out = tmp_path / "src.mcap", tmp_path / "replay.mcap"
    record(RunConfig.build(values), out=src, slots=30_000, seed=2)
    replay_log(src, out=out)
    with open_log(src) as a, open_log(out) as b:
        assert b.config is not None and a.config is not None
        assert b.config["objective"] == "control" and b.config["Q"] == a.config["Q"]
        for x, y in zip(a.blocks(), b.blocks(), strict=True):
            np.testing.assert_array_equal(x.x, y.x)
            np.testing.assert_array_equal(x.u, y.u)


# --------------------------------------------------------------------------- the commands

def test_cli_objective_control_with_k_is_one_sentence_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    for command in ("theory", "policy"):
        code, out, err = cli(capsys, command, "--A", "0.9", "--K", "0.5", "--objective", "control")
        assert code == 2 and out == ""
        assert err.count("\n") == 1 and "K was given" in err and "Traceback" not in err


def test_cli_theory_control_prints_the_cost_and_error_is_unchanged(capsys: pytest.CaptureFixture[str]) -> None:
    flags = ("--A", "0.9", "--channel", "geometric:p=0.2")
    code, out, _ = cli(capsys, "theory", *flags, "--objective", "control", "--json")
    rep = json.loads(out)
    assert code == 0 and round(rep["lq_cost"], 4) == 4.2749 and rep["objective"] == "control"
    assert rep["ef_delta"] == pytest.approx(3.88688, abs=1e-5)
    _, plain, _ = cli(capsys, "theory", *flags, "--json")
    _, error, _ = cli(capsys, "theory", *flags, "--objective", "error", "--json")
    assert plain == error and "lq_cost" not in json.loads(plain)
    _, text, _ = cli(capsys, "theory", *flags, "--objective", "control")
    assert "cost      4.274909259" in text


def test_cli_policy_optimal_control_is_the_cost_optimal_table(capsys: pytest.CaptureFixture[str]) -> None:
    flags = ["--A", D2["A"], "--B", D2["B"], "--sigma", D2["sigma"], "--Q", D2["Q"], "--channel", SMALL_CHANNEL]
    flags += ["--max-wait", "6", "--policy", "optimal", "--json"]
    _, error, _ = cli(capsys, "policy", *flags)
    _, control, _ = cli(capsys, "policy", *flags, "--objective", "control")
    g_error = dict(map(tuple, json.loads(error)["waits"]))
    g_control = dict(map(tuple, json.loads(control)["waits"]))
    assert (g_error[1], g_error[2], g_error[4]) == (0, 0, 0)
    assert (g_control[1], g_control[2], g_control[4]) == (1, 0, 0)  # the brute-force optimum above


def test_rerun_view_draws_the_cost_average_and_its_theory_line(tmp_path: Path) -> None:
    sample = Path(__file__).resolve().parents[2] / "sample_logs" / "d2_optimal.mcap"
    series, static = read_rrd(save_rrd(sample, tmp_path / "d2.rrd", max_points=0))
    with open_log(sample) as log:
        slots = log.to_pandas()["slots"]
    x, u = slots[["x_0", "x_1"]].to_numpy(), slots[["u_0"]].to_numpy()
    cost = np.einsum("ij,ij->i", x, x) + u[:, 0] ** 2  # Q = I, R = 1: the sample's LQR weights
    np.testing.assert_allclose(series[rs.ENTITY_COST_AVG]["value"], np.cumsum(cost) / np.arange(1, cost.size + 1))
    cfg = RunConfig.build(CASES[2])  # the flags the sample was recorded with
    want = lq_cost(cfg.system, cost_renewal(cfg.system, cfg.channel, cfg.max_wait), cfg.policy.waits)
    np.testing.assert_allclose(series[rs.ENTITY_COST_THEORY]["value"], [want, want], rtol=1e-12)
    assert f"{want:.10g}" in static[rs.ENTITY_CONFIG][0]["TextDocument:text"][0]
