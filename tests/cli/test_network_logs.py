"""``record --config NET.toml`` with ``[[loop]]`` tables and ``analyze`` of the network log it writes."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import pytest

from aoi_trace.commands.cli import main
from aoi_trace.network.model import read_network
from aoi_trace.network.simulator import simulate_network
from aoi_trace.network.theory import network_theory
from aoi_trace.recorders.mcaplog.network_reader import open_network_log

CELL = """
schedule = "cyclic:1,2,1,3"
[[loop]]
A = 0.9
channel = "geometric:p=0.5"
name = "slow"
[[loop]]
A = 1.02
channel = "pmf:1=0.5,2=0.5"
weight = 2.0
[[loop]]
A = [[0.8, 0.2], [0.0, 0.7]]
B = [[0.0], [1.0]]
K = [[0.0, 0.5]]
channel = "uniform:low=1,high=2"
"""


@pytest.fixture
def cell(tmp_path: Path) -> Path:
    path = tmp_path / "cell.toml"
    path.write_text(CELL)
    return path


def test_record_of_a_loop_file_writes_the_simulators_network_log(cell: Path, tmp_path: Path) -> None:
    out = tmp_path / "net.mcap"
    assert main(["record", "--config", str(cell), "--slots", "3000", "--seed", "4", "-o", str(out), "--quiet"]) == 0
    network = read_network(tomllib.loads(CELL))
    want = list(simulate_network(network, slots=3000, seed=4))
    with open_network_log(out) as log:
        assert log.config is not None and log.config["schedule"] == "cyclic:1,2,1,3"
        assert [e["name"] for e in log.config["loops"]] == ["slow", "loop 2", "loop 3"]
        got = list(log.blocks())
    assert len(got) == len(want)
    for a, b in zip(got, want, strict=True):
        for x, y in zip(a.loops, b.loops, strict=True):
            assert (x.x == y.x).all() and (x.aoi == y.aoi).all() and (x.departures.slot == y.departures.slot).all()
        assert (a.decisions.loop == b.decisions.loop).all()
    again = tmp_path / "again.mcap"
    assert main(["record", "--config", str(cell), "--slots", "3000", "--seed", "4", "-o", str(again), "--quiet"]) == 0
    assert again.read_bytes() == out.read_bytes()  # the same seed gives the same file


@pytest.mark.parametrize(
    ("flags", "sentence"),
    [
        (["--policy", "meas"], "--policy does not apply to a network of loops"),
        (["--max-wait", "5"], "--max-wait does not apply to a network of loops"),
        (["--A", "0.5"], "--A does not apply to a network of loops"),
    ],
)
def test_record_refuses_single_loop_flags_beside_loops_in_a_sentence(
    cell: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], flags: list[str], sentence: str
) -> None:
    out = tmp_path / "no.mcap"
    assert main(["record", "--config", str(cell), "--slots", "100", "-o", str(out), *flags]) == 2
    err = capsys.readouterr().err
    assert err.startswith("aoi-trace: error: ") and sentence in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_record_refuses_a_loop_without_A(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "bad.toml"
    path.write_text('[[loop]]\nchannel = "geometric:p=0.5"\n')
    assert main(["record", "--config", str(path), "--slots", "100", "-o", str(tmp_path / "x.mcap")]) == 2
    assert "loop 1: A is missing" in capsys.readouterr().err


def test_analyze_json_of_a_network_log_has_loops_and_a_total(
    cell: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "net.mcap"
    assert main(["record", "--config", str(cell), "--slots", "20000", "-o", str(out), "--quiet"]) == 0
    capsys.readouterr()
    assert main(["analyze", "--json", str(out)]) == 0
    result = json.loads(capsys.readouterr().out)
    theory = network_theory(read_network(tomllib.loads(CELL)))
    assert [lp["loop"] for lp in result["loops"]] == [1, 2, 3]
    for lp, lt in zip(result["loops"], theory.loops, strict=True):
        assert lp["ef_delta_theory"] == pytest.approx(lt.ef_delta, rel=1e-12)
        assert lp["aoi_consistent"] is True and lp["slots"] == 20000
    assert result["total"]["ef_delta_theory"] == pytest.approx(theory.ef_delta, rel=1e-12)
    assert main(["analyze", str(out)]) == 0
    text = capsys.readouterr().out
    assert "loop 1 (slow, weight 1)" in text and "total (weighted)" in text
    assert main(["info", "--check", str(out)]) == 0
