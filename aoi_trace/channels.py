"""Transmission-time distributions Y ∈ {1, 2, ...} (slots), parsed from their CLI string forms.

Every channel gives its pmf on a (possibly truncated) support and a numpy-Generator sampler.
Pure functions and frozen dataclasses; reading an ``empirical`` or ``trace`` file is the only I/O,
done once when the string is parsed.

Truncation of unbounded supports (geometric, poisson, negbin): the support is cut at the first N
whose *weighted* tail ``Σ_{y>N} p_y r^y`` is at most ``tol · E[r^Y]`` (``tol`` = 1e-15 by default),
where ``r ≥ 1`` is the growth rate of F in the quantity being computed (``r = max(1, ρ²)`` for
E[f(Δ)], docs/theory.md §Finiteness). The neglected part of every expectation the theory takes is then at most that
fraction of its value, so ``E[Δ]`` and ``E[f(Δ)]`` carry a relative truncation error below about
``1e-15 × (M + 2)``, far under what a simulation resolves. The pmf is renormalised on the cut support.

Delays with memory (docs/theory.md §Delays with memory: the pair law). Every channel also gives its
*pair law*, the stationary joint law of consecutive transmission times (Y_{k-1}, Y_k), which is
what Theorem 1 and the optimum need: the product of the pmf with itself for an i.i.d. channel, the
empirical law of the cyclic pairs for a ``trace``, and ``Σ π_s p_s(y) T[s,s'] p_{s'}(y')`` for a
``markov`` channel. ``pmf`` is always the marginal, the law of one Y_k.
"""

from __future__ import annotations

import math
import tomllib
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from aoi_trace.errors import ConfigError

TAIL_TOL = 1e-15
MAX_SUPPORT = 200_000  # beyond this a truncated support is too long for exact evaluation

IntArray = NDArray[np.int64]
FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Pmf:
    """A pmf on integers >= 1: ``support`` (increasing), ``prob`` (sums to 1) and its logarithm.

    ``log_prob`` keeps far-tail probabilities that underflow in ``prob``; the theory weights them
    by a growing factor ``r^y`` (see the module docstring).
    """

    support: IntArray
    prob: FloatArray
    log_prob: FloatArray

    def weighted(self, growth: float) -> FloatArray:
        """``p_y · growth^y`` on the support, computed in the log domain."""
        return np.exp(self.log_prob + self.support * math.log(growth))

    @property
    def mean(self) -> float:
        return float(self.prob @ self.support)

    @property
    def second_moment(self) -> float:
        return float(self.prob @ self.support.astype(np.float64) ** 2)

    def dense(self, values: FloatArray | None = None) -> FloatArray:
        """``values`` (default the probabilities) indexed by y = 0 .. max(support), zero off the support."""
        out = np.zeros(int(self.support[-1]) + 1)
        out[self.support] = self.prob if values is None else values
        return out


def point_pmf(y: int) -> Pmf:
    """The pmf of a transmission time that is always ``y`` slots."""
    return Pmf(support=np.array([y], dtype=np.int64), prob=np.ones(1), log_prob=np.zeros(1))


IID = "i.i.d."
PAIR_TRACE = "pair (cyclic trace)"


@dataclass(frozen=True, kw_only=True)
class PairLaw:
    """The pair law: the stationary joint law of consecutive transmission times (Y_{k-1}, Y_k).

    Stored as the marginal and, for each previous time y, the law of the next one as a mixture
    of *components* (docs/theory.md §Delays with memory: the pair law)::

        P(y, y') = p(y) · Σ_{e in row(y)} weight[e] · components[comp[e]](y')

    An i.i.d. channel has one row and one component, its pmf: ``P(y, y') = p(y) p(y')``. A Markov
    channel's components are its states' pmfs, and row y holds the state's law given Y_{k-1} = y.
    A trace's components are its distinct delays (one-point pmfs), and row y the frequencies of
    the delays that follow y in the cyclic sequence.

    Attributes
    ----------
    kind : str
        What the law is, as ``theory`` prints it: ``"i.i.d."``, ``"pair (cyclic trace)"`` or
        ``"pair (Markov, S states)"``.
    marginal : Pmf
        The law of one Y_k (either coordinate: the sequence is stationary).
    components : tuple of Pmf
        The laws the next transmission time is a mixture of.
    row_start : (R + 1,) int64
        The entries of law row j are ``row_start[j] .. row_start[j + 1] - 1``.
    comp : (E,) int64
        The component of each entry.
    weight : (E,) float64
        ``P(component | row)``; each row's weights sum to 1.
    row_of : (N + 1,) int64
        The law row for a previous time y = 0 .. N (N the largest time of the support). Row 0 is
        the law of the first transmission, which has no predecessor (the wait g(0)): the
        marginal. A y off the support, which the law never sees, takes the row of the nearest
        point of the support (the lower one on a tie), so that a wait table fitted on one trace
        has a sensible entry for every y of another.
    """

    kind: str
    marginal: Pmf
    components: tuple[Pmf, ...]
    row_start: IntArray
    comp: IntArray
    weight: FloatArray
    row_of: IntArray

    @classmethod
    def product(cls, pmf: Pmf) -> PairLaw:
        """The pair law of i.i.d. transmission times: ``P(y, y') = p(y) p(y')``."""
        return cls(
            kind=IID,
            marginal=pmf,
            components=(pmf,),
            row_start=np.array([0, 1], dtype=np.int64),
            comp=np.zeros(1, dtype=np.int64),
            weight=np.ones(1),
            row_of=np.zeros(int(pmf.support[-1]) + 1, dtype=np.int64),
        )

    @property
    def is_product(self) -> bool:
        """Whether the law is that of i.i.d. times (one row, one component)."""
        return self.row_start.size == 2 and self.comp.size == 1

    @property
    def max_y(self) -> int:
        """N, the largest transmission time of the marginal and of every component."""
        return max(int(self.marginal.support[-1]), *(int(c.support[-1]) for c in self.components))

    def row_moments(self) -> tuple[FloatArray, FloatArray]:
        """``E[Y_k | row]`` and ``E[Y_k² | row]`` of each law row, shape (R,)."""
        means = np.array([c.mean for c in self.components])
        seconds = np.array([c.second_moment for c in self.components])
        rows = np.repeat(np.arange(self.row_start.size - 1), np.diff(self.row_start))
        count = self.row_start.size - 1
        m1 = np.bincount(rows, weights=self.weight * means[self.comp], minlength=count)
        m2 = np.bincount(rows, weights=self.weight * seconds[self.comp], minlength=count)
        return m1.astype(np.float64), m2.astype(np.float64)

    def joint(self) -> FloatArray:
        """``P(y, y')`` as a dense matrix over the marginal's support (for checks on small supports)."""
        support = self.marginal.support
        index = {int(y): i for i, y in enumerate(support)}
        comp_dense = np.zeros((len(self.components), support.size))
        for c, pmf in enumerate(self.components):
            for y, p in zip(pmf.support.tolist(), pmf.prob.tolist(), strict=True):
                if y in index:  # a component's point of zero marginal mass cannot occur
                    comp_dense[c, index[y]] += p
        out = np.zeros((support.size, support.size))
        for i, y in enumerate(support.tolist()):
            row = int(self.row_of[y])
            lo, hi = int(self.row_start[row]), int(self.row_start[row + 1])
            out[i] = self.marginal.prob[i] * (self.weight[lo:hi] @ comp_dense[self.comp[lo:hi]])
        return out


