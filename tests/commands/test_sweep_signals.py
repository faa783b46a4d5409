"""``aoi-trace sweep`` on its local cluster: a point's Python warning is one line on the client's stderr,
and a terminal's Ctrl-C (SIGINT to the whole process group, workers included) gives the one sentence of
the client, with no KeyboardInterrupt traceback from the workers."""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import time
from pathlib import Path

import pytest
from logs import CLI

from aoi_trace.commands.sweep import _SyncCancelFilter

pytest.importorskip("distributed")
pytest.importorskip("pyarrow")
psutil = pytest.importorskip("psutil")


def _env() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if not k.startswith("DASK_")}


def test_a_point_with_an_infinite_j_warns_in_one_line(tmp_path: Path) -> None:
    spec = tmp_path / "s.toml"
    spec.write_text('slots = 3000\n[base]\nchannel = "geometric:p=0.1"\n[grid]\nA = [0.9, 1.3]\n')
    proc = subprocess.run(
        [CLI, "sweep", str(spec), "-o", str(tmp_path / "r.parquet"), "--workers", "1"],
        capture_output=True, text=True, timeout=300, env=_env(),
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    (line,) = proc.stderr.splitlines()
    assert line.startswith("aoi-trace: warning: point 1 (A=1.3, seed 0): J = E[f(Δ)] is infinite")
    assert "UserWarning" not in proc.stderr


def _importing(process: psutil.Process) -> bool:
    """Whether ``process`` is a worker (spawned by multiprocessing) that has loaded numpy's core."""
    try:
        if "spawn_main(tracker_fd" not in " ".join(process.cmdline()):
            return False
        return any("_multiarray_umath" in m.path for m in process.memory_maps())
    except psutil.Error:  # it exited meanwhile
        return False


def _ctrl_c(tmp_path: Path, ready: str) -> subprocess.CompletedProcess[str]:
    """Run a long sweep in its own process group, and send SIGINT to the group once ``ready`` holds."""
    spec = tmp_path / "s.toml"
    spec.write_text('slots = 400000\nseeds = [1, 2, 3, 4, 5, 6, 7, 8]\n[base]\nchannel = "geometric:p=0.5"\n')
    out = tmp_path / "r.parquet"
    proc = subprocess.Popen(
        [CLI, "sweep", str(spec), "-o", str(out), "--workers", "2"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(), start_new_session=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),  # as a terminal's shell starts it
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        while True:
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
            if ready == "workers starting":  # a worker process is importing: it has numpy's core loaded
                if any(_importing(k) for k in psutil.Process(proc.pid).children(recursive=True)):
                    break
            elif out.exists():  # a first point is done: the others are running
                break
            time.sleep(0.01)
        os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C does: the whole foreground process group
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
    return subprocess.CompletedProcess(proc.args, proc.returncode, stdout, stderr)


@pytest.mark.parametrize("ready", ["workers starting", "points running"])
def test_ctrl_c_gives_the_clients_sentence_and_no_worker_traceback(tmp_path: Path, ready: str) -> None:
    res = _ctrl_c(tmp_path, ready)
    assert res.returncode == 130, res.stderr
    assert "Traceback" not in res.stderr and "KeyboardInterrupt" not in res.stderr, res.stderr
    (line,) = res.stderr.splitlines()
    assert line.startswith("aoi-trace: interrupted")


def test_distributeds_cancel_callback_error_is_dropped_and_other_errors_are_kept() -> None:
    # distributed.utils.sync schedules `cancel` on Ctrl-C, which can read its future before it is assigned;
    # tornado logs that NameError with a traceback (seen under load): the sweep drops exactly that record
    def record(message: str, exc: BaseException) -> logging.LogRecord:
        return logging.LogRecord("tornado.application", logging.ERROR, __file__, 1, message, (), (type(exc), exc, None))

    name_error = NameError("cannot access free variable 'future' where it is not associated with a value")
    keep = _SyncCancelFilter().filter
    cancel = "Exception in callback functools.partial(<function sync.<locals>.cancel at 0x1>)"
    assert not keep(record(cancel, name_error))
    assert keep(record("Exception in callback functools.partial(<function other at 0x1>)", name_error))
    assert keep(record(cancel, OSError()))
