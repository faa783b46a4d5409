"""`aoi-trace theory` and `aoi-trace policy`: JSON output, config files, and bad input."""

from __future__ import annotations

import json
import subprocess

import pytest
from geometric_closed_forms import meas_beta, meas_e_delta
from logs import CLI

from aoi_trace.commands.cli import main


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_theory_json_has_the_documented_keys(capsys):
    code, out, _ = run(capsys, "theory", "--channel", "geometric:p=0.1", "--policy", "meas", "--json")
    rep = json.loads(out)
    assert code == 0
    assert {"ef_delta", "e_delta", "finite", "mean_y", "policy", "waits"} <= rep.keys()
    assert rep["finite"] is True and rep["policy"] == "meas"
    assert rep["mean_y"] == pytest.approx(10.0, abs=1e-9)
    assert rep["waits"][:3] == [[0, 8], [1, 7], [2, 6]]
    assert len(rep["waits"]) == 50
    assert rep["ef_delta"] == pytest.approx(meas_e_delta(0.1, "floor"), abs=1e-9)  # A = 1: J = E[Δ]


def test_theory_reports_infinite_as_null(capsys):
    code, out, _ = run(capsys, "theory", "--A", "2", "--channel", "geometric:p=0.5", "--json")
    rep = json.loads(out)
    assert code == 0 and rep["ef_delta"] is None and rep["finite"] is False
    assert rep["e_delta"] == pytest.approx(3.0, abs=1e-9)  # (4-p)/(2p) - 1/2


def test_theory_readable_table_says_infinite(capsys):
    code, out, _ = run(capsys, "theory", "--A", "2", "--channel", "geometric:p=0.5")
    assert code == 0 and "infinite" in out


def test_policy_json(capsys):
    code, out, _ = run(capsys, "policy", "--policy", "meas", "--channel", "geometric:p=0.1", "--json")
    rep = json.loads(out)
    assert code == 0 and rep["policy"] == "meas"
    assert rep["beta"] == pytest.approx(meas_beta(0.1), rel=1e-10)  # the root of o in closed form
    assert rep["waits"][1] == [1, 7]


def test_config_file_gives_the_same_answer_as_flags(capsys, tmp_path):
    cfg = tmp_path / "case.toml"
    cfg.write_text(
        'A = [[0.9, 0.1], [0, 0.8]]\nsigma = 2\nchannel = "poisson:mean=3"\npolicy = "optimal"\nmax_wait = 30\n'
    )
    _, from_file, _ = run(capsys, "theory", "--config", str(cfg), "--json")
    _, from_flags, _ = run(
        capsys,
        "theory",
        "--A",
        "[[0.9, 0.1], [0, 0.8]]",
        "--sigma",
        "2",
        "--channel",
        "poisson:mean=3",
        "--policy",
        "optimal",
        "--max-wait",
        "30",
        "--json",
    )
    assert json.loads(from_file) == json.loads(from_flags)
    # a flag overrides the file
    _, override, _ = run(capsys, "theory", "--config", str(cfg), "--policy", "zero-wait", "--json")
    assert json.loads(override)["policy"] == "zero-wait"


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["--A", "[[1, 2, 3], [4, 5, 6]]"], "A must be a square matrix"),
        (["--sigma", "[[1, 0], [0, -1]]", "--A", "[[1, 0], [0, 1]]"], "sigma must be positive semi-definite"),
        (["--sigma", "[[1, 2], [0, 1]]", "--A", "[[1, 0], [0, 1]]"], "sigma must be symmetric"),
        (["--channel", "geometric:p=1.5"], r"p must be in \(0, 1\]"),
        (["--channel", "geometric:p=0"], r"p must be in \(0, 1\]"),
        (["--channel", "pmf:0=0.5,2=0.5"], "integers >= 1"),
        (["--channel", "uniform:low=0,high=3"], "low must be >= 1"),
        (["--channel", "pmf:1=0.3,2=0.3"], "must sum to 1"),
        (["--max-wait", "-1"], "max_wait must be"),
        (["--policy", "fastest"], "unknown policy 'fastest'"),
        (["--channel", "carrier-pigeon:speed=3"], "unknown channel 'carrier-pigeon'"),
        (["--A", "[[1,0],[0,1"], "JSON matrix"),
        (["--config", "/nonexistent/x.toml"], "cannot read the config file"),
        (["--A", "[[1, 0], [0, 1]]", "--B", "[[1], [0], [0]]"], "B must have 2 rows"),
        (
            ["--A", "[[1, 0], [0, 1]]", "--sigma", "[[1, 0, 0], [0, 1, 0], [0, 0, 1]]"],
            "sigma must be a scalar or a 2×2",
        ),
        (["--K", "[[1, 2]]"], "K must be a 1×1"),
        (["--policy", "constant:g=500", "--max-wait", "10"], "g must be an integer in 0 .. max_wait = 10"),
    ],
)
def test_bad_input_is_one_sentence_and_exit_2(capsys, argv, match):
    code, out, err = run(capsys, "theory", *argv)
    assert code == 2
    assert out == ""
    assert err.startswith("aoi-trace: error: ") and err.count("\n") == 1
    import re

    assert re.search(match, err), err


def test_unreadable_config_and_unknown_key(capsys, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("A = [1, 2\n")
    code, _, err = run(capsys, "theory", "--config", str(bad))
    assert code == 2 and "not valid TOML" in err
    unknown = tmp_path / "unknown.toml"
    unknown.write_text("alpha = 3\n")
    code, _, err = run(capsys, "theory", "--config", str(unknown))
    assert code == 2 and "unknown key 'alpha'" in err


def test_empirical_delay_file(capsys, tmp_path):
    slots = tmp_path / "delays.txt"
    slots.write_text("# measured\n1\n3\n3\n1\n")
    code, out, _ = run(capsys, "theory", "--channel", f"empirical:path={slots}", "--json")
    assert code == 0 and json.loads(out)["mean_y"] == pytest.approx(2.0)
    seconds = tmp_path / "seconds.txt"
    seconds.write_text("0.0004\n0.0021\n0.000\n")  # 1 ms slots: rounded up, never 0
    code, out, _ = run(capsys, "theory", "--channel", f"empirical:path={seconds},slot_ns=1000000", "--json")
    assert code == 0 and json.loads(out)["mean_y"] == pytest.approx((1 + 3 + 1) / 3)
    zeros = tmp_path / "zeros.txt"
    zeros.write_text("1\n0\n")
    code, _, err = run(capsys, "theory", "--channel", f"empirical:path={zeros}")
    assert code == 2 and "line 2" in err and "0 slots" in err
    text = tmp_path / "text.txt"
    text.write_text("1\nfast\n")
    code, _, err = run(capsys, "theory", "--channel", f"empirical:path={text}")
    assert code == 2 and "line 2 is not" in err


def test_console_script_exits_2_without_traceback():
    proc = subprocess.run([CLI, "theory", "--A", "nope"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr and "A must be" in proc.stderr


def test_optimal_on_p_0p01_answers(capsys):
    code, out, _ = run(capsys, "theory", "--policy", "optimal", "--channel", "geometric:p=0.01", "--json")
    rep = json.loads(out)
    assert code == 0 and rep["waits"][0] == [0, 90]
    # between the continuous-wait infimum β + E[Y] - 1/2 and the better rounding of MEAS (the ceiling here)
    assert meas_e_delta(0.01, "continuous") - 1e-9 <= rep["ef_delta"] <= meas_e_delta(0.01, "ceil") + 1e-9