def _nearest_rows(support: IntArray, first_row: int = 1) -> IntArray:
    """``row_of`` for y = 0 .. max(support): row 0 for y = 0, else the row of the nearest support point.

    Support point i has row ``first_row + i``; ties go to the lower point.
    """
    y = np.arange(1, int(support[-1]) + 1, dtype=np.int64)
    right = np.minimum(np.searchsorted(support, y, side="left"), support.size - 1)
    left = np.maximum(right - 1, 0)
    use_left = np.abs(support[left] - y) <= np.abs(support[right] - y)
    nearest = np.where(use_left & (support[right] != y), left, right)
    return np.concatenate(([0], first_row + nearest)).astype(np.int64)


@dataclass(frozen=True, kw_only=True)
class Channel:
    """Base of the transmission-time distributions. ``spec`` is the canonical CLI string form."""

    spec: str = field(init=False, default="")

    def pmf(self, growth: float = 1.0, tol: float = TAIL_TOL) -> Pmf:
        """The marginal pmf, truncated for growth rate ``growth`` >= 1 (see the module docstring)."""
        raise NotImplementedError

    def pair_law(self, growth: float = 1.0, tol: float = TAIL_TOL) -> PairLaw:
        """The law of consecutive times (Y_{k-1}, Y_k), truncated like :meth:`pmf`; i.i.d. here."""
        return PairLaw.product(self.pmf(growth, tol))

    def sample(self, rng: np.random.Generator, n: int) -> IntArray:
        """Draw n i.i.d. transmission times (int64, all >= 1)."""
        raise NotImplementedError

    def moment_finite(self, growth: float) -> bool:
        """Whether ``E[growth^Y]`` is finite (always, for a bounded support)."""
        return True

    @property
    def mean(self) -> float:
        return self.pmf().mean


def _finite_pmf(support: IntArray, log_prob: FloatArray) -> Pmf:
    """A Pmf from log-probabilities on a (cut) support, renormalised to sum to 1."""
    keep = np.isfinite(log_prob)
    top = float(np.max(log_prob[keep]))
    log_prob = log_prob[keep] - (top + math.log(float(np.sum(np.exp(log_prob[keep] - top)))))
    return Pmf(support=support[keep].astype(np.int64), prob=np.exp(log_prob), log_prob=log_prob)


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


def _check_longest(longest: int, what: str, hint: str = "") -> None:
    """A bounded support must fit the tables the theory and the policies build (MAX_SUPPORT slots)."""
    if longest > MAX_SUPPORT:
        raise ConfigError(
            f"{what}: a transmission time of {longest:,} slots is longer than the longest this toolkit "
            f"evaluates exactly ({MAX_SUPPORT:,} slots){hint}"
        )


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
        if not (0.0 < self.p <= 1.0):
            raise ConfigError(f"geometric: p must be in (0, 1], got {self.p}")
        object.__setattr__(self, "spec", f"geometric:p={self.p!r}")

    def moment_finite(self, growth: float) -> bool:
        return (1.0 - self.p) * growth < 1.0

    def pmf(self, growth: float = 1.0, tol: float = TAIL_TOL) -> Pmf:
        qr = (1.0 - self.p) * growth
        if qr >= 1.0:
            raise ConfigError(f"{self.spec}: E[r^Y] is infinite for r = {growth:.6g}")
        # weighted tail / E[r^Y] = (q r)^N exactly
        n = 1 if qr == 0.0 else math.ceil(math.log(tol) / math.log(qr))
        n = _check_cut(n, self.spec)
        y = np.arange(1, n + 1, dtype=np.int64)
        if self.p == 1.0:
            return _finite_pmf(y[:1], np.zeros(1))
        return _finite_pmf(y, math.log(self.p) + (y - 1).astype(np.float64) * math.log1p(-self.p))

    def sample(self, rng: np.random.Generator, n: int) -> IntArray:
        return rng.geometric(self.p, size=n).astype(np.int64)


