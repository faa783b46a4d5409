"""Model → channels: the laws a channel gives the theory (Pmf, the pair law) and the Channel base.

Every channel (:mod:`aoi_trace.channels` parses them) gives the pmf of one transmission time
Y ∈ {1, 2, ...} (slots) on a (possibly truncated) support, its pair law, and a numpy-Generator
sampler. Pure functions and frozen dataclasses, no I/O.

Truncation of unbounded supports (geometric, poisson, negbin, :mod:`aoi_trace.iid`): the support
is cut at the first N whose *weighted* tail ``Σ_{y>N} p_y r^y`` is at most ``tol · E[r^Y]``
(``tol`` = TAIL_TOL = 1e-15 by default), where ``r ≥ 1`` is the growth rate of F in the quantity
being computed (``r = max(1, ρ²)`` for E[f(Δ)], docs/theory.md §Finiteness). The neglected part
of every expectation the theory takes is then at most that fraction of its value, so ``E[Δ]`` and
``E[f(Δ)]`` carry a relative truncation error below about ``1e-15 × (M + 2)``, far under what a
simulation resolves. The pmf is renormalised on the cut support.

Delays with memory (docs/theory.md §Delays with memory: the pair law). Every channel also gives its
*pair law*, the stationary joint law of consecutive transmission times (Y_{k-1}, Y_k), which is
what Theorem 1 and the optimum need: the product of the pmf with itself for an i.i.d. channel, the
empirical law of the cyclic pairs for a ``trace`` (:mod:`aoi_trace.traces`), and
``Σ π_s p_s(y) T[s,s'] p_{s'}(y')`` for a ``markov`` channel (:mod:`aoi_trace.markov`). ``pmf`` is
always the marginal, the law of one Y_k.

Channels with memory (a trace's position, a Markov chain's state) keep it per random stream,
looked up by the generator's state (:func:`stream_key`, :func:`remember`), so that the channel
stays an immutable value and a seeded run stays reproducible.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from aoi_trace.arrays import FloatArray, IntArray
from aoi_trace.errors import ConfigError

TAIL_TOL = 1e-15
MAX_SUPPORT = 200_000  # beyond this a truncated support is too long for exact evaluation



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

    def sample(self, rng: np.random.Generator, n: int) -> IntArray:
        """Draw n i.i.d. values of this law (int64)."""
        return self.support[rng.choice(self.support.size, size=n, p=self.prob)]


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


def nearest_rows(support: IntArray, first_row: int = 1) -> IntArray:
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


def finite_pmf(support: IntArray, log_prob: FloatArray) -> Pmf:
    """A Pmf from log-probabilities on a (cut) support, renormalised to sum to 1."""
    keep = np.isfinite(log_prob)
    top = float(np.max(log_prob[keep]))
    log_prob = log_prob[keep] - (top + math.log(float(np.sum(np.exp(log_prob[keep] - top)))))
    return Pmf(support=support[keep].astype(np.int64), prob=np.exp(log_prob), log_prob=log_prob)


def check_longest(longest: int, what: str, hint: str = "") -> None:
    """A bounded support must fit the tables the theory and the policies build (MAX_SUPPORT slots)."""
    if longest > MAX_SUPPORT:
        raise ConfigError(
            f"{what}: a transmission time of {longest:,} slots is longer than the longest this toolkit "
            f"evaluates exactly ({MAX_SUPPORT:,} slots){hint}"
        )


STREAMS_KEPT = 1024  # a channel with memory remembers the state of this many random streams


def stream_key(rng: np.random.Generator) -> object:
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


def remember(memory: dict[object, int], rng: np.random.Generator, value: int) -> None:
    """Keep ``value`` for the state the stream ``rng`` has reached, forgetting the oldest of STREAMS_KEPT."""
    if len(memory) >= STREAMS_KEPT:
        memory.pop(next(iter(memory)))
    memory[stream_key(rng)] = value
