"""No interval for an E[f(Δ)] that may be infinite: analyze and compare of state-aware logs.

Under max-error-state no loop's wait is bounded and its age's tail follows the errors, so for a
loop whose A has ρ(A) >= 1 (f unbounded) E[f(Δ)] may be infinite: its E[f(Δ)] rows (and a
network total that holds such a loop, and compare's differences of them) are printed without an
interval and say why, in the text, --json and --csv. error-threshold waits at most M slots after a
delivery (checked here on its log), so its E[f(Δ)] is finite exactly where the age-based policies'
is (docs/theory.md §Finiteness, for geometric(p): (1-p)ρ² < 1): at A = 1.2 on geometric:p=0.5 it
keeps its interval; on geometric:p=0.2 it is infinite, and the error's average, which grows with
it, loses its interval too. Everything else is as it was: checked against a direct numpy
recomputation from the logs read back through the readers (f(Δ) = Σ_{i<Δ} tr(A^i Σ A^iᵀ) by
matrix powers, batch means by reshaping the per-slot series, Student's t from scipy.stats), never
against printed text.
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from intervals import LoggedLoop, batch_interval, paired_ratio
from logs import CELL

from aoi_trace.commands.cli import main
from aoi_trace.recorders.mcaplog.network_reader import is_network_file, open_network_log
from aoi_trace.recorders.mcaplog.reader import open_log
from aoi_trace.simulator import concat_blocks

SLOTS = "20000"
ONE = ["--channel", "geometric:p=0.5", "--max-wait", "6", "--slots", SLOTS, "--seed", "3"]
TRIGGER = ["--policy", "error-threshold:delta=1.5", "--max-wait", "6"]
MARK = "(no interval: "
INTERVAL = "  ["  # how the text shows a mean's interval: "mean  [low, high]"


def run(args: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    assert main(args) == 0, args
    return capsys.readouterr().out


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Single-loop logs at A = 1.2 and 0.9 (optimal, and its replays under error-threshold, zero-wait,
    meas) and the docs' three-loop cell under round-robin and its replays under max-error-state and max-error."""
    folder = tmp_path_factory.mktemp("aware")
    out = {}

    def replay(name: str, of: str, *flags: str) -> None:
        out[name] = folder / f"{name}.mcap"
        assert main(["replay", str(out[of]), *flags, "-o", str(out[name])]) == 0

    for a, tag in (("1.2", "12"), ("0.9", "09")):
        out[f"opt{tag}"] = folder / f"opt{tag}.mcap"
        assert main(["record", "--A", a, *ONE, "--policy", "optimal", "-o", str(out[f"opt{tag}"])]) == 0
        replay(f"trig{tag}", f"opt{tag}", *TRIGGER)
    replay("zw12", "opt12", "--policy", "zero-wait")
    replay("meas12", "opt12", "--policy", "meas")
    out["zwinf"] = folder / "zwinf.mcap"  # (1 - 0.2) 1.2² = 1.152 >= 1: J infinite for every policy
    assert main(["record", "--A", "1.2", *ONE, "--channel", "geometric:p=0.2", "--policy", "zero-wait",
                 "-o", str(out["zwinf"])]) == 0  # fmt: skip
    replay("triginf", "zwinf", *TRIGGER)
    cell = folder / "cell.toml"
    cell.write_text(CELL)
    out["rr"] = folder / "rr.mcap"
    assert main(["record", "--loops", str(cell), "--schedule", "round-robin", "--slots", SLOTS, "--seed", "1",
                 "-o", str(out["rr"])]) == 0  # fmt: skip
    replay("state", "rr", "--schedule", "max-error-state")
    replay("maxerr", "rr", "--schedule", "max-error")
    return out


# --------------------------------------------------------------------------- the logs, read back
def loops_of(path: Path) -> tuple[list[LoggedLoop], str | None]:
    """The loops of a log (one for a single-loop log) and what reads the state in it, if anything
    (``"schedule"``, ``"policy"``), or ``"policy past the boundary"`` for error-threshold on a
    geometric(p) channel with (1-p)ρ² >= 1 (docs/theory.md §Finiteness)."""
    if is_network_file(path):
        with open_network_log(path) as log:
            config = log.config or {}
            blocks = [concat_blocks(list(log.loop_blocks(i))) for i in range(1, log.loops + 1)]
        entries = config["loops"]
        reader = "schedule" if config["schedule"] == "max-error-state" else None
    else:
        with open_log(path) as one:
            config = one.config or {}
            blocks = [concat_blocks(list(one.blocks()))]
        entries = [config]
        reader = "policy" if str(config["policy"]).startswith("error-threshold") else None
        rho = float(np.max(np.abs(np.linalg.eigvals(np.atleast_2d(config["A"])))))
        p = float(str(config["channel"]).removeprefix("geometric:p="))
        if reader and (1 - p) * rho**2 >= 1:
            reader = "policy past the boundary"
    loops = [LoggedLoop(e, b) for e, b in zip(entries, blocks, strict=True)]
    return loops, reader