@dataclass(frozen=True, kw_only=True)
class Deterministic(Channel):
    """``deterministic:y=…``: Y = y always."""

    y: int

    def __post_init__(self) -> None:
        if self.y < 1:
            raise ConfigError(f"deterministic: y must be an integer >= 1 (slots), got {self.y}")
        _check_longest(self.y, "deterministic")
        object.__setattr__(self, "spec", f"deterministic:y={self.y}")

    def pmf(self, growth: float = 1.0, tol: float = TAIL_TOL) -> Pmf:
        return _finite_pmf(np.array([self.y]), np.zeros(1))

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
        _check_longest(self.high, "uniform")
        object.__setattr__(self, "spec", f"uniform:low={self.low},high={self.high}")

    def pmf(self, growth: float = 1.0, tol: float = TAIL_TOL) -> Pmf:
        y = np.arange(self.low, self.high + 1, dtype=np.int64)
        return _finite_pmf(y, np.zeros(y.size))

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
            return _finite_pmf(np.array([1]), np.zeros(1))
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
        return _finite_pmf(np.arange(1, n + 1), -lam + k * math.log(lam) - _log_gamma(k + 1))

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
        if not (0.0 < self.p <= 1.0):
            raise ConfigError(f"negbin: p must be in (0, 1], got {self.p}")
        object.__setattr__(self, "spec", f"negbin:r={self.r!r},p={self.p!r}")

    def moment_finite(self, growth: float) -> bool:
        return (1.0 - self.p) * growth < 1.0

    def pmf(self, growth: float = 1.0, tol: float = TAIL_TOL) -> Pmf:
        qr = (1.0 - self.p) * growth
        if qr >= 1.0:
            raise ConfigError(f"{self.spec}: E[r^Y] is infinite for r = {growth:.6g}")
        if self.p == 1.0:
            return _finite_pmf(np.array([1]), np.zeros(1))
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
        return _finite_pmf(np.arange(1, n + 1), log_prob)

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
        _check_longest(max(self.values), self.label)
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
        return _finite_pmf(support, log_prob)

    def sample(self, rng: np.random.Generator, n: int) -> IntArray:
        pmf = self.pmf()
        return pmf.support[rng.choice(pmf.support.size, size=n, p=pmf.prob)]


def read_delays(path: Path, slot_ns: int | None) -> IntArray:
    """Read a delay file: one delay per line, in slots (integers) or in seconds when ``slot_ns`` is set.

    Seconds are converted with the slot length and rounded up, and never to 0. Blank lines and
    lines starting with ``#`` are skipped.
    """
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"cannot read the delay file {str(path)!r}: {exc}") from exc
    delays: list[int] = []
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        try:
            value = float(line) if slot_ns is not None else int(line)
        except ValueError as exc:
            unit = "a number of seconds" if slot_ns is not None else "an integer number of slots"
            raise ConfigError(f"{path}: line {lineno} is not {unit}: {line[:40]!r}") from exc
        if not math.isfinite(value) or value < 0:
            raise ConfigError(f"{path}: line {lineno}: a delay must be a non-negative number, got {line[:40]!r}")
        slots = value * 1e9 / slot_ns if slot_ns is not None else value
        if slots > MAX_SUPPORT:
            unit = f"{value:g} s at {slot_ns:,} ns per slot" if slot_ns is not None else "slots"
            _check_longest(
                math.ceil(slots) if math.isfinite(slots) else 10**400,
                f"{path}: line {lineno} ({unit})",
                "; a file in seconds needs its slot length, slot_ns=…" if slot_ns is None else "",
            )
        if slot_ns is not None:
            delays.append(max(1, math.ceil(slots - 1e-9)))
        elif value == 0:
            raise ConfigError(f"{path}: line {lineno}: a delay of 0 slots is impossible (Y >= 1)")
        else:
            delays.append(int(value))
    if not delays:
        raise ConfigError(f"{path}: the delay file holds no delays")
    return np.asarray(delays, dtype=np.int64)


def empirical(
    path: str,
    slot_ns: int | None = None,
    start: int = 0,
    end: int | None = None,
    *,
    log_delays: LogDelays | None = None,
    params: Mapping[str, str] | None = None,
) -> Explicit:
    """``empirical:path=FILE[,slot_ns=…][,start=…][,end=…]``: the empirical distribution of measured delays.

    The delays are taken as i.i.d. draws of their distribution (``trace:`` keeps their order);
    ``start`` and ``end`` keep delays ``start .. end - 1`` of the file, as for ``trace:``. FILE
    may be an MCAP log, read as for ``trace:`` (``topic=``, ``stamp=``: a foreign topic's delays).
    """
    delays = _part(_delays_of("empirical", path, slot_ns, log_delays, params), start, end, f"empirical: {path}")
    values, counts = np.unique(delays, return_counts=True)
    spec = f"empirical:path={path}{_topic_suffix(params)}" + ("" if slot_ns is None else f",slot_ns={slot_ns}")
    spec += _part_suffix(start, end)
    ch = Explicit(
        values=tuple(int(v) for v in values),
        weights=tuple(float(c) / delays.size for c in counts),
        label="empirical",
    )
    object.__setattr__(ch, "spec", spec)
    return ch


