"""compare gives no interval, and ranks nothing, where a log's J is infinite.

For waits bounded by M (zero-wait, optimal, and error-threshold, which waits at most --max-wait
slots after a delivery), J = E[f(Δ)] is infinite exactly when E[ρ^{2Y}] is (docs/theory.md
§Finiteness): for geometric(p) delays, when (1 - p) ρ² >= 1, with ρ the largest modulus of A's
eigenvalues (Σ of full rank here). The boundary is derived here from the logged A (np.linalg.eigvals)
and p, independently of the code. Past it the time averages of ||x - x̂||² and f(Δ) grow with the
log: both logs' averages and both differences (paired and unpaired) have no interval, no width
ratio, a reason, and ``better`` is null with ``unranked`` saying why. Short of it every interval is
as it was, checked against a numpy recomputation from the logs read back (batch means of the
per-slot difference; the delta-method interval of the paired ratio Σζ/ΣL), never against printed
text. A network's loop whose own delays are past the boundary (its age at a delivery is at least
its delay, so its J is infinite under any schedule) loses its intervals, and so does a total that
holds it with a positive weight; a loop short of it, and a total without the other, keep theirs.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from intervals import LoggedLoop, batch_interval, paired_ratio

from aoi_trace.commands.cli import main
from aoi_trace.recorders.mcaplog.network_reader import open_network_log
from aoi_trace.recorders.mcaplog.reader import open_log
from aoi_trace.simulator import concat_blocks

SLOTS = "4000"
MARK = "(no interval: "
TRIGGER = ["--policy", "error-threshold:delta=3", "--max-wait", "6"]
SYSTEMS = {  # name: (A, p)
    "inf": ("1.2", 0.2),  # (1 - 0.2) 1.44 = 1.152
    "fin": ("1.2", 0.5),  # (1 - 0.5) 1.44 = 0.72
    "inf2": ("[[1.2, 0.3], [0.0, 0.5]]", 0.2),  # eigenvalues 1.2 and 0.5
    "fin2": ("[[0.9, 0.3], [0.0, 0.5]]", 0.2),
}
NETWORK = """
[[loop]]
name = "heavy"
A = 1.2
channel = "geometric:p=0.2"
weight = {w}
[[loop]]
name = "calm"
A = 0.9
channel = "geometric:p=0.5"
"""


def run(args: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    assert main(args) == 0, args
    return capsys.readouterr().out


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Per system: zero-wait, and its replays under optimal and error-threshold; two-loop networks under
    round-robin (the heavy loop's weight 1 or 0) and their replays under max-age and (weight 1: at weight
    0 it would never serve the heavy loop, whose state would leave the floating-point range) max-error-state."""
    folder = tmp_path_factory.mktemp("infinite")
    out: dict[str, Path] = {}
    for name, (a, p) in SYSTEMS.items():
        out[f"{name}-zw"] = folder / f"{name}-zw.mcap"
        assert main(["record", "--A", a, "--channel", f"geometric:p={p}", "--policy", "zero-wait", "--max-wait", "6",
                     "--slots", SLOTS, "--seed", "1", "-o", str(out[f"{name}-zw"])]) == 0  # fmt: skip
        for tag, flags in (("opt", ["--policy", "optimal"]), ("trig", TRIGGER)):
            out[f"{name}-{tag}"] = folder / f"{name}-{tag}.mcap"
            assert main(["replay", str(out[f"{name}-zw"]), *flags, "-o", str(out[f"{name}-{tag}"])]) == 0
    for w in (1, 0):
        toml = folder / f"net{w}.toml"
        toml.write_text(NETWORK.format(w=w))
        out[f"rr{w}"] = folder / f"rr{w}.mcap"
        assert main(["record", "--loops", str(toml), "--schedule", "round-robin", "--slots", SLOTS, "--seed", "1",
                     "-o", str(out[f"rr{w}"])]) == 0  # fmt: skip
        for tag, schedule in (("ma", "max-age"), ("mes", "max-error-state"))[: 2 if w else 1]:
            out[f"{tag}{w}"] = folder / f"{tag}{w}.mcap"
            assert main(["replay", str(out[f"rr{w}"]), "--schedule", schedule, "-o", str(out[f"{tag}{w}"])]) == 0
    return out


# --------------------------------------------------------------------------- the logs, read back
def infinite(config: dict[str, Any]) -> bool:
    """(1 - p) ρ(A)² >= 1 for the logged A and geometric channel: J is infinite (docs/theory.md §Finiteness)."""
    rho = float(np.max(np.abs(np.linalg.eigvals(np.atleast_2d(np.asarray(config["A"], dtype=float))))))
    p = float(str(config["channel"]).removeprefix("geometric:p="))
    return (1.0 - p) * rho**2 >= 1.0


