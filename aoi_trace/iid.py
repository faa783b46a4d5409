"""Model → channels: the i.i.d. parametric channels (geometric, deterministic, uniform, poisson, negbin, pmf, iid:).

Each gives its pmf, truncated for a growth rate as :mod:`aoi_trace.laws` describes, its pair law
the product of that pmf with itself, and draws independent transmission times Y ≥ 1 (slots).
``empirical:`` (:func:`aoi_trace.traces.empirical`) is an :class:`Explicit` pmf read from delays.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from aoi_trace.arrays import FloatArray, IntArray
from aoi_trace.errors import ConfigError
from aoi_trace.laws import MAX_SUPPORT, TAIL_TOL, Channel, Pmf, check_longest, finite_pmf

_lgamma = np.frompyfunc(math.lgamma, 1, 1)


def _log_gamma(x: FloatArray) -> FloatArray:
    return np.asarray(_lgamma(x), dtype=np.float64)


def _tail_cut(log_w: Callable[[int], float], ratio_bound: Callable[[int], float], start: int, tol: float) -> int:
    """The first N >= start whose tail ``Σ_{k>=N} w_k <= tol``, for log-weights ``log_w`` (summing to 1).

    ``ratio_bound(N)`` bounds ``w_{k+1} / w_k`` for every k >= N, so the tail is at most
    ``w_N / (1 - ratio_bound(N))``, a geometric bound.
    """
    n = start
    while True:
        ratio = ratio_bound(n)
        if ratio < 1.0 and log_w(n) - math.log1p(-ratio) <= math.log(tol):
            return n
        n += 1
        if n > MAX_SUPPORT:
            return n


def _check_p(name: str, p: float) -> None:
    if not (0.0 < p <= 1.0):
        raise ConfigError(f"{name}: p must be in (0, 1], got {p}")


def _tail_ratio(channel: Channel, p: float, growth: float) -> float:
    """``q r = (1 - p) r``, the far tail's ratio of ``p_y r^y`` for geometric and negbin; E[r^Y] is finite iff < 1."""
    qr = (1.0 - p) * growth
    if qr >= 1.0:
        raise ConfigError(f"{channel.spec}: E[r^Y] is infinite for r = {growth:.6g}")
    return qr


def _check_cut(n: int, name: str) -> int:
    if n > MAX_SUPPORT:
        raise ConfigError(
            f"{name}: the tail is too heavy to evaluate exactly (the support would need {n} points, "
            f"more than {MAX_SUPPORT}); the system is too close to the finiteness boundary"
        )
    return max(n, 1)


@dataclass(frozen=True, kw_only=True)
class Geometric(Channel):
    """``geometric:p=…``: P(Y = y) = p (1-p)^(y-1), y >= 1; E[Y] = 1/p."""

    p: float

    def __post_init__(self) -> None:
        _check_p("geometric", self.p)
        object.__setattr__(self, "spec", f"geometric:p={self.p!r}")

    def moment_finite(self, growth: float) -> bool:
        return (1.0 - self.p) * growth < 1.0

    def pmf(self, growth: float = 1.0, tol: float = TAIL_TOL) -> Pmf:
        qr = _tail_ratio(self, self.p, growth)
        # weighted tail / E[r^Y] = (q r)^N exactly
        n = 1 if qr == 0.0 else math.ceil(math.log(tol) / math.log(qr))
        n = _check_cut(n, self.spec)
        y = np.arange(1, n + 1, dtype=np.int64)
        if self.p == 1.0:
            return finite_pmf(y[:1], np.zeros(1))
        return finite_pmf(y, math.log(self.p) + (y - 1).astype(np.float64) * math.log1p(-self.p))

    def sample(self, rng: np.random.Generator, n: int) -> IntArray:
        return rng.geometric(self.p, size=n).astype(np.int64)


