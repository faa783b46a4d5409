"""The C loop (aoi_trace/_kernel.c) against the numba compilation and the Python loop it replaces: the same bits.

The three run :func:`aoi_trace.kernel.slot_loop`'s IEEE operations in the same order (no fused
multiply-add, no reassociation), so every output array must be equal bit for bit, on many seeds and
dimensions, and a log recorded through either must be the same file. Where the C loop was not built,
``run_slots`` falls back to numba (and the interpreted loop for a process's first blocks).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import aoi_trace.kernel as kernel
from aoi_trace.commands.cli import main
from aoi_trace.config import RunConfig
from aoi_trace.simulator import concat_blocks, simulate

needs_c = pytest.mark.skipif(kernel.compiled_c is None, reason="aoi_trace._kernel was not built (no C compiler)")

SHAPES = [(1, 1), (2, 1), (2, 2), (3, 2), (4, 1), (4, 4)]


def random_args(seed: int, d: int, q: int, n: int, scale: float = 1.0) -> tuple[object, ...]:
    """A block's arguments: random matrices (A of spectral radius about ``scale``), drive and schedule."""
    rng = np.random.default_rng(seed)
    A = scale * rng.standard_normal((d, d)) / np.sqrt(d)
    A_cl = 0.3 * rng.standard_normal((d, d))
    BK = rng.standard_normal((d, d))
    K = rng.standard_normal((q, d))
    w_prev = rng.standard_normal((n, d)) * 10.0 ** rng.integers(-3, 4)
    restart_z = rng.random(n) < rng.uniform(0.02, 0.5)
    departure = rng.random(n) < rng.uniform(0.02, 0.5)
    departure_age = rng.integers(1, 30, int(departure.sum())).astype(np.int64)
    z0, e0, x0 = rng.standard_normal(d), rng.standard_normal(d), rng.standard_normal(d)
    return A, A_cl, BK, K, w_prev, restart_z, departure, departure_age, z0, e0, x0, int(rng.integers(0, 50))


def assert_same_bits(a: tuple[np.ndarray, ...], b: tuple[np.ndarray, ...]) -> None:
    for x, y in zip(a, b, strict=True):
        assert x.dtype == y.dtype and x.shape == y.shape
        assert x.tobytes() == y.tobytes()  # bit for bit (a NaN's payload and the sign of a zero too)


@needs_c
@pytest.mark.parametrize(("d", "q"), SHAPES)
def test_the_c_loop_equals_numba_and_the_python_loop_to_the_bit(d: int, q: int) -> None:
    numba_loop = kernel._compiled()
    for seed in range(25):
        args = random_args(1000 * d + 100 * q + seed, d, q, n=3_000, scale=1.1)
        c = kernel.c_slot_loop(*args)
        assert_same_bits(c, numba_loop(*args))
        if seed < 3:
            with np.errstate(all="ignore"):
                assert_same_bits(c, kernel.slot_loop(*args))


@needs_c
def test_the_c_loop_overflows_as_numba_does() -> None:
    # an unstable closed loop: the state grows past the largest double, to inf and then nan (inf - inf)
    args = list(random_args(7, 2, 2, n=5_000))
    args[1] = np.array([[3.0, 0.1], [-0.2, 3.0]])  # A_cl
    c = kernel.c_slot_loop(*args)
    assert np.isinf(c[0]).any() and np.isnan(c[0]).any()
    assert_same_bits(c, kernel._compiled()(*args))


