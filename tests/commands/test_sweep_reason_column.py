"""The sweep's rows carry analyze --csv's ``ef_delta_no_interval``: why a row's E[f(Δ)] has no interval.

Each point's task (:func:`aoi_trace.commands.sweep_grid.run_point`, run here in-process: no Dask
cluster) keeps its log; the row's reason is the one ``analyze --csv`` gives that log, and it is set
exactly where the theory says: for error-threshold past docs/theory.md §Finiteness's boundary
((1 - p) ρ(A)² >= 1, derived here from A and p), and for a loop with ρ(A) >= 1 under max-error-state
(and the total that holds it). A results file written before the column existed reads back with
the column empty.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

import pytest

from aoi_trace.commands.cli import main
from aoi_trace.commands.sweep_grid import load_sweep, run_point

pd = pytest.importorskip("pandas")
pytest.importorskip("pyarrow")

from aoi_trace.commands.sweep import read_results, results_frame, write_results  # noqa: E402

ONE = """
slots = 3000
seeds = [1]
[base]
channel = "geometric:p=0.2"
max_wait = 6
[grid]
A = [0.9, 1.2]
policy = ["zero-wait", "error-threshold:delta=3"]
"""
NETWORK = """
slots = 3000
seeds = [1]
[base]
[[base.loop]]
name = "unstable"
A = 1.2
channel = "geometric:p=0.5"
[[base.loop]]
name = "calm"
A = 0.9
channel = "geometric:p=0.5"
[grid]
schedule = ["round-robin", "max-error-state"]
"""


def swept(tmp_path: Path, text: str) -> tuple[list[dict], dict[str, int]]:
    spec = tmp_path / "s.toml"
    spec.write_text(text)
    sweep = load_sweep(spec)
    logs = tmp_path / "logs"
    logs.mkdir()
    rows = [r for p in sweep.points for r in run_point(p, str(logs)).to_rows()]
    assert all(r["error"] is None for r in rows), rows
    return rows, {p.key: p.index for p in sweep.points}


def csv_reasons(log: str, capsys: pytest.CaptureFixture[str]) -> list[str]:
    capsys.readouterr()
    assert main(["analyze", log, "--csv"]) == 0
    return [r["ef_delta_no_interval"] for r in csv.DictReader(io.StringIO(capsys.readouterr().out))]


def test_a_single_loop_rows_reason_is_analyzes_and_set_past_the_boundary(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rows, order = swept(tmp_path, ONE)
    out = tmp_path / "r.parquet"
    write_results(out, rows, order)
    df = pd.read_parquet(out)
    assert "ef_delta_no_interval" in df.columns
    for _, row in df.iterrows():
        past = (1 - 0.2) * row["A"] ** 2 >= 1.0  # 1.152 at A = 1.2, 0.648 at 0.9
        why = row["ef_delta_no_interval"]
        if past and row["policy"].startswith("error-threshold"):
            assert isinstance(why, str) and why.startswith("E[f(Δ)] is infinite")
        else:
            assert pd.isna(why)  # an empty cell
        assert pd.isna(row["ef_delta_empirical_ci95_low"]) == past  # J infinite: no interval, whatever the policy
        (want,) = csv_reasons(row["log"], capsys)
        assert (why if isinstance(why, str) else "") == want


def test_a_network_rows_reason_is_analyzes_per_loop_and_for_the_total(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rows, order = swept(tmp_path, NETWORK)
    df = results_frame(rows, order)
    for schedule, point in df.groupby("schedule", sort=False):
        aware = schedule == "max-error-state"
        loops = point[point["loop"] > 0].sort_values("loop")
        # ρ(A) = 1.2 and 0.9: the unstable loop's E[f(Δ)] may be infinite under a schedule reading the state
        assert [isinstance(w, str) for w in loops["ef_delta_no_interval"]] == [aware, False]
        (total,) = point.loc[point["loop"] == 0, "ef_delta_no_interval"]
        assert isinstance(total, str) == aware and (not aware or "loop 1 (unstable)" in total)
        want = csv_reasons(loops["log"].iloc[0], capsys)
        assert [w if isinstance(w, str) else "" for w in loops["ef_delta_no_interval"]] == want


def test_rows_of_an_older_results_file_without_the_column_read_back_empty(tmp_path: Path) -> None:
    rows, order = swept(tmp_path, ONE)
    older = tmp_path / "old.parquet"
    results_frame(rows, order).drop(columns=["ef_delta_no_interval"]).to_parquet(older, index=False)
    back = read_results(older)
    assert all("ef_delta_no_interval" not in r for r in back)
    again = results_frame(back, order)
    assert again["ef_delta_no_interval"].isna().all()
    assert again["time_avg_sq_error"].tolist() == pytest.approx([r["time_avg_sq_error"] for r in rows])
