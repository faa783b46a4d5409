"""Start-up: a short run interprets the slot loop instead of loading numba, and gets the same bits.

The interpreted :func:`aoi_trace.kernel.slot_loop` and its numba compilation do the same IEEE
operations in the same order (no fast-math), so every output array must be equal to the bit;
a log recorded through either path must be the same file.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import aoi_trace.kernel as kernel

CASES = [(1, 1), (2, 1), (3, 2), (4, 4)]


@pytest.mark.parametrize(("d", "q"), CASES)
def test_interpreted_loop_equals_the_compiled_one_to_the_bit(d: int, q: int) -> None:
    rng = np.random.default_rng(10 * d + q)
    n = 2_000
    A = rng.standard_normal((d, d))
    A_cl = 0.3 * rng.standard_normal((d, d))
    BK = rng.standard_normal((d, d))
    K = rng.standard_normal((q, d))
    w_prev = rng.standard_normal((n, d))
    restart_z = rng.random(n) < 0.1
    departure = rng.random(n) < 0.1
    departure_age = rng.integers(1, 20, int(departure.sum())).astype(np.int64)
    z0, e0, x0 = rng.standard_normal(d), rng.standard_normal(d), rng.standard_normal(d)
    args = (A, A_cl, BK, K, w_prev, restart_z, departure, departure_age, z0, e0, x0, 7)
    interpreted = kernel.slot_loop(*args)
    compiled = kernel._compiled()(*args)
    for a, b in zip(interpreted, compiled, strict=True):
        assert a.dtype == b.dtype and a.shape == b.shape
        assert np.array_equal(a, b)  # bit for bit, not to a tolerance
    # and they follow the recursion, not merely each other: Δ[0] = Y at a departure, else Δ + 1
    assert interpreted[3][0] == (departure_age[0] if departure[0] else 8)


PROBE = """
import sys
import aoi_trace.kernel as kernel
from aoi_trace.config import RunConfig
from aoi_trace.simulator import simulate
slots = int(sys.argv[1])
for _ in simulate(RunConfig.build({"A": 0.9, "channel": "geometric:p=0.2"}), slots=slots, seed=1):
    pass
print("numba" in sys.modules)
"""


@pytest.mark.parametrize(("slots", "numba_loaded"), [(1_000, False), (2_000_000, True)])
def test_a_short_run_does_not_load_numba_and_a_long_one_does(slots: int, numba_loaded: bool) -> None:
    proc = subprocess.run([sys.executable, "-c", PROBE, str(slots)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == str(numba_loaded)


# aoi-trace with the interpretation budget of its first argument
RECORD = (
    "import sys, aoi_trace.kernel as k, aoi_trace.commands.cli as c; "
    "k.INTERPRET_WORK = int(sys.argv.pop(1)); exit(c.main())"
)
FLAGS = ["--A", "[[1.0, 0.1], [0.0, 0.95]]", "--channel", "geometric:p=0.3", "--policy", "meas", "--seed", "3"]


def test_a_log_recorded_interpreted_is_the_compiled_one_byte_for_byte(tmp_path: Path) -> None:
    logs = {}
    for budget in (kernel.INTERPRET_WORK, 0):
        out = tmp_path / f"budget-{budget}.mcap"
        cmd = [sys.executable, "-c", RECORD, str(budget), "record", *FLAGS, "--slots", "1500"]
        proc = subprocess.run([*cmd, "-o", str(out), "--quiet"], capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0, proc.stderr
        logs[budget] = out.read_bytes()
    assert 1500 * kernel.slot_work(2, 2) <= kernel.INTERPRET_WORK  # the first run was interpreted
    assert logs[kernel.INTERPRET_WORK] == logs[0]
