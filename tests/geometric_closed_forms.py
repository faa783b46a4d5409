"""Closed forms for geometric(p) transmission times (P(Y = y) = p (1-p)^(y-1), y >= 1), derived here
without the package: the numbers the paper's Table 1 tests are checked against.

Moments: E[Y] = 1/p, E[Y²] = (2-p)/p²; the tail from y0 on is a shifted copy,
E[h(Y); Y >= y0] = (1-p)^(y0-1) E[h(y0 - 1 + Y)].
"""

from __future__ import annotations

import math
from collections.abc import Callable

from scipy.optimize import brentq  # type: ignore[import-untyped]


def zero_wait_e_delta(p: float) -> float:
    """E[Δ] under zero-wait: E[Y²]/(2E[Y]) + E[Y] - 1/2 = (4-p)/(2p) - 1/2 (the paper, Section IV)."""
    return (4.0 - p) / (2.0 * p) - 0.5


def _tail_moments(p: float, y0: int) -> tuple[float, float, float]:
    """P(Y >= y0), E[Y; Y >= y0], E[Y²; Y >= y0]."""
    q = (1.0 - p) ** (y0 - 1)
    s = y0 - 1
    return q, q * (s + 1.0 / p), q * (s * s + 2.0 * s / p + (2.0 - p) / p**2)


def meas_o(p: float, beta: float) -> float:
    """o(β) = E[max(Y, β)²] - 2β E[max(Y, β)] (the paper's Algorithm 1), in closed form."""
    n = max(0, math.floor(beta))  # Y <= n has max(Y, β) = β
    tail, m1, m2 = _tail_moments(p, n + 1)
    head = 1.0 - tail
    return beta * beta * head + m2 - 2.0 * beta * (beta * head + m1)


def meas_beta(p: float) -> float:
    """The root β of o (o(0) = E[Y²] > 0, o decreasing), by Brent's method on the closed form."""
    return float(brentq(lambda b: meas_o(p, b), 0.0, 10.0 / p + 10.0, xtol=1e-14, rtol=1e-15))


def e_delta(p: float, g: Callable[[int], float], y0: int) -> float:
    """E[Δ] = E[(Y+G)²] / (2 E[Y+G]) + E[Y] - 1/2 for waits g(y) that are 0 from y0 on."""
    s1 = s2 = 0.0
    for y in range(1, y0):
        w = p * (1.0 - p) ** (y - 1)
        s = y + g(y)
        s1 += w * s
        s2 += w * s * s
    _, m1, m2 = _tail_moments(p, y0)
    return (s2 + m2) / (2.0 * (s1 + m1)) + 1.0 / p - 0.5


def meas_e_delta(p: float, rounding: str = "floor") -> float:
    """E[Δ] of MEAS with its waits β - y rounded by ``floor``, ``ceil`` or not at all (``continuous``)."""
    beta = meas_beta(p)
    y0 = math.floor(beta) + 1  # max(β - y, 0) = 0 from here on
    if rounding == "continuous":
        return e_delta(p, lambda y: max(beta - y, 0.0), y0)
    rnd = math.floor if rounding == "floor" else math.ceil
    return e_delta(p, lambda y: float(rnd(max(beta - y, 0.0))), y0)
