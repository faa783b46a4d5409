"""`aoi-trace theory` of the optimal and index schedules, and the lower bound beside every network schedule.

Checked against independent figures: round-robin's exact renewal value (for loops identical in
f_i·w_i and delay law, max-age-first, i.e. round-robin, is the optimum without idling: Bedewy, Sun,
Kompella, Shroff), every other schedule's exact value (the optimum is below them all, the bound below
the optimum), the single-loop optimum of Dinkelbach (`theory --policy optimal`) for one loop, the
state count of the documented cap rule, and the one-slot closed form λ_a = a(a+1)/2 of the index.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from logs import one_sentence

from aoi_trace.commands.cli import main
from aoi_trace.commands.theory import NetworkTheoryResult
from aoi_trace.network.index import LoopIndex

RTOL = 1e-3  # the optimal schedule's default tolerance

# f_i·w_i = 2Δ for every loop (A = 1: f(Δ) = σ²Δ), one delay law: identical loops in what the schedule sees
IDENTICAL = """
channel = "pmf:1=0.5,2=0.3,4=0.2"

[[loop]]
A = 1.0
sigma = 2.0

[[loop]]
A = 1.0
sigma = 1.0
weight = 2

[[loop]]
A = 1.0
sigma = 0.5
weight = 4
"""

# a stable loop, an unstable plant, a loop with long packets: caps of 22 and 44, 85,184 states
CELL = """
[[loop]]
name = "conveyor"
A = 0.9
channel = "pmf:1=0.7,2=0.3"

[[loop]]
name = "arm"
A = 1.15
channel = "pmf:1=0.8,2=0.2"

