"""``aoi-trace replay NET.mcap --schedule SPEC``: a network log under another schedule on its own draws.

Oracles: the source file (own schedule: the same bytes), ``record`` with the log's seed under the
other schedule (the simulator's per-loop streams do not depend on the schedule), the logs' decisions
read back (each loop's delays), and max-age's coincidence with round-robin (docs/many-loops.md).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from logs import CELL, one_sentence

from aoi_trace.commands.cli import main
from aoi_trace.recorders.mcaplog.network_reader import open_network_log

SLOTS = "3000"


@pytest.fixture(scope="module")
def net(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("replaynet")
    (tmp / "cell.toml").write_text(CELL)
    out = tmp / "cell.mcap"
    assert main(["record", "--loops", str(tmp / "cell.toml"), "--slots", SLOTS, "--seed", "3", "-o", str(out),
                 "--quiet"]) == 0  # fmt: skip
    return out


def _record(net: Path, schedule: str, out: Path) -> Path:
    args = ["record", "--loops", str(net.parent / "cell.toml"), "--schedule", schedule, "--slots", SLOTS]
    assert main([*args, "--seed", "3", "-o", str(out), "--quiet"]) == 0
    return out


def _delays(path: Path) -> list[np.ndarray]:
    with open_network_log(path) as log:
        d = log.decisions()
        return [d.transmission[d.loop == i] for i in range(1, log.loops + 1)]


def test_replay_under_the_logs_own_schedule_writes_the_log_byte_for_byte(net: Path, tmp_path: Path) -> None:
    out = tmp_path / "own.mcap"
    assert main(["replay", str(net), "-o", str(out), "--quiet"]) == 0
    assert out.read_bytes() == net.read_bytes()
    again = tmp_path / "named.mcap"  # naming the log's schedule is the same
    assert main(["replay", str(net), "--schedule", "round-robin", "-o", str(again), "--quiet"]) == 0
    assert again.read_bytes() == net.read_bytes()


def test_replay_under_another_schedule_is_the_record_of_it_with_the_logs_seed(
    net: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "cyc.mcap"
    assert main(["replay", str(net), "--schedule", "cyclic:1,2,3,2", "-o", str(out), "--json"]) == 0
    captured = capsys.readouterr()
    summary = json.loads(captured.out)
    direct = _record(net, "cyclic:1,2,3,2", tmp_path / "direct.mcap")
    assert out.read_bytes() == direct.read_bytes()
    logged, mine = _delays(net), _delays(out)
    for a, b in zip(logged, mine, strict=True):  # loop i's k-th packet keeps the log's k-th delay of loop i
        k = min(a.size, b.size)
        np.testing.assert_array_equal(a[:k], b[:k])
    assert summary["schedule"] == "cyclic:1,2,3,2" and summary["source_schedule"] == "round-robin"
    assert [lp["recorded_packets"] for lp in summary["loops"]] == [a.size for a in logged]
    past = [max(0, b.size - a.size) for a, b in zip(logged, mine, strict=True)]
    assert [lp["past_packets"] for lp in summary["loops"]] == past
    assert mine[1].size > logged[1].size  # served twice a period, the arm needs more delays than the log holds
    assert f"the replay sends loop 2 {mine[1].size - logged[1].size:,} packets past the {logged[1].size:,}" in (
        captured.err
    )


def test_max_age_replays_the_round_robin_log_slot_for_slot(net: Path, tmp_path: Path) -> None:
    out = tmp_path / "age.mcap"
    assert main(["replay", str(net), "--schedule", "max-age", "-o", str(out), "--quiet"]) == 0
    with open_network_log(net) as a, open_network_log(out) as b:
        assert b.config is not None and b.config["schedule"] == "max-age"
        for x, y in zip(a.blocks(), b.blocks(), strict=True):
            np.testing.assert_array_equal(x.decisions.loop, y.decisions.loop)
            for p, q in zip(x.loops, y.loops, strict=True):
                assert p.x.tobytes() == q.x.tobytes() and p.x_hat.tobytes() == q.x_hat.tobytes()


def test_a_search_schedule_is_replayed_as_the_schedule_it_finds(net: Path, tmp_path: Path) -> None:
    out = tmp_path / "best.mcap"
    assert main(["replay", str(net), "--schedule", "best-cyclic:period=3", "-o", str(out), "--quiet"]) == 0
    with open_network_log(out) as log:
        assert log.config is not None
        found = log.config["schedule"]
    assert found.startswith("cyclic:")
    assert out.read_bytes() == _record(net, found, tmp_path / "found.mcap").read_bytes()


@pytest.mark.parametrize(
    ("flags", "words"),
    [
        (["--policy", "zero-wait"], "--policy does not apply to the network log"),
        (["--K", "0.5"], "--K does not apply to the network log"),
        (["--seed", "4"], "--seed does not apply to the network log"),
        (["--schedule", "cyclic:1,4"], "4"),
    ],
)
def test_bad_flags_for_a_network_log_are_one_sentence(
    net: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], flags: list[str], words: str
) -> None:
    out = tmp_path / "bad.mcap"
    assert main(["replay", str(net), *flags, "-o", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    one_sentence(err)
    assert words in err
    assert not out.exists() and not Path(f"{out}.partial").exists()


def test_schedule_for_a_single_loop_log_is_one_sentence(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    single = tmp_path / "one.mcap"
    assert main(["record", "--A", "0.9", "--slots", "500", "-o", str(single), "--quiet"]) == 0
    capsys.readouterr()
    assert main(["replay", str(single), "--schedule", "round-robin", "-o", str(tmp_path / "r.mcap")]) == 2
    err = capsys.readouterr().err
    one_sentence(err)
    assert "--schedule needs a network log" in err


@pytest.mark.parametrize("schedule", ["optimal", "index", "max-error-state"])
def test_the_decision_schedules_replay_to_their_record(net: Path, tmp_path: Path, schedule: str) -> None:
    out = tmp_path / "r.mcap"
    assert main(["replay", str(net), "--schedule", schedule, "-o", str(out), "--quiet"]) == 0
    assert out.read_bytes() == _record(net, schedule, tmp_path / "direct.mcap").read_bytes()
    again = tmp_path / "again.mcap"  # and that log replayed under its own schedule is itself
    assert main(["replay", str(out), "-o", str(again), "--quiet"]) == 0
    assert again.read_bytes() == out.read_bytes()
