"""The optimal age-based schedule of a network: a semi-Markov decision process solved on a bracketed age grid.

DESIGN §11 and docs/theory.md §Optimal schedules. State at each free channel: the loops' ages
(Δ_1, …, Δ_N) at that slot. Action: send loop k (its delay Y ~ p_k; every age grows by Y, then
Δ_k := Y) or idle one slot (every age grows by 1). Cost of the action: Σ_i w_i Σ_{t<Y} f_i(Δ_i + t),
the slots it takes; the average cost per slot is minimised.

Truncation. On the grid {1..C}^N with f saturated at C (f^C(m) = f(min(m, C))), ages past C are
lumped into C exactly: f is nondecreasing and ages only grow between resets, so the capped problem
is the true one with a smaller cost, and its optimum is a **lower** value. The capped policy (ages
clipped to C) evaluated on the grid of cap 2C is the **upper** value; the cap doubles until they
agree to ``rtol``.

Solution. The SMDP is turned into an MDP of the same average cost by Schweitzer's transformation
(c/τ, transition η/τ·p plus a self-loop 1 − η/τ, τ the action's expected slots, η < min τ) and
solved by relative value iteration; the span of ``T h − h`` brackets the average cost (Odoni's
bounds), so each grid's figure is exact to its own stopping tolerance. A sweep uses the structure:
after sending loop k with delay y, the next value is the slice ``h[..., y, ...]`` (axis k) shifted
by y on the other axes, which does not depend on Δ_k, so one action costs C^(N−1)·|support|
gathers, and the cost is separable, a sum of one-age terms.

Pure functions and frozen dataclasses, no I/O.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from aoi_trace.arrays import FloatArray, IntArray
from aoi_trace.control import Objective, parse_objective
from aoi_trace.errors import ConfigError
from aoi_trace.model import f_table
from aoi_trace.network.model import Network

#: the largest age grid (states) the solver builds
STATE_LIMIT = 10_000_000
#: the relative width the bracket [lower, upper] must shrink to
DEFAULT_RTOL = 1e-3
#: Schweitzer's η as a fraction of the shortest expected sojourn (< 1 keeps a self-loop: aperiodic)
ETA = 0.9
MAX_SWEEPS = 200_000
GATHER = 1 << 22  # values gathered at once by one action's expectation
IDLE = 0  # the action "idle one slot" in a decision table; loop k is k (from 1)


@dataclass(frozen=True)
class DecisionTable:
    """Ages → the loop to send (from 1) or ``0`` (idle one slot), on the grid {1..cap}^N, ages clipped.

    ``action[a_1 − 1, …, a_N − 1]`` is the decision when loop i's age is a_i; an age past ``cap``
    reads as ``cap`` and an age 0 (the start) as 1.
    """

    cap: int
    action: IntArray

    @property
    def loops(self) -> int:
        return int(self.action.ndim)

    def decide(self, ages: Sequence[int]) -> int:
        """The decision (loop from 1, or 0 = idle) at these ages."""
        index = tuple(min(max(int(a), 1), self.cap) - 1 for a in ages)
        return int(self.action[index])

    def to_json(self) -> str:
        """The table as JSON: ``{"cap": C, "loops": N, "action": nested lists}``, which :meth:`from_json` reads."""
        return json.dumps({"cap": self.cap, "loops": self.loops, "action": self.action.tolist()})

    @classmethod
    def from_json(cls, text: str) -> DecisionTable:
        """A table written by :meth:`to_json`; ConfigError on anything else."""
        try:
            data = json.loads(text)
            cap, loops = int(data["cap"]), int(data["loops"])
            action = np.asarray(data["action"], dtype=np.int64)
        except (ValueError, KeyError, TypeError) as exc:
            raise ConfigError(f"not a decision table written by aoi-trace: {exc}") from exc
        if cap < 1 or loops < 1 or action.shape != (cap,) * loops or np.any(action < 0) or np.any(action > loops):
            raise ConfigError(
                f"a decision table needs cap >= 1 and an action array of shape {cap}^{loops} with entries 0..{loops}"
            )
        return cls(cap=cap, action=action)

    def text(self) -> str:
        """A readable form: for two loops a grid (rows loop 1's age, columns loop 2's), ``.`` = idle.

        One loop: a single row. More loops: one grid per combination of the first N − 2 loops' ages.
        The last row/column is the cap, meaning "this age or more".
        """
        N, C = self.loops, self.cap
        width = len(str(N))

        def cell(v: int) -> str:
            return ".".rjust(width) if v == IDLE else str(v).rjust(width)

        lines = [f"decision at each free channel: the loop to send (. = idle one slot); ages past {C} read as {C}"]
        if N == 1:
            lines.append("age " + " ".join(cell(int(v)) for v in self.action))
            return "\n".join(lines)
        for head in np.ndindex(*(C,) * (N - 2)):
            grid = self.action[head]
            if head:
                lines.append(", ".join(f"loop {i + 1} age {a + 1}" for i, a in enumerate(head)) + ":")
            lines.append(f"loop {N - 1} age \\ loop {N} age 1..{C}")
            for a in range(C):
                lines.append(f"{a + 1:>4} " + " ".join(cell(int(v)) for v in grid[a]))
        return "\n".join(lines)


@dataclass(frozen=True, kw_only=True)
class OptimalLoop:
    """One loop's value under the optimal schedule: E[f_i(Δ_i)] (or its LQ cost), bracketed."""

    loop: int
    name: str
    weight: float
    lower: float
    upper: float


