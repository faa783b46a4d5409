"""Model/theory: exact E[f(Δ)] and E[Δ] of a wait policy (Theorem 1, docs/theory.md §The renewal formula).

``E[f(Δ)] = E[F(Y + G + Y') - F(Y)] / E[G + Y']`` with ``F(m) = Σ_{j<m} f(j)`` and ``G = g(Y)``,
the expectations taken under the *pair law* of consecutive transmission times (Y, Y') =
(Y_{k-1}, Y_k): cycle k's reward and length depend on that pair only, so the formula holds for any
stationary ergodic delay sequence that does not depend on the policy (docs/theory.md §Delays with
memory: the pair law). For i.i.d. delays the pair law is the product of the pmf with itself and
the formula is the paper's. Everything here works on whole tables; there is no loop over (y, G)
pairs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from aoi_trace.arrays import FloatArray, IntArray
from aoi_trace.channels import Channel, PairLaw, Pmf
from aoi_trace.errors import ConfigError, TheoryError
from aoi_trace.model import System, excited_spectral_radius, f_table


@dataclass(frozen=True, kw_only=True)
class Renewal:
    """The tables the renewal formula needs for one (f, pair law, max wait).

    F grows like ``r^m`` with ``r = max(1, ρ²)`` (ρ the spectral radius of A on the subspace the
    noise excites), so the tables hold it divided by that growth: ``F(m) = r^m · F_scaled[m]``.
    An unstable A near the finiteness boundary then stays in double range; for ρ <= 1, ``r = 1``
    and the tables are plain.

    The conditional expectation ``H(y, m) = E[F(m + Y_k) | Y_{k-1} = y]`` is, divided by ``r^m``,
    ``Σ_e weight[e] · tables[base[e] + m]`` over the entries e of y's law row (the components of
    :class:`~aoi_trace.channels.PairLaw`): a component with several points has its own table
    ``Σ_{y'} q(y') r^{y'} F_s[m + y']`` (one correlation), and a one-point component at v is
    ``F_s`` shifted by v (its factor ``r^v`` in the weight). For an i.i.d. channel H does not
    depend on y: one entry, the paper's ``H(m) = E[F(m + Y')]``.

    Attributes
    ----------
    law : PairLaw
        The pair law, truncated for the growth rate r (see ``aoi_trace.laws``).
    max_wait : int
        M, the largest allowed wait in slots.
    growth : float
        r.
    F_scaled : (2N + M + 1,) float64
        ``F(m) / r^m``, N the largest transmission time of the law.
    tables : (T,) float64
        ``F_scaled`` followed by the components' H tables, each of N + M + 1 values.
    base : (E,) int64
        Where entry e's table starts in ``tables`` (one per entry of ``law``).
    entry_weight : (E,) float64
        The entry's weight in its row, times ``r^v`` for a one-point component at v.
    weighted : (len(support),) float64
        ``p_y r^y`` on the marginal's support.
    finite : bool
        Whether E[f(Δ)] is finite (docs/theory.md §Finiteness); the tables are empty when it is not.
    """

    law: PairLaw
    max_wait: int
    growth: float
    F_scaled: FloatArray
    tables: FloatArray
    base: IntArray
    entry_weight: FloatArray
    weighted: FloatArray
    finite: bool

    @property
    def pmf(self) -> Pmf:
        """The marginal pmf, the law of one transmission time."""
        return self.law.marginal

    @property
    def max_y(self) -> int:
        return self.law.max_y

    @property
    def H_scaled(self) -> FloatArray:
        """``E[F(m + Y)] / r^m`` for m = 0 .. N + M, Y from the marginal (row 0; the i.i.d. H)."""
        lo, hi = int(self.law.row_start[0]), int(self.law.row_start[1])
        size = self.max_y + self.max_wait + 1
        window = sliding_window_view(self.tables, size)[self.base[lo:hi]]
        return np.asarray(self.entry_weight[lo:hi] @ window, dtype=np.float64)

    def growth_powers(self) -> FloatArray:
        """``r^G`` for G = 0 .. M (``inf`` where it leaves double range: such a wait is never optimal)."""
        with np.errstate(over="ignore"):
            return self.growth ** np.arange(self.max_wait + 1, dtype=np.float64)

    def entries_of(self, y: IntArray) -> tuple[IntArray, IntArray, FloatArray]:
        """The entries of the law rows of previous times ``y``: (which y, table index at m = y, weight).

        ``H(y_i, y_i + G) / r^(y_i + G) = Σ weight · tables[index + G]`` over the entries of ``y_i``.
        The first array is sorted, every y has at least one entry.
        """
        rows = self.law.row_of[np.minimum(y, self.law.row_of.size - 1)]
        first = self.law.row_start[rows]
        count = self.law.row_start[rows + 1] - first
        owner = np.repeat(np.arange(y.size, dtype=np.int64), count)
        offset = np.arange(owner.size, dtype=np.int64) - np.repeat(np.cumsum(count) - count, count)
        entry = np.repeat(first, count) + offset
        return owner, self.base[entry] + y[owner], self.entry_weight[entry]

    def entry_counts(self) -> IntArray:
        """The number of entries of each previous time y = 0 .. N (the optimum's work per row)."""
        rows = self.law.row_of
        return np.asarray(self.law.row_start[rows + 1] - self.law.row_start[rows], dtype=np.int64)

    def conditional_window(self, lo: int, hi: int) -> FloatArray:
        """``H(y, y + G) / r^(y + G)`` for y = lo .. hi - 1 and G = 0 .. M, shape (hi - lo, M + 1).

        For an i.i.d. channel, a view of the one H table (no copy).
        """
        width = self.max_wait + 1
        windows = sliding_window_view(self.tables, width)
        if self.law.is_product and self.entry_weight[0] == 1.0:
            return windows[self.base[0] + lo : self.base[0] + hi]
        owner, index, weight = self.entries_of(np.arange(lo, hi, dtype=np.int64))
        starts = np.flatnonzero(np.concatenate(([True], owner[1:] != owner[:-1])))
        return np.add.reduceat(windows[index] * weight[:, None], starts, axis=0)


def renewal(system: System, channel: Channel, max_wait: int, *, weight: FloatArray | None = None) -> Renewal:
    """Prepare F and the conditional H for ``system`` over ``channel`` with waits in 0 .. ``max_wait``.

    E[f(Δ)] is finite iff the pair-law expectation of ``F(Y_{k-1} + M + Y_k)`` is, which for a
    growth rate ``r = ρ² > 1`` of f means ``Σ P(y, y') r^(y + y') < ∞``: ``E[r^Y] < ∞`` for i.i.d.
    delays (for geometric(p): ``(1-p) ρ² < 1``), every state's ``E_s[r^Y] < ∞`` for an irreducible
    Markov channel, and always for a trace (docs/theory.md §Finiteness). With ``weight = W`` the
    tables are those of ``f_W(Δ) = tr(W P_Δ)`` (:func:`aoi_trace.model.f_table`), the control
    cost's term; :func:`renewal_terms` takes any f table.
    """
    if max_wait < 0:
        raise ConfigError(f"max_wait must be >= 0, got {max_wait}")
    rho = excited_spectral_radius(system.A, system.Sigma)
    r = max(1.0, rho * rho)
    if not channel.moment_finite(r):
        return infinite_terms(channel.pair_law(), max_wait=max_wait, growth=r)
    # r^M may leave double range (a strongly unstable A over a bounded channel): the tables stay
    # scaled, and only a policy that really waits that long has an E[f(Δ)] beyond it (ef_delta).
    law = channel.pair_law(growth=r)
    f_scaled = f_table(system.A, system.Sigma, 2 * law.max_y + max_wait, scale=r, weight=weight)  # f_W with a weight
    return renewal_terms(law, f_scaled, growth=r, max_wait=max_wait, what=channel.spec)


def infinite_terms(law: PairLaw, *, max_wait: int, growth: float) -> Renewal:
    """The Renewal of a configuration whose E[f(Δ)] is infinite for every policy (empty tables)."""
    empty, none = np.empty(0), np.empty(0, dtype=np.int64)
    return Renewal(
        law=law,
        max_wait=max_wait,
        growth=growth,
        F_scaled=empty,
        tables=empty,
        base=none,
        entry_weight=empty,
        weighted=empty,
        finite=False,
    )


def renewal_terms(law: PairLaw, f_scaled: FloatArray, *, growth: float, max_wait: int, what: str = "") -> Renewal:
    """The renewal tables of any f over a pair law: the general form of :func:`renewal`.

    Parameters
    ----------
    law : PairLaw
        The pair law of the delays, truncated for ``growth``.
    f_scaled : (2N + M + 1,) float64
        ``f(Δ) / growth^Δ`` for Δ = 0 .. 2N + M (N = ``law.max_y``), e.g. from
        :func:`aoi_trace.model.f_table` with ``scale=growth``.
    growth : float
        r >= 1, the growth rate f is divided by.
    max_wait : int
        M.
    what : str
        Names the channel in an overflow error.
    """
    n, r = law.max_y, growth
    if f_scaled.size < 2 * n + max_wait + 1:
        raise ConfigError(f"the f table must cover Δ = 0 .. {2 * n + max_wait}, it has {f_scaled.size} values")
    f_scaled = f_scaled[: 2 * n + max_wait + 1]
    # F(m+1) = F(m) + f(m), divided by r^(m+1): F_s[m+1] = (F_s[m] + f_s[m]) / r
    F_scaled = _scaled_cumsum(f_scaled, r)
    with np.errstate(over="ignore"):
        weighted = law.marginal.weighted(r)
    if not np.all(np.isfinite(weighted)):
        raise TheoryError(f"E[f(Δ)] is beyond double precision: E[ρ^(2Y)] overflows ({what}, ρ² = {r:.6g})")
    # one table per component with several points: H_c,s[m] = Σ_j q_c(j) r^j F_s[m + j], m = 0 .. N + M
    # (one correlation, not a loop over m); a one-point component at v is F_s shifted by v
    parts, start = [F_scaled], F_scaled.size
    table_of = np.empty(len(law.components), dtype=np.int64)
    factor = np.ones(len(law.components))
    for c, pmf in enumerate(law.components):
        with np.errstate(over="ignore"):
            q_weighted = pmf.weighted(r)
        if pmf.support.size == 1:
            table_of[c], factor[c] = int(pmf.support[0]), float(q_weighted[0])
            continue
        with np.errstate(over="ignore", invalid="ignore"):
            table = _correlate_valid(F_scaled, pmf.dense(q_weighted))[: n + max_wait + 1]
        table_of[c] = start
        parts.append(table)
        start += table.size
    tables = np.concatenate(parts)
    entry_weight = law.weight * factor[law.comp]
    if not (np.all(np.isfinite(tables)) and np.all(np.isfinite(entry_weight))):
        raise TheoryError(f"E[f(Δ)] overflows double precision ({what}, ρ² = {r:.6g})")
    return Renewal(
        law=law,
        max_wait=max_wait,
        growth=r,
        F_scaled=F_scaled,
        tables=tables,
        base=table_of[law.comp],
        entry_weight=entry_weight,
        weighted=weighted,
        finite=True,
    )


#: Multiply-adds up to which H is a direct correlation; past it (long supports near the
#: finiteness boundary, where the direct sum takes minutes) an FFT one, O(n log n). Both are
#: accurate to about 1e-12 relative on these positive tables (tests/core/test_theory.py).
_DIRECT_CORRELATION_MAX = 1 << 28  # less than importing scipy.signal costs (docs/performance.md)


def _correlate_valid(a: FloatArray, v: FloatArray) -> FloatArray:
    """``out[m] = Σ_j a[m + j] v[j]`` for m = 0 .. len(a) - len(v) (``np.correlate``'s "valid" mode)."""
    if a.size * v.size <= _DIRECT_CORRELATION_MAX:
        return np.correlate(a, v, mode="valid")
    from scipy.signal import fftconvolve  # imported here: scipy costs time at start-up

    return np.asarray(fftconvolve(a, v[::-1], mode="valid"), dtype=np.float64)


def _scaled_cumsum(f_scaled: FloatArray, r: float) -> FloatArray:
    """``F_s[0] = 0``, ``F_s[m+1] = (F_s[m] + f_s[m]) / r``: F(m) = Σ_{j<m} f(j), divided by r^m."""
    if r == 1.0:
        return np.concatenate(([0.0], np.cumsum(f_scaled[:-1])))
    out = [0.0]
    inv, acc = 1.0 / r, 0.0
    for value in f_scaled[:-1].tolist():  # a growing sum must be rescaled term by term
        acc = (acc + value) * inv
        out.append(acc)
    return np.asarray(out)


def wait_at(waits: IntArray, y: IntArray) -> IntArray:
    """g(y) from a wait table indexed by y = 0, 1, ...; beyond the table, its last entry."""
    return waits[np.minimum(y, waits.size - 1)]


def conditional_h(terms: Renewal, y: IntArray, g: IntArray) -> FloatArray:
    """``H(y, y + g) / r^(y + g)``, ``H(y, m) = E[F(m + Y_k) | Y_{k-1} = y]``, for arrays y and g."""
    owner, index, weight = terms.entries_of(y)
    return np.bincount(owner, weights=weight * terms.tables[index + g[owner]], minlength=y.size).astype(np.float64)


def ef_delta(terms: Renewal, waits: IntArray) -> float:
    """E[f(Δ)] of the wait table ``waits`` (inf when infinite): Theorem 1, renewal form, under the pair law.

    ``Σ_y p_y (H(y, y+g) - F(y)) / (E[g(Y)] + E[Y])``, with ``p_y (H(y, y+g) - F(y)) =
    p_y r^y (r^g H_s(y, y+g) - F_s[y])`` to keep every factor in range.
    """
    if not terms.finite:
        return float("inf")
    y = terms.pmf.support
    g = wait_at(waits, y)
    h = conditional_h(terms, y, g)
    with np.errstate(over="ignore", invalid="ignore"):
        numerator = float(terms.weighted @ (terms.growth_powers()[g] * h - terms.F_scaled[y]))
        if not math.isfinite(numerator):
            # r^g alone left double range: multiply the factors as logarithms (p_y r^y may be tiny)
            with np.errstate(divide="ignore"):
                log_h = np.log(terms.weighted) + g * math.log(terms.growth) + np.log(h)
            numerator = float(np.sum(np.exp(log_h) - terms.weighted * terms.F_scaled[y]))
    value = numerator / (float(terms.pmf.prob @ g) + terms.pmf.mean)
    if not math.isfinite(value):
        raise TheoryError(
            f"E[f(Δ)] is finite but beyond double precision for this policy (waits up to {int(g.max())} slots "
            f"at ρ² = {terms.growth:.6g}); a policy with shorter waits, or a smaller --max-wait, has a finite value"
        )
    return value


def e_delta(law: PairLaw | Pmf, waits: IntArray) -> float:
    """E[Δ] of the wait table (f(j) = j in Theorem 1), under a pair law or for i.i.d. times of a pmf.

    i.i.d.: ``E[(Y+G)²] / (2 E[Y+G]) + E[Y] - 1/2``. Under a pair law, with ``s = y + g(y)`` and
    ``F(m) = m(m-1)/2``: ``E[F(s + Y') - F(Y)] / E[G + Y']``, whose numerator is
    ``E[s² - s - Y² + Y + (2s - 1) E[Y' | Y] + E[Y'² | Y]] / 2``.
    """
    if isinstance(law, Pmf) or law.is_product:
        pmf = law if isinstance(law, Pmf) else law.marginal
        g = wait_at(waits, pmf.support).astype(np.float64)
        s = pmf.support + g
        return float(pmf.prob @ s**2) / (2.0 * float(pmf.prob @ s)) + pmf.mean - 0.5
    pmf = law.marginal
    y = pmf.support.astype(np.float64)
    g = wait_at(waits, pmf.support).astype(np.float64)
    s = y + g
    row_m1, row_m2 = law.row_moments()
    rows = law.row_of[pmf.support]
    m1, m2 = row_m1[rows], row_m2[rows]
    numerator = float(pmf.prob @ (s * s - s - y * y + y + (2.0 * s - 1.0) * m1 + m2)) / 2.0
    return numerator / (float(pmf.prob @ g) + pmf.mean)
