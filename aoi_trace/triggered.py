"""Simulate: event-triggered sampling, the packets of ``error-threshold:delta=δ``.

docs/simulate-and-analyze.md §Event-triggered sampling says what it does and why Theorem 1 fails.

After a delivery at slot D (or the start, D = 0) the channel is free; the sensor, which knows x
and, by the delivery's feedback, x̂, sends its sample at the first slot n >= D where the
estimation error exceeds the level, ``||e[n]||² > δ``, and at the latest at n = D + M. The error
follows the recursion of docs/theory.md §Slot conventions, which does not depend on the control:

- ``z[n] = A z[n-1] + W[n-1]``, restarted (``z[n] = W[n-1]``) after a sample slot n - 1: the error
  the sample in flight will leave when it arrives;
- ``e[n] = A e[n-1] + W[n-1]``, and ``e[D] = z[D]`` at a delivery.

This is the compiled kernel's recursion (:mod:`aoi_trace.kernel`) taken slot by slot in Python, so
that the sample slots are known before the kernel runs the block on the same noise; it is slower
than the age-based policies' schedule, which needs no noise. :class:`ErrorTrigger` carries the
recursion across blocks.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from aoi_trace.arrays import FloatArray, IntArray


class ErrorTrigger:
    """The sampling decisions of ``error-threshold``, block by block.

    Parameters
    ----------
    A : (d, d) array
        The plant matrix.
    delta : float
        δ > 0: a sample is sent when ``||x - x̂||² > δ``.
    max_wait : int
        M >= 0: the latest wait after a delivery (slots).
    transmission : callable
        ``transmission()`` is the next packet's transmission time Y >= 1 (slots).
    """

    def __init__(self, A: FloatArray, delta: float, max_wait: int, transmission: Callable[[], int]) -> None:
        self.A = np.asarray(A, dtype=np.float64)
        self.delta, self.max_wait, self._transmission = float(delta), int(max_wait), transmission
        d = self.A.shape[0]
        self._z = np.zeros(d)  # z and e at the slot before the next one to process (slot -1: zeros)
        self._e = np.zeros(d)
        self._w_last = np.zeros(d)  # W[n-1] of the next slot n to process
        self._restart = False  # whether the slot before the next one was a sample slot
        self._departure = 0  # the slot the packet in flight departs (or departed: the channel is free since)
        self._slot = 0  # the next slot to process
        #: called as ``observe(slot, ||e||²)`` at each sample, with the error that triggered it (tests read it)
        self.observe: Callable[[int, float], None] | None = None

    def block(self, s0: int, w: FloatArray) -> tuple[IntArray, IntArray]:
        """The samples generated in slots ``s0 .. s0 + len(w) - 1``: their slots and transmission times.

        ``w[m]`` is ``W[s0 + m]``, the noise that drives slot ``s0 + m + 1``; blocks come in order.
        """
        if s0 != self._slot:
            raise ValueError(f"blocks must come in order: expected slot {self._slot}, got {s0}")
        if self.A.shape == (1, 1):
            return self._scalar_block(s0, w)
        A, delta, top = self.A, self.delta, self.max_wait
        z, e, w_prev, restart = self._z, self._e, self._w_last, self._restart
        departure = self._departure
        slots: list[int] = []
        ys: list[int] = []
        for m in range(w.shape[0]):
            n = s0 + m
            z = w_prev if restart else A @ z + w_prev
            e = z if n == departure else A @ e + w_prev
            restart = False
            if n >= departure:  # the channel is free: the sensor compares the error with δ
                sq = float(e @ e)
                if sq > delta or n - departure >= top:
                    if self.observe is not None:
                        self.observe(n, sq)
                    y = self._transmission()
                    slots.append(n)
                    ys.append(y)
                    departure = n + y
                    restart = True
            w_prev = w[m]
        self._z, self._e, self._w_last, self._restart = z, e, w_prev, restart
        self._departure = departure
        self._slot = s0 + w.shape[0]
        return np.array(slots, dtype=np.int64), np.array(ys, dtype=np.int64)

    def _scalar_block(self, s0: int, w: FloatArray) -> tuple[IntArray, IntArray]:
        """:meth:`block` for d = 1, in Python floats (the same recursion, a few times faster)."""
        a, delta, top = float(self.A[0, 0]), self.delta, self.max_wait
        z, e, w_prev, restart = float(self._z[0]), float(self._e[0]), float(self._w_last[0]), self._restart
        departure = self._departure
        slots: list[int] = []
        ys: list[int] = []
        for m, w_m in enumerate(w[:, 0].tolist()):
            n = s0 + m
            z = w_prev if restart else a * z + w_prev
            e = z if n == departure else a * e + w_prev
            restart = False
            if n >= departure and (e * e > delta or n - departure >= top):
                if self.observe is not None:
                    self.observe(n, e * e)
                y = self._transmission()
                slots.append(n)
                ys.append(y)
                departure = n + y
                restart = True
            w_prev = w_m
        self._z, self._e, self._w_last, self._restart = np.array([z]), np.array([e]), np.array([w_prev]), restart
        self._departure = departure
        self._slot = s0 + w.shape[0]
        return np.array(slots, dtype=np.int64), np.array(ys, dtype=np.int64)