[[loop]]
name = "camera"
A = 0.95
channel = "pmf:2=0.5,4=0.5"
"""


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def theory(capsys: pytest.CaptureFixture[str], *argv: str) -> dict:  # type: ignore[type-arg]
    code, out, err = run(capsys, "theory", *argv, "--json")
    assert code == 0, err
    return json.loads(out)  # type: ignore[no-any-return]


def network(tmp_path: Path, text: str, name: str = "net.toml") -> str:
    path = tmp_path / name
    path.write_text(text)
    return str(path)


def test_identical_loops_without_idling_the_optimum_is_round_robin(capsys, tmp_path: Path) -> None:
    loops = network(tmp_path, IDENTICAL)
    rr = theory(capsys, "--loops", loops, "--schedule", "round-robin")["total"]["ef_delta"]
    rep = theory(capsys, "--loops", loops, "--schedule", "optimal:idle=false")
    opt = rep["optimal"]
    assert opt["idle"] is False and opt["rtol"] == RTOL
    assert opt["lower"] <= rr <= opt["upper"] * (1 + RTOL)  # the bracket holds round-robin's exact value
    assert rep["total"]["ef_delta"] == pytest.approx(rr, rel=RTOL)
    # identical loops: each loop's weighted figure is a third of the total
    shares = [lp["weight"] * lp["ef_delta"] for lp in rep["loops"]]
    assert shares == pytest.approx([rr / 3] * 3, rel=2 * RTOL)
    with_idle = theory(capsys, "--loops", loops, "--schedule", "optimal")
    assert with_idle["optimal"]["idle"] is True
    assert with_idle["optimal"]["lower"] <= rr and with_idle["total"]["ef_delta"] <= rr * (1 + RTOL)


def test_on_a_heterogeneous_cell_the_optimum_beats_every_schedule_and_the_bound_is_below_it(
    capsys, tmp_path: Path
) -> None:
    loops = network(tmp_path, CELL)
    rep = theory(capsys, "--loops", loops, "--schedule", "optimal")
    opt, bound = rep["optimal"], rep["lower_bound"]["value"]
    assert opt["states"] == (2 * opt["cap"]) ** 3 and opt["upper"] - opt["lower"] <= RTOL * opt["upper"]
    # the per-loop figures add up to the total, each inside its own bracket
    assert sum(lp["ef_delta"] for lp in rep["loops"]) == pytest.approx(rep["total"]["ef_delta"], rel=RTOL)
    for lp in rep["loops"]:
        assert lp["bracket"]["lower"] <= lp["ef_delta"] <= lp["bracket"]["upper"] and lp["finite"]
    others = {}
    for schedule in ("round-robin", "best-cyclic:period=4", "best-random", "cyclic:2,1,2,3", "max-age"):
        other = theory(capsys, "--loops", loops, "--schedule", schedule)
        others[schedule] = other["total"]["ef_delta"]
        assert other["lower_bound"]["value"] == bound  # the bound does not depend on the schedule
    assert all(opt["lower"] <= value for value in others.values()), (opt, others)
    assert min(others.values()) > opt["upper"]  # here the optimum is strictly better than all of them
    assert bound < opt["lower"]
    assert rep["lower_bound"]["lambda"] > 0.0  # the channel constraint binds: λ = 0 alone is the trivial bound
    assert rep["lower_bound"]["channel_share"] == pytest.approx(1.0, abs=0.05)


@pytest.mark.parametrize(
    ("A", "sigma", "channel"),
    [
        ("1.1", "1", "uniform:low=1,high=4"),
        ("0.7", "2", "geometric:p=0.3"),
        ("[[1.0, 0.2], [0.0, 0.5]]", "1", "pmf:1=0.5,3=0.5"),
    ],
)
def test_for_one_loop_the_bound_and_the_optimum_are_the_single_loop_optimum(
    capsys, tmp_path: Path, A: str, sigma: str, channel: str
) -> None:
    single = theory(capsys, "--A", A, "--sigma", sigma, "--channel", channel, "--policy", "optimal")["ef_delta"]
    loops = network(tmp_path, f'[[loop]]\nA = {A}\nsigma = {sigma}\nchannel = "{channel}"\n')
    rr = theory(capsys, "--loops", loops)
    assert rr["lower_bound"]["value"] == pytest.approx(single, rel=1e-9)
    assert rr["lower_bound"]["lambda"] == 0.0  # one loop never fills the channel's constraint
    opt = theory(capsys, "--loops", loops, "--schedule", "optimal")
    assert opt["total"]["ef_delta"] == pytest.approx(single, rel=RTOL)
    assert opt["optimal"]["lower"] <= single * (1 + 1e-9)


def test_the_text_gives_each_loops_value_the_bracket_and_the_bound(capsys, tmp_path: Path) -> None:
    loops = network(tmp_path, IDENTICAL)
    rep = theory(capsys, "--loops", loops, "--schedule", "optimal")
    code, out, _ = run(capsys, "theory", "--loops", loops, "--schedule", "optimal")
    assert code == 0
    lines = out.splitlines()
    opt = rep["optimal"]
    (line,) = [ln for ln in lines if ln.startswith("optimal   ")]
    assert f"to the tolerance {RTOL:g}" in line and f"{opt['states']:,} states" in line
    assert f"f held at age {opt['cap']}" in line
    lower, upper = (float(x) for x in line.split(" in [", 1)[1].split("]", 1)[0].split(", "))
    assert lower == pytest.approx(opt["lower"], rel=1e-6) and upper == pytest.approx(opt["upper"], rel=1e-6)
    errors = [ln for ln in lines if ln.startswith("  E[f(Δ)]")]
    assert len(errors) == 3
    for ln, lp in zip(errors, rep["loops"], strict=True):
        assert float(ln.split()[1]) == pytest.approx(lp["ef_delta"], rel=1e-4)  # 5 digits for 1e-3
    (bound,) = [ln for ln in lines if ln.startswith("bound     ")]
    assert float(bound.split(">=")[1].split()[0]) == pytest.approx(rep["lower_bound"]["value"], rel=1e-9)
    assert lines.index(bound) == len(lines) - 1  # after the total


def test_every_network_schedule_prints_the_bound(capsys, tmp_path: Path) -> None:
    loops = network(tmp_path, IDENTICAL)
    for schedule in ("round-robin", "random:1=0.5,2=0.5", "max-error", "index"):
        code, out, _ = run(capsys, "theory", "--loops", loops, "--schedule", schedule)
        assert code == 0 and out.splitlines()[-1].startswith("bound     E[f(Δ)] >= ")
    control = theory(capsys, "--loops", loops, "--objective", "control")
    # each loop's LQ cost is at least its tr(PΣ); the bound on the total cost is at least their sum
    assert control["lower_bound"]["value"] > sum(lp["weight"] * lp["trace_p_sigma"] for lp in control["loops"])
    assert control["lower_bound"]["value"] < control["total"]["lq_cost"]


def test_past_the_state_limit_optimal_is_one_sentence_with_the_state_count(capsys, tmp_path: Path) -> None:
    # four loops of mean delay 10: the cap starts at 2 · 40 = 80, its bracket needs (2 · 80)^4 states
    loops = network(tmp_path, "[[loop]]\nA = 0.9\n" * 4, "four.toml")
    code, out, err = run(capsys, "theory", "--loops", loops, "--schedule", "optimal")
    assert code == 2 and out == ""
    one_sentence(err)
    assert f"{160**4:,} states" in err and "10,000,000" in err


def test_index_has_no_closed_form_and_prints_each_loops_indexability(capsys, tmp_path: Path) -> None:
    # one-slot packets and f(Δ) = Δ: λ_a = a(a + 1)/2 grows with a, so each loop is indexable
    loops = network(tmp_path, 'channel = "deterministic:y=1"\n[[loop]]\nA = 1.0\n[[loop]]\nA = 1.0\nweight = 3\n')
    rep = theory(capsys, "--loops", loops, "--schedule", "index")
    assert rep["loops"] is None and rep["total"] is None and "no closed form" in rep["reason"]
    assert [ix["indexable"] for ix in rep["index"]] == [True, True]
    assert [ix["first_decrease"] for ix in rep["index"]] == [None, None]
    code, out, _ = run(capsys, "theory", "--loops", loops, "--schedule", "index")
    assert code == 0
    assert "theory    none: the index policy has no closed form" in out
    assert "index     loop 1 (loop 1) indexable on ages 0.." in out and "index     loop 2 (loop 2) indexable" in out


def test_a_loop_that_is_not_indexable_is_printed_with_the_age_where_its_index_falls() -> None:
    values = np.array([0.0, 1.0, 3.0, 6.0, 5.0, 7.0])  # falls after age 3
    falls = LoopIndex(values=values, indexable=False, first_decrease=3)
    grows = LoopIndex(values=np.arange(6.0), indexable=True, first_decrease=None)
    res = NetworkTheoryResult(
        schedule="index", size=2, objective="error", loops=[], ef_delta=None, lq_cost=None, reason="none here",
        names=("arm", "camera"), index=(falls, grows), bound_reason="not computed",
    )  # fmt: skip
    lines = res.text().splitlines()
    assert "index     loop 1 (arm) not indexable: its index falls after age 3 (checked on ages 0..5)" in lines
    assert "index     loop 2 (camera) indexable on ages 0..5 (its index grows with the age)" in lines
    assert lines[-1] == "bound     none: not computed"
    assert res.to_json()["index"][0] == {"loop": 1, "indexable": False, "first_decrease": 3, "ages": 5}


def test_a_bound_that_cannot_be_computed_is_a_line_saying_why_and_the_theory_stands(capsys, tmp_path: Path) -> None:
    # 200 loops of mean delay 10: thresholds up to 4 · 8 · 2000, times 200 loops, past the limit
    many = network(tmp_path, 'channel = "geometric:p=0.1"\n' + "[[loop]]\nA = 0.5\n" * 200, "many.toml")
    rep = theory(capsys, "--loops", many, "--schedule", "max-error")
    assert rep["lower_bound"]["value"] is None
    assert f"200 loops × 64,002 threshold policies = {200 * (4 * 16_000 + 2):,}, past" in rep["lower_bound"]["reason"]
    # f of A = 3 leaves the floating-point range before the bound's largest threshold; J itself is finite
    wild = network(tmp_path, '[[loop]]\nA = 3.0\nchannel = "geometric:p=0.9"\n' * 2, "wild.toml")
    code, out, err = run(capsys, "theory", "--loops", wild)
    assert code == 0, err
    lines = out.splitlines()
    assert lines[-2].startswith("total     E[f(Δ)] = ") and "infinite" not in lines[-2]
    assert lines[-1].startswith("bound     none: the lower bound cannot be computed: loop 1: its error f(Δ) leaves")