def assert_interval(got: dict[str, Any], want: tuple[float, float, float]) -> None:
    assert [got["mean"], got["ci95_low"], got["ci95_high"]] == pytest.approx(list(want), rel=1e-9)


def marked(loops: list[LoggedLoop], reader: str | None) -> list[str | None]:
    """Per loop: "may" where E[f(Δ)] may be infinite (a schedule that reads the state and ρ(A) >= 1),
    "is" where it is (error-threshold past the finiteness boundary), else None."""
    if reader == "policy past the boundary":
        return ["is" for _ in loops]
    return ["may" if reader == "schedule" and lp.rho >= 1.0 - 1e-12 else None for lp in loops]


def test_error_threshold_waits_at_most_max_wait_so_its_age_is_capped_by_the_delays(logs: dict[str, Path]) -> None:
    """Why its E[f(Δ)] is finite where the channel's moment is: Δ <= Y_{k-1} + M + Y_k in every cycle."""
    (lp,), _ = loops_of(logs["trig12"])
    dep = lp.block.departures
    ends = dep.slot - int(lp.block.slot[0])
    waits = np.diff(np.concatenate(([0], ends))) - dep.transmission
    assert waits.min() >= 0 and waits.max() <= 6
    cap = np.concatenate(([0], dep.transmission[:-1])) + 6 + dep.transmission
    first = np.concatenate(([0], ends[:-1]))
    for k in range(len(ends)):
        assert lp.block.aoi[first[k] : ends[k]].max(initial=0) <= cap[k]


# --------------------------------------------------------------------------- analyze
ANALYZED = ["trig12", "trig09", "triginf", "opt12", "zw12", "meas12", "state", "rr", "maxerr"]


