"""Theory speed: `optimal` on geometric:p=0.01 (a support of thousands of points).

Prints the vectorised Dinkelbach optimum's time next to one sweep of a plain Python loop over the
(y, G) pairs (the baseline, measured in the same run), and the ratio. Run: make bench.
"""

from __future__ import annotations

import time

import numpy as np

from aoi_trace.channels import Geometric
from aoi_trace.model import System
from aoi_trace.policies import optimal
from aoi_trace.theory import ef_delta, renewal


def best_of(fn, repeat=5):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    system, channel, max_wait = System.build(A=1.0, sigma=1.0), Geometric(p=0.01), 200
    t_full = best_of(lambda: optimal(renewal(system, channel, max_wait)))
    terms = renewal(system, channel, max_wait)
    lam = ef_delta(terms, np.zeros(terms.max_y + 1, dtype=np.int64))
    H = terms.H_scaled.tolist()

    def loop_one_sweep():  # one Dinkelbach step as a Python loop over (y, G)
        for y in range(terms.max_y + 1):
            best = float("inf")
            for g in range(max_wait + 1):
                best = min(best, H[y + g] - lam * g)

    t_loop = best_of(loop_one_sweep, repeat=1)
    print(f"support points: {terms.max_y}, max wait: {max_wait}")
    print(f"optimal (renewal tables + all Dinkelbach steps): {t_full * 1e3:8.1f} ms")
    print(f"one Dinkelbach step as a Python (y, G) loop:     {t_loop * 1e3:8.1f} ms")
    print(f"ratio (loop step / whole vectorised optimum):    {t_loop / t_full:8.1f}x")


if __name__ == "__main__":
    main()
