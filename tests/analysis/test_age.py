"""analysis/age.py's counts of receptions that do not lower the age: ``stale`` (not fresher than the
freshest g so far: a repeated stamp or an older one) and, of those, ``out_of_order`` (strictly older),
against a plain loop over the receptions."""

from __future__ import annotations

import numpy as np
import pytest

from aoi_trace.analysis.age import age


def brute_counts(g: list[int]) -> tuple[int, int, int]:
    """(peaks, stale, out_of_order) of the receptions after the first, in reception order."""
    freshest, peaks, stale, older = g[0], 0, 0, 0
    for x in g[1:]:
        if x > freshest:
            peaks, freshest = peaks + 1, x
        else:
            stale += 1
            older += x < freshest
    return peaks, stale, older


@pytest.mark.parametrize(
    "g",
    [
        [0, 10, 10, 20, 30],  # a repeated stamp: stale, not out of order
        [0, 10, 20, 20, 20, 30],  # the same stamp three times
        [0, 10, 5, 20, 30],  # an older stamp: stale and out of order
        [0, 10, 10, 5, 20, 20, 15, 40],  # both kinds
        [0, 10, 20, 30],  # neither
    ],
)
def test_stale_and_out_of_order_are_told_apart(g: list[int]) -> None:
    r = 1_000 + 100 * np.arange(len(g), dtype=np.int64)  # distinct reception times, in order
    a = age(np.asarray(g, dtype=np.int64), r)
    assert (a.peaks, a.stale, a.out_of_order) == brute_counts(g)


def test_a_repeated_stamp_is_stale_but_not_out_of_order() -> None:
    a = age(np.array([0, 10, 10, 20]), np.array([5, 15, 25, 35]))
    assert (a.stale, a.out_of_order) == (1, 0)
