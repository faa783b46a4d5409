"""Every option of every command, given hostile values: exit 0, 1 or 2, and one sentence, never a traceback.

The options are read from the parser itself, so a flag added later is fuzzed too. ``view`` (Rerun's
global recording) and ``sweep`` (a Dask cluster per run) are left out here; their bad input has
its own tests.
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

import pytest

from aoi_trace.commands.cli import build_parser, main

SAMPLE = Path(__file__).resolve().parents[2] / "sample_logs" / "d1_meas.mcap"
HOSTILE = ["-1", "0", "nan", "inf", "1e400", "abc", "9" * 5000, "", "/nonexistent/x", "[[1, 2]]"]


def bases(tmp: Path) -> dict[str, list[str]]:
    """Each command with valid arguments that make a cheap run; the fuzzed option comes after."""
    log = tmp / "log.mcap"
    return {
        "theory": [],
        "policy": [],
        "record": ["--slots", "200", "-o", str(tmp / "out.mcap"), "--force", "--quiet"],
        "analyze": [str(log)],
        "replay": [str(log), "--policy", "zero-wait", "-o", str(tmp / "replayed.mcap"), "--force", "--quiet"],
        "compare": [str(log), str(log)],
        "info": [str(log)],
        "recover": [str(log), "-o", str(tmp / "recovered.mcap"), "--force"],
        "table": ["--slots", "100"],
        "figure waits": ["-o", str(tmp / "waits.png")],
        "figure error-vs-p": ["-o", str(tmp / "error.png"), "--slots", "100"],
    }


def options(command: str) -> list[tuple[str, str]]:
    """(flag, dest) of every option of a (sub)command that takes a value."""
    parser: argparse.ArgumentParser = build_parser()
    for word in command.split():
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        parser = sub.choices[word]
    return [
        (a.option_strings[-1], a.dest)
        for a in parser._actions
        if a.option_strings and a.nargs != 0 and a.dest != "help"
    ]


@pytest.mark.parametrize("command", sorted(bases(Path("."))))
def test_hostile_option_values_get_a_sentence(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch, command: str
) -> None:
    monkeypatch.chdir(tmp_path)  # a fuzzed output path such as "abc" lands here, not in the repository
    shutil.copy(SAMPLE, tmp_path / "log.mcap")
    base = bases(tmp_path)[command]
    cases = [
        ([*base, flag, value], value)
        for flag, dest in options(command)
        for value in HOSTILE
        if not (dest in ("slots", "table_slots") and value.isdigit())  # a valid but long run, not bad input
    ]
    if base and base[0] == str(tmp_path / "log.mcap"):  # the input log itself
        cases += [([value, *base[1:]], value) for value in HOSTILE]
    assert cases
    for args, value in cases:
        argv = [*command.split(), *args]
        try:
            code = main(argv)
        except SystemExit as exc:  # argparse: its own usage error
            code = exc.code
        err = capsys.readouterr().err
        assert code in (0, 1, 2), (argv[:6], code, err[-500:])
        assert "Traceback" not in err, (argv[:6], err[-2000:])
        errors = [line for line in err.splitlines() if ": error: " in line]
        assert len(errors) <= 1 and (code != 2 or errors), (argv[:6], err[-500:])
        assert all(len(line) < 400 + 2 * len(value) for line in errors), (argv[:6], errors)  # a path is echoed


TOML_VALUES = [
    "true",
    "1979-05-27",
    "07:32:00",
    "[]",
    "[[]]",
    '[1, "a"]',
    "{a = 1}",
    '"x"',
    '""',
    "nan",
    "inf",
    "-inf",
    "9223372036854775807",
    "-9223372036854775808",
    "1e308",
    "[[1, 2], [3]]",
    "[[nan]]",
    "0",
    "-1",
    "0.5",
]


@pytest.mark.parametrize("key", ["A", "B", "sigma", "K", "Q", "R", "channel", "policy", "max_wait"])
def test_hostile_config_file_values_get_a_sentence(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch, key: str
) -> None:
    """TOML gives typed values (booleans, dates, tables, inf): each key of --config takes them all."""
    monkeypatch.chdir(tmp_path)
    path = tmp_path / "config.toml"
    for value in TOML_VALUES:
        path.write_text(f"{key} = {value}\n")
        code = main(["theory", "--config", str(path)])
        err = capsys.readouterr().err
        assert code in (0, 2) and "Traceback" not in err, (key, value, err[-2000:])
        assert code == 0 or err.count("\n") == 1 and err.startswith("aoi-trace: error: "), (key, value, err)