class ChannelWarning(UserWarning):
    """Something a run should know about its channel: a delay trace that ran out and is cycled."""


MCAP_MAGIC = b"\x89MCAP0\r\n"
_STREAMS_KEPT = 1024  # a trace remembers the positions of this many random streams


def _state_key(rng: np.random.Generator) -> object:
    """A hashable fingerprint of a generator's state."""

    def freeze(value: object) -> object:
        if isinstance(value, dict):
            return tuple(sorted((k, freeze(v)) for k, v in value.items()))
        if isinstance(value, np.ndarray):
            return (value.dtype.str, value.tobytes())
        if isinstance(value, list | tuple):
            return tuple(freeze(v) for v in value)
        return value

    return freeze(rng.bit_generator.state)


def _advance(rng: np.random.Generator, n: int) -> None:
    """Move a generator n steps on (``advance`` where the bit generator has it, else n raw draws)."""
    bits = rng.bit_generator
    advance = getattr(bits, "advance", None)
    if advance is not None:
        advance(n)
    elif n:
        bits.random_raw(n)


def _part(delays: IntArray, start: int, end: int | None, what: str) -> IntArray:
    """Delays ``start .. end - 1`` (0-based, ``end`` None for the last): one part of a sequence."""
    size = delays.size
    stop = size if end is None else end
    if start < 0 or stop < 0:
        raise ConfigError(f"{what}: start and end must be >= 0 (delay indices from 0), got start={start}, end={end}")
    if stop > size:
        raise ConfigError(f"{what}: end={stop:,} is past the end of the sequence, which holds {size:,} delays")
    if start >= stop:
        raise ConfigError(f"{what}: start={start:,} must be below end={stop:,}; the part would hold no delay")
    return delays[start:stop]


def _part_suffix(start: int, end: int | None) -> str:
    return ("" if start == 0 else f",start={start}") + ("" if end is None else f",end={end}")


@dataclass(frozen=True, kw_only=True, eq=False)
class Trace(Channel):
    """``trace:path=FILE[,slot_ns=…][,start=…][,end=…]``: a measured delay sequence, replayed in order.

    FILE is a delay file (the format of :func:`read_delays`) or an MCAP log, whose
    ``/channel/departure`` transmission times are taken in packet order. ``start`` and ``end``
    keep one part of it, delays ``start .. end - 1`` counted from 0 (Python's slice
    ``start:end``), so that a policy can be fitted on one part and run on another.

    The theory sees the sequence as it is replayed: its pair law is the empirical law of the n
    cyclic pairs (y_{k-1 mod n}, y_k), the last delay followed by the first, so that the theory
    of a trace is the exact time average of replaying it (docs/theory.md §Delays with memory: the
    pair law). ``pmf`` is the marginal, the empirical distribution of the delays, which MEAS uses.

    The sampler is deterministic: every random stream gets the sequence from its start, in order,
    and when the sequence runs out it starts again, with a :class:`ChannelWarning` (once per
    stream). The position of a stream is carried by the generator itself, so that the channel
    stays an immutable value and a seeded run stays reproducible: drawing n delays advances the
    generator n steps, and the position is looked up by the generator's state. A new generator
    (a new run, whatever its seed) starts at the first delay; a copy of one continues with it.

    Attributes
    ----------
    path : str
        The file, as given.
    slot_ns : int or None
        Slot length for a delay file in seconds (None: the file is in slots).
    delays : (L,) int64
        The sequence (the part kept), every value >= 1.
    start, end : int, int or None
        Where that part lies in the file (0 and None: all of it); :func:`trace` cuts it.
    """

    path: str
    slot_ns: int | None = None
    delays: IntArray = field(repr=False)
    start: int = 0
    end: int | None = None
    _pmf: Pmf = field(init=False, repr=False)
    _law: list[PairLaw] = field(init=False, repr=False, default_factory=list)
    _positions: dict[object, int] = field(init=False, repr=False, default_factory=dict)

    def __post_init__(self) -> None:
        delays = np.array(self.delays, dtype=np.int64).reshape(-1)
        if delays.size == 0:
            raise ConfigError(f"trace: {self.path} holds no delays")
        if np.any(delays < 1):
            i = int(np.argmax(delays < 1))
            raise ConfigError(
                f"trace: delay {self.start + i + 1} of {self.path} is {int(delays[i])} slots; transmission times "
                f"must be >= 1"
            )
        _check_longest(int(delays.max()), f"trace: {self.path}")
        delays.setflags(write=False)
        object.__setattr__(self, "delays", delays)
        values, counts = np.unique(delays, return_counts=True)
        object.__setattr__(self, "_pmf", _finite_pmf(values, np.log(counts / delays.size)))
        suffix = ("" if self.slot_ns is None else f",slot_ns={self.slot_ns}") + _part_suffix(self.start, self.end)
        object.__setattr__(self, "spec", f"trace:path={self.path}{suffix}")

    def pmf(self, growth: float = 1.0, tol: float = TAIL_TOL) -> Pmf:
        return self._pmf

    def pair_law(self, growth: float = 1.0, tol: float = TAIL_TOL) -> PairLaw:
        """The empirical law of the cyclic pairs (y_{k-1 mod n}, y_k); exact, whatever the growth."""
        if not self._law:
            self._law.append(cyclic_pair_law(self.delays))
        return self._law[0]

    def take(self, start: int, n: int) -> IntArray:
        """Delays ``start .. start + n - 1`` of the sequence (0-based; cycled past its end, with a warning)."""
        size = self.delays.size
        if start < size < start + n:
            warnings.warn(
                f"{self.spec}: the trace holds {size:,} delays; packets from {size + 1:,} on take them again "
                f"from its start (the sequence is cycled)",
                ChannelWarning,
                stacklevel=3,
            )
        return self.delays[(start + np.arange(n, dtype=np.int64)) % size]

    def sample(self, rng: np.random.Generator, n: int) -> IntArray:
        """The next n delays of the stream ``rng`` (the first n for a new stream)."""
        start = self._positions.get(_state_key(rng), 0)
        out = self.take(start, n)
        _advance(rng, n)
        if len(self._positions) >= _STREAMS_KEPT:
            self._positions.pop(next(iter(self._positions)))
        self._positions[_state_key(rng)] = start + n
        return out


