"""Network search: the best cyclic schedule of period <= P and the best randomized probabilities (DESIGN §10).

Both minimize the network's weighted total, ``Σ_i weight_i J_i`` (``--objective error``) or
``Σ_i weight_i cost_i`` (``--objective control``), by the exact formula of
:mod:`aoi_trace.network.theory`.

- ``best-cyclic:period=P`` compares every cyclic schedule whose period has at most P entries.
  Two periods give the same figures when one is a rotation of the other (loop i's gaps are read
  cyclically), a repetition of the other (numerator and length of the renewal ratio both scale),
  or its reversal (each gap keeps its loops, and a sum of independent delays does not depend on
  their order). So the search runs over the Lyndon words of length <= P on the loops 1 .. N (the
  aperiodic sequences up to rotation, generated in lexicographic order by Duval's algorithm),
  skipping a word whose reversal has a smaller rotation. More than :data:`MAX_CANDIDATES` words is
  refused before any is evaluated.
- ``best-random`` minimizes over the probability simplex with scipy.optimize's SLSQP (bounds
  0 <= π_j, Σ π_j = 1, and the linear finiteness constraints ``Σ_{j≠i} π_j E[r_i^{Y_j}] <= 1`` of
  every unstable loop of positive weight), from the most central finite point (a linear program).
  The result is checked against the KKT conditions on the simplex: with the total written as a
  function of π/Σπ (homogeneous of degree 0, so the multiplier of Σ π = 1 is 0), every served
  loop's partial derivative is 0 and every unserved loop's is >= 0, to :data:`KKT_TOL` relative
  to the total (central differences).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from decimal import Decimal
from typing import Literal

import numpy as np

from aoi_trace.control import Objective
from aoi_trace.errors import ConfigError
from aoi_trace.network.model import Loop, Network, Schedule, parse_schedule
from aoi_trace.network.theory import Lift, _cyclic, _randomized, growth_moment, open_loop_error

SearchKind = Literal["best-cyclic", "best-random"]
SEARCH_KINDS: tuple[SearchKind, ...] = ("best-cyclic", "best-random")
MAX_CANDIDATES = 10**6  # cyclic periods compared at most
RANDOM_DIGITS = 12  # decimals of the printed probabilities (best-random)
FTOL = 1e-13  # SLSQP's goal on the total, scaled to 1 at the start
KKT_TOL = 1e-6  # the KKT residual accepted, relative to the total
PI_SERVED = 1e-12  # a loop of probability at most this counts as never served (its J tends to the open-loop one)


@dataclass(frozen=True, kw_only=True)
class Search:
    """A schedule search: ``best-cyclic`` with its largest period, or ``best-random``."""

    kind: SearchKind
    period: int = 0

    @property
    def spec(self) -> str:
        return f"best-cyclic:period={self.period}" if self.kind == "best-cyclic" else self.kind


def parse_search(text: str) -> Search | None:
    """The search a spec names (``best-cyclic:period=6``, ``best-random``), or None for any other spec."""
    name, sep, body = text.strip().partition(":")
    name = name.strip().lower()
    if name not in SEARCH_KINDS:
        return None
    body = body.strip()
    if name == "best-random":
        if sep and body:
            raise ConfigError(f"best-random: takes no parameters, got {body!r}")
        return Search(kind="best-random")
    key, eq, value = body.partition("=")
    if key.strip() != "period" or not eq:
        raise ConfigError(f"best-cyclic: expected period=P (the longest period searched), got {body!r}")
    try:
        period = int(value)
    except ValueError:
        raise ConfigError(f"best-cyclic: period must be a whole number >= 1, got {value.strip()!r}") from None
    if period < 1:
        raise ConfigError(f"best-cyclic: period must be a whole number >= 1, got {period}")
    return Search(kind="best-cyclic", period=period)


@dataclass(frozen=True, kw_only=True)
class SearchResult:
    """What a search found.

    Attributes
    ----------
    search : Search
    schedule : Schedule
        The best schedule, as ``parse_schedule`` reads its spec back.
    total : float
        Its weighted total (E[f(Δ)] or the LQ cost, by ``objective``).
    objective : str
        ``error`` or ``control``.
    candidates : int
        ``best-cyclic``: the periods compared; ``best-random``: the evaluations of the total.
    kkt_residual : float or None
        ``best-random``: the largest violation of the KKT conditions, relative to the total.
    """

    search: Search
    schedule: Schedule
    total: float
    objective: Objective
    candidates: int
    kkt_residual: float | None = None


class WeightedTotal:
    """The weighted total of a network's loops under a cyclic period or randomized probabilities.

    One :class:`~aoi_trace.network.theory.Lift` per loop, kept, so that each channel's moment
    E[M^Y] is computed once for the whole search.
    """

    def __init__(self, loops: tuple[Loop, ...], objective: Objective) -> None:
        self.loops = loops
        self.channels = [lp.channel for lp in loops]
        self.weights = [lp.weight for lp in loops]
        self.lifts: list[Lift] = []
        self.offsets: list[float] = []
        self.unserved: list[float] = []
        for number, lp in enumerate(loops, start=1):
            s = lp.system
            W = None
            offset = 0.0
            if objective == "control":
                if not s.is_lqr:
                    raise ConfigError(
                        f"the control cost needs every loop's LQR weights: loop {number} gives K, so no Q and R say "
                        "which cost it minimizes; give Q and R in its [[loop]] instead"
                    )
                W, offset = s.lq_cost().W, s.lq_cost().offset
            self.lifts.append(Lift.of(s.A, s.Sigma, W))
            self.offsets.append(offset)
            self.unserved.append(offset + open_loop_error(s.A, s.Sigma, W))
        self.evaluations = 0

    @property
    def size(self) -> int:
        return len(self.loops)

    def _sum(self, value: list[float]) -> float:
        return math.fsum(w * v for w, v in zip(self.weights, value, strict=True) if w > 0.0)

    def cyclic(self, period: tuple[int, ...]) -> float:
        """The weighted total under the cyclic schedule of one ``period`` of loop numbers (from 1)."""
        self.evaluations += 1
        values = []
        for i in range(1, self.size + 1):
            if self.weights[i - 1] == 0.0:
                values.append(0.0)
            elif i not in period:
                values.append(self.unserved[i - 1])
            else:
                parts = _cyclic(self.lifts[i - 1], self.channels, period, i)
                values.append(math.inf if parts is None else self.offsets[i - 1] + parts.numerator / parts.length)
        return self._sum(values)

    def random(self, pi: tuple[float, ...]) -> float:
        """The weighted total when each free channel serves loop j with probability ``pi[j-1]`` (summing to 1)."""
        self.evaluations += 1
        values = []
        for i in range(1, self.size + 1):
            if self.weights[i - 1] == 0.0:
                values.append(0.0)
            elif pi[i - 1] <= PI_SERVED:
                values.append(self.unserved[i - 1])
            else:
                parts = _randomized(self.lifts[i - 1], self.channels, pi, i)
                values.append(math.inf if parts is None else self.offsets[i - 1] + parts.numerator / parts.length)
        return self._sum(values)


# ------------------------------------------------------------------ best-cyclic
def lyndon_count(loops: int, period: int) -> int:
    """The number of Lyndon words of length 1 .. ``period`` on ``loops`` letters (Moreau's necklace formula)."""

    def mobius(n: int) -> int:
        out, k = 1, 2
        while k * k <= n:
            if n % k == 0:
                n //= k
                if n % k == 0:
                    return 0
                out = -out
            k += 1
        return -out if n > 1 else out

    return sum(
        sum(mobius(d) * loops ** (n // d) for d in range(1, n + 1) if n % d == 0) // n for n in range(1, period + 1)
    )


def lyndon_words(loops: int, period: int) -> Iterator[tuple[int, ...]]:
    """Every Lyndon word of length <= ``period`` on 1 .. ``loops``, in lexicographic order (Duval, 1988)."""
    w = [1]
    while True:
        yield tuple(w)
        m = len(w)
        while len(w) < period:
            w.append(w[len(w) - m])
        while w and w[-1] == loops:
            w.pop()
        if not w:
            return
        w[-1] += 1


def _least_rotation(word: tuple[int, ...]) -> tuple[int, ...]:
    return min(word[k:] + word[:k] for k in range(len(word)))


def best_cyclic(network: Network, period: int, objective: Objective = "error") -> SearchResult:
    """The cyclic schedule of period <= ``period`` with the least weighted total (the module docstring)."""
    n = network.size
    count = lyndon_count(n, period)
    search = Search(kind="best-cyclic", period=period)
    if count > MAX_CANDIDATES:
        raise ConfigError(
            f"{search.spec} would compare {count:,} cyclic periods of {n} loops (the sequences of length <= {period} "
            f"up to rotation), more than {MAX_CANDIDATES:,}; give a shorter period"
        )
    total = WeightedTotal(network.loops, objective)
    best: tuple[float, int, tuple[int, ...]] | None = None
    for word in lyndon_words(n, period):
        if len(word) > 2 and _least_rotation(word[::-1]) < word:
            continue  # its reversal, a rotation of an earlier word, has the same figures
        key = (total.cyclic(word), len(word), word)
        if best is None or key < best:
            best = key
    assert best is not None  # noqa: S101 - the words of length 1 are always there
    if not math.isfinite(best[0]):
        raise ConfigError(
            f"{search.spec}: every cyclic schedule of period <= {period} leaves a weighted loop's "
            f"{'cost' if objective == 'control' else 'error'} infinite (theory under any of them says which, and why)"
        )
    schedule = parse_schedule("cyclic:" + ",".join(str(i) for i in best[2]))
    return SearchResult(
        search=search, schedule=schedule, total=best[0], objective=objective, candidates=total.evaluations
    )


# ------------------------------------------------------------------ best-random
def _random_spec(pi: np.ndarray) -> Schedule:
    """The randomized schedule of ``pi`` to :data:`RANDOM_DIGITS` decimals, loops of probability 0 left out.

    The largest probability takes what makes the decimals sum to exactly 1, so that the spec, which
    ``parse_schedule`` normalises, usually prints as these short decimals.
    """
    quantum = Decimal(1).scaleb(-RANDOM_DIGITS)
    digits = {j: Decimal(repr(p)).quantize(quantum) for j, p in enumerate(pi.tolist(), start=1)}
    digits = {j: d for j, d in digits.items() if d > 0}
    largest = max(digits, key=lambda j: digits[j])
    digits[largest] += 1 - sum(digits.values())
    return parse_schedule("random:" + ",".join(f"{j}={d.normalize()}" for j, d in sorted(digits.items())))


def kkt_residual(total: WeightedTotal, pi: tuple[float, ...], step: float = 1e-6) -> float:
    """The KKT residual of ``pi`` on the simplex, relative to the total (the module docstring).

    The total is taken as a function of π/Σπ; its partial derivatives g_j (central differences,
    forward at π_j = 0) must be 0 where π_j > 0 and >= 0 where π_j = 0.
    """
    x = np.asarray(pi, dtype=np.float64)
    f0 = total.random(pi)

    def f(y: np.ndarray) -> float:
        return total.random(tuple((y / y.sum()).tolist()))

    worst = 0.0
    for j in range(x.size):
        e = np.zeros_like(x)
        e[j] = step
        if x[j] > step:
            g = (f(x + e) - f(x - e)) / (2.0 * step)
            worst = max(worst, abs(g))
        elif x[j] > 0.0:
            g = (f(x + e) - f0) / step
            worst = max(worst, abs(g))
        else:
            g = (f(x + e) - f0) / step
            worst = max(worst, -g)
    return worst / max(abs(f0), 1e-300)


def best_random(network: Network, objective: Objective = "error") -> SearchResult:
    """The randomized probabilities with the least weighted total, by SLSQP on the simplex (the module docstring)."""
    import scipy.optimize  # imported here: scipy costs time at start-up, and only this search needs it

    n = network.size
    search = Search(kind="best-random")
    total = WeightedTotal(network.loops, objective)
    upper = np.ones(n)
    rows: list[np.ndarray] = []  # Σ_{j≠i} π_j E[r_i^{Y_j}] <= 1, one row per unstable loop of positive weight
    for i, lp in enumerate(network.loops):
        r = total.lifts[i].growth
        if lp.weight == 0.0 or r <= 1.0:
            continue
        if not lp.channel.moment_finite(r):
            raise ConfigError(
                f"best-random: loop {i + 1}'s error is infinite under every randomized schedule (E[r^Y] diverges on "
                f"its own channel {lp.channel.spec} for r = ρ_exc(A)² = {r:.6g})"
            )
        row = np.zeros(n)
        for j, other in enumerate(network.loops):
            if j != i:
                m = growth_moment(other.channel, r)
                if math.isfinite(m):
                    row[j] = m
                else:
                    upper[j] = 0.0  # any packet of loop j would make loop i's error infinite
        rows.append(row)
    if n == 1:
        schedule = parse_schedule("random:1=1")
        return SearchResult(
            search=search, schedule=schedule, total=total.random((1.0,)), objective=objective, candidates=1,
            kkt_residual=0.0,
        )  # fmt: skip
    # the most central finite point: max t subject to the constraints with slack t and π_j >= t where allowed
    free = upper > 0.0
    c = np.zeros(n + 1)
    c[-1] = -1.0
    a_ub = [np.append(row, 1.0) for row in rows]
    a_ub += [np.append(-np.eye(n)[j], 1.0) for j in range(n) if free[j]]
    central = scipy.optimize.linprog(
        c,
        A_ub=np.array(a_ub),
        b_ub=np.array([1.0] * len(rows) + [0.0] * int(free.sum())),
        A_eq=np.append(np.ones(n), 0.0)[None, :],
        b_eq=np.array([1.0]),
        bounds=[(0.0, float(u)) for u in upper] + [(None, 1.0)],
        method="highs",
    )
    if central.status != 0 or central.x[-1] <= 1e-12:
        raise ConfigError(
            "best-random: no randomized schedule keeps every weighted loop's error finite (an unstable loop would "
            "need more of the channel than the others leave it)"
        )
    start = np.clip(central.x[:n], 0.0, None)
    start /= start.sum()
    scale = total.random(tuple(start.tolist()))
    penalty = 1e6  # outside the finite region: above any total the search keeps (scaled to 1 at the start)

    def f(x: np.ndarray) -> float:
        x = np.clip(x, 0.0, None)
        value = total.random(tuple((x / x.sum()).tolist())) / scale
        return value if math.isfinite(value) else penalty

    constraints = [{"type": "eq", "fun": lambda x: float(np.sum(x) - 1.0), "jac": lambda x: np.ones(n)}]
    for row in rows:
        constraints.append(
            {"type": "ineq", "fun": lambda x, row=row: float(1.0 - row @ x), "jac": lambda x, row=row: -row}
        )
    res = scipy.optimize.minimize(
        f,
        start,
        method="SLSQP",
        bounds=[(0.0, float(u)) for u in upper],
        constraints=constraints,
        options={"ftol": FTOL, "maxiter": 1000},
    )
    x = np.clip(res.x, 0.0, None)
    if not (f(x) <= 1.0):  # the start was better: SLSQP stepped out of the finite region and stopped
        x = start
    x[x <= PI_SERVED] = 0.0
    schedule = _random_spec(x / x.sum())
    pi = schedule.pi(n)
    value = total.random(pi)
    residual = kkt_residual(total, pi)
    return SearchResult(
        search=search, schedule=schedule, total=value, objective=objective, candidates=total.evaluations,
        kkt_residual=residual,
    )  # fmt: skip


def run_search(network: Network, search: Search, objective: Objective = "error") -> SearchResult:
    """Run ``search`` on the network's loops (the network's own schedule is ignored)."""
    if search.kind == "best-cyclic":
        return best_cyclic(network, search.period, objective)
    return best_random(network, objective)

