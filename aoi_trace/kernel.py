"""Simulate: the simulator's per-slot loop, compiled ahead of time in C (numba where it was not built).

For the slots m = 0 .. n-1 of a block, from the carries (the values at the slot before the
block) and the drive ``w_prev[m] = W[m-1]``:

- ``z[m] = A z[m-1] + W[m-1]``, restarted (``z[m] = W[m-1]``) where ``restart_z[m]``, that is
  when slot m-1 was a sample slot: the error a sample taken now would carry when it arrives;
- ``e[m] = A e[m-1] + W[m-1]``, except at a departure, where ``e[m] = z[m]``: the estimation
  error ``X - X̂``;
- ``Δ[m] = Δ[m-1] + 1``, except at a departure, where ``Δ[m] = Y`` of the departing packet;
- ``x[m] = (A - BK) x[m-1] + BK e[m-1] + W[m-1]``: the plant under ``U = -K X̂ = -K (X - e)``;
- ``x̂[m] = x[m] - e[m]`` and ``u[m] = -K x̂[m]``.

:func:`slot_loop` is the loop in Python. Three implementations run it, with the same results to the
bit (the same IEEE operations in the same order: no fast-math, so no reassociation or fused
multiply-add; ``tests/core/test_kernel_c.py`` and ``tests/cli/test_startup.py`` check it):

- ``aoi_trace/_kernel.c``, compiled when the package is installed (pyproject.toml's
  ``ext-modules``, with ``-ffp-contract=off``): loaded with this module, in about a millisecond;
- where it was not built (no C compiler at install), numba's compilation of :func:`slot_loop`,
  cached per installation (``cache=True``). Loading numba and the cached loop costs a process more
  than a short run takes (docs/performance.md), so numba is imported only when a block is first
  simulated, and the first blocks of a process, up to ``INTERPRET_WORK`` work units, run
  :func:`slot_loop` interpreted.

The C extension also decides the network simulator's ``max-error`` and ``index`` schedules
(:func:`c_decide`, one packet at a time); where it was not built, the simulator decides them in
Python (aoi_trace/network/simulator.py), with the same decisions. It also fills the MCAP writer's
Message records (``fill_records``, called by aoi_trace/recorders/mcaplog/encode.py, which lays
them out with numpy where it was not built: the same bytes).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from types import ModuleType

import numpy as np
from numpy.typing import NDArray

from aoi_trace.arrays import BoolArray, FloatArray, IntArray

compiled_c: ModuleType | None
try:
    from aoi_trace import _kernel as compiled_c  # the C loop; None: numba's compilation is used instead
except ImportError:  # the package was installed without building it
    compiled_c = None


@dataclass
class Carry:
    """The loop's state at the slot before a block: z, e, x (each shape (d,)) and Δ."""

    z: FloatArray
    e: FloatArray
    x: FloatArray
    aoi: int


def slot_loop(
    A: FloatArray,
    A_cl: FloatArray,
    BK: FloatArray,
    K: FloatArray,
    w_prev: FloatArray,
    restart_z: BoolArray,
    departure: BoolArray,
    departure_age: IntArray,
    z0: FloatArray,
    e0: FloatArray,
    x0: FloatArray,
    aoi0: int,
) -> tuple[FloatArray, FloatArray, FloatArray, IntArray, FloatArray, FloatArray]:
    """``x, x̂, u, Δ`` of the block and the last ``z, e`` (the module docstring gives the loop).

    ``departure_age`` holds the transmission time of each departure in the block, in slot order.
    """
    n, d = w_prev.shape
    q = K.shape[0]
    # row 0 holds the carry from the previous block, rows 1 .. n the block's slots
    z = np.empty((n + 1, d))
    e = np.empty((n + 1, d))
    x = np.empty((n + 1, d))
    z[0], e[0], x[0] = z0, e0, x0
    x_hat = np.empty((n, d))
    u = np.empty((n, q))
    aoi = np.empty(n, dtype=np.int64)
    age = aoi0
    k = 0
    for m in range(1, n + 1):
        for i in range(d):
            s = w_prev[m - 1, i]
            if not restart_z[m - 1]:
                for j in range(d):
                    s += A[i, j] * z[m - 1, j]
            z[m, i] = s
        if departure[m - 1]:
            age = departure_age[k]
            k += 1
            for i in range(d):
                e[m, i] = z[m, i]
        else:
            age += 1
            for i in range(d):
                s = w_prev[m - 1, i]
                for j in range(d):
                    s += A[i, j] * e[m - 1, j]
                e[m, i] = s
        aoi[m - 1] = age
        for i in range(d):
            s = w_prev[m - 1, i]
            for j in range(d):
                s += A_cl[i, j] * x[m - 1, j] + BK[i, j] * e[m - 1, j]
            x[m, i] = s
            x_hat[m - 1, i] = s - e[m, i]
        for r in range(q):
            s = 0.0
            for j in range(d):
                s -= K[r, j] * x_hat[m - 1, j]
            u[m - 1, r] = s
    return x[1:], x_hat, u, aoi, z[n].copy(), e[n].copy()


