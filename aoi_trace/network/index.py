"""A Whittle-type index for each loop of a network, from its own f_i and delay law (DESIGN §11).

docs/theory.md §Optimal schedules. Relax the channel to a charge λ per slot of airtime: loop i alone
then minimises ``w_i J_i(g) + λ u_i(g)`` over its waits g, ``u_i = E[Y]/E[g(Y) + Y']`` its share
of the channel. Its threshold policies "send as soon as the age reaches t" (wait ``max(0, t − y)``
after a delivery of delay y) have, for i.i.d. delays (H(m) = E[F(m + Y')])::

    J(t) = Σ_y p_y (H(max(y, t)) − F(y)) / L(t),   u(t) = E[Y] / L(t),   L(t) = E[max(t − Y, 0)] + E[Y],

and the index at age a is the charge at which thresholds a and a + 1 cost the same,
``λ_a = w (J(a + 1) − J(a)) / (u(a) − u(a + 1))``: sending at age a is worth that much airtime. The
loop is *indexable* (the threshold grows with the charge, so this is its Whittle index) where λ_a
is nondecreasing in a; :attr:`LoopIndex.indexable` says whether it is on the table's ages. The
index policy sends, at each free channel, the loop of largest index at its age. With one-slot
transmissions and f(Δ) = Δ, λ_a = a(a + 1)/2: the closed form of Kadota et al. and Tripathi &
Modiano (reliable channel).

Ages below the shortest transmission time do not occur at a free channel (a loop's age is at least
its last delay), and are read as it. Pure functions and frozen dataclasses, no I/O; vectorised over
ages, one loop at a time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from aoi_trace.arrays import FloatArray, IntArray
from aoi_trace.control import Objective, parse_objective
from aoi_trace.errors import ConfigError
from aoi_trace.model import excited_spectral_radius, f_table
from aoi_trace.network.model import Loop, Network
from aoi_trace.network.optimal import IDLE, DecisionTable


@dataclass(frozen=True, kw_only=True)
class LoopIndex:
    """One loop's index λ_a on ages a = 0 .. top (ages past ``top`` read as ``top``).

    Attributes
    ----------
    values : (top + 1,) float64
        λ_a, already weighted by the loop's weight (ages below the shortest delay read as it).
    indexable : bool
        Whether λ_a is nondecreasing over the table's ages.
    first_decrease : int or None
        The first age a with λ_{a+1} < λ_a, when it is not.
    """

    values: FloatArray
    indexable: bool
    first_decrease: int | None

    def at(self, age: int) -> float:
        return float(self.values[min(max(age, 0), self.values.size - 1)])


def threshold_figures(f: FloatArray, support: IntArray, prob: FloatArray, top: int) -> tuple[FloatArray, FloatArray]:
    """J(t) and u(t) of the threshold policies t = 0 .. top + 1 (the module docstring).

    ``f`` must cover ages 0 .. max(top + 1, max Y) + max Y.
    """
    ymax = int(support[-1])
    hi = max(top + 1, ymax)
    F = np.concatenate(([0.0], np.cumsum(f[: hi + ymax])))  # F(n), n = 0 .. hi + ymax
    m = np.arange(hi + 1)
    H = F[m[:, None] + support[None, :]] @ prob  # H(m) = E[F(m + Y')], m = 0 .. hi
    t = np.arange(top + 2)
    start = np.maximum(support[None, :], t[:, None])  # the age when the next packet goes
    numerator = (H[start] - F[support][None, :]) @ prob
    mean = float(prob @ support)
    length = np.maximum(t[:, None] - support[None, :], 0) @ prob + mean
    return np.asarray(numerator / length, dtype=np.float64), np.asarray(mean / length, dtype=np.float64)


def loop_thresholds(
    loop: Loop, *, top: int, objective: Objective | str = "error"
) -> tuple[FloatArray, FloatArray, int]:
    """Loop ``loop``'s J(t) (f_i, or f_{W_i} for the control objective, unweighted) and u(t), t = 0 .. top + 1.

    Also its shortest transmission time. The pmf is truncated for the growth of f (aoi_trace.laws).
    """
    obj = parse_objective(objective)
    sysm = loop.system
    W = None
    if obj == "control":
        if not sysm.is_lqr:
            raise ConfigError(
                f"{loop.name}: the control objective needs the loop's Q and R (its cost f_W(Δ)), but it gives K"
            )
        W = sysm.lq_cost().W
    rho = excited_spectral_radius(sysm.A, sysm.Sigma)
    pmf = loop.channel.pmf(max(1.0, rho * rho))
    support, prob = pmf.support, pmf.prob
    f = f_table(sysm.A, sysm.Sigma, max(top + 1, int(support[-1])) + int(support[-1]), weight=W)
    if not np.all(np.isfinite(f)):
        raise ConfigError(f"{loop.name}: its error f(Δ) leaves the floating-point range within {top} slots of age")
    J, u = threshold_figures(f, support, prob, top)
    return J, u, int(support[0])


def loop_index(loop: Loop, *, top: int, objective: Objective | str = "error") -> LoopIndex:
    """Loop ``loop``'s index λ_a for ages 0 .. ``top`` (f_i, or f_{W_i} for the control objective)."""
    J, u, ymin = loop_thresholds(loop, top=top, objective=objective)
    a = np.minimum(np.maximum(np.arange(top + 1), ymin), top)
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = loop.weight * (J[a + 1] - J[a]) / (u[a] - u[a + 1])
    lam = np.where(u[a] > u[a + 1], lam, lam[min(ymin, top)])
    drops = np.flatnonzero(np.diff(lam[ymin:]) < -1e-9 * np.maximum(1.0, np.abs(lam[ymin:-1])))
    return LoopIndex(
        values=np.asarray(lam, dtype=np.float64),
        indexable=drops.size == 0,
        first_decrease=None if drops.size == 0 else int(drops[0]) + ymin,
    )


def index_top(network: Network) -> int:
    """The ages the index tables cover: 8 times the loops' total mean airtime, at least 64."""
    return max(64, math.ceil(8.0 * sum(loop.channel.mean for loop in network.loops)))


def network_index(
    network: Network, *, objective: Objective | str = "error", top: int | None = None
) -> tuple[LoopIndex, ...]:
    """Every loop's index table (:func:`loop_index`) on ages 0 .. ``top`` (default :func:`index_top`)."""
    t = index_top(network) if top is None else int(top)
    return tuple(loop_index(loop, top=t, objective=objective) for loop in network.loops)


def index_table(
    network: Network, cap: int, *, idle: bool = True, objective: Objective | str = "error"
) -> DecisionTable:
    """The index policy as a decision table on ages 1..``cap`` (largest index; idle when all are below 0).

    Ties go to the lowest loop number (the simulator breaks them by least recent service instead;
    with real-valued indices they occur only between identical loops).
    """
    idx = network_index(network, objective=objective, top=max(cap, index_top(network)))
    N = network.size
    grids = np.meshgrid(*([np.arange(1, cap + 1)] * N), indexing="ij")
    values = np.stack([ix.values[g] for ix, g in zip(idx, grids, strict=True)])
    action = np.argmax(values, axis=0) + 1
    if idle:
        action = np.where(values.max(axis=0) < 0, IDLE, action)
    return DecisionTable(cap=cap, action=np.asarray(action, dtype=np.int64))
