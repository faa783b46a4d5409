"""aoi_trace/commands/encoding.py: a stdout or stderr that cannot encode Δ, Σ, ρ (PYTHONIOENCODING=latin-1,
an ASCII terminal) gets their ASCII names, not a UnicodeEncodeError."""

from __future__ import annotations

import os
import subprocess

import pytest
from logs import CLI

from aoi_trace.commands.encoding import ascii_text


def _run(encoding: str, *argv: str) -> subprocess.CompletedProcess[bytes]:
    env = {**os.environ, "PYTHONIOENCODING": encoding}
    return subprocess.run([CLI, *argv], capture_output=True, env=env, timeout=120)


@pytest.mark.parametrize("encoding", ["latin-1", "ascii"])
def test_theory_prints_ascii_names_where_the_stream_cannot_encode_the_symbols(encoding: str) -> None:
    utf8 = _run("utf-8", "theory")
    res = _run(encoding, "theory")
    assert res.returncode == 0 and res.stderr == b"", res.stderr
    text = res.stdout.decode(encoding)  # every byte is of the stream's encoding
    assert "rho(A) = 1, tr Sigma = 1" in text and "E[f(Delta)]" in text
    # the text of a UTF-8 stream, with the symbols the stream lacks named (all of them in ASCII)
    want = "".join(c if c.encode(encoding, "ignore") else ascii_text(c) for c in utf8.stdout.decode("utf-8"))
    assert text == want


def test_an_error_sentence_on_an_ascii_stderr_names_the_symbols() -> None:
    res = _run("ascii", "age", "sample_logs/d1_optimal.mcap", "--A", "1")
    assert res.returncode == 2 and res.stdout == b""
    assert res.stderr.decode("ascii") == (
        "aoi-trace: error: E[f(Delta)] needs the plant and the slot length: give --A and --slot-ns (--sigma: 1)\n"
    )


def test_help_on_an_ascii_stdout() -> None:
    res = _run("ascii", "theory", "--help")
    assert res.returncode == 0 and b"Traceback" not in res.stderr
    res.stdout.decode("ascii")


def test_ascii_text_names_symbols_and_runs_of_superscripts() -> None:
    assert ascii_text("E[f(Δ)] ≥ tr Σ·ρ² ± 10⁻⁶ − 1") == "E[f(Delta)] >= tr Sigma*rho^2 +/- 10^-6 - 1"
    assert ascii_text("x̂ₖ") == "x^\\u2096"  # an unnamed character: its escape
