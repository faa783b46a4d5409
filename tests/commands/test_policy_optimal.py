"""`aoi-trace policy --schedule optimal`: the decision table printed and written, and `record --table` following it.

The printed grid is read back and compared with the written file; for identical loops the table
sends to an oldest loop (max-age-first is optimal there: Bedewy, Sun, Kompella, Shroff); a run from
the file is byte for byte the run that solves; bad tables are refused in a sentence before any file
is written.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
from logs import one_sentence

from aoi_trace.commands.cli import main
from aoi_trace.network.optimal import DecisionTable
from aoi_trace.recorders.mcaplog.network_reader import open_network_log

# two loops identical in f·w (A = 1: f = σ²Δ, so 2·Δ each) and in their delay law
IDENTICAL = """
channel = "pmf:1=0.5,2=0.3,4=0.2"

[[loop]]
A = 1.0
sigma = 2.0

[[loop]]
A = 1.0
weight = 2
"""

# an unstable loop and a marginal one with long packets: both served, not alike
TWO = """
[[loop]]
name = "arm"
A = 1.1
channel = "pmf:1=0.6,3=0.4"

[[loop]]
name = "camera"
A = 1.0
channel = "pmf:1=0.8,5=0.2"
"""


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture
def two(tmp_path: Path) -> str:
    path = tmp_path / "two.toml"
    path.write_text(TWO)
    return str(path)


def printed_grid(out: str, cap: int) -> np.ndarray:
    """The two-loop grid of the text (rows loop 1's age, columns loop 2's; ``.`` = idle = 0)."""
    lines = out.splitlines()
    head = lines.index(f"loop 1 age \\ loop 2 age 1..{cap}")
    rows = []
    for a, line in enumerate(lines[head + 1 : head + 1 + cap], start=1):
        first, *cells = line.split()
        assert int(first) == a
        rows.append([0 if c == "." else int(c) for c in cells])
    return np.array(rows)


def test_policy_prints_the_table_and_writes_the_same_one(capsys, tmp_path: Path, two: str) -> None:
    out_file = tmp_path / "table.json"
    code, out, err = run(capsys, "policy", "--loops", two, "--schedule", "optimal", "--table-out", str(out_file))
    assert code == 0, err
    written = DecisionTable.from_json(out_file.read_text())
    assert not (tmp_path / "table.json.partial").exists()
    assert np.array_equal(printed_grid(out, written.cap), written.action)
    assert f"table     {out_file}" in out
    code, js, _ = run(capsys, "policy", "--loops", two, "--schedule", "optimal", "--json")
    rep = json.loads(js)
    assert rep["table"] == json.loads(out_file.read_text()) and rep["table_out"] is None
    assert rep["optimal"]["cap"] == written.cap and rep["optimal"]["states"] == (2 * written.cap) ** 2
    # both loops are served somewhere inside the grid, and the total is the theory's
    assert {1, 2} <= set(np.unique(written.action).tolist())
    theory = json.loads(run(capsys, "theory", "--loops", two, "--schedule", "optimal", "--json")[1])
    assert rep["total"]["ef_delta"] == theory["total"]["ef_delta"]


@pytest.mark.parametrize("schedule", ["optimal", "optimal:idle=false"])
def test_for_identical_loops_the_table_sends_to_an_oldest_loop(capsys, tmp_path: Path, schedule: str) -> None:
    loops = tmp_path / "identical.toml"
    loops.write_text(IDENTICAL)
    code, js, err = run(capsys, "policy", "--loops", str(loops), "--schedule", schedule, "--json")
    assert code == 0, err
    table = DecisionTable.from_json(json.dumps(json.loads(js)["table"]))
    C = table.cap
    for a1 in range(1, C):  # ages below the cap: the cap reads "this age or more"
        for a2 in range(1, C):
            act = table.decide([a1, a2])
            assert act != 0, (a1, a2)  # f linear and the law as here: no idling
            assert (a1, a2)[act - 1] == max(a1, a2), (a1, a2, act)


def test_table_out_follows_the_output_rule(capsys, tmp_path: Path, two: str) -> None:
    out_file = tmp_path / "table.json"
    out_file.write_text("mine")
    code, out, err = run(capsys, "policy", "--loops", two, "--schedule", "optimal", "--table-out", str(out_file))
    assert code == 2 and out == "" and "already exists" in err
    one_sentence(err)
    assert out_file.read_text() == "mine"
    code, _, err = run(
        capsys, "policy", "--loops", two, "--schedule", "optimal", "--table-out", str(out_file), "--force"
    )
    assert code == 0, err
    DecisionTable.from_json(out_file.read_text())
    for argv in (
        ["--loops", two, "--schedule", "round-robin", "--table-out", str(tmp_path / "rr.json")],
        ["--channel", "geometric:p=0.5", "--table-out", str(tmp_path / "one.json")],
        ["--loops", two, "--schedule", "optimal", "--table-out", str(tmp_path / "no" / "t.json")],
    ):
        code, out, err = run(capsys, "policy", *argv)
        assert code == 2 and out == "", argv
        one_sentence(err)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["table.json", "two.toml"]


def test_a_run_from_the_table_file_is_byte_for_byte_the_run_that_solves(capsys, tmp_path: Path, two: str) -> None:
    table = tmp_path / "t.json"
    assert run(capsys, "policy", "--loops", two, "--schedule", "optimal", "--table-out", str(table))[0] == 0
    solved, followed = tmp_path / "solved.mcap", tmp_path / "followed.mcap"
    common = ["record", "--loops", two, "--schedule", "optimal", "--slots", "5000", "--seed", "4", "--quiet"]
    assert run(capsys, *common, "-o", str(solved))[0] == 0
    code, _, err = run(capsys, *common, "--table", str(table), "-o", str(followed))
    assert code == 0, err
    assert solved.read_bytes() == followed.read_bytes()
    with open_network_log(followed) as log:
        logged = log.config["table"]  # type: ignore[index]
        decisions = [nb.decisions for nb in log.blocks()]
    text = DecisionTable.from_json(table.read_text()).to_json()
    assert logged == {"cap": json.loads(text)["cap"], "loops": 2, "sha256": hashlib.sha256(text.encode()).hexdigest()}
    # the run follows the table: each free slot idles or sends the loop the table names at the ages then
    read = DecisionTable.from_json(table.read_text())
    last, free, sent = [0, 0], 0, 0
    for d in decisions:
        for slot, loop, y in zip(d.slot.tolist(), d.loop.tolist(), d.transmission.tolist(), strict=True):
            assert all(read.decide([t - g for g in last]) == 0 for t in range(free, slot))  # idle slots
            assert read.decide([slot - g for g in last]) == loop
            last[loop - 1], free, sent = slot, slot + y, sent + 1
    assert sent > 1000


def test_a_bad_table_is_refused_in_a_sentence_before_any_file(capsys, tmp_path: Path, two: str) -> None:
    three = tmp_path / "three.toml"
    three.write_text(TWO + '\n[[loop]]\nA = 0.5\nchannel = "deterministic:y=1"\n')
    table3 = tmp_path / "t3.json"
    assert run(capsys, "policy", "--loops", str(three), "--schedule", "optimal", "--table-out", str(table3))[0] == 0
    idles = tmp_path / "idles.json"
    idles.write_text(json.dumps({"cap": 2, "loops": 2, "action": [[0, 1], [2, 1]]}))
    junk = tmp_path / "junk.json"
    junk.write_text('{"cap": 3}')
    out = tmp_path / "run.mcap"
    cases = [
        (["--schedule", "optimal", "--table", str(table3)], "is for 3 loops, but the network has 2 loops"),
        (["--schedule", "optimal:idle=false", "--table", str(idles)], "idles the channel"),
        (["--schedule", "optimal", "--table", str(junk)], "not a decision table"),
        (["--schedule", "optimal", "--table", str(tmp_path / "missing.json")], "cannot read"),
        (["--schedule", "round-robin", "--table", str(idles)], "the schedule is round-robin"),
    ]
    for flags, words in cases:
        code, stdout, err = run(capsys, "record", "--loops", two, *flags, "--slots", "100", "-o", str(out))
        assert code == 2 and stdout == "", flags
        one_sentence(err)
        assert words in err, err
    code, _, err = run(capsys, "record", "--A", "0.9", "--table", str(idles), "--slots", "100", "-o", str(out))
    assert code == 2 and "--loops" in err
    one_sentence(err)
    assert not out.exists() and not (tmp_path / "run.mcap.partial").exists()