@dataclass(frozen=True, kw_only=True)
class OptimalResult:
    """The optimal schedule's bracketed value, per loop and in total, and its decision table.

    Attributes
    ----------
    lower, upper : float
        The weighted total: the optimum on the capped grid (a lower value) and the capped policy's
        value on the grid of cap 2C (the upper value); they agree to ``rtol``.
    loops : tuple of OptimalLoop
        Each loop's unweighted value under the policy on the 2C grid (its own Odoni bracket).
    table : DecisionTable
    cap : int
    states : int
        The largest grid built, (2·cap)^N.
    objective : ``"error"`` or ``"control"``
        ``control`` adds each loop's tr(P_iΣ_i) to its value and f_{W_i} replaces f_i.
    """

    lower: float
    upper: float
    rtol: float
    loops: tuple[OptimalLoop, ...]
    table: DecisionTable
    cap: int
    states: int
    idle: bool
    objective: Objective

    @property
    def value(self) -> float:
        return 0.5 * (self.lower + self.upper)


@dataclass(frozen=True)
class _Law:
    """One loop's delay law on the grid of cap C: p_y for y = 1..C−1, the tail P(Y >= C) and E[Y]."""

    prob: FloatArray  # (C − 1,)
    tail: float
    mean: float
    tail_mean: float  # E[Y; Y >= C]


def _law(pmf_support: IntArray, pmf_prob: FloatArray, cap: int) -> _Law:
    prob = np.zeros(cap - 1)
    inside = pmf_support < cap
    prob[pmf_support[inside] - 1] = pmf_prob[inside]
    tail = float(np.sum(pmf_prob[~inside]))
    return _Law(
        prob=prob,
        tail=tail,
        mean=float(pmf_prob @ pmf_support),
        tail_mean=float(pmf_prob[~inside] @ pmf_support[~inside]),
    )