def cyclic_pair_law(delays: IntArray) -> PairLaw:
    """The empirical pair law of a sequence replayed cyclically: its n pairs (y_{k-1 mod n}, y_k), each 1/n.

    The components are the distinct delays (one-point pmfs); row 1 + i holds the frequencies of
    the delays that follow the i-th distinct delay, and row 0 the marginal (the first packet).
    """
    values, inverse, counts = np.unique(delays, return_inverse=True, return_counts=True)
    d = values.size
    codes, pair_counts = np.unique(np.roll(inverse, 1) * d + inverse, return_counts=True)
    first, second = codes // d, codes % d  # sorted by the first delay, as the rows need
    # each delay is followed as often as it occurs (the sequence is cyclic): the row totals are its counts
    row_start = np.concatenate(([0, d], d + np.cumsum(np.bincount(first, minlength=d)))).astype(np.int64)
    return PairLaw(
        kind=PAIR_TRACE,
        marginal=_finite_pmf(values, np.log(counts / delays.size)),
        components=tuple(point_pmf(int(v)) for v in values),
        row_start=row_start,
        comp=np.concatenate((np.arange(d), second)).astype(np.int64),
        weight=np.concatenate((counts / delays.size, pair_counts / counts[first])),
        row_of=_nearest_rows(values.astype(np.int64)),
    )


def _markov_path(cum: FloatArray, previous: int, u: FloatArray) -> IntArray:
    """The states s_1 .. s_n of a Markov chain from s_0 = ``previous``, with uniforms ``u`` (n,).

    ``cum`` (S, S) holds the rows' cumulative sums (``inf`` from each row's last possible state
    on, so that rounding never picks an impossible state): ``s_k`` is the first j with
    ``u_k < cum[s_{k-1}, j]``. Step k is a map of the states, ``m_k(s)``; the path is the prefix
    compositions ``m_k ∘ … ∘ m_1`` applied to s_0, composed in log2(n) doublings (a scan,
    vectorised over the packets, instead of a Python loop over them).
    """
    n, size = u.size, cum.shape[0]
    maps = np.empty((n, size), dtype=np.int64)
    for s in range(size):
        maps[:, s] = np.searchsorted(cum[s], u, side="right")
    shift = 1
    while shift < n:  # maps[k] := maps[k] ∘ maps[k - shift]: maps[k] then covers steps k - 2·shift + 1 .. k
        maps[shift:] = np.take_along_axis(maps[shift:], maps[:-shift], axis=1)
        shift *= 2
    return maps[:, previous].copy()


def _check_transition(T: FloatArray, count: int, where: str) -> None:
    """A transition matrix of ``count`` states: square, non-negative, row-stochastic and irreducible."""
    if T.ndim != 2 or T.shape[0] != T.shape[1] or T.size == 0:
        raise ConfigError(f"{where}: transition must be a square S×S matrix, got shape {'×'.join(map(str, T.shape))}")
    size = T.shape[0]
    if size != count:
        raise ConfigError(
            f"{where}: transition is {size}×{size} but {count} state(s) are given (one delay spec per state)"
        )
    if not np.all(np.isfinite(T)):
        raise ConfigError(f"{where}: transition must hold finite numbers")
    if np.any(T < 0):
        i, j = (int(v) for v in np.argwhere(T < 0)[0])
        raise ConfigError(f"{where}: transition[{i}][{j}] = {T[i, j]:g} is negative; transition probabilities are >= 0")
    sums = T.sum(axis=1)
    bad = np.flatnonzero(np.abs(sums - 1.0) > 1e-9)
    if bad.size:
        i = int(bad[0])
        raise ConfigError(
            f"{where}: row {i} of transition sums to {sums[i]:.12g}, not 1; the matrix must be row-stochastic "
            f"(row i is the law of the next packet's state after state i)"
        )
    reach = ((T > 0) | np.eye(size, dtype=bool)).astype(np.float64)
    for _ in range(max(1, math.ceil(math.log2(size))) + 1):
        reach = ((reach @ reach) > 0).astype(np.float64)
    if not np.all(reach > 0):
        i, j = (int(v) for v in np.argwhere(reach == 0)[0])
        raise ConfigError(
            f"{where}: the chain is reducible (state {j} cannot be reached from state {i}), so it has no unique "
            f"stationary law that every start reaches; every state must be reachable from every other"
        )


