"""The paper's reproductions: `table`, `figure` and `demo`."""

from __future__ import annotations

import json

import pytest
from geometric_closed_forms import meas_beta, meas_e_delta, zero_wait_e_delta

from aoi_trace.analysis.paper import PAPER_TABLE1
from aoi_trace.commands.cli import main

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def test_table_json_rows_from_theory_and_recorded_runs(capsys):
    assert main(["table", "--slots", "40000", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["p"] for r in rows] == sorted(PAPER_TABLE1)
    keys = {
        "p",
        "zero_wait_theory",
        "zero_wait_sim",
        "meas_theory",
        "meas_sim",
        "optimal_theory",
        "paper_zero_wait",
        "paper_meas",
    }
    for r in rows:
        assert keys <= r.keys()
        p = r["p"]
        assert r["zero_wait_theory"] == pytest.approx(zero_wait_e_delta(p), abs=1e-9)
        # A = 1: J = E[Δ]; floored MEAS with β from o(β) = 0 in closed form (tests/geometric_closed_forms.py)
        assert r["meas_theory"] == pytest.approx(meas_e_delta(p, "floor"), abs=1e-9)
        # the optimum lies between the continuous-wait infimum and the better rounding of MEAS
        bound = min(meas_e_delta(p, "floor"), meas_e_delta(p, "ceil"))
        assert meas_e_delta(p, "continuous") - 1e-9 <= r["optimal_theory"] <= bound + 1e-9
        for sim in (r["zero_wait_sim"], r["meas_sim"]):
            half = sim["ci95_high"] - sim["mean"]
            assert half > 0 and sim["mean"] - sim["ci95_low"] == pytest.approx(half, rel=1e-9)
    # the short runs are near the theory where cycles are short: within 4 half-widths (8 standard errors)
    fast = [r for r in rows if r["p"] >= 0.2]
    for r in fast:
        for sim, theory in ((r["zero_wait_sim"], r["zero_wait_theory"]), (r["meas_sim"], r["meas_theory"])):
            assert abs(sim["mean"] - theory) < 4 * (sim["ci95_high"] - sim["mean"])


def test_table_readable_output_has_the_paper_columns(capsys):
    assert main(["table", "--slots", "20000"]) == 0
    out = capsys.readouterr().out
    assert "zero-wait" in out and "simulated" in out
    for p in PAPER_TABLE1:
        (row,) = [line for line in out.splitlines() if line.split("|")[0].strip() == f"{p:g}"]
        zero_wait, meas = row.split("|")[1].split(), row.split("|")[2].split()
        assert zero_wait[0] == f"{zero_wait_e_delta(p):.4f}" and meas[0] == f"{meas_e_delta(p):.4f}"


@pytest.mark.parametrize("suffix", [".png", ".svg"])
def test_figures_are_written_by_suffix(tmp_path, capsys, suffix):
    waits = tmp_path / f"waits{suffix}"
    assert main(["figure", "waits", "-o", str(waits)]) == 0
    err = tmp_path / f"err{suffix}"
    assert main(["figure", "error-vs-p", "-o", str(err), "--slots", "5000"]) == 0
    for path in (waits, err):
        data = path.read_bytes()
        assert len(data) > 10_000
        if suffix == ".png":
            assert data.startswith(PNG_MAGIC)
        else:
            assert b"<svg" in data[:2000] and b"MEAS" in data


def test_figure_bad_suffix_or_directory_exit_2(tmp_path, capsys):
    assert main(["figure", "waits", "-o", str(tmp_path / "w.txt")]) == 2
    assert "must end in .png" in capsys.readouterr().err
    assert main(["figure", "waits", "-o", str(tmp_path / "no" / "w.png")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_demo_records_analyzes_and_draws(tmp_path, capsys, short_demo_figure):
    runs = tmp_path / "runs"
    assert main(["demo", "--runs", str(runs), "--slots", "20000", "--table-slots", "5000"]) == 0
    out = capsys.readouterr().out
    for policy in ("zero-wait", "meas", "optimal"):
        assert (runs / f"{policy}.mcap").stat().st_size > 10_000
        assert (runs / f"{policy}.rrd").read_bytes()[:4] == b"RRF2"  # a Rerun recording
        assert f"policy {policy}" in out
    assert (runs / "waits.png").read_bytes().startswith(PNG_MAGIC)
    assert (runs / "error-vs-p.png").read_bytes().startswith(PNG_MAGIC)
    assert "Table 1" in out


def test_paper_meas_column_is_floored_meas_up_to_simulation_noise() -> None:
    """What the paper's MEAS column is (docs/theory.md §MEAS, Table 1): floored MEAS, estimated by simulation.

    - p >= 0.2 reproduce the floored waits exactly (to the printed digits), and neither the ceiling nor
      continuous waits do (p = 0.4: 3.931 against the paper's 4; p = 0.2: the ceiling gives 8.728);
    - p = 0.01 and 0.05 are below the infimum over every policy, continuous waits included, which is
      β + E[Y] - 1/2 at the root of o: no exact evaluation of the model gives them;
    - p <= 0.1 lie less than 0.1 % below floored MEAS, within a simulation's noise.
    """
    for p, (paper_zw, paper_meas) in PAPER_TABLE1.items():
        assert zero_wait_e_delta(p) == pytest.approx(paper_zw, abs=1e-12)
        floor, ceil, cont = (meas_e_delta(p, r) for r in ("floor", "ceil", "continuous"))
        assert cont == pytest.approx(meas_beta(p) + 1 / p - 0.5, rel=1e-12)  # o(β) = 0 gives this
        if p >= 0.2:
            assert round(floor, 2) == pytest.approx(paper_meas, abs=1e-9)
        else:
            assert 0 < floor - paper_meas < 1e-3 * floor
    assert round(meas_e_delta(0.4, "continuous"), 2) != 4 and round(meas_e_delta(0.4, "ceil"), 2) != 4
    assert round(meas_e_delta(0.2, "ceil"), 2) != 8.70
    for p in (0.01, 0.05):
        assert PAPER_TABLE1[p][1] < meas_e_delta(p, "continuous")
