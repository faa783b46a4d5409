"""A closed stdout (`aoi-trace … | head`): every command ends quietly with the SIGPIPE status."""

from __future__ import annotations

import shlex
import signal
import subprocess

import pytest
from logs import CLI


@pytest.mark.parametrize(
    "argv",
    [
        ["policy", "--policy", "optimal", "--channel", "geometric:p=0.01", "--count", "3000"],
        ["theory"],
        ["theory", "--json"],
        ["table", "--slots", "1000", "--json"],
    ],
    ids=["policy", "theory", "theory-json", "table"],
)
def test_a_closed_stdout_ends_quietly_with_the_sigpipe_status(argv: list[str]) -> None:
    """The reader of a real pipe is gone before the command writes (as `| head -1` is, once it has its
    line): no traceback, nothing on stderr, exit status 128 + SIGPIPE."""
    proc = subprocess.Popen([CLI, *argv], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 128 + signal.SIGPIPE
    assert err == ""


def test_head_of_a_long_table_through_the_shell() -> None:
    """`aoi-trace policy ... --count 3000 | head -1`, as the user typed it."""
    script = f"{shlex.quote(CLI)} policy --policy optimal --channel geometric:p=0.01 --count 3000 | head -1"
    proc = subprocess.run(["bash", "-o", "pipefail", "-c", script], capture_output=True, text=True, timeout=120)
    assert proc.stdout == "policy optimal on geometric:p=0.01, max wait 200\n"
    assert proc.stderr == "" and proc.returncode in (0, 128 + signal.SIGPIPE)
