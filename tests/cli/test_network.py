"""`aoi-trace theory` and `policy` of a network (--loops, --config with [[loop]] tables, --schedule), and bad input.

The CLI's figures are checked against aoi_trace.network.theory called directly, a one-loop network
against `aoi-trace theory` of that loop, and each printed schedule spec by passing it back.
"""

from __future__ import annotations

import json
import re
import tomllib
from pathlib import Path

import pytest

from aoi_trace.commands.cli import main
from aoi_trace.network.model import read_network
from aoi_trace.network.theory import network_theory

CELL = """
schedule = "round-robin"

[[loop]]
name = "conveyor"
A = 0.9
channel = "geometric:p=0.5"

[[loop]]
name = "arm"
A = 1.2
channel = "uniform:low=1,high=3"
weight = 2

[[loop]]
name = "camera"
A = [[1.0, 0.1], [0.0, 0.8]]
sigma = [[0.5, 0.0], [0.0, 0.2]]
channel = "poisson:mean=2"
"""


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture
def cell(tmp_path: Path) -> Path:
    path = tmp_path / "cell.toml"
    path.write_text(CELL)
    return path


def _json(capsys: pytest.CaptureFixture[str], *argv: str) -> dict:  # type: ignore[type-arg]
    code, out, err = run(capsys, *argv, "--json")
    assert code == 0, err
    return json.loads(out)  # type: ignore[no-any-return]


@pytest.mark.parametrize("schedule", ["round-robin", "cyclic:2,1,2,3", "random:1=0.2,2=0.5,3=0.3", "max-age",
                                      "cyclic:2,3"])  # fmt: skip
@pytest.mark.parametrize("objective", ["error", "control"])
def test_the_cli_per_loop_figures_are_the_network_theory(capsys, cell: Path, schedule: str, objective: str) -> None:
    rep = _json(capsys, "theory", "--loops", str(cell), "--schedule", schedule, "--objective", objective)
    th = network_theory(read_network({**tomllib.loads(CELL), "schedule": schedule}))
    assert rep["schedule"] == schedule and len(rep["loops"]) == 3
    for got, want in zip(rep["loops"], th.loops, strict=True):
        assert got["loop"] == want.loop and got["name"] == want.name and got["weight"] == want.weight
        assert got["ef_delta"] == (want.ef_delta if want.finite else None)
        assert got["e_delta"] == (want.e_delta if want.e_delta != float("inf") else None)
        assert got["finite"] == want.finite and got["note"] == want.note
        if objective == "control":
            assert got["lq_cost"] == (want.lq_cost if want.finite else None)
    assert rep["total"]["ef_delta"] == (th.ef_delta if th.ef_delta != float("inf") else None)
    assert ("lq_cost" in rep["total"]) == (objective == "control")
    if objective == "control":
        assert rep["total"]["lq_cost"] == (th.lq_cost if th.lq_cost != float("inf") else None)


def test_a_loop_left_out_of_a_cyclic_schedule_gets_its_sentence(capsys, cell: Path) -> None:
    code, out, _ = run(capsys, "theory", "--loops", str(cell), "--schedule", "cyclic:2,3")
    assert code == 0
    assert "loop 1 is never served by the schedule cyclic:2,3: it keeps the open-loop error tr P = 5.26316" in out
    assert re.search(r"E\[Δ\]\s+infinite", out)


def _numbers(text: str) -> dict[str, str]:
    """The printed E[Y], cost, E[f(Δ)] and E[Δ] of a theory text, each as printed (its first line)."""
    out: dict[str, str] = {}
    for line in text.splitlines():
        row = re.match(r"\s*(cost|E\[f\(Δ\)\]|E\[Δ\])\s+(\S+)", line)
        if row:
            out.setdefault(row[1], row[2])
        mean = re.search(r"E\[Y\] = (\S+)", line)
        if mean:
            out.setdefault("E[Y]", mean[1])
    return out


@pytest.mark.parametrize("objective", ["error", "control"])
@pytest.mark.parametrize(("A", "channel"), [("1.2", "uniform:low=1,high=3"), ("[[1.0, 0.2], [0.0, 0.7]]",
                                             "pmf:1=0.2,3=0.5,7=0.3"), ("0.9", "geometric:p=0.3")])  # fmt: skip