@pytest.mark.parametrize("name", ANALYZED)
def test_analyze_drops_the_interval_of_e_f_delta_exactly_where_it_may_be_infinite(
    logs: dict[str, Path], name: str, capsys: pytest.CaptureFixture[str]
) -> None:
    path = logs[name]
    loops, reader = loops_of(path)
    marks = marked(loops, reader)
    # by hand: the arm (ρ = 1.15) and the camera (ρ = 1) under max-error-state; error-threshold on geometric:p=0.2
    assert marks == {"triginf": ["is"], "state": [None, "may", "may"]}.get(name, [None] * len(loops))
    out = json.loads(run(["analyze", str(path), "--json"], capsys))
    rows = out["loops"] if "loops" in out else [out]
    for lp, mark, row in zip(loops, marks, rows, strict=True):
        b, m = row["batches"], row["batch_slots"]
        f, sq = lp.f(), lp.sq()
        assert row["time_avg_sq_error"]["mean"] == pytest.approx(float(sq.mean()), rel=1e-9)
        if mark == "is":  # the error's average grows with f's: no interval either
            assert row["time_avg_sq_error"]["ci95_low"] is None and row["lq_cost"]["ci95_low"] is None
        else:
            assert_interval(row["time_avg_sq_error"], batch_interval(sq, b, m, cut=True))  # the error: unchanged
        assert row["ef_delta_empirical"]["mean"] == pytest.approx(float(f.mean()), rel=1e-9)  # the number: unchanged
        assert row["sq_error_minus_ef_delta"]["mean"] == pytest.approx(float((sq - f).mean()), rel=1e-9, abs=1e-12)
        if mark:
            why = row["ef_delta_no_interval"]
            assert why is not None and f"ρ(A) = {lp.rho:.3g}" in why
            assert why.startswith("E[f(Δ)] is infinite") if mark == "is" else "may be infinite" in why
            for key in ("ef_delta_empirical", "sq_error_minus_ef_delta", "lq_cost_from_aoi"):
                assert row[key]["ci95_low"] is None and row[key]["ci95_high"] is None, key
        else:
            assert row["ef_delta_no_interval"] is None
            assert_interval(row["ef_delta_empirical"], batch_interval(f, b, m, cut=True))
            assert row["lq_cost_from_aoi"]["ci95_low"] is not None
    if "total" in out:
        total = out["total"]
        w = np.array([lp.weight for lp in loops])
        f_total = sum(wi * lp.f() for wi, lp in zip(w, loops, strict=True))
        sq_total = sum(wi * lp.sq() for wi, lp in zip(w, loops, strict=True))
        # the total's batches are the longest any loop needs
        b, m = min(r["batches"] for r in rows), max(r["batch_slots"] for r in rows)
        assert_interval(total["time_avg_sq_error"], batch_interval(sq_total, b, m, cut=True))
        assert total["ef_delta_empirical"]["mean"] == pytest.approx(float(f_total.mean()), rel=1e-9)
        if any(marks):
            assert total["ef_delta_empirical"]["ci95_low"] is None and total["ef_delta_empirical"]["ci95_high"] is None
            assert "loop 2 (arm) and loop 3 (camera)" in total["ef_delta_no_interval"]
        else:
            assert total["ef_delta_no_interval"] is None
            assert_interval(total["ef_delta_empirical"], batch_interval(f_total, b, m, cut=True))
    # the text: the E[f(Δ)] rows say why they have no interval, exactly where they have none
    text = run(["analyze", str(path)], capsys).splitlines()
    ef_lines = [line for line in text if "E[f(Δ)] empirical" in line]
    for line, mark in zip(ef_lines, [*marks, any(marks)] if "total" in out else marks, strict=True):
        assert (MARK in line) == bool(mark) and (INTERVAL in line) == (not mark), line
    cost_lines = [line for line in text if "tr(PΣ) + E[f_W(Δ)] from Δ" in line]
    for line, mark in zip(cost_lines, marks, strict=True):
        assert (MARK in line) == bool(mark) and (INTERVAL in line) == (not mark), line
    sq_lines = [line for line in text if "time-average ||x - x̂||²" in line]
    for line, mark in zip(sq_lines, marks, strict=True):
        assert (INTERVAL in line) == (mark != "is"), line
    # the CSV: empty interval columns and the reason, per loop
    table = list(csv.DictReader(io.StringIO(run(["analyze", str(path), "--csv"], capsys))))
    for lp, mark, row in zip(loops, marks, table, strict=True):
        assert (row["ef_delta_empirical_ci95_low"] == "" == row["ef_delta_empirical_ci95_high"]) == bool(mark)
        assert (row["ef_delta_no_interval"] != "") == bool(mark)
        assert float(row["ef_delta_empirical"]) == pytest.approx(float(lp.f().mean()), rel=1e-9)
        assert (row["time_avg_sq_error_ci95_low"] != "") == (mark != "is")


# --------------------------------------------------------------------------- compare, one loop
@pytest.mark.parametrize(
    ("first", "second", "mark"),
    [("opt12", "trig12", None), ("opt09", "trig09", None), ("opt12", "zw12", None), ("zwinf", "triginf", "is")],
)
def test_compare_drops_the_interval_of_the_e_f_delta_difference_where_it_is_infinite(
    logs: dict[str, Path], first: str, second: str, mark: str | None, capsys: pytest.CaptureFixture[str]
) -> None:
    (a,), _ = loops_of(logs[first])
    (b,), reader = loops_of(logs[second])
    assert marked([b], reader) == [mark]
    rep = json.loads(run(["compare", str(logs[first]), str(logs[second]), "--json"], capsys))
    assert rep["paired"]
    diff = rep["ef_delta_difference"]
    want = paired_ratio(a, b, diff["batches"], diff["batch_length"])
    assert diff["mean"] == pytest.approx(want[0], rel=1e-9)  # the number: unchanged
    # each log's renewal estimate Σζ/ΣL over all its cycles
    for side, lp in (("first", a), ("second", b)):
        z, length = lp.cycles()
        assert rep[side]["ef_delta"]["mean"] == pytest.approx(float(z.sum() / length.sum()), rel=1e-9)
    # the first log past the boundary is zero-wait, whose J is infinite too (tests/commands/test_compare_infinite.py)
    assert (rep["first"]["ef_delta"]["ci95_low"] is not None) == (rep["first"]["ef_delta_no_interval"] is None)
    assert (rep["first"]["ef_delta_no_interval"] is None) == (not mark)
    if mark:
        assert rep["second"]["ef_delta_no_interval"].startswith("E[f(Δ)] is infinite: with ρ(A) = 1.2,")
        assert rep["second"]["ef_delta_no_interval"] in rep["ef_delta_no_interval"]
        assert rep["second"]["ef_delta"]["ci95_low"] is None and rep["second"]["ef_delta"]["ci95_high"] is None
        for key in ("ef_delta_difference", "ef_delta_difference_unpaired"):
            assert rep[key]["ci95_low"] is None and rep[key]["ci95_high"] is None, key
        assert rep["ef_delta_width_ratio"] is None
    else:
        assert rep["ef_delta_no_interval"] is None and rep["second"]["ef_delta_no_interval"] is None
        assert_interval(diff, want)
        assert rep["second"]["ef_delta"]["ci95_low"] is not None
    # the squared error's paired difference: the batch-means interval of the per-slot difference, unchanged
    sq = rep["sq_error_difference"]
    if not mark:
        assert_interval(sq, batch_interval(b.sq() - a.sq(), sq["batches"], sq["batch_length"]))
    # ranked as before: on the squared error when a policy reads the state
    assert rep["ranked_on"] == ("sq_error" if reader else "ef_delta")
    text = run(["compare", str(logs[first]), str(logs[second])], capsys)
    block = text[text.index("E[f(Δ)], the renewal estimate") :].splitlines()
    assert [MARK in line for line in block[1:4]] == [bool(mark), bool(mark), bool(mark)]
    assert ("unpaired [" in block[3]) == (not mark)