@dataclass(frozen=True, kw_only=True)
class Deterministic(Channel):
    """``deterministic:y=…``: Y = y always."""

    y: int

    def __post_init__(self) -> None:
        if self.y < 1:
            raise ConfigError(f"deterministic: y must be an integer >= 1 (slots), got {self.y}")
        check_longest(self.y, "deterministic")
        object.__setattr__(self, "spec", f"deterministic:y={self.y}")

    def pmf(self, growth: float = 1.0, tol: float = TAIL_TOL) -> Pmf:
        return finite_pmf(np.array([self.y]), np.zeros(1))

    def sample(self, rng: np.random.Generator, n: int) -> IntArray:
        return np.full(n, self.y, dtype=np.int64)


@dataclass(frozen=True, kw_only=True)
class Uniform(Channel):
    """``uniform:low=…,high=…``: Y uniform on the integers low .. high (both included)."""

    low: int
    high: int

    def __post_init__(self) -> None:
        if self.low < 1:
            raise ConfigError(f"uniform: low must be >= 1 (a transmission takes at least one slot), got {self.low}")
        if self.high < self.low:
            raise ConfigError(f"uniform: high must be >= low, got low={self.low}, high={self.high}")
        check_longest(self.high, "uniform")
        object.__setattr__(self, "spec", f"uniform:low={self.low},high={self.high}")

    def pmf(self, growth: float = 1.0, tol: float = TAIL_TOL) -> Pmf:
        y = np.arange(self.low, self.high + 1, dtype=np.int64)
        return finite_pmf(y, np.zeros(y.size))

    def sample(self, rng: np.random.Generator, n: int) -> IntArray:
        return rng.integers(self.low, self.high, size=n, endpoint=True, dtype=np.int64)


@dataclass(frozen=True, kw_only=True)
class Poisson(Channel):
    """``poisson:mean=…``: Y = 1 + Poisson(mean - 1), so E[Y] = mean >= 1."""

    mean_slots: float

    def __post_init__(self) -> None:
        if not (self.mean_slots >= 1.0 and math.isfinite(self.mean_slots)):
            raise ConfigError(f"poisson: mean must be >= 1 (Y = 1 + Poisson(mean - 1)), got {self.mean_slots}")
        object.__setattr__(self, "spec", f"poisson:mean={self.mean_slots!r}")

    def pmf(self, growth: float = 1.0, tol: float = TAIL_TOL) -> Pmf:
        lam = self.mean_slots - 1.0
        if lam == 0.0:
            return finite_pmf(np.array([1]), np.zeros(1))
        # p_k r^k ∝ Poisson(λ r) pmf: cut where that distribution's tail is below tol
        mu = lam * growth
        n_k = _tail_cut(
            lambda k: -mu + k * math.log(mu) - math.lgamma(k + 1),
            lambda k: mu / (k + 1),
            math.ceil(mu),
            tol,
        )
        n = _check_cut(n_k, self.spec)
        k = np.arange(0, n, dtype=np.float64)
        return finite_pmf(np.arange(1, n + 1), -lam + k * math.log(lam) - _log_gamma(k + 1))

    def sample(self, rng: np.random.Generator, n: int) -> IntArray:
        return 1 + rng.poisson(self.mean_slots - 1.0, size=n).astype(np.int64)