def stationary_law(T: FloatArray) -> FloatArray:
    """π with ``π T = π`` and ``Σ π = 1``, for an irreducible row-stochastic T (a least-squares solve)."""
    size = T.shape[0]
    lhs = np.vstack((T.T - np.eye(size), np.ones((1, size))))
    rhs = np.zeros(size + 1)
    rhs[-1] = 1.0
    pi = np.clip(np.linalg.lstsq(lhs, rhs, rcond=None)[0], 0.0, None)
    return np.asarray(pi / pi.sum(), dtype=np.float64)


@dataclass(frozen=True, kw_only=True, eq=False)
class Markov(Channel):
    """``markov:path=FILE.toml``: transmission times driven by a per-packet hidden Markov chain.

    The state s_k of packet k follows ``P(s_k = j | s_{k-1} = i) = transition[i][j]``, and given
    it Y_k is drawn from the state's i.i.d. channel ``states[s_k]`` (any i.i.d. spec). Two states
    make a Gilbert–Elliott channel. The chain starts in its stationary law π, so the delays are
    stationary from the first packet; the pair law is ``P(y, y') = Σ_{s,s'} π_s p_s(y) T[s,s']
    p_{s'}(y')`` and the marginal ``Σ_s π_s p_s(y)`` (docs/theory.md §Delays with memory: the pair law).

    The sampler draws the state chain, then each packet's time from its state's channel, all from
    the one generator it is given (the run's channel stream). Like a trace's position, the state
    a stream has reached is carried by the generator: it is looked up by the generator's state,
    so a seeded run is reproducible and a new generator starts afresh from π.

    Attributes
    ----------
    path : str
        The TOML file, as given.
    transition : (S, S) float64
        Row-stochastic and irreducible.
    states : tuple of Channel
        One i.i.d. channel per state.
    stationary : (S,) float64
        π.
    """

    path: str
    transition: FloatArray
    states: tuple[Channel, ...]
    stationary: FloatArray = field(init=False)
    _cum: FloatArray = field(init=False, repr=False)
    _laws: dict[tuple[float, float], PairLaw] = field(init=False, repr=False, default_factory=dict)
    _last_state: dict[object, int] = field(init=False, repr=False, default_factory=dict)

    def __post_init__(self) -> None:
        where = f"markov: {self.path}"
        for i, state in enumerate(self.states):
            if isinstance(state, Trace | Markov):
                raise ConfigError(
                    f"{where}: state {i} is {state.spec}; a state's delays must be an i.i.d. spec "
                    f"(geometric, deterministic, uniform, poisson, negbin, pmf or empirical)"
                )
        T = np.array(self.transition, dtype=np.float64)
        _check_transition(T, len(self.states), where)
        T.setflags(write=False)
        object.__setattr__(self, "transition", T)
        object.__setattr__(self, "stationary", stationary_law(T))
        cum = np.cumsum(T, axis=1)
        for s in range(T.shape[0]):
            cum[s, int(np.flatnonzero(T[s] > 0)[-1]) :] = np.inf
        object.__setattr__(self, "_cum", cum)
        object.__setattr__(self, "spec", f"markov:path={self.path}")

    def moment_finite(self, growth: float) -> bool:
        """``E[r^(Y_{k-1} + Y_k)]`` is finite iff every state's ``E_s[r^Y]`` is (the chain is irreducible)."""
        return all(state.moment_finite(growth) for state in self.states)

    def pmf(self, growth: float = 1.0, tol: float = TAIL_TOL) -> Pmf:
        return self.pair_law(growth, tol).marginal

    def pair_law(self, growth: float = 1.0, tol: float = TAIL_TOL) -> PairLaw:
        key = (growth, tol)
        if key not in self._laws:
            self._laws[key] = self._pair_law(growth, tol)
        return self._laws[key]

    def _pair_law(self, growth: float, tol: float) -> PairLaw:
        pmfs = [state.pmf(growth, tol) for state in self.states]
        top = max(int(p.support[-1]) for p in pmfs)
        log_p = np.full((len(pmfs), top + 1), -np.inf)
        for s, p in enumerate(pmfs):
            log_p[s, p.support] = p.log_prob
        with np.errstate(divide="ignore"):
            log_joint = np.log(self.stationary)[:, None] + log_p  # log π_s p_s(y)
        peak = log_joint.max(axis=0)
        support = np.flatnonzero(np.isfinite(peak)).astype(np.int64)
        log_marginal = peak[support] + np.log(np.exp(log_joint[:, support] - peak[support]).sum(axis=0))
        posterior = np.exp(log_joint[:, support] - log_marginal)  # P(s_{k-1} = s | Y_{k-1} = y), (S, n)
        given = np.vstack((self.stationary, posterior.T @ self.transition))  # row 0: the first packet, π
        size = len(pmfs)
        keep = given > 0
        return PairLaw(
            kind=f"pair (Markov, {size} state{'s' * (size != 1)})",
            marginal=_finite_pmf(support, log_marginal),
            components=tuple(pmfs),
            row_start=np.concatenate(([0], np.cumsum(keep.sum(axis=1)))).astype(np.int64),
            comp=np.nonzero(keep)[1].astype(np.int64),
            weight=given[keep],
            row_of=_nearest_rows(support),
        )

    def sample(self, rng: np.random.Generator, n: int) -> IntArray:
        """The next n transmission times of the stream ``rng``: the state chain, then the times given it."""
        previous = self._last_state.pop(_state_key(rng), None)
        if previous is None:  # a new stream: s_0 from π, so that s_1 = m_1(s_0) is stationary too
            previous = int(np.searchsorted(np.cumsum(self.stationary)[:-1], rng.random(), side="right"))
        path = _markov_path(self._cum, previous, rng.random(n))
        out = np.empty(n, dtype=np.int64)
        for s, state in enumerate(self.states):
            where = np.flatnonzero(path == s)
            if where.size:
                out[where] = state.sample(rng, int(where.size))
        if len(self._last_state) >= _STREAMS_KEPT:
            self._last_state.pop(next(iter(self._last_state)))
        self._last_state[_state_key(rng)] = int(path[-1]) if n else previous
        return out