def one(path: Path) -> LoggedLoop:
    with open_log(path) as log:
        return LoggedLoop(log.config or {}, concat_blocks(list(log.blocks())))


def network(path: Path) -> list[LoggedLoop]:
    with open_network_log(path) as log:
        entries = (log.config or {})["loops"]
        return [LoggedLoop(e, concat_blocks(list(log.loop_blocks(i)))) for i, e in enumerate(entries, start=1)]


def assert_interval(got: dict[str, Any], want: tuple[float, float, float]) -> None:
    assert [got["mean"], got["ci95_low"], got["ci95_high"]] == pytest.approx(list(want), rel=1e-9)


def assert_none(got: dict[str, Any], mean: float) -> None:
    """A mean (as numpy has it) without an interval."""
    assert got["mean"] == pytest.approx(mean, rel=1e-9, abs=1e-12)
    assert got["ci95_low"] is None and got["ci95_high"] is None


def winner(interval: tuple[float, float, float]) -> str | None:
    """What an interval of second − first says: "second" when below 0, "first" when above, else None."""
    return "second" if interval[2] < 0 else "first" if interval[1] > 0 else None


def check_pair(rep: dict[str, Any], a: LoggedLoop, b: LoggedLoop, past: bool, aware: bool) -> None:
    """One comparison's JSON (a single-loop one, or a loop's of a network) against the logs' numbers."""
    assert rep["paired"]
    sq_d, ef_d = rep["sq_error_difference"], rep["ef_delta_difference"]
    sq_want = batch_interval(b.sq()[: len(a.sq())] - a.sq(), sq_d["batches"], sq_d["batch_length"])
    ef_want = paired_ratio(a, b, ef_d["batches"], ef_d["batch_length"])
    rep_sides = (rep["first"], rep["second"])
    if past:
        assert_none(sq_d, sq_want[0])
        assert_none(ef_d, ef_want[0])
        for key in ("sq_error_difference_unpaired", "ef_delta_difference_unpaired"):
            assert rep[key]["ci95_low"] is None and rep[key]["ci95_high"] is None, key
        assert rep["sq_error_width_ratio"] is None and rep["ef_delta_width_ratio"] is None
        assert rep["sq_error_no_interval"] and rep["ef_delta_no_interval"]
        assert rep["better"] is None and rep["better_by_sq_error"] is None
        assert rep["unranked"] and "neither" in rep["unranked"]
    else:
        assert_interval(sq_d, sq_want)
        assert_interval(ef_d, ef_want)
        assert rep["sq_error_no_interval"] is None and rep["ef_delta_no_interval"] is None
        assert rep["unranked"] is None
        assert rep["better"] == winner(sq_want if aware else ef_want)
        assert rep["better_by_sq_error"] == winner(sq_want)
        for key in ("sq_error", "ef_delta"):
            paired, unpaired = rep[f"{key}_difference"], rep[f"{key}_difference_unpaired"]
            width = paired["ci95_high"] - paired["ci95_low"]  # 0 for two identical runs: no ratio
            ratio = (unpaired["ci95_high"] - unpaired["ci95_low"]) / width if width > 0 else None
            assert rep[f"{key}_width_ratio"] == (None if ratio is None else pytest.approx(ratio, rel=1e-12))
    for side, lp in zip(rep_sides, (a, b), strict=True):
        z, length = lp.cycles()
        for key, mean in (("time_avg_sq_error", float(lp.sq().mean())), ("ef_delta", float(z.sum() / length.sum()))):
            assert side[key]["mean"] == pytest.approx(mean, rel=1e-9)
            assert (side[key]["ci95_low"] is None) == past == (side[key]["ci95_high"] is None), key
            if not past:
                assert 0.0 <= side[key]["ci95_low"] <= mean <= side[key]["ci95_high"]
        assert (side["sq_error_no_interval"] is not None) == past
    assert rep["ranked_on"] == ("sq_error" if aware else "ef_delta")


def check_text(text: str, past: bool) -> None:
    """The text: each row of both blocks says why it has no interval exactly where it has none, and
    "not ranked" replaces "better at 95 %" past the boundary."""
    lines = text.splitlines()
    heads = [i for i, line in enumerate(lines) if line.startswith(("time-average squared error", "E[f(Δ)], the"))]
    rows = [line for i in heads for line in lines[i + 1 : i + 4]]
    assert len(rows) == 6 and [line.split()[0] for line in rows] == ["first", "second", "second"] * 2, rows
    for line in rows:
        assert (MARK in line) == past and ("  [" in line) == (not past), line
        assert ("unpaired [" in line) == (not past and "second − first" in line), line
    assert any(line.lstrip().startswith("not ranked: ") for line in lines) == past
    assert any(line.lstrip().startswith("better at 95 %") for line in lines) == (not past)


