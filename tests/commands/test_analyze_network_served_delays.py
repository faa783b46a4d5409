"""analyze and compare of a network log: a loop whose J another loop's delays make infinite has no interval.

While the channel carries a packet of loop j, loop i's age grows by its delay Y_j, so J_i is
infinite when E[ρ(A_i)^{2 Y_j}] diverges for a loop j the channel serves at a positive rate
(docs/theory.md §Finiteness). The cell: a stable loop on long geometric:p=0.1 delays ("slow") and an
unstable one on short ones ("arm", A = 1.1 on geometric:p=0.9): the arm's own delays are inside the
boundary ((1 - 0.9) 1.1² = 0.121), the slow loop's are past it ((1 - 0.1) 1.1² = 1.089), both derived
here from the logged configuration. The exact theory of round-robin says the arm's J is infinite;
under max-error (no exact theory) analyze and compare now say so too, where they printed an interval.
Which loops the log serves is read from its message indexes (``NetworkLogReader.served``), checked
against the departures read back, on a log of cyclic:2, which never serves the slow loop.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from logs import geometric_cell, record_cell

from aoi_trace.commands.cli import main
from aoi_trace.recorders.mcaplog.network_reader import open_network_log
from aoi_trace.simulator import concat_blocks

LOOPS = [("slow", 0.5, 0.1), ("arm", 1.1, 0.9)]  # name, A, p of geometric:p


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[tuple[str, float], Path]:
    folder = tmp_path_factory.mktemp("served")
    return {
        (schedule, 1.0): record_cell(folder, geometric_cell(LOOPS), schedule, slots=6000, seed=2,
                                     name=schedule.replace(":", "-"))
        for schedule in ("max-error", "round-robin", "cyclic:2")
    }  # fmt: skip


def run_json(args: list[str], capsys: pytest.CaptureFixture[str]) -> dict:
    capsys.readouterr()
    assert main([*args, "--json"]) == 0, args
    return json.loads(capsys.readouterr().out)


def past_boundary_by_served_delays(path: Path) -> list[bool]:
    """Per loop i: whether (1 - p_j) ρ(A_i)² >= 1 for the geometric(p_j) delays of a loop j != i with departures."""
    with open_network_log(path) as log:
        entries = (log.config or {})["loops"]
        served = [len(concat_blocks(list(log.loop_blocks(j))).departures.slot) > 0 for j in (1, 2)]
    p = [float(str(e["channel"]).removeprefix("geometric:p=")) for e in entries]
    rho = [float(np.max(np.abs(np.linalg.eigvals(np.atleast_2d(e["A"]))))) for e in entries]
    own = [(1 - p[i]) * rho[i] ** 2 >= 1 for i in range(2)]
    assert own == [False, False]  # neither loop's own delays are past the boundary
    return [any(served[j] and (1 - p[j]) * rho[i] ** 2 >= 1 for j in range(2) if j != i) for i in range(2)]


def test_the_exact_theory_says_the_slow_loops_delays_make_the_arms_j_infinite(
    logs: dict[tuple[str, float], Path], capsys: pytest.CaptureFixture[str]
) -> None:
    out = run_json(["analyze", str(logs["round-robin", 1.0])], capsys)
    assert [row["ef_delta_theory"] is None for row in out["loops"]] == [False, True]
    assert past_boundary_by_served_delays(logs["round-robin", 1.0]) == [False, True]


def test_under_max_error_the_arm_and_the_totals_have_no_interval_and_say_why(
    logs: dict[tuple[str, float], Path], capsys: pytest.CaptureFixture[str]
) -> None:
    path = logs["max-error", 1.0]
    assert past_boundary_by_served_delays(path) == [False, True]
    out = run_json(["analyze", str(path)], capsys)
    slow, arm = out["loops"]
    for key in ("time_avg_sq_error", "ef_delta_empirical", "lq_cost"):
        assert arm[key]["ci95_low"] is None and arm[key]["ci95_high"] is None, key
        assert arm[key]["mean"] > 0  # the mean stays
        assert slow[key]["ci95_low"] is not None and slow[key]["ci95_high"] is not None, key
        assert out["total"][key]["ci95_low"] is None, key
    why = arm["ef_delta_no_interval"]
    assert why.startswith("E[f(Δ)] is infinite: with ρ(A) = 1.1, the delays of loop 1's geometric:p=0.1")
    assert slow["ef_delta_no_interval"] is None
    assert "loop 2 (arm) is infinite" in out["total"]["sq_error_no_interval"]


@pytest.mark.parametrize(("schedule", "want"), [("max-error", (True, True)), ("cyclic:2", (False, True))])
def test_the_reader_says_which_loops_the_log_serves(
    logs: dict[tuple[str, float], Path], schedule: str, want: tuple[bool, bool]
) -> None:
    with open_network_log(logs[schedule, 1.0]) as log:
        departures = tuple(len(concat_blocks(list(log.loop_blocks(j))).departures.slot) > 0 for j in (1, 2))
        assert log.served() == departures == want


def test_compare_ranks_nothing_on_the_arm(
    logs: dict[tuple[str, float], Path], capsys: pytest.CaptureFixture[str]
) -> None:
    out = run_json(["compare", str(logs["max-error", 1.0]), str(logs["round-robin", 1.0])], capsys)
    arm = out["loops"][1]
    for side in ("first", "second"):
        assert arm[side]["ef_delta"]["ci95_low"] is None, side
        assert arm[side]["time_avg_sq_error"]["ci95_low"] is None, side
    assert arm["better"] is None and arm["unranked"]
