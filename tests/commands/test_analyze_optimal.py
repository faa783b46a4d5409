"""`aoi-trace analyze` of network logs recorded under the optimal and index schedules.

An optimal log's theory is its SMDP solved again; its simulated intervals must cover it (the
simulation is the independent method). An index log has no closed form: its theory is none, with
the reason, and its figures and intervals are there as for any schedule. A log that followed a
table other than the one solved again gets no theory, in a sentence.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from aoi_trace.commands.cli import main

TWO = """
[[loop]]
name = "arm"
A = 1.1
channel = "pmf:1=0.6,3=0.4"

[[loop]]
name = "camera"
A = 1.0
channel = "pmf:1=0.8,5=0.2"
"""

SLOTS = "60000"


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def record(capsys: pytest.CaptureFixture[str], loops: Path, out: Path, *flags: str) -> dict:  # type: ignore[type-arg]
    code, _, err = run(capsys, "record", "--loops", str(loops), *flags, "--slots", SLOTS, "--quiet", "-o", str(out))
    assert code == 0, err
    code, js, err = run(capsys, "analyze", str(out), "--json")
    assert code == 0, err
    return json.loads(js)  # type: ignore[no-any-return]


def covers(interval: dict, value: float) -> bool:  # type: ignore[type-arg]
    return bool(interval["ci95_low"] <= value <= interval["ci95_high"])


@pytest.fixture
def two(tmp_path: Path) -> Path:
    path = tmp_path / "two.toml"
    path.write_text(TWO)
    return path


@pytest.mark.parametrize("objective", ["error", "control"])
def test_an_optimal_logs_intervals_cover_its_theory(capsys, tmp_path: Path, two: Path, objective: str) -> None:
    rep = record(capsys, two, tmp_path / "opt.mcap", "--schedule", "optimal", "--objective", objective)
    code, js, _ = run(capsys, "theory", "--loops", str(two), "--schedule", "optimal", "--objective", objective,
                      "--json")  # fmt: skip
    theory = json.loads(js)
    assert rep["schedule"] == "optimal" and not any("no closed form" in w for w in rep["warnings"])
    for row, th in zip(rep["loops"], theory["loops"], strict=True):
        assert row["ef_delta_theory"] == pytest.approx(th["ef_delta"], rel=1e-3)
        assert row["e_delta_theory"] == pytest.approx(th["e_delta"], rel=1e-3)
        assert covers(row["ef_delta_empirical"], row["ef_delta_theory"]), row
        assert covers(row["e_delta_empirical"], row["e_delta_theory"]), row
        assert covers(row["lq_cost_from_aoi"], row["lq_cost_theory"]), row
        assert row["theorem1_consistent"] is True
    total = rep["total"]
    assert total["ef_delta_theory"] == pytest.approx(theory["total"]["ef_delta"], rel=1e-3)
    assert covers(total["ef_delta_empirical"], total["ef_delta_theory"]), total
    if objective == "control":
        assert total["lq_cost_theory"] == pytest.approx(theory["total"]["lq_cost"], rel=1e-3)


def test_an_index_log_has_its_intervals_and_no_theory_with_the_reason(capsys, tmp_path: Path, two: Path) -> None:
    rep = record(capsys, two, tmp_path / "index.mcap", "--schedule", "index")
    assert rep["schedule"] == "index" and rep["total"]["ef_delta_theory"] is None
    for row in rep["loops"]:
        assert row["ef_delta_theory"] is None and row["e_delta_theory"] is None
        assert any("the index policy has no closed form" in w for w in row["warnings"])
        lo, hi = row["ef_delta_empirical"]["ci95_low"], row["ef_delta_empirical"]["ci95_high"]
        assert lo < row["ef_delta_empirical"]["mean"] < hi
    code, out, err = run(capsys, "analyze", str(tmp_path / "index.mcap"))
    assert code == 0 and "E[f(Δ)] theory            —" in out
    assert "the index policy has no closed form" in err


def test_a_log_that_followed_another_table_gets_no_theory_in_a_sentence(capsys, tmp_path: Path, two: Path) -> None:
    other = tmp_path / "other.toml"
    other.write_text(TWO + "weight = 5\n")  # the camera weighs more: the same loops, another optimum
    table = tmp_path / "other.json"
    assert run(capsys, "policy", "--loops", str(other), "--schedule", "optimal", "--table-out", str(table))[0] == 0
    rep = record(capsys, two, tmp_path / "followed.mcap", "--schedule", "optimal", "--table", str(table))
    assert rep["total"]["ef_delta_theory"] is None
    for row in rep["loops"]:
        assert row["ef_delta_theory"] is None
        assert any("followed a decision table" in w for w in row["warnings"]), row["warnings"]
