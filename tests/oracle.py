"""The plain per-slot oracle: docs/theory.md §Slot conventions straight from the paper's equations, slot by slot.

No vectorisation and nothing shared with the fast simulator but the policy's wait table: the state
recursion (1), the estimator (eq:estimator) with its explicit control sum and matrix powers, and
the AoI by its definition (the generation slot of the newest sample received at or before n).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class OracleTrace:
    x: np.ndarray
    u: np.ndarray
    x_hat: np.ndarray
    aoi: np.ndarray
    samples: list[tuple[int, int, int, int]] = field(default_factory=list)  # k, S_k, G_k, Y_{k-1}
    departures: list[tuple[int, int, int, int]] = field(default_factory=list)  # k, S_k, D_k, Y_k


def oracle(A, B, K, wait_of, W, Y, slots) -> OracleTrace:
    """Simulate ``slots`` slots with noise ``W[n]`` (n = 0..) and transmission times ``Y[k-1]`` (k = 1..)."""
    d, q = A.shape[0], B.shape[1]
    tr = OracleTrace(
        x=np.zeros((slots, d)), u=np.zeros((slots, q)), x_hat=np.zeros((slots, d)), aoi=np.zeros(slots, dtype=np.int64)
    )
    newest_gen = 0  # T[n]: the estimator knows X[0]
    k, prev_y = 1, 0
    wait = wait_of(prev_y)
    sample_slot = 0 + wait  # S_1 = D_0 + G_1, D_0 = 0
    depart_slot = sample_slot + Y[0]
    for n in range(slots):
        if n > 0:
            tr.x[n] = A @ tr.x[n - 1] + B @ tr.u[n - 1] + W[n - 1]
        if n == depart_slot:  # packet k is received
            tr.departures.append((k, sample_slot, depart_slot, int(Y[k - 1])))
            newest_gen = sample_slot
            prev_y = int(Y[k - 1])
            k += 1
            wait = wait_of(prev_y)
            sample_slot = depart_slot + wait
            depart_slot = sample_slot + int(Y[k - 1])
        if n == sample_slot:
            tr.samples.append((k, sample_slot, wait, prev_y))
        delta = n - newest_gen
        est = np.linalg.matrix_power(A, delta) @ tr.x[n - delta]
        for i in range(1, delta + 1):
            est = est + np.linalg.matrix_power(A, i - 1) @ B @ tr.u[n - i]
        tr.x_hat[n] = est
        tr.u[n] = -K @ est
        tr.aoi[n] = delta
    return tr


@dataclass
class ArrayDraws:
    """Feed the fast simulator given noise and transmission times (the Draws protocol)."""

    W: np.ndarray
    Y: np.ndarray
    _w: int = 0
    _y: int = 0

    def noise(self, n: int) -> np.ndarray:
        out = self.W[self._w : self._w + n]
        self._w += n
        assert out.shape[0] == n, "the test gave too little noise"
        return out

    def transmissions(self, n: int) -> np.ndarray:
        out = self.Y[self._y : self._y + n]
        self._y += n
        if out.size < n:  # the simulator asks for whole batches; the tail is never used
            out = np.concatenate((out, np.ones(n - out.size, dtype=np.int64)))
        return out