# --------------------------------------------------------------------------- compare, networks
@pytest.mark.parametrize(("second", "marks"), [("state", [None, "may", "may"]), ("maxerr", [None, None, None])])
def test_network_compare_drops_the_intervals_of_the_loops_and_total_whose_e_f_delta_may_be_infinite(
    logs: dict[str, Path], second: str, marks: list[str | None], capsys: pytest.CaptureFixture[str]
) -> None:
    la, _ = loops_of(logs["rr"])
    lb, reader = loops_of(logs[second])
    assert marked(lb, reader) == marks
    rep = json.loads(run(["compare", str(logs["rr"]), str(logs[second]), "--json"], capsys))
    assert rep["paired"]
    for a, b, mark, loop in zip(la, lb, marks, rep["loops"], strict=True):
        diff = loop["ef_delta_difference"]
        want = paired_ratio(a, b, diff["batches"], diff["batch_length"])
        assert diff["mean"] == pytest.approx(want[0], rel=1e-9)
        why, why_second = loop["ef_delta_no_interval"], loop["second"]["ef_delta_no_interval"]
        assert (why is not None) == bool(mark) == (why_second is not None)
        assert loop["first"]["ef_delta_no_interval"] is None and loop["first"]["ef_delta"]["ci95_low"] is not None
        if mark:
            assert diff["ci95_low"] is None and loop["second"]["ef_delta"]["ci95_low"] is None
        else:
            assert_interval(diff, want)
        assert loop["sq_error_difference"]["ci95_low"] is not None
        assert loop["ranked_on"] == ("sq_error" if reader else "ef_delta")
    total = rep["total"]
    w = [lp.weight for lp in la]
    per_slot = {
        key: sum(wi * (getattr(b, key)() - getattr(a, key)()) for wi, a, b in zip(w, la, lb, strict=True))
        for key in ("sq", "f")
    }
    for key, series in (("sq_error_difference", per_slot["sq"]), ("ef_delta_difference", per_slot["f"])):
        d = total[key]
        assert d["mean"] == pytest.approx(float(series.mean()), rel=1e-9)
        if key == "ef_delta_difference" and any(marks):
            assert d["ci95_low"] is None and d["ci95_high"] is None
            assert total["ef_delta_difference_unpaired"]["ci95_low"] is None
            assert "loop 2 (arm) and loop 3 (camera)" in total["ef_delta_no_interval"]
            assert total["second"]["ef_delta_empirical"]["ci95_low"] is None
            assert total["first"]["ef_delta_empirical"]["ci95_low"] is not None
        else:
            assert_interval(d, batch_interval(series, d["batches"], d["batch_length"]))
    assert total["ranked_on"] == ("sq_error" if reader else "ef_delta")
    if not any(marks):
        assert total["ef_delta_no_interval"] is None
    text = run(["compare", str(logs["rr"]), str(logs[second])], capsys)
    # each marked loop's second log and difference, and the total's
    assert text.count(MARK) == 2 * sum(map(bool, marks)) + (2 if any(marks) else 0)