MARKOV_KEYS = ("transition", "states")


def markov(path: str) -> Markov:
    """``markov:path=FILE.toml``: read a Markov channel, ``transition`` (S×S) and ``states`` (S delay specs).

    The states' specs are parsed like ``--channel`` (a path in one is relative to the current
    directory, as everywhere); a state cannot itself be a ``trace:`` or a ``markov:`` channel.
    """
    where = f"markov: {path}"
    try:
        data = tomllib.loads(Path(path).read_text())
    except OSError as exc:
        raise ConfigError(f"cannot read the Markov channel file {path!r}: {exc.strerror or exc}") from exc
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"the Markov channel file {path!r} is not valid TOML: {exc}") from exc
    unknown = sorted(set(data) - set(MARKOV_KEYS))
    if unknown:
        raise ConfigError(f"{where}: unknown key {unknown[0]!r} (expected {' and '.join(MARKOV_KEYS)})")
    for key in MARKOV_KEYS:
        if key not in data:
            raise ConfigError(f"{where}: missing key {key!r} (a Markov channel needs transition and states)")
    rows, specs = data["transition"], data["states"]
    if (
        not (
            isinstance(rows, list)
            and all(
                isinstance(r, list) and all(isinstance(v, int | float) and not isinstance(v, bool) for v in r)
                for r in rows
            )
        )
        or len({len(r) for r in rows}) > 1
    ):
        raise ConfigError(
            f"{where}: transition must be a list of equally long rows of numbers, such as [[0.9, 0.1], [0.3, 0.7]]"
        )
    if not (isinstance(specs, list) and specs and all(isinstance(v, str) for v in specs)):
        raise ConfigError(f'{where}: states must be a list of delay specs (strings), such as ["geometric:p=0.8"]')
    states: list[Channel] = []
    for i, text in enumerate(specs):
        name = text.strip().partition(":")[0].strip().lower()
        if name in ("trace", "markov"):
            raise ConfigError(
                f"{where}: state {i} is a {name}: channel; a state's delays must be an i.i.d. spec "
                f"(geometric, deterministic, uniform, poisson, negbin, pmf or empirical)"
            )
        try:
            states.append(parse_channel(text))
        except ConfigError as exc:
            raise ConfigError(f"{where}: state {i} ({text!r}) is not a delay spec: {exc}") from exc
    return Markov(path=path, transition=np.array(rows, dtype=np.float64).reshape(len(rows), -1), states=tuple(states))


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
        pmf = self.pmf()
        return pmf.support[rng.choice(pmf.support.size, size=n, p=pmf.prob)]


def _is_mcap(path: Path) -> bool:
    if path.suffix.lower() == ".mcap" or path.is_dir():  # a directory: a rosbag2 bag's .mcap files
        return True
    try:
        with path.open("rb") as fh:
            return fh.read(len(MCAP_MAGIC)) == MCAP_MAGIC
    except OSError:
        return False  # read_delays says why


LogDelays = Callable[[Path, Mapping[str, str]], IntArray]
"""Reads the delays Y_k of an MCAP log (the log-reading layer's job, handed in by the commands): its
``/channel/departure`` transmission times, or with ``topic`` (and ``slot_ns``, ``stamp``) in the
parameters a foreign topic's delays Y_k = max(1, ceil((r_k − g_k)/slot_ns))."""

_LOG_KEYS = ("topic", "stamp")  # the channel keys that only an MCAP log's reader understands


def _topic_suffix(params: Mapping[str, str] | None) -> str:
    return "".join(f",{k}={params[k]}" for k in _LOG_KEYS if params and k in params)


def _delays_of(
    name: str, path: str, slot_ns: int | None, log_delays: LogDelays | None, params: Mapping[str, str] | None
) -> IntArray:
    """The delays of a delay file, or of an MCAP log through ``log_delays`` (``params``: topic=, stamp=)."""
    file, extra = Path(path), dict(params or {})
    if not _is_mcap(file):
        if extra:
            raise ConfigError(f"{name}: {sorted(extra)[0]}= applies to an MCAP log, and {path} is a delay file")
        return read_delays(file, slot_ns)
    if slot_ns is not None and "topic" not in extra:
        raise ConfigError(
            f"{name}: slot_ns applies to a delay file or a topic=; an MCAP log's transmission times are in slots"
        )
    if "stamp" in extra and "topic" not in extra:
        raise ConfigError(f"{name}: stamp= needs topic=, the topic whose stamps it names")
    if log_delays is None:
        raise ConfigError(f"{name}: {path} is an MCAP log, and reading its delays needs the log reader")
    if slot_ns is not None:
        extra["slot_ns"] = str(slot_ns)
    return log_delays(file, extra)


