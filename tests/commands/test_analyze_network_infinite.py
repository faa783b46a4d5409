"""analyze of a network log: no interval for a loop whose J is infinite, nor for a total that holds one.

A loop's age at a delivery is at least the delay Y of the packet just delivered (of it or of a
loop served before it), so its J = E[f(Δ)] is infinite when E[ρ^{2Y}] diverges for the delays of
a loop the channel serves (docs/theory.md §Finiteness), whatever the schedule: for geometric(p)
delays where ``(1 - p) ρ(A)² >= 1``, derived here from the logged A and p of every loop served.
The cell has one loop past that boundary through its own delays (A = 1.2 on geometric:p=0.2:
1.152), one unstable loop inside it (A = 1.05 on geometric:p=0.5, and 0.882 against the first
loop's delays) and a stable one. Under max-error and max-error-state (no exact theory) and
round-robin (one), the first loop's squared error, E[f(Δ)] and cost have no interval, in the text
(a reason in words), --json (null, with ``ef_delta_no_interval``) and --csv (empty cells); so have
the totals Σ w ||x - x̂||², Σ w f(Δ) and Σ w (x'Qx + u'Ru) (``sq_error_no_interval``,
``lq_cost_no_interval``), unless that loop's weight is 0 (under round-robin: max-error and
max-error-state never serve a loop of weight 0, whose unstable plant then leaves the
floating-point range). Everywhere else the intervals are those recomputed with numpy from the log
read back through the network reader (batch means by reshaping the per-slot series, Student's t
from scipy.stats).
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path
from typing import Any

import intervals
import numpy as np
import pytest
from logs import geometric_cell, record_cell

from aoi_trace.commands.cli import main
from aoi_trace.recorders.mcaplog.network_reader import open_network_log
from aoi_trace.simulator import concat_blocks

SLOTS = 4000
LOOPS = [("heavy", 1.2, 0.2), ("mild", 1.05, 0.5), ("calm", 0.5, 0.5)]  # name, A, p of geometric:p
SCHEDULES = ["max-error", "max-error-state", "round-robin"]
RUNS = [(schedule, 1.0) for schedule in SCHEDULES] + [("round-robin", 0.0)]  # (schedule, the heavy loop's weight)
INTERVAL = "  ["  # how the text shows a mean's interval: "mean  [low, high]"
ESTIMATES = ("time_avg_sq_error", "ef_delta_empirical", "sq_error_minus_ef_delta", "lq_cost", "lq_cost_from_aoi")


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[tuple[str, float], Path]:
    """The cell under each schedule with the heavy loop at weight 1, and under round-robin at weight 0."""
    folder = tmp_path_factory.mktemp("netinf")
    return {
        (schedule, weight): record_cell(folder, geometric_cell(LOOPS, {"heavy": weight}), schedule, slots=SLOTS,
                                        seed=1, name=f"{schedule}-{weight:g}")
        for schedule, weight in RUNS
    }  # fmt: skip


def run(args: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    capsys.readouterr()
    assert main(args) == 0, args
    return capsys.readouterr().out


def read_back(path: Path) -> tuple[list[dict[str, Any]], list[Any]]:
    """The logged loops' configuration and each loop's slots, through the network reader."""
    with open_network_log(path) as log:
        entries = (log.config or {})["loops"]
        blocks = [concat_blocks(list(log.loop_blocks(i))) for i in range(1, log.loops + 1)]
    return entries, blocks


def past_boundary(entries: list[dict[str, Any]], blocks: list[Any]) -> list[bool]:
    """Per loop: whether (1 - p_j) ρ(A_i)² >= 1 for the geometric(p_j) delays of a loop j the log shows served."""
    served = [float(str(e["channel"]).removeprefix("geometric:p=")) for e, b in zip(entries, blocks, strict=True)
              if len(b.departures.slot) > 0]  # fmt: skip
    rho = [float(np.max(np.abs(np.linalg.eigvals(np.atleast_2d(e["A"]))))) for e in entries]
    return [max((1.0 - p) * r**2 for p in served) >= 1.0 for r in rho]


def f_of(A: float, sigma: float, aoi: np.ndarray) -> np.ndarray:
    """f(Δ) = σ² (a^{2Δ} - 1) / (a² - 1) of a scalar plant, at every slot."""
    return sigma * (A ** (2.0 * aoi) - 1.0) / (A * A - 1.0)


def series(entry: dict[str, Any], block: Any) -> dict[str, np.ndarray]:
    """A scalar loop's per-slot ||x - x̂||², f(Δ) and x'Qx + u'Ru (Q = R = 1, the LQR defaults)."""
    A, sigma = float(np.squeeze(entry["A"])), float(np.squeeze(entry["Sigma"]))
    e = (block.x - block.x_hat)[:, 0]
    return {
        "time_avg_sq_error": e * e,
        "ef_delta_empirical": f_of(A, sigma, block.aoi.astype(float)),
        "lq_cost": block.x[:, 0] ** 2 + block.u[:, 0] ** 2,
    }


