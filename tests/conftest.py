"""Shared helpers for the tests: independent, plain implementations to check the fast paths against, the
small logs several test modules read (the fixtures `small` and `logs`), and the command line run in this
process (:func:`cli` for the command tests, :func:`console` for the documentation's examples)."""

from __future__ import annotations

import functools
import io
import os
import shutil
import signal
import sys
import tempfile
import time
import warnings
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
from logs import CLI, SAMPLE_LOGS, plain_log, small_chunk_log

from aoi_trace import model
from aoi_trace.commands import cli as cli_module
from aoi_trace.commands.cli import main

# One argument parser per test process: main() builds the same parser on every call (7 ms, once per process for
# a user, thousands of times in the suite's in-process runs). Parsing leaves nothing in it: no mutable default,
# no action of our own (tests/cli/test_parser_reuse.py checks both). A test that changes how the parser is built
# takes aoi_trace.commands.parser.build_parser, which stays uncached.
cli_module.build_parser = functools.cache(cli_module.build_parser)


def exit_status(exc: SystemExit) -> int:
    """The status the interpreter exits with for ``exc`` (None: 0; a message: printed by it, 1)."""
    if exc.code is None:
        return 0
    if isinstance(exc.code, int):
        return exc.code
    print(exc.code, file=sys.stderr)
    return 1


def cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    """``aoi-trace ARGV`` in this process (the console script's ``main``): its exit status, argparse's
    ``SystemExit`` included, and what it wrote to stdout and to stderr."""
    try:
        code = main(list(argv))
    except SystemExit as exc:  # argparse's errors and --help
        code = exit_status(exc)
    out, err = capsys.readouterr()
    return code, out, err


@contextmanager
def python_default_warnings() -> Iterator[None]:
    """The warning filters of a plain ``python`` (no -W, no PYTHONWARNINGS) instead of pytest's, which
    show DeprecationWarnings a user never sees; the filters and ``warnings.showwarning`` restored after."""
    with warnings.catch_warnings():
        warnings.resetwarnings()
        for category in (ResourceWarning, ImportWarning, PendingDeprecationWarning, DeprecationWarning):
            warnings.filterwarnings("ignore", category=category)  # each put first: the list ends as Python's
        warnings.filterwarnings("default", category=DeprecationWarning, module="__main__")
        yield


def console(argv: Sequence[str], cwd: Path, env: Mapping[str, str]) -> tuple[int, str]:
    """``aoi-trace ARGV`` run in this process as the console script runs it with stdout and stderr on one
    pipe (``2>&1``) and PYTHONUNBUFFERED: its exit status and the text written to either, in order.

    As in that process: the working directory ``cwd``, the environment ``env``, ``sys.argv``, Python's
    own warning filters, and stdout and stderr as the interpreter makes them for a pipe (UTF-8, errors
    strict and backslashreplace, not a terminal, written through) on file descriptors 1 and 2, which
    point at one file meanwhile, so that what a library writes to them directly is read too. What the
    run changes in this process is put back: those, the SIGINT and SIGTERM handlers, numpy's error state,
    the store of solved Riccati equations the command line installs.
    """
    saved_env, saved_cwd, saved_argv = dict(os.environ), os.getcwd(), sys.argv
    saved_streams = sys.stdout, sys.stderr
    saved_signals = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    saved_numpy, saved_riccati = np.geterr(), model._solved  # the command line's store of Riccati solutions
    for stream in saved_streams:
        stream.flush()
    saved_fds = os.dup(1), os.dup(2)
    with tempfile.TemporaryFile() as out, python_default_warnings():
        try:
            os.dup2(out.fileno(), 1)
            os.dup2(out.fileno(), 2)
            os.environ.clear()
            os.environ.update(env)
            os.chdir(cwd)
            sys.argv = [CLI, *argv]
            sys.stdout = io.TextIOWrapper(io.FileIO(1, "w", closefd=False), "utf-8", "strict", write_through=True)
            sys.stderr = io.TextIOWrapper(
                io.FileIO(2, "w", closefd=False), "utf-8", "backslashreplace", write_through=True
            )
            try:
                code = main(list(argv))
            except SystemExit as exc:  # argparse's errors and --help
                code = exit_status(exc)
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            sys.stdout, sys.stderr = saved_streams
            for fd, saved in zip((1, 2), saved_fds, strict=True):
                os.dup2(saved, fd)
                os.close(saved)
            sys.argv = saved_argv
            os.chdir(saved_cwd)
            os.environ.clear()
            os.environ.update(saved_env)
            for s, handler in saved_signals.items():
                if signal.getsignal(s) is not handler:
                    signal.signal(s, handler)
            np.seterr(**saved_numpy)
            model.remember_riccati(saved_riccati)
        out.seek(0)
        text = out.read().decode("utf-8", "replace")
    return code, text