def test_a_one_loop_network_prints_the_single_loop_figures(capsys, tmp_path: Path, A: str, channel: str,
                                                           objective: str) -> None:  # fmt: skip
    path = tmp_path / "one.toml"
    path.write_text(f'[[loop]]\nA = {A}\nchannel = "{channel}"\n')
    single = _json(capsys, "theory", "--A", A, "--channel", channel, "--objective", objective)
    net = _json(capsys, "theory", "--loops", str(path), "--objective", objective)
    (loop,) = net["loops"]
    for key in ("ef_delta", "e_delta", "mean_y", "finite", "rho", "rho_excited", "trace_sigma", "channel", "law",
                "policy", "beta", *(("lq_cost", "trace_p_sigma") if objective == "control" else ())):  # fmt: skip
        if isinstance(single[key], float):
            assert loop[key] == pytest.approx(single[key], rel=1e-11), key
        else:
            assert loop[key] == single[key], key
    assert net["total"]["ef_delta"] == pytest.approx(single["ef_delta"], rel=1e-11)
    _, text_single, _ = run(capsys, "theory", "--A", A, "--channel", channel, "--objective", objective)
    _, text_net, _ = run(capsys, "theory", "--loops", str(path), "--objective", objective)
    assert _numbers(text_net) == _numbers(text_single)
    assert len(_numbers(text_single)) == (4 if objective == "control" else 3)


def test_a_config_file_of_loop_tables_is_the_same_network_as_loops(capsys, cell: Path) -> None:
    a = _json(capsys, "theory", "--loops", str(cell))
    b = _json(capsys, "theory", "--config", str(cell))
    assert a == b
    extra = cell.parent / "extra.toml"
    extra.write_text('objective = "control"\n')
    c = _json(capsys, "theory", "--loops", str(cell), "--config", str(extra))
    assert c["objective"] == "control" and c["total"]["lq_cost"] is not None


@pytest.mark.parametrize("schedule", ["best-cyclic:period=4", "best-random", "cyclic:2,1,2,3", "round-robin",
                                      "random:1=0.25,2=0.5,3=0.25"])  # fmt: skip
@pytest.mark.parametrize("objective", ["error", "control"])
def test_policy_prints_a_schedule_that_gives_the_same_theory_passed_back(capsys, cell: Path, schedule: str,
                                                                         objective: str) -> None:  # fmt: skip
    pol = _json(capsys, "policy", "--loops", str(cell), "--schedule", schedule, "--objective", objective)
    if not schedule.startswith("best"):
        assert pol["schedule"] == schedule and pol["search"] is None
    else:
        assert pol["search"]["spec"] == schedule and pol["search"]["schedule"] == pol["schedule"]
    searched = _json(capsys, "theory", "--loops", str(cell), "--schedule", schedule, "--objective", objective)
    again = _json(capsys, "theory", "--loops", str(cell), "--schedule", pol["schedule"], "--objective", objective)
    assert again["loops"] == searched["loops"] and again["total"] == searched["total"] == pol["total"]
    if schedule.startswith("best"):
        key = "lq_cost" if objective == "control" else "ef_delta"
        assert pol["search"]["total"] == pol["total"][key]
        rr = _json(capsys, "theory", "--loops", str(cell), "--objective", objective)
        assert pol["total"][key] <= rr["total"][key]
    code, out, _ = run(capsys, "policy", "--loops", str(cell), "--schedule", schedule, "--objective", objective)
    assert code == 0 and out.splitlines()[0] == f"schedule  {pol['schedule']}"


def test_max_error_has_null_theory_with_its_reason(capsys, cell: Path) -> None:
    rep = _json(capsys, "theory", "--loops", str(cell), "--schedule", "max-error")
    assert rep["loops"] is None and rep["total"] is None and "max-error has no closed form" in rep["reason"]
    pol = _json(capsys, "policy", "--loops", str(cell), "--schedule", "max-error")
    assert pol["schedule"] == "max-error" and pol["total"] is None


def test_single_loop_theory_is_unchanged_by_the_network_flags(capsys) -> None:
    code, out, _ = run(capsys, "theory", "--A", "1.2", "--channel", "uniform:low=1,high=3")
    assert code == 0 and out.startswith("system    d = 1, q = 1, ρ(A) = 1.2, tr Σ = 1\n")


MIXED = '[[loop]]\nA = 0.5\n[[loop]]\nA = [[1.0, 0.0], [0.0, 0.5]]\n'


