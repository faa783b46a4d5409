"""The simulator's per-slot recursions, compiled with numba.

For the slots m = 0 .. n-1 of a block, from the carries ``z0, e0, x0`` (the values at the slot
before the block) and the drive ``w_prev[m] = W[m-1]``:

- ``z[m] = A z[m-1] + W[m-1]``, restarted (``z[m] = W[m-1]``) where ``restart_z[m]``, that is
  when slot m-1 was a sample slot: the error a sample taken now would carry when it arrives;
- ``e[m] = A e[m-1] + W[m-1]``, except at a departure, where ``e[m] = z[m]``: the estimation
  error ``X - X̂``;
- ``x[m] = (A - BK) x[m-1] + BK e[m-1] + W[m-1]``: the plant under ``U = -K X̂ = -K (X - e)``.

Compiled once per installation (numba's file cache, ``cache=True``) and loaded in about 0.1 s
afterwards; numba is imported only when a block is first simulated, so the commands that never
simulate do not pay for it.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


def recursions(
    A: FloatArray,
    A_cl: FloatArray,
    BK: FloatArray,
    w_prev: FloatArray,
    restart_z: BoolArray,
    departure: BoolArray,
    z0: FloatArray,
    e0: FloatArray,
    x0: FloatArray,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``z, e, x`` of the block, each of shape (n, d) (the module docstring gives the recursions)."""
    n, d = w_prev.shape
    # row 0 holds the carry from the previous block, rows 1 .. n the block's slots
    z = np.empty((n + 1, d))
    e = np.empty((n + 1, d))
    x = np.empty((n + 1, d))
    z[0], e[0], x[0] = z0, e0, x0
    for m in range(1, n + 1):
        for i in range(d):
            s = w_prev[m - 1, i]
            if not restart_z[m - 1]:
                for j in range(d):
                    s += A[i, j] * z[m - 1, j]
            z[m, i] = s
        for i in range(d):
            if departure[m - 1]:
                e[m, i] = z[m, i]
            else:
                s = w_prev[m - 1, i]
                for j in range(d):
                    s += A[i, j] * e[m - 1, j]
                e[m, i] = s
        for i in range(d):
            s = w_prev[m - 1, i]
            for j in range(d):
                s += A_cl[i, j] * x[m - 1, j] + BK[i, j] * e[m - 1, j]
            x[m, i] = s
    return z[1:], e[1:], x[1:]


@functools.cache
def _compiled() -> Callable[..., tuple[FloatArray, FloatArray, FloatArray]]:
    import numba

    try:
        return numba.njit(cache=True, nogil=True, boundscheck=False)(recursions)
    except RuntimeError:  # no writable cache directory: compile in memory, once per process
        return numba.njit(nogil=True, boundscheck=False)(recursions)


def run_recursions(
    A: FloatArray,
    A_cl: FloatArray,
    BK: FloatArray,
    w_prev: FloatArray,
    restart_z: BoolArray,
    departure: BoolArray,
    z0: FloatArray,
    e0: FloatArray,
    x0: FloatArray,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """:func:`recursions`, compiled. Arguments are made C-contiguous float64 / bool (one signature)."""

    def f(a: NDArray) -> FloatArray:
        return np.ascontiguousarray(a, dtype=np.float64)

    def b(a: NDArray) -> BoolArray:
        return np.ascontiguousarray(a, dtype=np.bool_)

    args = (f(A), f(A_cl), f(BK), f(w_prev), b(restart_z), b(departure), f(z0), f(e0), f(x0))
    kernel = _compiled()
    try:
        return kernel(*args)
    except OSError:
        # numba compiled the loop but could not write its cache file (a full disk, a file-size
        # limit): the compiled code is loaded all the same, and the call goes through now
        return kernel(*args)
