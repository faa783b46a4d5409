"""numba's compilation of the loop (the C loop's fallback) when its file cache cannot be written: the run goes on.

Each test runs ``record`` in a fresh process without the C loop (as an install without a C compiler)
that must compile the loop with numba (about 2 s) and then cannot save it; the log must be the one
the same run records in this process.
"""

from __future__ import annotations

import os
import resource
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from logs import assert_blocks_equal, read_all

import aoi_trace.kernel
from aoi_trace.commands.cli import main

# aoi-trace in a process without the C loop that compiles with numba from its first block (short runs are
# interpreted otherwise)
COMPILING = (
    "import aoi_trace.kernel as k, aoi_trace.commands.cli as c; k.compiled_c = None; k.INTERPRET_WORK = 0; "
    "exit(c.main())"
)
CLI = [sys.executable, "-c", COMPILING]
FLAGS = ["--A", "0.9", "--channel", "geometric:p=0.2", "--policy", "optimal", "--slots", "300", "--seed", "4"]


def reference(tmp_path: Path) -> object:
    path = tmp_path / "reference.mcap"
    assert main(["record", *FLAGS, "-o", str(path), "--quiet"]) == 0
    return read_all(path)


def clean_env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")}
    return {**env, **extra}


def test_a_cache_file_past_the_file_size_limit_does_not_stop_the_run(tmp_path: Path) -> None:
    cache = tmp_path / "numba-cache"
    cache.mkdir()
    limit = 100_000  # the 300-slot log (about 36 kB) fits; numba's cache data (about 145 kB) does not

    def preexec() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    out = tmp_path / "limited.mcap"
    proc = subprocess.run(
        [*CLI, "record", *FLAGS, "-o", str(out), "--quiet"],
        capture_output=True,
        text=True,
        timeout=120,
        env=clean_env(NUMBA_CACHE_DIR=str(cache)),
        preexec_fn=preexec,
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""
    assert not list(cache.rglob("*.nbc"))  # the save did fail: the compiled code was not written
    assert_blocks_equal(read_all(out), reference(tmp_path))


def test_no_writable_cache_location_compiles_in_memory(tmp_path: Path) -> None:
    if shutil.which("unshare") is None:
        pytest.skip("unshare (util-linux) is needed for a read-only mount")
    pycache = Path(aoi_trace.kernel.__file__).parent / "__pycache__"
    pycache.mkdir(exist_ok=True)  # a worker that writes no bytecode (pytest-xdist's) may not have made it
    not_a_dir = tmp_path / "a-file"
    not_a_dir.write_text("")
    out = tmp_path / "in-memory.mcap"
    # the package's __pycache__ read-only (a tmpfs mounted ro over it, in a private mount namespace,
    # so root cannot write there either) and the user-wide cache under a regular file
    script = f'mount -t tmpfs -o ro tmpfs "{pycache}" || exit 99; exec "$@"'
    proc = subprocess.run(
        ["unshare", "-m", "sh", "-c", script, "sh", *CLI, "record", *FLAGS, "-o", str(out), "--quiet"],
        capture_output=True,
        text=True,
        timeout=120,
        env=clean_env(XDG_CACHE_HOME=str(not_a_dir / "cache"), HOME=str(not_a_dir)),
    )
    if proc.returncode == 99 or "unshare failed" in proc.stderr:
        pytest.skip(f"a private read-only mount is not permitted here: {proc.stderr.strip()}")
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""
    assert_blocks_equal(read_all(out), reference(tmp_path))
