"""Exact E[f(Δ)] and E[Δ] of a wait policy by the renewal formula (Theorem 1: docs/theory.md §The renewal formula).

``E[f(Δ)] = E[F(Y + G + Y') - F(Y)] / E[G + Y']`` with ``F(m) = Σ_{j<m} f(j)``, ``G = g(Y)`` and
``Y, Y'`` independent transmission times. Everything here works on whole tables; there is no loop
over (y, G) pairs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from aoi_trace.channels import Channel, Pmf
from aoi_trace.errors import ConfigError, TheoryError
from aoi_trace.model import System, excited_spectral_radius, f_table

IntArray = NDArray[np.int64]
FloatArray = NDArray[np.float64]


@dataclass(frozen=True, kw_only=True)
class Renewal:
    """The tables the renewal formula needs for one (system, channel, max wait).

    F grows like ``r^m`` with ``r = max(1, ρ²)`` (ρ the spectral radius of A on the subspace the
    noise excites), so the tables hold it divided by that growth: ``F(m) = r^m · F_scaled[m]`` and
    ``H(m) = r^m · H_scaled[m]``. An unstable A near the finiteness boundary then stays in double
    range; for ρ <= 1, ``r = 1`` and the tables are plain.

    Attributes
    ----------
    pmf : Pmf
        Transmission-time pmf, truncated for the growth rate r (see ``aoi_trace.channels``).
    max_wait : int
        M, the largest allowed wait in slots.
    growth : float
        r.
    F_scaled : (2N + M + 1,) float64
        ``F(m) / r^m`` with ``F(m) = Σ_{j<m} f(j)``, N the largest transmission time of the support.
    H_scaled : (N + M + 1,) float64
        ``H(m) / r^m`` with ``H(m) = E[F(m + Y')]``.
    weighted : (len(support),) float64
        ``p_y r^y`` on the support.
    finite : bool
        Whether E[f(Δ)] is finite (docs/theory.md §Finiteness); the tables are empty when it is not.
    """

    pmf: Pmf
    max_wait: int
    growth: float
    F_scaled: FloatArray
    H_scaled: FloatArray
    weighted: FloatArray
    finite: bool

    @property
    def max_y(self) -> int:
        return int(self.pmf.support[-1])

    def growth_powers(self) -> FloatArray:
        """``r^G`` for G = 0 .. M (``inf`` where it leaves double range: such a wait is never optimal)."""
        with np.errstate(over="ignore"):
            return self.growth ** np.arange(self.max_wait + 1, dtype=np.float64)


def renewal(system: System, channel: Channel, max_wait: int, *, weight: FloatArray | None = None) -> Renewal:
    """Prepare F and H for ``system`` over ``channel`` with waits in 0 .. ``max_wait``.

    E[f(Δ)] is finite iff ``E[F(Y + M + Y')]`` is, which for a growth rate ``r = ρ² > 1`` of f
    means ``E[r^Y] < ∞`` (for geometric(p): ``(1-p) ρ² < 1``). With ``weight = W`` the tables are
    those of ``f_W(Δ) = tr(W P_Δ)`` (:func:`aoi_trace.model.f_table`), the control cost's term.
    """
    if max_wait < 0:
        raise ConfigError(f"max_wait must be >= 0, got {max_wait}")
    rho = excited_spectral_radius(system.A, system.Sigma)
    r = max(1.0, rho * rho)
    if not channel.moment_finite(r):
        empty = np.empty(0)
        return Renewal(
            pmf=channel.pmf(), max_wait=max_wait, growth=r, F_scaled=empty, H_scaled=empty, weighted=empty, finite=False
        )
    # r^M may leave double range (a strongly unstable A over a bounded channel): the tables stay
    # scaled, and only a policy that really waits that long has an E[f(Δ)] beyond it (ef_delta).
    pmf = channel.pmf(growth=r)
    n = int(pmf.support[-1])
    f_scaled = f_table(system.A, system.Sigma, 2 * n + max_wait, scale=r, weight=weight)  # f_W with a weight
    # F(m+1) = F(m) + f(m), divided by r^(m+1): F_s[m+1] = (F_s[m] + f_s[m]) / r
    F_scaled = _scaled_cumsum(f_scaled, r)
    with np.errstate(over="ignore"):
        weighted = pmf.weighted(r)
    if not np.all(np.isfinite(weighted)):
        raise TheoryError(f"E[f(Δ)] is beyond double precision: E[ρ^(2Y)] overflows ({channel.spec}, ρ² = {r:.6g})")
    # H_s[m] = Σ_j p_j r^j F_s[m + j] for m = 0 .. N + M: one correlation, not a loop over m
    with np.errstate(over="ignore", invalid="ignore"):
        H_scaled = _correlate_valid(F_scaled, pmf.dense(weighted))
    if not np.all(np.isfinite(H_scaled)):
        raise TheoryError(f"E[f(Δ)] overflows double precision ({channel.spec}, ρ² = {r:.6g})")
    return Renewal(
        pmf=pmf, max_wait=max_wait, growth=r, F_scaled=F_scaled, H_scaled=H_scaled, weighted=weighted, finite=True
    )


#: Multiply-adds up to which H is a direct correlation; past it (long supports near the
#: finiteness boundary, where the direct sum takes minutes) an FFT one, O(n log n). Both are
#: accurate to about 1e-12 relative on these positive tables (tests/test_robustness.py).
_DIRECT_CORRELATION_MAX = 1 << 28  # about 0.2 s here; scipy.signal alone costs 0.8 s to import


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


def ef_delta(terms: Renewal, waits: IntArray) -> float:
    """E[f(Δ)] of the wait table ``waits`` (inf when infinite): Theorem 1, renewal form.

    ``p_y (H(y+g) - F(y)) = p_y r^y (r^g H_s[y+g] - F_s[y])`` keeps every factor in range.
    """
    if not terms.finite:
        return float("inf")
    y = terms.pmf.support
    g = wait_at(waits, y)
    with np.errstate(over="ignore", invalid="ignore"):
        numerator = float(terms.weighted @ (terms.growth_powers()[g] * terms.H_scaled[y + g] - terms.F_scaled[y]))
        if not math.isfinite(numerator):
            # r^g alone left double range: multiply the factors as logarithms (p_y r^y may be tiny)
            with np.errstate(divide="ignore"):
                log_h = np.log(terms.weighted) + g * math.log(terms.growth) + np.log(terms.H_scaled[y + g])
            numerator = float(np.sum(np.exp(log_h) - terms.weighted * terms.F_scaled[y]))
    value = numerator / (float(terms.pmf.prob @ g) + terms.pmf.mean)
    if not math.isfinite(value):
        raise TheoryError(
            f"E[f(Δ)] is finite but beyond double precision for this policy (waits up to {int(g.max())} slots "
            f"at ρ² = {terms.growth:.6g}); a policy with shorter waits, or a smaller --max-wait, has a finite value"
        )
    return value


def e_delta(pmf: Pmf, waits: IntArray) -> float:
    """E[Δ] of the wait table: ``E[(Y+G)²] / (2 E[Y+G]) + E[Y] - 1/2`` (f(j) = j in Theorem 1)."""
    g = wait_at(waits, pmf.support).astype(np.float64)
    s = pmf.support + g
    return float(pmf.prob @ s**2) / (2.0 * float(pmf.prob @ s)) + pmf.mean - 0.5


def check_waits(waits: IntArray, max_wait: int) -> IntArray:
    """Validate a wait table: integers in 0 .. max_wait."""
    waits = np.asarray(waits, dtype=np.int64)
    if waits.ndim != 1 or waits.size == 0:
        raise ConfigError("a wait table must be a non-empty list of waits")
    if np.any(waits < 0) or np.any(waits > max_wait):
        raise ConfigError(f"every wait must lie in 0 .. max_wait = {max_wait}")
    return waits