def trace(
    path: str,
    slot_ns: int | None = None,
    *,
    start: int = 0,
    end: int | None = None,
    log_delays: LogDelays | None = None,
    params: Mapping[str, str] | None = None,
) -> Trace:
    """``trace:path=FILE[,slot_ns=…][,start=…][,end=…]``: the delays of a delay file or of an MCAP log, in order.

    ``start`` and ``end`` keep delays ``start .. end - 1`` (counted from 0). An MCAP log's delays
    are read by ``log_delays`` (channels are mathematics and read no logs: the commands pass
    :func:`aoi_trace.recorders.log_delays.logged_transmissions`); ``params`` (``topic=``,
    ``stamp=``) name a foreign topic of the log, whose delays are taken in reception order.
    """
    delays = _delays_of("trace", path, slot_ns, log_delays, params)
    if delays.size == 0:
        raise ConfigError(f"trace: {path} holds no delays")
    part = _part(np.asarray(delays, dtype=np.int64), start, end, f"trace: {path}")
    ch = Trace(path=path, slot_ns=slot_ns, delays=part, start=start, end=end)
    if params:
        object.__setattr__(
            ch, "spec", ch.spec.replace(f"trace:path={path}", f"trace:path={path}{_topic_suffix(params)}", 1)
        )
    return ch


def _parse_kv(body: str, name: str) -> dict[str, str]:
    out: dict[str, str] = {}
    for part in body.split(","):
        if not part.strip():
            continue
        key, sep, value = part.partition("=")
        if not sep:
            raise ConfigError(f"{name}: expected key=value, got {part!r}")
        out[key.strip()] = value.strip()
    return out


def _num(kv: dict[str, str], key: str, name: str, kind: type = float) -> float:
    if key not in kv:
        raise ConfigError(f"{name}: missing {key}=…")
    try:
        if kind is int:
            value = float(kv[key])
            if not value.is_integer():
                raise ValueError
            return int(value)
        return float(kv[key])
    except ValueError as exc:
        raise ConfigError(
            f"{name}: {key} must be {'an integer' if kind is int else 'a number'}, got {kv[key]!r}"
        ) from exc


_KEYS = {
    "geometric": {"p"},
    "deterministic": {"y"},
    "uniform": {"low", "high"},
    "poisson": {"mean"},
    "negbin": {"r", "p"},
    "empirical": {"path", "slot_ns", "start", "end", *_LOG_KEYS},
    "trace": {"path", "slot_ns", "start", "end", *_LOG_KEYS},
    "markov": {"path"},
}


def parse_channel(text: str, *, log_delays: LogDelays | None = None) -> Channel:
    """Parse a CLI channel string such as ``geometric:p=0.1``, ``pmf:1=0.2,3=0.8`` or ``markov:path=F.toml``.

    ``log_delays`` reads the delays of a ``trace:`` over an MCAP log (see :func:`trace`).
    """
    name, _, body = text.strip().partition(":")
    name = name.strip().lower()
    if name == "iid":
        if not body.strip():
            raise ConfigError("iid: expected iid:SPEC, the i.i.d. channel of another channel's marginal, got nothing")
        return Iid(base=parse_channel(body, log_delays=log_delays))
    if name == "pmf":
        kv = _parse_kv(body, "pmf")
        try:
            values = tuple(int(k) for k in kv)
            weights = tuple(float(v) for v in kv.values())
        except ValueError as exc:
            raise ConfigError(f"pmf: expected integer=probability pairs, got {body!r}") from exc
        return Explicit(values=values, weights=weights)
    if name not in _KEYS:
        known = ", ".join(sorted([*_KEYS, "pmf", "iid"]))
        raise ConfigError(f"unknown channel {name!r} in {text!r} (known: {known})")
    kv = _parse_kv(body, name)
    unknown = set(kv) - _KEYS[name]
    if unknown:
        raise ConfigError(
            f"{name}: unknown parameter {sorted(unknown)[0]!r} (expected {', '.join(sorted(_KEYS[name]))})"
        )
    if name == "geometric":
        return Geometric(p=_num(kv, "p", name))
    if name == "deterministic":
        return Deterministic(y=int(_num(kv, "y", name, int)))
    if name == "uniform":
        return Uniform(low=int(_num(kv, "low", name, int)), high=int(_num(kv, "high", name, int)))
    if name == "poisson":
        return Poisson(mean_slots=_num(kv, "mean", name))
    if name == "negbin":
        return NegBin(r=_num(kv, "r", name), p=_num(kv, "p", name))
    if "path" not in kv:
        raise ConfigError(f"{name}: missing path=FILE")
    if name == "markov":
        return markov(kv["path"])
    slot_ns = int(_num(kv, "slot_ns", name, int)) if "slot_ns" in kv else None
    if slot_ns is not None and slot_ns <= 0:
        raise ConfigError(f"{name}: slot_ns must be > 0, got {slot_ns}")
    start = int(_num(kv, "start", name, int)) if "start" in kv else 0
    end = int(_num(kv, "end", name, int)) if "end" in kv else None
    params = {k: kv[k] for k in _LOG_KEYS if k in kv}
    if name == "trace":
        return trace(kv["path"], slot_ns, start=start, end=end, log_delays=log_delays, params=params)
    return empirical(kv["path"], slot_ns, start, end, log_delays=log_delays, params=params)