@needs_c
def test_the_c_loop_follows_the_recursion() -> None:
    # d = 1, no control: z, e and Δ by hand for a short schedule
    a, n = 0.5, 4
    w = np.array([[1.0], [2.0], [3.0], [4.0]])
    restart = np.array([False, True, False, False])
    departure = np.array([False, False, True, False])
    zeros = np.zeros((1, 1))
    x, x_hat, u, aoi, z, e = kernel.c_slot_loop(
        np.array([[a]]), zeros, zeros, zeros, w, restart, departure, np.array([5]), *np.ones((3, 1)), 2
    )
    z_by_hand = [a * 1 + 1, 2.0, a * 2 + 3, a * (a * 2 + 3) + 4]  # restarted at slot 1
    e_by_hand = [a * 1 + 1, a * 1.5 + 2]
    e_by_hand += [z_by_hand[2], a * z_by_hand[2] + 4]  # e = z at the departure
    assert z[0] == z_by_hand[-1] and e[0] == e_by_hand[-1]
    assert aoi.tolist() == [3, 4, 5, 6]
    assert x[:, 0].tolist() == w[:, 0].tolist()  # A_cl = BK = 0: x[m] = W[m-1]
    assert x_hat[:, 0].tolist() == [w[m, 0] - e_by_hand[m] for m in range(n)]
    assert u.tolist() == [[0.0]] * n


@needs_c
def test_the_c_loop_refuses_buffers_that_do_not_agree() -> None:
    args = list(random_args(1, 2, 1, n=10))
    with pytest.raises(ValueError, match="fewer departure ages"):
        kernel.c_slot_loop(*args[:7], np.zeros(0, dtype=np.int64), *args[8:])
    args[3] = np.zeros((1, 3))  # K of the wrong width
    with pytest.raises(ValueError, match="do not agree"):
        kernel.c_slot_loop(*args)


@needs_c
def test_a_run_uses_the_c_loop_and_loads_no_numba() -> None:
    probe = (
        "import sys; from aoi_trace.config import RunConfig; from aoi_trace.simulator import simulate\n"
        "for _ in simulate(RunConfig.build({'A': 0.9}), slots=400_000, seed=1): pass\n"
        "print('numba' in sys.modules)"
    )
    proc = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "False"


CONFIGS = [
    {"A": 0.95, "channel": "geometric:p=0.2", "policy": "optimal"},
    {"A": "[[1.0, 0.1], [0.0, 0.95]]", "channel": "geometric:p=0.3", "policy": "meas"},
    {"A": str(np.diag([1.0, 0.9, 0.8, 1.02]).tolist()), "channel": "geometric:p=0.1", "policy": "meas"},
]


@needs_c
@pytest.mark.parametrize("values", CONFIGS)
def test_without_the_c_loop_a_run_falls_back_to_numba_with_the_same_bits(
    values: dict[str, object], monkeypatch: pytest.MonkeyPatch
) -> None:
    cfg = RunConfig.build(values)
    slots = 300_000  # past INTERPRET_WORK: the fallback's later blocks are numba's
    with_c = concat_blocks(list(simulate(cfg, slots=slots, seed=5)))
    monkeypatch.setattr(kernel, "compiled_c", None)
    monkeypatch.setattr(kernel, "_interpreted_work", 0)
    fallback = concat_blocks(list(simulate(cfg, slots=slots, seed=5)))
    assert kernel._compiled.cache_info().currsize == 1  # numba did run the fallback's blocks
    for name in ("x", "x_hat", "u", "aoi"):
        assert getattr(with_c, name).tobytes() == getattr(fallback, name).tobytes(), name


@needs_c
def test_a_log_recorded_through_the_fallback_is_the_same_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    flags = ["record", "--A", "[[1.0, 0.1], [0.0, 0.95]]", "--channel", "geometric:p=0.3", "--slots", "200000"]
    flags += ["--seed", "3", "--quiet"]
    assert main([*flags, "-o", str(tmp_path / "c.mcap")]) == 0
    monkeypatch.setattr(kernel, "compiled_c", None)
    monkeypatch.setattr(kernel, "INTERPRET_WORK", 0)  # every block through numba
    assert main([*flags, "-o", str(tmp_path / "numba.mcap")]) == 0
    assert (tmp_path / "c.mcap").read_bytes() == (tmp_path / "numba.mcap").read_bytes()