def pytest_configure(config: pytest.Config) -> None:
    """The command line keeps its solved Riccati equations (aoi_trace/commands/solved_riccati.py) in a folder of
    the test run's own, never in the user's cache, in this process and the processes it starts."""
    config.aoi_trace_cache = tempfile.mkdtemp(prefix="aoi-trace-cache-")  # type: ignore[attr-defined]
    os.environ["AOI_TRACE_CACHE"] = config.aoi_trace_cache  # type: ignore[attr-defined]


def pytest_unconfigure(config: pytest.Config) -> None:
    shutil.rmtree(getattr(config, "aoi_trace_cache", ""), ignore_errors=True)


@pytest.fixture
def short_demo_figure(monkeypatch: pytest.MonkeyPatch) -> int:
    """The demo's error-vs-p figure drawn from 20,000 slots per point instead of the 200,000 it simulates
    whatever ``--slots`` says (most of a demo's time): for the tests of what the demo runs, writes and says,
    none of which reads the figure's points (tests/analysis/test_figures.py checks those). The slots used."""
    from aoi_trace.analysis import figures  # matplotlib: imported by the tests that use it, not by every worker

    slots = 20_000
    draw = figures.figure_error_vs_p
    monkeypatch.setattr(figures, "figure_error_vs_p", lambda out, **kw: draw(out, **{"slots": slots, **kw}))
    return slots


def wait_for_size(path: Path, size: int, timeout: float) -> None:
    """Wait until ``path`` (a running record's .partial) holds ``size`` bytes, or ``timeout`` seconds pass."""
    deadline = time.time() + timeout
    while time.time() < deadline and (not path.exists() or path.stat().st_size < size):
        time.sleep(0.02)


def f_by_powers(A: np.ndarray, Sigma: np.ndarray, j: int) -> float:
    """f(j) = Σ_{i<j} tr(A^iᵀ A^i Σ), the paper's Theorem 1 formula, by explicit matrix powers."""
    total, Ai = 0.0, np.eye(A.shape[0])
    for _ in range(j):
        total += float(np.trace(Ai.T @ Ai @ Sigma))
        Ai = A @ Ai
    return total


def ef_delta_brute(A, Sigma, support, prob, waits) -> float:
    """E[f(Δ)] straight from the paper's equation (ExpfDelta): a double sum over (Y_{k-1}, Y_k).

    ``waits`` maps y -> g(y).
    """
    A, Sigma = np.atleast_2d(A).astype(float), np.atleast_2d(Sigma).astype(float)
    mean_y = float(np.dot(support, prob))
    top = max(support) * 2 + max(waits.values()) + 1
    f = [f_by_powers(A, Sigma, j) for j in range(top)]
    num = 0.0
    den = 0.0
    for y, py in zip(support, prob, strict=True):
        g = waits[y]
        den += py * (g + mean_y)
        for y2, py2 in zip(support, prob, strict=True):
            num += py * py2 * sum(f[j] for j in range(y, y + g + y2))
    return num / den


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    tmp = tmp_path_factory.mktemp("logs")
    return {
        "sample": SAMPLE_LOGS[0],  # 2 chunks of 1 MiB, the recorder's default
        "small": small_chunk_log(tmp / "small.mcap", slots=3_000),  # 8 KiB chunks: dozens
        "plain": plain_log(tmp / "plain.mcap"),
    }


@pytest.fixture(scope="module")
def small(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A recorder log of 3,000 slots in 8 KiB chunks (dozens of chunks)."""
    return small_chunk_log(tmp_path_factory.mktemp("small") / "small.mcap", slots=3_000)
