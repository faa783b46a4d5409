"""The command line's BLAS (aoi_trace/commands/blas.py): one thread, unless the user's environment says otherwise."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest

from aoi_trace.commands.blas import THREAD_VARIABLES

# a command run through main() in a fresh process, then the threads that process has
THREADS_AFTER_THEORY = textwrap.dedent(
    """
    import contextlib, io, os, sys
    from aoi_trace.commands.cli import main

    with contextlib.redirect_stdout(io.StringIO()):
        assert main(["theory", "--A", "0.9"]) == 0
    import numpy, scipy.linalg  # both OpenBLAS libraries are loaded by now
    print(len(os.listdir("/proc/self/task")), os.environ.get("OPENBLAS_NUM_THREADS"))
    """
)


def threads_after_theory(**variables: str) -> tuple[int, str]:
    env = {k: v for k, v in os.environ.items() if k not in THREAD_VARIABLES} | variables
    out = subprocess.run(
        [sys.executable, "-c", THREADS_AFTER_THEORY], env=env, capture_output=True, text=True, check=True
    ).stdout.split()
    return int(out[0]), out[1]


@pytest.mark.skipif(not os.path.isdir("/proc/self/task"), reason="threads are counted in /proc")
def test_a_command_runs_with_one_blas_thread() -> None:
    assert threads_after_theory() == (1, "1")  # the main thread, no OpenBLAS thread beside it


@pytest.mark.skipif(not os.path.isdir("/proc/self/task"), reason="threads are counted in /proc")
@pytest.mark.skipif((os.cpu_count() or 1) < 2, reason="OpenBLAS starts no thread of its own on one core")
@pytest.mark.parametrize("variable", THREAD_VARIABLES)
def test_the_users_own_choice_stands(variable: str) -> None:
    threads, openblas = threads_after_theory(**{variable: "2"})
    assert threads > 1  # OpenBLAS's threads, as the user asked
    assert openblas == ("2" if variable == "OPENBLAS_NUM_THREADS" else "None")
