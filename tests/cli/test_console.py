"""The command line run in this process (``conftest.console``, which the documentation's examples use) prints
what the console script prints, ends with its exit status, and leaves this process as it found it."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import warnings
from pathlib import Path

import conftest
import numpy as np
import pytest
from conftest import console
from logs import CLI, SAMPLE_LOGS

from aoi_trace import model

CASES = {
    "theory": ["theory", "--A", "0.9", "--channel", "geometric:p=0.2", "--policy", "optimal"],
    "theory-json": ["theory", "--A", "1.05", "--channel", "geometric:p=0.8", "--json"],
    "usage error": ["theory", "--A", "nope"],
    "help": ["policy", "--help"],
    "error sentence": ["info", "missing.mcap"],
    "info": ["info", str(SAMPLE_LOGS[0]), "--check"],
    "warning then result": ["record", "--A", "1.2", "--channel", "geometric:p=0.1", "--slots", "1000", "-o", "x.mcap"],
}
RATE = re.compile(r"\([^()]* s, [^()]* slots/s\)")  # the record line's size, time and rate: the machine's


def environment() -> dict[str, str]:
    return {**os.environ, "PYTHONUNBUFFERED": "1", "COLUMNS": "100", "NO_COLOR": "1"}


@pytest.mark.parametrize("argv", CASES.values(), ids=CASES.keys())
def test_in_process_prints_what_the_console_script_prints(argv: list[str], tmp_path: Path) -> None:
    """stdout and stderr on one pipe, byte for byte (but a record's timings), and the same exit status."""
    (tmp_path / "script").mkdir()
    (tmp_path / "here").mkdir()
    proc = subprocess.run(
        [CLI, *argv], cwd=tmp_path / "script", env=environment(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT
    )
    code, text = console(argv, tmp_path / "here", environment())
    want = proc.stdout.decode("utf-8", "replace")
    assert (code, RATE.sub("()", text)) == (proc.returncode, RATE.sub("()", want))
    assert text.strip()
    if argv[0] == "record":  # the file went to the given directory, and the warning came before the result
        assert (tmp_path / "here" / "x.mcap").stat().st_size == (tmp_path / "script" / "x.mcap").stat().st_size
        assert text.startswith("aoi-trace: warning: ") and "\nrecorded 1,000 slots" in text


def test_what_is_written_to_the_file_descriptors_is_read_in_order(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A library writing to fd 1 or 2 itself (not through sys.stdout) is read too, in the order written."""

    def fake_main(argv: list[str]) -> int:
        print("one")
        os.write(2, b"two\n")
        print("three", file=sys.stderr)
        os.write(1, b"four\n")
        assert not sys.stdout.isatty() and sys.stdout.encoding == "utf-8" and sys.argv == [CLI, *argv]
        return 3

    monkeypatch.setattr(conftest, "main", fake_main)
    assert console(["x"], tmp_path, environment()) == (3, "one\ntwo\nthree\nfour\n")


def test_the_run_leaves_this_process_as_it_found_it(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Directory, environment, argv, streams, signal handlers, numpy's error state, the warning filters and
    the store of Riccati solutions."""

    def fake_main(argv: list[str]) -> int:
        assert os.getcwd() == str(tmp_path) and os.environ["AOI_TEST_ONLY"] == "1"
        assert warnings.filters[0][:3:2] == ("default", DeprecationWarning)  # Python's filters, not pytest's
        os.chdir("/")
        os.environ["AOI_TEST_LEAK"] = "1"
        signal.signal(signal.SIGTERM, lambda *_: None)
        np.seterr(all="raise")
        warnings.simplefilter("error")
        warnings.showwarning = lambda *a, **k: None
        sys.argv = ["changed"]
        model.remember_riccati(None)  # as the command line installs its store
        return 0

    before = (os.getcwd(), dict(os.environ), sys.argv, sys.stdout, sys.stderr, signal.getsignal(signal.SIGTERM))
    numpy_before, filters_before, show_before = np.geterr(), list(warnings.filters), warnings.showwarning
    store = object()
    model.remember_riccati(store)  # type: ignore[arg-type]
    monkeypatch.setattr(conftest, "main", fake_main)
    assert console([], tmp_path, {**os.environ, "AOI_TEST_ONLY": "1"}) == (0, "")
    after = (os.getcwd(), dict(os.environ), sys.argv, sys.stdout, sys.stderr, signal.getsignal(signal.SIGTERM))
    assert after == before
    assert (np.geterr(), list(warnings.filters), warnings.showwarning) == (numpy_before, filters_before, show_before)
    assert model._solved is store
    model.remember_riccati(None)
