"""State-aware sampling through the commands: record, analyze, theory, replay and compare.

Theorem 1 does not hold when sampling depends on the state (error-threshold, max-error-state):
analyze says "Theorem 1 not applicable" instead of testing it and keeps the error's interval, which
must cover a long-run Monte Carlo mean from independent seeds. The value of knowing the state is
compare's paired difference of a replay under error-threshold against the optimal age-based log:
checked against the per-slot difference computed from the two logs themselves.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from logs import one_sentence, read_all

from aoi_trace.analysis.metrics import t_quantile_975
from aoi_trace.commands.cli import main
from aoi_trace.config import RunConfig
from aoi_trace.simulator import simulate

MODEL = ["--A", "0.9", "--channel", "geometric:p=0.5", "--max-wait", "6"]
POLICY = "error-threshold:delta=1.5"
CELL = """
schedule = "max-error-state"
[[loop]]
A = 0.9
channel = "geometric:p=0.6"
[[loop]]
A = 1.05
channel = "pmf:1=0.5,3=0.5"
weight = 2.0
"""


def run(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main(args)
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """An optimal log, its replay under error-threshold, and a direct error-threshold log (seed 11)."""
    folder = tmp_path_factory.mktemp("state")
    out = {name: folder / f"{name}.mcap" for name in ("optimal", "replay", "direct")}
    assert main(["record", *MODEL, "--policy", "optimal", "--slots", "30000", "--seed", "11", "-o",
                 str(out["optimal"])]) == 0  # fmt: skip
    assert main(["replay", str(out["optimal"]), "--policy", POLICY, "--max-wait", "6", "-o", str(out["replay"])]) == 0
    assert main(["record", *MODEL, "--policy", POLICY, "--slots", "30000", "--seed", "11", "-o",
                 str(out["direct"])]) == 0  # fmt: skip
    return out


def test_analyze_says_theorem_1_is_not_applicable_and_keeps_the_errors_interval(
    logs: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    code, out, err = run(["analyze", str(logs["direct"]), "--json"], capsys)
    row = json.loads(out)
    assert code == 0 and row["policy"] == "error-threshold:delta=1.5"
    assert row["theorem1_consistent"] is None and "Theorem 1 (error = E[f(Δ)]) does not hold" in (
        row["theorem1_not_applicable"]
    )
    assert row["ef_delta_theory"] is None and row["e_delta_theory"] is None and row["lq_cost_theory"] is None
    assert "Theorem 1 not applicable: error-threshold:delta=1.5 decides when to sample" in err
    sq = row["time_avg_sq_error"]
    assert sq["ci95_low"] is not None and sq["ci95_low"] < sq["mean"] < sq["ci95_high"]
    # the long-run mean, from independent seeds (the log's is 11), lies in the log's interval
    cfg = RunConfig.build({"A": 0.9, "channel": "geometric:p=0.5", "policy": POLICY, "max_wait": 6})
    means = []
    for seed in range(100, 108):
        total = count = 0.0
        for b in simulate(cfg, slots=30_000, seed=seed, record_noise=False):
            e = b.x - b.x_hat
            total, count = total + float(np.einsum("ij,ij->", e, e)), count + len(b)
        means.append(total / count)
    mc = float(np.mean(means))
    assert sq["ci95_low"] <= mc <= sq["ci95_high"], (sq, mc, means)
    # E[f(Δ)] is not the error here: event-triggering keeps the error below what the AoI alone predicts
    assert row["ef_delta_empirical"]["ci95_low"] > sq["ci95_high"]
    code, out, _ = run(["analyze", str(logs["direct"])], capsys)
    assert "Theorem 1 (error = E[f(Δ)]): not applicable (sampling on the state)" in out


def test_theory_and_policy_refuse_error_threshold_in_a_sentence(capsys: pytest.CaptureFixture[str]) -> None:
    for command in ("theory", "policy"):
        code, _, err = run([command, *MODEL, "--policy", POLICY], capsys)
        assert code == 2 and "error-threshold:delta=1.5 has no closed form" in err
        one_sentence(err)


@pytest.mark.parametrize("delta", ["0", "-2"])
def test_record_refuses_a_delta_not_above_zero(tmp_path: Path, capsys: pytest.CaptureFixture[str], delta: str) -> None:
    out = tmp_path / "bad.mcap"
    code, _, err = run(["record", *MODEL, "--policy", f"error-threshold:delta={delta}", "-o", str(out)], capsys)
    assert code == 2 and "delta must be a number > 0" in err and not out.exists()
    one_sentence(err)


def test_a_replay_under_its_own_policy_reproduces_an_error_threshold_log(tmp_path: Path, logs: dict[str, Path]) -> None:
    again = tmp_path / "again.mcap"
    assert main(["replay", str(logs["direct"]), "-o", str(again)]) == 0
    a, b = read_all(logs["direct"]), read_all(again)
    assert np.array_equal(a.x, b.x) and np.array_equal(a.x_hat, b.x_hat) and np.array_equal(a.aoi, b.aoi)
    assert np.array_equal(a.samples.slot, b.samples.slot) and np.array_equal(a.departures.slot, b.departures.slot)


def test_compare_gives_the_paired_value_of_the_state_against_the_optimal_age_based_policy(
    logs: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    code, out, err = run(["compare", str(logs["optimal"]), str(logs["replay"]), "--json"], capsys)
    rep = json.loads(out)
    assert code == 0 and rep["paired"] and rep["noise_shared"] and rep["channel_shared"]
    assert rep["second"]["policy"] == POLICY and rep["first"]["policy"] == "optimal"
    # the paired difference is the time average of the per-slot difference of the two logs' errors
    a, b = read_all(logs["optimal"]), read_all(logs["replay"])
    ea, eb = a.x - a.x_hat, b.x - b.x_hat
    per_slot = np.einsum("ij,ij->i", eb, eb) - np.einsum("ij,ij->i", ea, ea)
    diff = rep["sq_error_difference"]
    assert diff["paired"] and diff["mean"] == pytest.approx(float(per_slot.mean()), rel=1e-9)
    assert diff["ci95_low"] < diff["mean"] < diff["ci95_high"]
    # the paired interval is the batch-means interval of that series: t_{0.975, b-1} · sd(batch means) / √b
    m, count = diff["batch_length"], diff["batches"]
    means = per_slot[: count * m].reshape(count, m).mean(axis=1)
    half = t_quantile_975(count - 1) * float(np.std(means, ddof=1)) / np.sqrt(count)
    assert (diff["ci95_high"] - diff["ci95_low"]) / 2 == pytest.approx(half, rel=1e-9)
    unpaired = rep["sq_error_difference_unpaired"]
    assert diff["ci95_high"] - diff["ci95_low"] < unpaired["ci95_high"] - unpaired["ci95_low"]
    # the noise is the same slot by slot: the replay's noise is the optimal log's
    assert a.w is not None and b.w is not None and np.array_equal(a.w, b.w)
    # ranked on the error, not on E[f(Δ)], which is not the error of a state-aware policy
    assert rep["ranked_on"] == "sq_error" and rep["better"] == rep["better_by_sq_error"]
    assert "ranked on the squared error" in err


def test_a_max_error_state_network_records_and_analyzes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cell = tmp_path / "cell.toml"
    cell.write_text(CELL)
    log = tmp_path / "cell.mcap"
    code, out, err = run(["theory", "--loops", str(cell)], capsys)
    assert code == 0 and "theory    none: max-error-state has no closed form" in out
    assert main(["record", "--loops", str(cell), "--slots", "20000", "-o", str(log)]) == 0
    capsys.readouterr()
    code, out, err = run(["analyze", str(log), "--json"], capsys)
    result = json.loads(out)
    assert code == 0 and result["schedule"] == "max-error-state" and len(result["loops"]) == 2
    for row in result["loops"]:
        assert row["theorem1_consistent"] is None and "does not hold" in row["theorem1_not_applicable"]
        sq = row["time_avg_sq_error"]
        assert sq["ci95_low"] is not None and sq["ci95_low"] < sq["mean"] < sq["ci95_high"]
    total = result["total"]["time_avg_sq_error"]
    assert total["ci95_low"] is not None and total["ci95_low"] < total["mean"] < total["ci95_high"]
    assert result["total"]["ef_delta_theory"] is None
    code, out, _ = run(["analyze", str(log)], capsys)
    assert out.count("Theorem 1 (error = E[f(Δ)]): not applicable") == 2