class CappedModel:
    """The SMDP on the age grid {1..cap}^N with f saturated at the cap (the module docstring).

    Parameters
    ----------
    f : list of (cap + 1,) arrays
        f_i(0..cap), already weighted as the cost wants.
    laws : list of (support, prob)
        Each loop's delay pmf (Y >= 1).
    idle : bool
        Whether idling one slot is an action.
    """

    def __init__(self, f: Sequence[FloatArray], laws: Sequence[tuple[IntArray, FloatArray]], cap: int, idle: bool):
        if cap < 2:
            raise ConfigError(f"the age cap must be >= 2, got {cap}")
        self.N, self.C, self.idle = len(f), cap, idle
        C = cap
        self.laws = [_law(s, p, C) for s, p in laws]
        self.tau = np.array([law.mean for law in self.laws] + ([1.0] if idle else []))
        self.eta = ETA * float(self.tau.min())
        ages = np.arange(1, C + 1)
        self.fc = [np.asarray(fi[: C + 1], dtype=np.float64)[np.minimum(ages, C)] for fi in f]  # f^C(a), a = 1..C
        # phi[k][i][a-1] = E[F^C_i(a + Y_k) − F^C_i(a)]: loop i's cost over loop k's transmission
        self.phi: list[list[FloatArray]] = []
        for law in self.laws:
            row = []
            for fi in f:
                fcap = np.asarray(fi[: C + 1], dtype=np.float64)
                Fc = np.concatenate(([0.0], np.cumsum(fcap[np.minimum(np.arange(2 * C), C)])))  # Fc(n), n = 0..2C
                y = np.arange(1, C)
                inner = law.prob @ Fc[ages[None, :] + y[:, None]]  # Σ_{y<C} p_y F^C(a + y)
                # y >= C: a + y > C, F^C(a + y) = F^C(C) + (a + y − C) f(C)
                tail = law.tail * (Fc[C] + (ages - C) * fcap[C]) + fcap[C] * law.tail_mean
                row.append(np.asarray(inner + tail - Fc[ages], dtype=np.float64))
            self.phi.append(row)
        self._shift = np.minimum(np.arange(C)[None, :] + np.arange(C)[:, None], C - 1)  # [y, a−1]: a + y, capped

    @property
    def states(self) -> int:
        return math.prod((self.C,) * self.N)

    def _separable(self, terms: Sequence[FloatArray]) -> FloatArray:
        """Σ_i terms[i] broadcast along axis i: the array of a sum of one-age costs."""
        out = np.zeros((self.C,) * self.N)
        for i, t in enumerate(terms):
            shape = [1] * self.N
            shape[i] = self.C
            out = out + t.reshape(shape)
        return out

    def costs(self, which: Sequence[float]) -> list[FloatArray]:
        """Each action's expected cost over its slots, loop i's part scaled by ``which[i]``."""
        out = [self._separable([w * p for w, p in zip(which, row, strict=True)]) for row in self.phi]
        if self.idle:
            out.append(self._separable([w * fc for w, fc in zip(which, self.fc, strict=True)]))
        return out

    def expected_next(self, h: FloatArray, k: int) -> FloatArray:
        """E[h(next state)] after sending loop k, broadcast to the full grid (it does not depend on Δ_k).

        Delay y: the slice of h at Δ_k = y, every other age grown by y (clipped at the cap); the
        delays are taken in chunks of at most ``GATHER`` gathered values.
        """
        law, C, N = self.laws[k], self.C, self.N
        corner = float(h[(C - 1,) * N])
        if N == 1:
            out = law.prob @ h[: C - 1] + law.tail * corner
            return np.full((C,), out)
        acc = np.full((C,) * (N - 1), law.tail * corner)
        ys = np.flatnonzero(law.prob) + 1
        step = max(1, GATHER // C ** (N - 1))
        for at in range(0, ys.size, step):
            chunk = ys[at : at + step]
            n = chunk.size
            sl = np.moveaxis(np.take(h, chunk - 1, axis=k), k, 0)  # (n, C, …, C): the other N − 1 ages
            index: list[IntArray] = [np.arange(n).reshape((n,) + (1,) * (N - 1))]
            for j in range(N - 1):
                shape = [n] + [1] * (N - 1)
                shape[j + 1] = C
                index.append(self._shift[chunk].reshape(shape))
            acc += np.tensordot(law.prob[chunk - 1], sl[tuple(index)], axes=1)
        return np.expand_dims(acc, axis=k)

    def idle_next(self, h: FloatArray) -> FloatArray:
        """h after one idle slot: every age grown by 1, clipped at the cap."""
        out = h
        for axis in range(self.N):
            out = np.concatenate(
                (out[(slice(None),) * axis + (slice(1, None),)], out[(slice(None),) * axis + (slice(-1, None),)]),
                axis=axis,
            )
        return np.asarray(out, dtype=np.float64)

    def q_values(self, h: FloatArray, cost: list[FloatArray]) -> list[FloatArray]:
        """Each action's transformed one-step value ``(c + η (E h' − h)) / τ`` (the module docstring)."""
        nexts = [self.expected_next(h, k) for k in range(self.N)]
        if self.idle:
            nexts.append(self.idle_next(h))
        out = []
        for c, nx, t in zip(cost, nexts, self.tau.tolist(), strict=True):
            q = nx - h  # a fresh full-grid array (nx may be broadcast along one axis)
            q *= self.eta / t
            q += c / t if t != 1.0 else c
            out.append(q)
        return out


@dataclass(frozen=True)
class CappedSolution:
    """One grid's relative value iteration: the average cost within [low, high], h and the actions."""

    low: float
    high: float
    h: FloatArray
    action: IntArray  # 0 = idle, k = loop k


def _iterate(model: CappedModel, cost: list[FloatArray], policy: IntArray | None, rtol: float,
             h0: FloatArray | None) -> CappedSolution:  # fmt: skip
    """Relative value iteration (optimal when ``policy`` is None, else that policy's evaluation)."""
    h = np.zeros((model.C,) * model.N) if h0 is None else h0 - h0.flat[0]
    order = list(range(1, model.N + 1)) + ([IDLE] if model.idle else [])
    codes = np.array(order, dtype=np.int64)
    pick = None
    if policy is not None:
        position = {code: n for n, code in enumerate(order)}
        pick = np.vectorize(position.__getitem__, otypes=[np.int64])(policy)
    low = high = 0.0
    for _ in range(MAX_SWEEPS):
        q = np.stack(model.q_values(h, cost))
        best = np.argmin(q, axis=0) if pick is None else pick
        step = np.take_along_axis(q, best[None], axis=0)[0]  # T h − h
        low, high = float(step.min()), float(step.max())
        h = h + step
        h -= h.flat[0]
        if high - low <= rtol * max(abs(high), abs(low), 1e-300):
            break
    else:
        raise ConfigError(f"relative value iteration did not converge in {MAX_SWEEPS} sweeps (span {high - low:.3g})")
    action = codes[np.argmin(np.stack(model.q_values(h, cost)), axis=0)] if policy is None else policy
    return CappedSolution(low=low, high=high, h=h, action=np.asarray(action, dtype=np.int64))


def solve_capped(
    model: CappedModel, *, rtol: float = DEFAULT_RTOL / 10, h0: FloatArray | None = None
) -> CappedSolution:
    """The optimum of the capped SMDP by relative value iteration, to ``rtol`` relative (total cost)."""
    return _iterate(model, model.costs([1.0] * model.N), None, rtol, h0)


def evaluate_capped(model: CappedModel, policy: DecisionTable, *, which: Sequence[float] | None = None,
                    rtol: float = DEFAULT_RTOL / 10, h0: FloatArray | None = None) -> CappedSolution:  # fmt: skip
    """The average cost of ``policy`` (ages clipped to its cap) on ``model``'s grid; ``which`` selects loops' parts."""
    idx = np.minimum(np.arange(model.C), policy.cap - 1)
    action = policy.action[np.ix_(*([idx] * model.N))]
    if not model.idle and np.any(action == IDLE):
        raise ConfigError("the decision table idles, but the model forbids idling")
    cost = model.costs([1.0] * model.N if which is None else list(which))
    return _iterate(model, cost, np.asarray(action, dtype=np.int64), rtol, h0)


def _prolong(h: FloatArray, cap: int) -> FloatArray:
    """h of a grid of cap C on the grid of cap ``cap`` >= C, ages clipped: a warm start."""
    idx = np.minimum(np.arange(cap), h.shape[0] - 1)
    return np.asarray(h[np.ix_(*([idx] * h.ndim))], dtype=np.float64)


def _tables(network: Network, objective: Objective, top: int) -> tuple[list[FloatArray], list[float]]:
    """Each loop's f_i (or f_{W_i}) on 0..top and the constant its value adds (tr(P_iΣ_i) for control)."""
    f, offsets = [], []
    for number, loop in enumerate(network.loops, start=1):
        sysm = loop.system
        W, offset = None, 0.0
        if objective == "control":
            if not sysm.is_lqr:
                raise ConfigError(
                    f"the optimal schedule with the control objective minimizes the loops' costs f_W(Δ), but loop "
                    f"{number} gives K, so no Q and R say which cost it minimizes; give its Q and R instead"
                )
            cost = sysm.lq_cost()
            W, offset = cost.W, cost.offset
        values = f_table(sysm.A, sysm.Sigma, top, weight=W)
        if not np.all(np.isfinite(values)):
            raise ConfigError(
                f"loop {number}: its error f(Δ) leaves the floating-point range before the age cap {top}; "
                "the optimal schedule cannot be computed on this grid"
            )
        f.append(values)
        offsets.append(offset)
    return f, offsets


def _check_finite(network: Network, what: str) -> None:
    """ConfigError when a loop of positive weight has an infinite J under every schedule (:meth:`Loop.delays_too_long`):
    there is no finite value to bracket, and the cap would double until the state limit."""
    for number, loop in enumerate(network.loops, start=1):
        rho = loop.delays_too_long()
        if loop.weight > 0.0 and rho is not None:
            raise ConfigError(
                f"loop {number} ({loop.name}): with ρ(A) = {rho:.3g}, the delays of {loop.channel.spec} are too long "
                f"for any schedule (E[ρ^(2Y)] is infinite), so every schedule's J is infinite and {what}"
            )


def _states_sentence(states: int, what: str) -> str:
    return (
        f"the optimal schedule needs {states:,} states ({what}), past the limit of {STATE_LIMIT:,}; "
        'use schedule = "index" for a network this large'
    )


def initial_cap(network: Network) -> int:
    """The first age cap tried: twice the loops' total mean airtime, at least 8."""
    return max(8, math.ceil(2.0 * sum(loop.channel.mean for loop in network.loops)))


def optimal_schedule(
    network: Network,
    *,
    idle: bool = True,
    objective: Objective | str = "error",
    rtol: float = DEFAULT_RTOL,
    cap: int | None = None,
    state_limit: int = STATE_LIMIT,
) -> OptimalResult:
    """The optimal age-based schedule of ``network``, its bracketed value and decision table (the module docstring).

    The cap starts at ``cap`` (default :func:`initial_cap`) and doubles until the lower value (the
    optimum with f saturated at the cap) and the upper value (that policy on the grid of twice the
    cap) agree to ``rtol``. Raises ConfigError when a grid would pass ``state_limit`` states.
    """
    obj = parse_objective(objective)
    if not (0.0 < rtol < 1.0):
        raise ConfigError(f"the tolerance must be in (0, 1), got {rtol}")
    _check_finite(network, "there is no optimal schedule to compute")
    N = network.size
    C = initial_cap(network) if cap is None else int(cap)
    weights = [loop.weight for loop in network.loops]
    pmfs = [loop.channel.pmf() for loop in network.loops]
    laws = [(p.support, p.prob) for p in pmfs]
    inner = rtol / 10.0
    h0: FloatArray | None = None
    while True:
        if (2 * C) ** N > state_limit:
            what = f"{N} loops, ages capped at {2 * C} to bracket the value"
            if h0 is not None:
                what += f"; at cap {C} the bracket was still wider than the tolerance {rtol:g}"
            raise ConfigError(_states_sentence((2 * C) ** N, what))
        f, offsets = _tables(network, obj, 2 * C)
        fw = [w * fi if w > 0.0 else np.zeros_like(fi) for w, fi in zip(weights, f, strict=True)]
        small = CappedModel(fw, laws, C, idle)
        sol = solve_capped(small, rtol=inner, h0=h0)
        table = DecisionTable(cap=C, action=sol.action)
        large = CappedModel(fw, laws, 2 * C, idle)
        up = evaluate_capped(large, table, rtol=inner, h0=_prolong(sol.h, 2 * C))
        lower, upper = sol.low, up.high
        if upper - lower <= rtol * max(abs(upper), 1e-300):
            break
        h0 = up.h
        C *= 2
    unweighted = CappedModel(f, laws, 2 * C, idle)
    per_loop = []
    for i, loop in enumerate(network.loops):
        which = [1.0 if j == i else 0.0 for j in range(N)]
        ev = evaluate_capped(unweighted, table, which=which, rtol=inner)
        per_loop.append(
            OptimalLoop(
                loop=i + 1, name=loop.name, weight=loop.weight, lower=ev.low + offsets[i], upper=ev.high + offsets[i]
            )
        )
    const = math.fsum(w * o for w, o in zip(weights, offsets, strict=True) if w > 0.0)
    return OptimalResult(
        lower=lower + const,
        upper=upper + const,
        rtol=rtol,
        loops=tuple(per_loop),
        table=table,
        cap=C,
        states=(2 * C) ** N,
        idle=idle,
        objective=obj,
    )


@dataclass(frozen=True, kw_only=True)
class TableValue:
    """A schedule's value from its decision table on two grids: caps C and 2C, f saturated at each.

    ``lower`` is the capped (smaller) cost on the grid of cap C, ``upper`` the cost on the grid of
    cap 2C (each the top of its Odoni bracket); they agree to ``rtol``.
    """

    lower: float
    upper: float
    cap: int
    states: int


def table_value(
    network: Network,
    table_at: Callable[[int], DecisionTable],
    *,
    idle: bool = True,
    objective: Objective | str = "error",
    rtol: float = DEFAULT_RTOL,
    cap: int | None = None,
    state_limit: int = STATE_LIMIT,
) -> TableValue:
    """The average weighted cost of the schedule whose decisions at cap C are ``table_at(C)`` (ages clipped).

    The cap doubles until the values on the grids of caps C and 2C agree to ``rtol``; ConfigError
    past ``state_limit`` states. :func:`aoi_trace.network.index.index_table` gives the index policy's tables.
    """
    obj = parse_objective(objective)
    _check_finite(network, "the schedule's value is infinite")
    N = network.size
    C = initial_cap(network) if cap is None else int(cap)
    weights = [loop.weight for loop in network.loops]
    laws = [(p.support, p.prob) for p in (loop.channel.pmf() for loop in network.loops)]
    previous: CappedSolution | None = None
    while True:
        if (2 * C) ** N > state_limit:
            raise ConfigError(
                _states_sentence((2 * C) ** N, f"{N} loops, ages capped at {2 * C} to evaluate a schedule")
            )
        f, offsets = _tables(network, obj, 2 * C)
        fw = [w * fi if w > 0.0 else np.zeros_like(fi) for w, fi in zip(weights, f, strict=True)]
        small = previous or evaluate_capped(CappedModel(fw, laws, C, idle), table_at(C), rtol=rtol / 10)
        large = evaluate_capped(CappedModel(fw, laws, 2 * C, idle), table_at(2 * C), rtol=rtol / 10)
        if abs(large.high - small.high) <= rtol * max(abs(large.high), 1e-300):
            const = math.fsum(w * o for w, o in zip(weights, offsets, strict=True) if w > 0.0)
            return TableValue(lower=small.high + const, upper=large.high + const, cap=C, states=(2 * C) ** N)
        previous = large
        C *= 2