@pytest.mark.parametrize(
    ("files", "flags", "message"),
    [
        ({}, ["--schedule", "cyclic:1,4"], "cyclic: the schedule names loop 4, but the network has 3 loops"),
        ({}, ["--schedule", "random:1=0.5,2=-0.5"], "random: the probability of loop 2 must be a non-negative number"),
        ({}, ["--schedule", "random:1=0,2=0"], "random: the probabilities sum to 0"),
        ({"loops": "Q = [[1.0, 0.0], [0.0, 1.0]]\n" + MIXED}, [], r"Q at the top level applies to every loop .* mixed "
                                                                    r"dimensions \(1, 2\)"),
        ({"loops": '[[loop]]\nA = 0.5\n[[loop]]\nchannel = "geometric:p=0.5"\n'}, [], r"loop 2: A is missing"),
        ({"loops": "[[loop]]\nA = 0.5\nspeed = 3\n"}, [], "loop 1: unknown key 'speed'"),
        ({"loops": "scheduler = 'x'\n[[loop]]\nA = 0.5\n"}, [], "unknown key 'scheduler' in the network file"),
        ({"loops": "[[loop]]\nA = 0.5\nname = 'a'\n", "config": "name = 'b'\n"}, [], "name at the top level"),
        ({"config": 'schedule = "round-robin"\n'}, [], "schedule is given both in --loops .* and in --config"),
        ({}, ["--policy", "meas"], "--policy does not apply to a network of loops: each loop samples when the "
                                   "channel serves it, and waits belong to the schedule"),
        ({}, ["--max-wait", "5"], "--max-wait does not apply to a network of loops"),
        ({"loops": "policy = 'meas'\n[[loop]]\nA = 0.5\n"}, [], "the network file gives policy, which does not apply"),
        ({}, ["--channel", "geometric:p=0.5"], r"--channel does not apply to a network of loops: give channel in each"),
        ({"loops": "[[loop]]\nA = 0.5\nK = 0.3\n[[loop]]\nA = 0.8\n"}, ["--schedule", "max-error", "--objective",
         "control"], "max-error with --objective control serves the loop of largest cost f_W.*: loop 1 gives K"),
        ({"loops": "[[loop]]\nA = 0.5\nK = 0.3\n"}, ["--objective", "control"], "the control cost needs every loop's "
                                                                              "LQR weights: loop 1 gives K"),
        ({"loops": "A = 1\n"}, [], r"has no \[\[loop\]\] tables"),
        ({}, ["--schedule", "best-cyclic:period=0"], "best-cyclic: period must be a whole number >= 1, got 0"),
        ({}, ["--schedule", "fifo"], "unknown schedule 'fifo'"),
    ],
)
@pytest.mark.parametrize("command", ["theory", "policy"])
def test_bad_network_input_is_one_sentence_and_exit_2(capsys, cell: Path, files: dict[str, str], flags: list[str],
                                                      message: str, command: str) -> None:  # fmt: skip
    argv = [command]
    loops = cell
    if "loops" in files:
        loops = cell.parent / "loops.toml"
        loops.write_text(files["loops"])
    argv += ["--loops", str(loops)]
    if "config" in files:
        config = cell.parent / "config.toml"
        config.write_text(files["config"])
        argv += ["--config", str(config)]
    code, out, err = run(capsys, *argv, *flags)
    assert code == 2 and out == ""
    assert err.startswith("aoi-trace: error: ") and err.count("\n") == 1
    assert re.search(message, err), err


def test_schedule_without_a_network_is_refused(capsys) -> None:
    code, _, err = run(capsys, "theory", "--schedule", "round-robin")
    assert code == 2 and "--schedule needs a network of loops" in err


def test_a_left_out_loop_with_an_eigenvalue_one_has_an_infinite_error_not_a_crash(capsys, tmp_path: Path) -> None:
    # ρ_exc of [[1, 0.2], [0, 0.7]] comes out as 0.9999999999999997: the open-loop Lyapunov solve is singular
    path = tmp_path / "marginal.toml"
    path.write_text('[[loop]]\nA = 0.5\n[[loop]]\nA = [[1.0, 0.2], [0.0, 0.7]]\n')
    rep = _json(capsys, "theory", "--loops", str(path), "--schedule", "cyclic:1")
    assert rep["loops"][1]["ef_delta"] is None and rep["loops"][1]["finite"] is False
    assert "loop 2 is never served by the schedule cyclic:1: it has an infinite error" in rep["loops"][1]["note"]
