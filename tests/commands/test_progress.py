"""Progress bars: on stderr when stdout is a terminal (a real pseudo-terminal here), never otherwise.

Each command runs twice: stdout on a pty, and stdout on a pipe. On the terminal stderr carries a
bar that reaches 100 %; on the pipe stderr is empty. Either way stdout holds the same report.
"""

from __future__ import annotations

import os
import pty
import re
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from logs import CLI

from aoi_trace.recorders.mcaplog.reader import open_log

SAMPLE = Path(__file__).resolve().parents[2] / "sample_logs" / "d1_meas.mcap"
ENV = {**os.environ, "COLUMNS": "100"}
BAR_DONE = re.compile(r"100%\|")


def report(out: str) -> str:
    """A command's report without what differs between two runs: output names, times, rates."""
    out = re.sub(r"\b(r|fixed)[01]\.mcap", "OUT.mcap", out)
    out = re.sub(r"\bv[01]\.rrd", "OUT.rrd", out)
    return re.sub(r"[\d.]+ s, [\d.]+ [kM] slots/s", "TIME", out)


def on_a_terminal(argv: list[str]) -> tuple[int, str, str]:
    """Run with stdout on a pseudo-terminal: exit status, stdout (newlines as written), stderr."""
    try:
        master, slave = pty.openpty()
    except OSError as exc:
        pytest.skip(f"no pseudo-terminal on this machine: {exc}")
    chunks: list[bytes] = []

    def drain() -> None:
        while True:
            try:
                data = os.read(master, 65536)
            except OSError:  # EIO once the child has exited and the slave is closed
                return
            if not data:
                return
            chunks.append(data)

    reader = threading.Thread(target=drain)
    reader.start()
    try:
        proc = subprocess.run(
            argv, stdin=subprocess.DEVNULL, stdout=slave, stderr=subprocess.PIPE, env=ENV, timeout=120
        )
    finally:
        os.close(slave)
        reader.join(timeout=10)
        os.close(master)
    out = b"".join(chunks).decode().replace("\r\n", "\n")  # the terminal's line discipline adds \r
    return proc.returncode, out, proc.stderr.decode()


def on_a_pipe(argv: list[str]) -> tuple[int, str, str]:
    proc = subprocess.run(argv, capture_output=True, text=True, env=ENV, timeout=120)
    return proc.returncode, proc.stdout, proc.stderr


def truncated_copy(tmp_path: Path) -> Path:
    """The sample log cut inside its last chunk: what a crash leaves (recover keeps the first chunk)."""
    data = SAMPLE.read_bytes()
    cut = tmp_path / "cut.mcap.partial"
    cut.write_bytes(data[: len(data) * 3 // 4])
    return cut


@pytest.mark.parametrize("command", ["record", "analyze", "view", "info --check", "recover"])
def test_a_bar_on_a_terminal_and_none_on_a_pipe(tmp_path: Path, command: str) -> None:
    if command == "record":
        runs = [[CLI, "record", "--slots", "300000", "-o", str(tmp_path / f"r{i}.mcap")] for i in range(2)]
    elif command == "analyze":
        runs = [[CLI, "analyze", str(SAMPLE)]] * 2
    elif command == "view":
        runs = [[CLI, "view", str(SAMPLE), "--save", str(tmp_path / f"v{i}.rrd")] for i in range(2)]
    elif command == "info --check":
        runs = [[CLI, "info", "--check", str(SAMPLE)]] * 2
    else:
        cut = truncated_copy(tmp_path)
        runs = [[CLI, "recover", str(cut), "-o", str(tmp_path / f"fixed{i}.mcap")] for i in range(2)]
    code_t, out_t, err_t = on_a_terminal(runs[0])
    code_p, out_p, err_p = on_a_pipe(runs[1])
    assert code_t == code_p == 0, (err_t, err_p)
    assert BAR_DONE.search(err_t), err_t  # the bar was drawn and finished
    assert "%|" not in err_p  # no bar when stdout is not a terminal: only the warnings, if any
    assert all(line.startswith("aoi-trace: warning: ") for line in err_p.splitlines()), err_p
    assert report(out_t) == report(out_p)  # the same report, bar or not
    if command == "recover":  # the two outputs hold the same slots
        with open_log(tmp_path / "fixed0.mcap") as a, open_log(tmp_path / "fixed1.mcap") as b:
            assert a.slots == b.slots > 0


def test_quiet_record_draws_no_bar_on_a_terminal(tmp_path: Path) -> None:
    code, out, err = on_a_terminal([CLI, "record", "--slots", "300000", "--quiet", "-o", str(tmp_path / "q.mcap")])
    assert code == 0 and out == "" and err == ""


def test_the_helper_gives_stdout_a_terminal() -> None:
    probe = [sys.executable, "-c", "import sys; print(sys.stdout.isatty(), sys.stderr.isatty())"]
    assert on_a_terminal(probe)[1] == "True False\n"
    assert on_a_pipe(probe)[1] == "False False\n"