# --------------------------------------------------------------------------- one loop
PAIRS = [(s, t) for s in SYSTEMS for t in ("opt", "trig")]


@pytest.mark.parametrize(("system", "second"), PAIRS)
def test_compare_has_no_interval_and_no_winner_exactly_where_j_is_infinite(
    logs: dict[str, Path], system: str, second: str, capsys: pytest.CaptureFixture[str]
) -> None:
    a, b = one(logs[f"{system}-zw"]), one(logs[f"{system}-{second}"])
    past = infinite(a.config)
    assert past == infinite(b.config) == system.startswith("inf")  # by hand: 1.152 and 0.72, eigenvalues 1.2, 0.9
    aware = second == "trig"
    first_path, second_path = str(logs[f"{system}-zw"]), str(logs[f"{system}-{second}"])
    rep = json.loads(run(["compare", first_path, second_path, "--json"], capsys))
    check_pair(rep, a, b, past, aware)
    if past:  # each side's reason: the theory's for zero-wait, analyze's rule for error-threshold
        assert rep["first"]["sq_error_no_interval"].startswith("J = E[f(Δ)] is infinite")
        assert rep["second"]["sq_error_no_interval"].startswith("E[f(Δ)] is infinite" if aware else "J = E[f(Δ)]")
    check_text(run(["compare", first_path, second_path], capsys), past)
    # the warnings say so, and do not claim a ranking on the squared error
    assert main(["compare", first_path, second_path]) == 0
    err = capsys.readouterr().err
    assert ("the logs are not ranked" in err) == past
    if aware:
        assert ("the logs would be ranked on the squared error" in err) == past
        assert ("the logs are ranked on the squared error" in err) == (not past)
    assert not (past and "the squared error keeps its interval" in err)


# --------------------------------------------------------------------------- networks
@pytest.mark.parametrize(("weight", "second"), [(1, "ma"), (1, "mes"), (0, "ma")])
def test_network_compare_drops_the_intervals_of_a_loop_and_total_whose_j_is_infinite(
    logs: dict[str, Path], weight: int, second: str, capsys: pytest.CaptureFixture[str]
) -> None:
    la, lb = network(logs[f"rr{weight}"]), network(logs[f"{second}{weight}"])
    pasts = [infinite(lp.config) for lp in la]
    assert pasts == [True, False]
    aware = second == "mes"
    rep = json.loads(run(["compare", str(logs[f"rr{weight}"]), str(logs[f"{second}{weight}"]), "--json"], capsys))
    # loop 1 under max-error-state: its own delays are past the boundary, so its J is infinite under any
    # schedule, and both sides' squared error lose their interval (tests/commands/test_compare_network_infinite.py)
    for a, b, past, loop in zip(la, lb, pasts, rep["loops"], strict=True):
        assert loop["ranked_on"] == ("sq_error" if aware else "ef_delta")
        if aware and past:
            assert loop["first"]["sq_error_no_interval"] is not None
            assert loop["sq_error_difference"]["ci95_low"] is None and loop["better"] is None and loop["unranked"]
            assert loop["ef_delta_difference"]["ci95_low"] is None
            continue
        check_pair(loop, a, b, past, aware)
    total = rep["total"]
    w = [float(lp.config.get("weight", 1.0)) for lp in la]
    held = any(p and wi > 0 for p, wi in zip(pasts, w, strict=True))
    assert held == (weight == 1)
    for key, series in (("sq_error_difference", "sq"), ("ef_delta_difference", "f")):
        diff = sum(wi * (getattr(b, series)() - getattr(a, series)()) for wi, a, b in zip(w, la, lb, strict=True))
        d = total[key]
        if held:
            assert_none(d, float(diff.mean()))
            assert total[f"{key}_unpaired"]["ci95_low"] is None
        else:
            assert_interval(d, batch_interval(diff, d["batches"], d["batch_length"]))
    if held:
        assert total["sq_error_no_interval"] and "loop 1 (heavy)" in total["sq_error_no_interval"]
        assert total["first"]["time_avg_sq_error"]["ci95_low"] is None
        assert total["better"] is None and total["unranked"] and total["sq_error_width_ratio"] is None
    else:
        assert total["sq_error_no_interval"] is None and total["unranked"] is None
        assert total["first"]["time_avg_sq_error"]["ci95_low"] is not None
    text = run(["compare", str(logs[f"rr{weight}"]), str(logs[f"{second}{weight}"])], capsys)
    tail = text[text.index("total (weighted)") :].splitlines()
    assert (MARK in tail[4]) == held  # the total's squared error: second − first
    assert any(line.startswith("not ranked: ") for line in tail) == held