_Result = tuple[FloatArray, FloatArray, FloatArray, IntArray, FloatArray, FloatArray]


def c_slot_loop(
    A: FloatArray,
    A_cl: FloatArray,
    BK: FloatArray,
    K: FloatArray,
    w_prev: FloatArray,
    restart_z: BoolArray,
    departure: BoolArray,
    departure_age: IntArray,
    z0: FloatArray,
    e0: FloatArray,
    x0: FloatArray,
    aoi0: int,
) -> _Result:
    """:func:`slot_loop` run by the C loop (``aoi_trace/_kernel.c``); C-contiguous arguments of its dtypes.

    Raises ``RuntimeError`` if the C loop was not built (``compiled_c`` is None).
    """
    if compiled_c is None:
        raise RuntimeError("aoi_trace._kernel was not built: the C loop is not available")
    n, d = w_prev.shape
    q = K.shape[0]
    x, x_hat, u = np.empty((n, d)), np.empty((n, d)), np.empty((n, q))
    aoi = np.empty(n, dtype=np.int64)
    z, e = np.array(z0, dtype=np.float64), np.array(e0, dtype=np.float64)  # copies: the loop updates them
    compiled_c.slot_loop(A, A_cl, BK, K, w_prev, restart_z, departure, departure_age, z, e, x0, aoi0, x, x_hat, u, aoi)
    return x, x_hat, u, aoi, z, e


# Work units of one slot of the interpreted loop (their cost: docs/performance.md §Start-up and imports).
# Without the C loop, a process interprets blocks until it has done this much, less than loading numba
# would cost.
INTERPRET_WORK = 250_000
_interpreted_work = 0


def slot_work(d: int, q: int) -> int:
    """Work units of one slot of :func:`slot_loop` at dimensions d and q (see ``INTERPRET_WORK``)."""
    return 10 + 4 * d * d + q * d


def load() -> None:
    """Load the compiled loop now (a warm-up before timed or parallel work).

    The C loop is loaded with this module; without it, numba is imported and its compilation of
    the loop loaded, by one call on a one-slot block (the argument types do not depend on d or q).
    """
    if compiled_c is not None:
        return
    one, flag = np.zeros((1, 1)), np.zeros(1, dtype=np.bool_)
    _compiled()(one, one, one, one, one, flag, flag, np.zeros(0, dtype=np.int64), *np.zeros((3, 1)), 0)


@functools.cache
def _compiled() -> Callable[..., _Result]:
    import numba  # imported here: slow to load, paid only by a process without the C loop

    try:
        return numba.njit(cache=True, nogil=True, boundscheck=False)(slot_loop)
    except RuntimeError:  # no writable cache directory: compile in memory, once per process
        return numba.njit(nogil=True, boundscheck=False)(slot_loop)


