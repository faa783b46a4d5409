"""`make test` and `make test-fast`: the suite on every core, with what a clean clone installs.

CI runs `make test` on a clean clone (.ci/run): its pytest runs the workers of pytest-xdist
(``-n``), so the test extras it installs must hold pytest-xdist; `make test-fast`, the edit-test
loop, leaves out the ``slow`` marker's tests (declared in pyproject's pytest configuration) and the
end-to-end runs of tests/cli, and stops at the first failure.
"""

from __future__ import annotations

import re
import shlex
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def recipe(target: str) -> list[list[str]]:
    """The commands of a Makefile target's recipe, each split into words (make's variables left as written)."""
    make = (ROOT / "Makefile").read_text()
    match = re.search(rf"^{re.escape(target)}:[^\n]*\n((?:\t[^\n]*\n)+)", make, re.M)
    assert match, f"no rule for {target}"
    return [shlex.split(line.strip()) for line in match.group(1).splitlines()]


def pytest_command(target: str) -> list[str]:
    """The recipe's pytest command, from the pytest executable on (past an ``env`` that sets its environment)."""
    (command,) = [words for words in recipe(target) if any(w.endswith("/pytest") for w in words)]
    return command[next(i for i, w in enumerate(command) if w.endswith("/pytest")) :]


def test_make_test_runs_the_suite_on_xdist_workers_which_the_test_extras_install() -> None:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    extras = [re.split(r"[<>=!~ ;\[]", r, maxsplit=1)[0] for r in project["project"]["optional-dependencies"]["test"]]
    assert "pytest-xdist" in extras
    for target in ("test", "test-fast"):
        assert "-n" in pytest_command(target), target
    assert "--ignore=tests/cli" not in pytest_command("test") and "-m" not in pytest_command("test")  # everything
    assert (ROOT / ".ci" / "run").read_text().strip().splitlines()[-1] == "make test"


def test_make_test_fast_leaves_out_the_slow_marker_and_the_cli_runs_and_stops_at_a_failure() -> None:
    command = pytest_command("test-fast")
    assert command[command.index("-m") + 1] == "not slow" and "-x" in command
    assert "--ignore=tests/cli" in command and (ROOT / "tests" / "cli").is_dir()
    markers = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["pytest"]["ini_options"]["markers"]
    assert any(m.startswith("slow:") for m in markers)