@dataclass(frozen=True, kw_only=True)
class NegBin(Channel):
    """``negbin:r=…,p=…``: Y = 1 + NB(r, p), NB the number of failures before the r-th success.

    E[Y] = 1 + r (1-p) / p.
    """

    r: float
    p: float

    def __post_init__(self) -> None:
        if not (self.r > 0 and math.isfinite(self.r)):
            raise ConfigError(f"negbin: r must be > 0, got {self.r}")
        _check_p("negbin", self.p)
        object.__setattr__(self, "spec", f"negbin:r={self.r!r},p={self.p!r}")

    def moment_finite(self, growth: float) -> bool:
        return (1.0 - self.p) * growth < 1.0

    def pmf(self, growth: float = 1.0, tol: float = TAIL_TOL) -> Pmf:
        qr = _tail_ratio(self, self.p, growth)
        if self.p == 1.0:
            return finite_pmf(np.array([1]), np.zeros(1))
        # p_k s^k ∝ NB(r, 1 - q s) pmf: cut where that distribution's tail is below tol
        r = self.r

        def log_nb(k: float, p: float) -> float:
            return math.lgamma(k + r) - math.lgamma(r) - math.lgamma(k + 1) + r * math.log(p) + k * math.log1p(-p)

        n_k = _tail_cut(
            lambda k: log_nb(k, 1.0 - qr),
            lambda k: qr * max(1.0, (k + r) / (k + 1)),
            0,
            tol,
        )
        n = _check_cut(n_k, self.spec)
        k = np.arange(0, n, dtype=np.float64)
        log_prob = (
            _log_gamma(k + r) - math.lgamma(r) - _log_gamma(k + 1) + r * math.log(self.p) + k * math.log1p(-self.p)
        )
        return finite_pmf(np.arange(1, n + 1), log_prob)

    def sample(self, rng: np.random.Generator, n: int) -> IntArray:
        return 1 + rng.negative_binomial(self.r, self.p, size=n).astype(np.int64)


@dataclass(frozen=True, kw_only=True)
class Explicit(Channel):
    """``pmf:1=0.2,3=0.8``: an explicit pmf; the weights must sum to 1."""

    values: tuple[int, ...]
    weights: tuple[float, ...]
    label: str = "pmf"

    def __post_init__(self) -> None:
        if not self.values:
            raise ConfigError(f"{self.label}: at least one value is needed")
        for v in self.values:
            if v < 1:
                raise ConfigError(f"{self.label}: transmission times must be integers >= 1 (slots), got {v}")
        for w in self.weights:
            if not (w >= 0.0 and math.isfinite(w)):
                raise ConfigError(f"{self.label}: weights must be non-negative numbers, got {w}")
        if len(set(self.values)) != len(self.values):
            raise ConfigError(f"{self.label}: a transmission time is listed twice")
        check_longest(max(self.values), self.label)
        total = math.fsum(self.weights)
        if self.label == "pmf" and abs(total - 1.0) > 1e-9:
            raise ConfigError(f"pmf: the weights must sum to 1, they sum to {total:.12g}")
        if self.label == "pmf":
            body = ",".join(f"{v}={w!r}" for v, w in zip(self.values, self.weights, strict=True))
            object.__setattr__(self, "spec", f"pmf:{body}")

    def pmf(self, growth: float = 1.0, tol: float = TAIL_TOL) -> Pmf:
        order = np.argsort(self.values)
        support = np.asarray(self.values, dtype=np.int64)[order]
        with np.errstate(divide="ignore"):
            log_prob = np.log(np.asarray(self.weights, dtype=np.float64)[order])
        return finite_pmf(support, log_prob)

    def sample(self, rng: np.random.Generator, n: int) -> IntArray:
        return self.pmf().sample(rng, n)


@dataclass(frozen=True, kw_only=True, eq=False)
class Iid(Channel):
    """``iid:SPEC``: the i.i.d. channel with another channel's marginal law.

    What the i.i.d. theory of a trace or a Markov channel assumes: the same distribution of one
    delay, drawn independently (``iid:trace:path=F`` is ``empirical:path=F``).
    """

    base: Channel

    def __post_init__(self) -> None:
        object.__setattr__(self, "spec", f"iid:{self.base.spec}")

    def moment_finite(self, growth: float) -> bool:
        return self.base.moment_finite(growth)

    def pmf(self, growth: float = 1.0, tol: float = TAIL_TOL) -> Pmf:
        return self.base.pmf(growth, tol)

    def sample(self, rng: np.random.Generator, n: int) -> IntArray:
        return self.pmf().sample(rng, n)