def run_slots(
    A: FloatArray,
    A_cl: FloatArray,
    BK: FloatArray,
    K: FloatArray,
    w_prev: FloatArray,
    restart_z: BoolArray,
    departure: BoolArray,
    departure_age: IntArray,
    carry: Carry,
) -> tuple[FloatArray, FloatArray, FloatArray, IntArray, Carry]:
    """:func:`slot_loop`, compiled: ``x, x̂, u, Δ`` of the block and the carry into the next one.

    Arguments are made C-contiguous float64 / int64 / bool (for numba: so that one signature is compiled).
    """

    def f(a: NDArray[np.generic]) -> FloatArray:
        return np.ascontiguousarray(a, dtype=np.float64)

    args = (
        *(f(a) for a in (A, A_cl, BK, K, w_prev)),
        np.ascontiguousarray(restart_z, dtype=np.bool_),
        np.ascontiguousarray(departure, dtype=np.bool_),
        np.ascontiguousarray(departure_age, dtype=np.int64),
        f(carry.z),
        f(carry.e),
        f(carry.x),
        int(carry.aoi),
    )
    if compiled_c is not None:
        c_loop: Callable[..., _Result] = c_slot_loop
        x, x_hat, u, aoi, z_end, e_end = c_loop(*args)
        return x, x_hat, u, aoi, Carry(z=z_end, e=e_end, x=x[-1].copy(), aoi=int(aoi[-1]))
    global _interpreted_work
    work = w_prev.shape[0] * slot_work(w_prev.shape[1], K.shape[0])
    if _compiled.cache_info().currsize == 0 and _interpreted_work + work <= INTERPRET_WORK:
        _interpreted_work += work
        interpreted: Callable[..., _Result] = slot_loop
        with np.errstate(all="ignore"):  # numpy scalars warn on overflow where the compiled loop does not
            x, x_hat, u, aoi, z_end, e_end = interpreted(*args)
        return x, x_hat, u, aoi, Carry(z=z_end, e=e_end, x=x[-1].copy(), aoi=int(aoi[-1]))
    kernel = _compiled()
    try:
        x, x_hat, u, aoi, z_end, e_end = kernel(*args)
    except OSError:
        # numba compiled the loop but could not write its cache file (a full disk, a file-size
        # limit): the compiled code is loaded all the same, and the call goes through now
        x, x_hat, u, aoi, z_end, e_end = kernel(*args)
    return x, x_hat, u, aoi, Carry(z=z_end, e=e_end, x=x[-1].copy(), aoi=int(aoi[-1]))


def c_decide(
    values: FloatArray,
    clip: bool,
    idle: bool,
    first: IntArray,
    generated: IntArray,
    last: IntArray,
    delays: IntArray,
    delay_at: IntArray,
    delay_end: IntArray,
    out: IntArray,
    count: int,
    free: int,
    decided: int,
    until: int,
) -> tuple[int, int, int, int]:
    """The network simulator's ``max-error`` and ``index`` decisions in C (``aoi_trace/_kernel.c``'s ``decide``).

    ``values`` (N, width) float64 holds each loop's value at each age, ``first`` (N,) each loop's first
    age of index >= 0 (read with ``idle``), ``generated`` and ``last`` each loop's newest generation
    slot and last decision (-1: never), ``delays`` (C-contiguous, read flat) holding loop i's next
    delays at ``delay_at[i] .. delay_end[i] - 1``;
    ``out`` (3, capacity) int64 receives the loops (from 0), delays and slots of the decisions from
    column ``count`` on. ``generated``, ``last`` and ``delay_at`` are updated in place. Returns
    ``(free, decided, count, status)``: status -1 when the channel frees at or past ``until``, -2 when
    an age reaches the table's width without ``clip``, i >= 0 when loop i's delays are used up (the
    state is then the one before that decision).

    Raises ``RuntimeError`` if the C loop was not built (``compiled_c`` is None).
    """
    if compiled_c is None:
        raise RuntimeError("aoi_trace._kernel was not built: the C loop is not available")
    result: tuple[int, int, int, int] = compiled_c.decide(
        values, clip, idle, first, generated, last, delays, delay_at, delay_end, out[0], out[1], out[2],
        count, free, decided, until,
    )  # fmt: skip
    return result
