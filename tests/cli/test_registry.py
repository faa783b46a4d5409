"""The command registry: light help, one --json, help epilogs made from the keys the code accepts.

Each command's flags live in its light module (``aoi_trace/commands/args/``); the registry imports
a command's run module only when the command runs, so ``--help`` loads no numerical library.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from aoi_trace.commands.args import common
from aoi_trace.commands.cli import main
from aoi_trace.commands.parser import COMMANDS, build_parser  # a fresh parser (conftest caches cli's)
from aoi_trace.commands.sweep_grid import load_sweep
from aoi_trace.errors import ConfigError

ROOT = Path(__file__).resolve().parents[2]
SAMPLE = ROOT / "sample_logs" / "d1_meas.mcap"
HEAVY = ("numpy", "scipy", "numba", "pandas", "matplotlib", "rerun", "mcap", "dask")
# every help in one fresh interpreter, in turn: after each, the heavy modules loaded so far (none, if that help
# and the ones before it imported none) and whether it printed a usage
PROBE = """
import contextlib, io, json, sys
from aoi_trace.commands.cli import main
heavy, seen = {heavy!r}, []
for words in json.loads(sys.argv[1]):
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        try:
            main([*words, "--help"])
        except SystemExit:
            pass
    loaded = sorted(m for m in sys.modules if m.split(".")[0] in heavy)
    seen.append({{"words": words, "usage": "usage: aoi-trace" in out.getvalue(), "heavy": loaded}})
print(json.dumps(seen))
"""


def subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    (action,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(action.choices)


def help_cases() -> list[list[str]]:
    parser = build_parser()
    cases: list[list[str]] = [[]]
    for name, sub in subparsers(parser).items():
        cases.append([name])
        if name == "figure":
            cases += [[name, kind] for kind in subparsers(sub)]
    return cases


@pytest.fixture(scope="module")
def helps() -> dict[str, dict[str, object]]:
    """Each help case's usage and the heavy modules loaded once it was printed, from one fresh interpreter."""
    cases = help_cases()
    proc = subprocess.run(
        [sys.executable, "-c", PROBE.format(heavy=HEAVY), json.dumps(cases)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr
    seen = json.loads(proc.stdout)
    assert [c["words"] for c in seen] == cases
    return {" ".join(c["words"]): c for c in seen}


@pytest.mark.parametrize("words", help_cases(), ids=lambda w: " ".join(w) or "aoi-trace")
def test_help_imports_no_numerical_library(words: list[str], helps: dict[str, dict[str, object]]) -> None:
    """The help was printed, and no heavy module is loaded after it (nor after the helps printed before it
    in the same interpreter: imports only add, so an empty list vouches for this help and those)."""
    case = helps[" ".join(words)]
    assert case["usage"]
    assert case["heavy"] == []


def test_every_json_flag_is_the_shared_declaration(monkeypatch: pytest.MonkeyPatch) -> None:
    """Each sub-parser with --json got it from common.add_output_format, and no other way."""
    through_helper: set[int] = set()
    helper = common.add_output_format

    def counting(p: argparse.ArgumentParser, json_help: str, csv_help: str | None = None) -> None:
        through_helper.add(id(p))
        helper(p, json_help, csv_help)

    for module in (common, *COMMANDS.values()):
        if hasattr(module, "add_output_format"):  # each command module imports the helper by name
            monkeypatch.setattr(module, "add_output_format", counting)
    parser = build_parser()
    with_json = {
        name
        for name, sub in subparsers(parser).items()
        if any("--json" in a.option_strings for a in sub._actions)
    }
    assert with_json == {
        name for name, sub in subparsers(parser).items() if id(sub) in through_helper
    }
    assert with_json == set(subparsers(parser)) - {"figure", "demo"}  # every command that prints a result


@pytest.mark.parametrize("command", ["analyze", "age"])
def test_json_and_csv_are_exclusive(capsys: pytest.CaptureFixture[str], command: str) -> None:
    with pytest.raises(SystemExit) as exc:
        main([command, str(SAMPLE), "--json", "--csv"])
    assert exc.value.code == 2
    assert "not allowed with argument" in capsys.readouterr().err


def json_cases(tmp: Path) -> dict[str, list[str]]:
    """Each command that prints a result, in a cheap run, with --json."""
    log = str(SAMPLE)
    return {
        "theory": ["theory"],
        "policy": ["policy", "--count", "5"],
        "record": ["record", "--slots", "300", "-o", str(tmp / "r.mcap"), "--quiet"],
        "analyze": ["analyze", log],
        "table": ["table", "--slots", "1000"],
        "view": ["view", log, "--save", str(tmp / "v.rrd"), "--slots", "0:2000"],
        "replay": ["replay", log, "--policy", "zero-wait", "-o", str(tmp / "p.mcap"), "--quiet"],
        "compare": ["compare", log, log],
        "info": ["info", log],
        "recover": ["recover", log, "-o", str(tmp / "fixed.mcap")],
        "age": ["age", log, "--topic", "/channel/departure"],
    }


@pytest.mark.parametrize("command", sorted(json_cases(Path("."))))
def test_every_command_prints_valid_json(tmp_path: Path, capsys: pytest.CaptureFixture[str], command: str) -> None:
    code = main([*json_cases(tmp_path)[command], "--json"])
    out = capsys.readouterr().out
    assert code == 0
    value = json.loads(out)  # the whole of stdout is one JSON value
    assert isinstance(value, dict | list) and value


def test_sweep_epilog_lists_every_key_the_grid_accepts(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    spec = tmp_path / "s.toml"
    spec.write_text("[grid]\nno_such_key = [1]\n")
    with pytest.raises(ConfigError) as exc:
        load_sweep(spec)
    known = re.search(r"\(known: ([^)]*)\)", str(exc.value))
    assert known is not None
    accepted = set(known.group(1).split(", "))
    assert {"A", "channel", "policy", "objective"} <= accepted
    with pytest.raises(SystemExit):
        main(["sweep", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    listed = re.search(r"the keys of --config files: ([^)]*)\)", text)
    assert listed is not None
    assert set(listed.group(1).split(", ")) == accepted


def test_no_getattr_defaults_in_the_commands() -> None:
    found = [
        f"{path.relative_to(ROOT)}:{n}"
        for path in sorted((ROOT / "aoi_trace" / "commands").rglob("*.py"))
        for n, line in enumerate(path.read_text().splitlines(), 1)
        if "getattr(args" in line
    ]
    assert found == []


FREEZE_PROBE = """
import contextlib, gc, io, sys
from aoi_trace.commands.cli import main

with contextlib.redirect_stdout(io.StringIO()):
    if sys.argv[1] == "console":
        sys.argv = ["aoi-trace", "theory", "--A", "0.9"]
        main()
    else:
        main(["theory", "--A", "0.9"])
print(gc.get_freeze_count())
"""


@pytest.mark.parametrize("how", ["console", "argv"])
def test_only_a_process_that_is_the_command_freezes_what_it_imported(how: str) -> None:
    """The console script (main()) freezes the imports for the collector; a program that calls
    main(argv), as the tests do, keeps its collector as it was."""
    out = subprocess.run([sys.executable, "-c", FREEZE_PROBE, how], capture_output=True, text=True, check=True)
    frozen = int(out.stdout)
    assert frozen > 10_000 if how == "console" else frozen == 0