def batch_interval(values: np.ndarray, length: int) -> list[float]:
    """The mean of a non-negative per-slot series and its 95 % interval from batches of ``length`` slots."""
    return list(intervals.batch_interval(values, len(values) // length, length, cut=True))


def assert_has(got: dict[str, Any], want: list[float]) -> None:
    assert [got["mean"], got["ci95_low"], got["ci95_high"]] == pytest.approx(want, rel=1e-9)


def assert_none(got: dict[str, Any], mean: float) -> None:
    assert got["ci95_low"] is None and got["ci95_high"] is None
    assert got["mean"] == pytest.approx(mean, rel=1e-9)  # the number stays


@pytest.mark.parametrize(("schedule", "weight"), RUNS)
def test_json_has_no_interval_exactly_where_a_loops_j_is_infinite(
    logs: dict[tuple[str, float], Path], schedule: str, weight: float, capsys: pytest.CaptureFixture[str]
) -> None:
    path = logs[schedule, weight]
    entries, blocks = read_back(path)
    past = past_boundary(entries, blocks)
    assert len(blocks[0].departures.slot) > 0  # the heavy loop is served (max-error never serves the calm one)
    assert past == [True, False, False]  # (1-p)ρ² = 1.152 for the heavy loop, below 1 for the rest
    out = json.loads(run(["analyze", str(path), "--json"], capsys))
    aware = schedule == "max-error-state"
    per_loop = []
    for row, entry, block, infinite in zip(out["loops"], entries, blocks, past, strict=True):
        s = series(entry, block)
        per_loop.append(s)
        rho = abs(float(np.squeeze(entry["A"])))
        if infinite:
            for key in ESTIMATES:
                assert row[key]["ci95_low"] is None and row[key]["ci95_high"] is None, key
            assert_none(row["time_avg_sq_error"], float(s["time_avg_sq_error"].mean()))
            assert_none(row["lq_cost"], float(s["lq_cost"].mean()))
            assert row["theorem1_consistent"] is None and row["lq_cost_consistent"] is None
            if schedule == "round-robin":  # the exact theory says so (its J is infinite: no theory figure)
                assert row["ef_delta_theory"] is None and row["ef_delta_no_interval"] is None
                assert any(w.startswith("J = E[f(Δ)] is infinite") for w in row["warnings"])
            else:
                assert row["ef_delta_no_interval"].startswith("E[f(Δ)] is infinite: with ρ(A) = 1.2")
        else:
            length = row["batch_slots"]
            assert_has(row["time_avg_sq_error"], batch_interval(s["time_avg_sq_error"], length))
            assert_has(row["lq_cost"], batch_interval(s["lq_cost"], length))
            if aware and rho >= 1.0:  # a schedule reading the state: E[f(Δ)] may be infinite
                assert row["ef_delta_empirical"]["ci95_low"] is None
                assert row["ef_delta_no_interval"].startswith("under a schedule that reads the state")
            else:
                assert_has(row["ef_delta_empirical"], batch_interval(s["ef_delta_empirical"], length))
                assert row["ef_delta_no_interval"] is None
    total = out["total"]
    weights = [float(e.get("weight", 1.0)) for e in entries]
    assert weights == [weight, 1.0, 1.0]
    sums = {key: sum(w * s[key] for w, s in zip(weights, per_loop, strict=True)) for key in per_loop[0]}
    holds = any(inf and w > 0.0 for inf, w in zip(past, weights, strict=True))
    length = max(row["batch_slots"] for row in out["loops"])  # the longest batches any loop needs
    for key, why in (("time_avg_sq_error", "sq_error_no_interval"), ("lq_cost", "lq_cost_no_interval")):
        if holds:
            assert_none(total[key], float(sums[key].mean()))
            assert "loop 1 (heavy) is infinite" in total[why]
        else:
            assert_has(total[key], batch_interval(sums[key], length))
            assert total[why] is None
    if holds:
        assert_none(total["ef_delta_empirical"], float(sums["ef_delta_empirical"].mean()))
        assert "loop 1 (heavy) is infinite" in total["ef_delta_no_interval"]
    elif aware:  # the mild loop (ρ = 1.05) may make it infinite
        assert total["ef_delta_empirical"]["ci95_low"] is None and "loop 2 (mild)" in total["ef_delta_no_interval"]
    else:
        assert_has(total["ef_delta_empirical"], batch_interval(sums["ef_delta_empirical"], length))
        assert total["ef_delta_no_interval"] is None


@pytest.mark.parametrize("schedule", ["max-error", "max-error-state"])
def test_csv_leaves_the_infinite_loops_interval_cells_empty_and_says_why(
    logs: dict[tuple[str, float], Path], schedule: str, capsys: pytest.CaptureFixture[str]
) -> None:
    path = logs[schedule, 1.0]
    past = past_boundary(*read_back(path))
    rows = list(csv.DictReader(io.StringIO(run(["analyze", str(path), "--csv"], capsys))))
    assert [r["path"] for r in rows] == [f"{path}#loop={i}" for i in (1, 2, 3)]
    for row, infinite in zip(rows, past, strict=True):
        for key in ("time_avg_sq_error", "ef_delta_empirical", "lq_cost"):
            assert row[key] != ""  # the mean stays
            assert (row[f"{key}_ci95_low"] == "" and row[f"{key}_ci95_high"] == "") == (
                infinite or (key == "ef_delta_empirical" and schedule == "max-error-state" and row["path"][-1] == "2")
            ), (row["path"], key)
        assert row["ef_delta_no_interval"].startswith("E[f(Δ)] is infinite") == infinite


@pytest.mark.parametrize("schedule", ["max-error-state", "round-robin"])
def test_text_says_why_in_words_and_shows_no_bracket_where_there_is_no_interval(
    logs: dict[tuple[str, float], Path], schedule: str, capsys: pytest.CaptureFixture[str]
) -> None:
    text = run(["analyze", str(logs[schedule, 1.0])], capsys)
    heavy = text.split("loop 1 (heavy")[1].split("loop 2 (mild")[0].splitlines()
    for label in ("time-average ||x - x̂||²", "E[f(Δ)] empirical", "cost x'Qx + u'Ru", "tr(PΣ) + E[f_W(Δ)] from Δ"):
        (line,) = [ln for ln in heavy if ln.strip().startswith(label)]
        assert INTERVAL not in line, line
    if schedule == "max-error-state":  # no exact theory: the reason is on the row (the theory's is a warning)
        (line,) = [ln for ln in heavy if ln.strip().startswith("E[f(Δ)] empirical")]
        assert "(no interval: E[f(Δ)] is infinite" in line
    for weight in (1.0, 0.0):
        if (schedule, weight) not in logs:
            continue
        total = run(["analyze", str(logs[schedule, weight])], capsys).split("total (weighted)")[1].splitlines()
        for label in ("time-average Σ w ||x - x̂||²", "Σ w E[f(Δ)] empirical", "cost Σ w (x'Qx + u'Ru)"):
            (line,) = [ln for ln in total if ln.strip().startswith(label)]
            if weight > 0.0:
                assert INTERVAL not in line and "(no interval: J = E[f(Δ)] of loop 1 (heavy) is infinite" in line, line
            else:  # at weight 0 the heavy loop is not in the totals
                assert INTERVAL in line and "no interval" not in line, line
