"""A lower bound on the weighted total any schedule of a network can reach, for any N (DESIGN §11).

docs/theory.md §Optimal schedules. Relax "one packet in flight on the channel" to "the loops'
packets occupy the channel at most all of the time on average", each loop keeping one packet in
flight of its own and any waits. The Lagrangian of that constraint separates into single-loop
problems with a charge λ per slot of airtime::

    bound = max_{λ ≥ 0}  Σ_i G_i(λ) − λ,    G_i(λ) = min_g [w_i J_i(g) + λ u_i(g)],

u_i = E[Y_i]/E[g(Y_i) + Y_i'] the share of the channel loop i uses. For i.i.d. delays and a
nondecreasing f the minimising g is a threshold on the age (send once the age reaches t; the
single-loop theory's threshold policies, :func:`aoi_trace.network.index.threshold_figures`), so
G_i is a minimum over t of lines in λ: concave, and so is the bound. λ* is where Σ_i u_i crosses 1
(λ = 0 alone gives the trivial bound: every loop zero-wait, as if it had the channel to itself).
For one loop λ* = 0 and the bound is the single-loop optimum. Pure functions, no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from aoi_trace.control import Objective, parse_objective
from aoi_trace.network.index import index_top, loop_thresholds
from aoi_trace.network.model import Network

BISECTIONS = 200


@dataclass(frozen=True, kw_only=True)
class LowerBound:
    """The Lagrangian lower bound and where it is attained.

    Attributes
    ----------
    value : float
        ``Σ_i G_i(λ*) − λ*`` (plus the weighted tr(P_iΣ_i) for the control objective).
    lam : float
        λ*, the charge per slot of airtime.
    usage : float
        Σ_i u_i at λ* (≈ 1 when the channel constraint binds; ≤ 1 when λ* = 0).
    thresholds : tuple of int
        Each loop's age threshold at λ* (``top + 2``: past the grid, a loop that would wait longer or never send).
    """

    value: float
    lam: float
    usage: float
    thresholds: tuple[int, ...]


def lower_hull(u: np.ndarray, c: np.ndarray) -> np.ndarray:
    """The thresholds that minimise ``c + λ u`` for some λ ≥ 0: the lower convex hull of the points (u, c).

    Returned from the least share (large λ) to the least cost (λ = 0), ties to the lower threshold.
    A point on or above the chord of its two neighbours is no hull vertex, so every such point is
    dropped at once, again until none is left (numpy passes, each O(points)).
    """
    ok = np.flatnonzero(np.isfinite(c) & np.isfinite(u))
    if ok.size == 0:
        return ok
    order = ok[np.lexsort((ok, c[ok], u[ok]))]  # by share, then cost, then the lower threshold
    first = np.ones(order.size, dtype=bool)
    first[1:] = u[order[1:]] != u[order[:-1]]  # of equal shares, the least cost
    idx = order[first]
    while idx.size >= 3:
        x, y = u[idx], c[idx]
        above = (y[1:-1] - y[:-2]) * (x[2:] - x[:-2]) >= (y[2:] - y[:-2]) * (x[1:-1] - x[:-2])
        if not above.any():
            break
        idx = idx[~np.concatenate(([False], above, [False]))]
    least = int(np.argmin(c[idx]))  # the first of the least costs: past it the slopes are >= 0
    return idx[: least + 1]


def lower_bound(network: Network, *, objective: Objective | str = "error", top: int | None = None) -> LowerBound:
    """The lower bound of the module docstring, thresholds t = 0 .. ``top`` + 1 (default: the index's ages).

    Each loop keeps only the hull of its (u(t), w J(t)) points (:func:`lower_hull`), so memory is
    the hulls', not N times the thresholds.
    """
    obj = parse_objective(objective)
    t_top = 4 * index_top(network) if top is None else int(top)
    hull_t, hull_u, hull_c, offset = [], [], [], 0.0
    for loop in network.loops:
        J, u, _ = loop_thresholds(loop, top=t_top, objective=obj)
        w = loop.weight
        # thresholds past the grid (top + 1 < t <= ∞, never sending included) cost at least the grid's last, with a
        # share of at least 0: the last point (0, C[-1]) keeps G_i a lower estimate for a loop that would wait longer
        wJ = w * J if w > 0.0 else np.zeros_like(J)
        C = np.append(wJ, wJ[-1])
        U = np.append(u, 0.0)
        h = lower_hull(U, C)
        if h.size == 0:  # no threshold of finite cost
            h, C = np.zeros(1, dtype=np.int64), np.full(C.size, math.inf)
        hull_t.append(h)
        hull_u.append(U[h])
        hull_c.append(C[h])
        if obj == "control" and w > 0.0:
            offset += w * loop.system.lq_cost().offset
    sizes = np.array([h.size for h in hull_t])
    starts = np.concatenate(([0], np.cumsum(sizes)[:-1]))
    T, Uh, Ch = np.concatenate(hull_t), np.concatenate(hull_u), np.concatenate(hull_c)
    # slope from vertex k to k + 1 of each hull (negative, increasing); the last vertex of a hull has none
    has_next = np.ones(T.size, dtype=bool)
    has_next[starts + sizes - 1] = False
    with np.errstate(invalid="ignore"):
        slope = np.where(has_next, (np.roll(Ch, -1) - Ch) / (np.roll(Uh, -1) - Uh), np.inf)

    def at(lam: float) -> tuple[float, float, np.ndarray]:
        # a hull's vertex k beats k + 1 once the slope between them is >= −λ: count the steps still downhill
        k = starts + np.add.reduceat((slope < -lam).astype(np.int64), starts)
        return math.fsum((Ch[k] + lam * Uh[k]).tolist()) - lam, math.fsum(Uh[k].tolist()), T[k]

    value, usage, best = at(0.0)
    lam = 0.0
    if usage > 1.0:
        lo, hi = 0.0, 1.0
        while at(hi)[1] > 1.0:
            lo, hi = hi, 2.0 * hi
            if hi > 1e300:
                break
        for _ in range(BISECTIONS):
            mid = 0.5 * (lo + hi)
            if at(mid)[1] > 1.0:
                lo = mid
            else:
                hi = mid
            if hi - lo <= 1e-13 * hi:
                break
        # every λ gives a valid bound: keep the larger of the two ends of the last bracket
        (v_lo, u_lo, b_lo), (v_hi, u_hi, b_hi) = at(lo), at(hi)
        value, usage, best, lam = (v_lo, u_lo, b_lo, lo) if v_lo >= v_hi else (v_hi, u_hi, b_hi, hi)
    return LowerBound(value=value + offset, lam=lam, usage=usage, thresholds=tuple(int(t) for t in best))
