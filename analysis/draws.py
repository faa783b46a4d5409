"""Read → analyze: a log's random inputs as streams — its noise slot by slot, rows of two logs aligned.

What replay feeds back to the simulator and what compare pairs: the plant noise ``w[n]`` of a log
(``/plant/noise``, or recovered as ``w[n-1] = x[n] - A x[n-1] - B u[n-1]``), and the rows of two
logs' streams over their common prefix.
"""

from __future__ import annotations

import hashlib
from collections import deque
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from aoi_trace.arrays import FloatArray
from aoi_trace.block import Block
from aoi_trace.recorders.mcaplog.reader import LogReader

Columns = tuple[NDArray[Any], ...]


# --------------------------------------------------------------------------- row queues
class RowQueue:
    """A FIFO of row-aligned columns read from an iterator of column tuples.

    ``take(n)`` returns exactly n rows (fewer only when the source is exhausted), whatever the
    sizes of the parts the source yields: this is what lets the simulator's blocks, the log's
    chunks and a stream of packets run at their own sizes and rates.
    """

    def __init__(self, source: Iterator[Columns]) -> None:
        self._source = source
        self._parts: deque[Columns] = deque()
        self.buffered = 0
        self.exhausted = False

    def ensure(self, n: int) -> int:
        """Read parts until at least n rows are buffered (or the source ends); the rows buffered."""
        while self.buffered < n and not self.exhausted:
            part = next(self._source, None)
            if part is None:
                self.exhausted = True
            elif len(part[0]):
                self._parts.append(part)
                self.buffered += len(part[0])
        return self.buffered

    def take(self, n: int) -> Columns | None:
        """The next n rows (fewer at the end; None when there are none)."""
        self.ensure(n)
        need = min(n, self.buffered)
        if need == 0:
            return None
        out: list[Columns] = []
        self.buffered -= need
        while need:
            part = self._parts.popleft()
            size = len(part[0])
            if size <= need:
                out.append(part)
                need -= size
            else:
                out.append(tuple(c[:need] for c in part))
                self._parts.appendleft(tuple(c[need:] for c in part))
                need = 0
        if len(out) == 1:
            return tuple(np.array(c) for c in out[0])  # a copy: never a view into a reader's buffer
        return tuple(np.concatenate([p[i] for p in out]) for i in range(len(out[0])))


def aligned(a: Iterator[Columns], b: Iterator[Columns]) -> Iterator[tuple[Columns | None, Columns | None]]:
    """Pairs of equal-length pieces of two row streams over their common prefix, then the rest of the longer."""
    qa, qb = RowQueue(a), RowQueue(b)
    while True:
        na, nb = qa.ensure(1), qb.ensure(1)
        if na == 0 or nb == 0:
            break
        m = min(na, nb)
        yield qa.take(m), qb.take(m)
    for q, first in ((qa, True), (qb, False)):
        while (rest := q.take(max(q.ensure(1), 1))) is not None:
            yield (rest, None) if first else (None, rest)


# --------------------------------------------------------------------------- the log's noise
def recovered_noise(block: Block, next_x: FloatArray | None, A: FloatArray, B: FloatArray, last: float) -> FloatArray:
    """``w[n] = x[n+1] - A x[n] - B u[n]`` for the slots of ``block``.

    ``next_x`` is the state of the slot after the block (None at the log's end, where the last
    row is ``last``: 0 for a replay, NaN for a comparison).
    """
    x, u = block.x, block.u
    after = np.concatenate((x[1:], next_x[None, :] if next_x is not None else np.full((1, x.shape[1]), np.nan)))
    w = after - x @ A.T - u @ B.T
    if next_x is None:
        w[-1] = last
    return w


def slot_noise(
    log: LogReader, A: FloatArray | None, B: FloatArray | None, *, last: float
) -> Iterator[tuple[Block, FloatArray | None]]:
    """Each block of the log with its noise: recorded, or recovered (None without A and B).

    Recovery needs the first state of the next block, so the stream reads one block ahead.
    """
    blocks = log.blocks()
    block = next(blocks, None)
    while block is not None:
        following = next(blocks, None)
        if block.w is not None:
            w: FloatArray | None = block.w
        elif A is None or B is None:
            w = None
        else:
            w = recovered_noise(block, None if following is None else following.x[0], A, B, last)
        yield block, w
        block = following


def sha256_of(path: Path) -> str:
    with path.open("rb") as fh:
        return hashlib.file_digest(fh, "sha256").hexdigest()
