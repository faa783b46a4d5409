"""Analyze: streaming metrics over blocks of slots, what ``aoi-trace analyze`` computes from a log.

Everything is recomputed from the blocks (from a log, never from the simulator's memory):
the time-average squared error, the empirical E[f(Δ)] and E[Δ], the renewal estimate from the
departures alone, the consistency checks, and, with the LQR weights Q and R, the control cost
``XᵀQX + UᵀRU`` next to its decomposition ``tr(PΣ) + f_W(Δ)`` (docs/theory.md §The control cost).
Memory is O(block).

Confidence intervals: batch means. The per-slot series are strongly correlated (Δ is a
saw-tooth), so their slots are grouped into contiguous batches and the batch averages are
treated as independent: ``mean ± t_{0.975, k-1} · sd(batches) / √k``. The batch rule: batches
start one slot long and double in length (adjacent batches merged) whenever there would be
``2 · MIN_BATCHES`` full ones, so a run of n slots ends with k ∈ [MIN_BATCHES, 2·MIN_BATCHES)
equal batches of at least n / (2·MIN_BATCHES) slots (a partial last batch is left out of the
interval, not of the mean). The intervals are valid when a batch is much longer than an AoI cycle:
on a short log :class:`LogMetrics` merges batches (down to 8) until each spans 50 departures, and
warns when even then a batch spans fewer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from aoi_trace.arrays import FloatArray
from aoi_trace.block import Block
from aoi_trace.errors import AoiTraceError
from aoi_trace.model import FTable, LqCost, System, same_gain

MIN_BATCHES = 32
MIN_FINAL_BATCHES = 8
DEPARTURES_PER_BATCH = 50


#: The standard normal distribution's 97.5 % point Φ⁻¹(0.975) = 1.95996 39845 40054 23…, the t quantile's limit.
Z_975 = 1.959963984540054
#: Beyond this many degrees of freedom, the Cornish–Fisher series in 1/ν is exact to rounding.
_T_SERIES_DOF = 1_000


def _t_within(t: float, dof: int) -> tuple[float, float]:
    """P(|T| ≤ t) for Student's t with an integer ``dof`` ≥ 1, and its derivative in t.

    Abramowitz & Stegun 26.7.3–4: with θ = atan(t / √ν), a finite sum of positive terms in
    cos²θ, (ν − 1) / 2 or ν / 2 of them.
    """
    theta = math.atan(t / math.sqrt(dof))
    sin, cos2 = math.sin(theta), math.cos(theta) ** 2
    if dof % 2:  # (2/π)(θ + sin θ (cos θ + (2/3) cos³θ + … + (2·4⋯(ν−3))/(3·5⋯(ν−2)) cos^(ν−2) θ))
        term = math.cos(theta)
        total = term if dof > 1 else 0.0
        for k in range(1, (dof - 1) // 2):
            term *= cos2 * (2 * k) / (2 * k + 1)
            total += term
        within = 2.0 / math.pi * (theta + sin * total)
    else:  # sin θ (1 + (1/2) cos²θ + … + (1·3⋯(ν−3))/(2·4⋯(ν−2)) cos^(ν−2) θ)
        term = total = 1.0
        for k in range(1, dof // 2):
            term *= cos2 * (2 * k - 1) / (2 * k)
            total += term
        within = sin * total
    log_density = (
        math.lgamma((dof + 1) / 2) - math.lgamma(dof / 2) - 0.5 * math.log(dof * math.pi)
        - (dof + 1) / 2 * math.log1p(t * t / dof)
    )  # fmt: skip
    return within, 2.0 * math.exp(log_density)


def t_quantile_975(dof: int) -> float:
    """The 97.5 % quantile of Student's t with ``dof`` ≥ 1 degrees of freedom (an integer).

    Solved by Newton's method on the finite series of :func:`_t_within`, from the Cornish–Fisher
    expansion (Abramowitz & Stegun 26.7.5), which alone is used past :data:`_T_SERIES_DOF`. It
    agrees with scipy's ``stdtrit(dof, 0.975)`` to 1e-14 relative for the batch counts of an
    interval (dof < 130) and to 1e-13 beyond, without scipy.special's import (a fifth of a second
    of every analyze).
    """
    if dof < 1:
        raise ValueError(f"Student's t needs at least one degree of freedom, got {dof}")
    x, nu = Z_975, float(dof)
    t = x + sum(
        g / nu**k
        for k, g in enumerate(
            (
                (x**3 + x) / 4,
                (5 * x**5 + 16 * x**3 + 3 * x) / 96,
                (3 * x**7 + 19 * x**5 + 17 * x**3 - 15 * x) / 384,
                (79 * x**9 + 776 * x**7 + 1482 * x**5 - 1920 * x**3 - 945 * x) / 92160,
            ),
            start=1,
        )
    )
    if dof > _T_SERIES_DOF:
        return t
    if dof <= 2:  # closed forms: the Cauchy quantile, and ν = 2's
        return math.tan(0.475 * math.pi) if dof == 1 else 0.95 * math.sqrt(2.0 / (1.0 - 0.95**2))
    for _ in range(50):
        within, slope = _t_within(t, dof)
        step = (within - 0.95) / slope
        t -= step
        if abs(step) <= 1e-15 * t:
            break
    return t


@dataclass(frozen=True, kw_only=True)
class Estimate:
    """A mean with its 95 % batch-means confidence interval."""

    mean: float
    ci95_low: float
    ci95_high: float
    batches: int
    batch_slots: int

    def to_json(self) -> dict[str, float | None]:
        return {"mean": _num(self.mean), "ci95_low": _num(self.ci95_low), "ci95_high": _num(self.ci95_high)}

    def covers(self, value: float) -> bool:
        return self.ci95_low <= value <= self.ci95_high


def _num(x: float) -> float | None:
    return x if math.isfinite(x) else None


class BatchMeans:
    """Batch means of k per-slot series at once, with the doubling batch rule of the module docstring."""

    def __init__(self, columns: int, min_batches: int = MIN_BATCHES) -> None:
        self.k, self.min_batches = columns, min_batches
        self.batch = 1  # slots per batch
        self.full: list[FloatArray] = []  # sums of the full batches, each (k,)
        self.partial = np.zeros(columns)
        self.fill = 0  # slots in the partial batch
        self.total = np.zeros(columns)
        self.n = 0

    def add(self, values: FloatArray) -> None:
        """Append per-slot values, shape (n, k)."""
        self.add_rows(np.ascontiguousarray(np.asarray(values, dtype=np.float64).T))

    def add_rows(self, rows: FloatArray) -> None:
        """Append per-slot values given as one row per series, shape (k, n).

        The layout analyze builds: every sum runs along a contiguous row (summing the columns of
        an (n, k) array strides across it, several times slower; docs/performance.md).
        """
        n = rows.shape[1]
        self.total += rows.sum(axis=1)
        self.n += n
        pos = 0
        while pos < n:
            take = min(self.batch - self.fill, n - pos)
            if self.fill == 0 and take == self.batch:
                # whole batches at once: as many as fit before the next doubling
                room = 2 * self.min_batches - len(self.full)
                count = min((n - pos) // self.batch, room)
                sums = rows[:, pos : pos + count * self.batch].reshape(self.k, count, self.batch).sum(axis=2)
                self.full.extend(sums.T)
                pos += count * self.batch
            else:
                self.partial += rows[:, pos : pos + take].sum(axis=1)
                self.fill += take
                pos += take
                if self.fill == self.batch:
                    self.full.append(self.partial)
                    self.partial, self.fill = np.zeros(self.k), 0
            if len(self.full) >= 2 * self.min_batches:
                self._double()

    def _double(self) -> None:
        sums = np.asarray(self.full)
        self.full = list(sums[0::2] + sums[1::2])
        # the partial batch's slots now count toward a batch twice as long
        self.batch *= 2

    def estimates(self, merges: int = 0) -> list[Estimate]:
        """One Estimate per column; the interval is NaN while there are fewer than 2 full batches.

        ``merges`` times, adjacent batches are merged first (an odd last batch is then left out).
        """
        mean = self.total / self.n if self.n else np.full(self.k, np.nan)
        sums, batch = np.asarray(self.full).reshape(-1, self.k), self.batch
        for _ in range(merges):
            even = sums.shape[0] // 2 * 2
            sums, batch = sums[0:even:2] + sums[1:even:2], batch * 2
        k = sums.shape[0]
        if k < 2:
            return [
                Estimate(mean=float(m), ci95_low=math.nan, ci95_high=math.nan, batches=k, batch_slots=batch)
                for m in mean
            ]
        half = t_quantile_975(k - 1) * (sums / batch).std(axis=0, ddof=1) / math.sqrt(k)
        return [
            Estimate(mean=float(m), ci95_low=float(m - h), ci95_high=float(m + h), batches=k, batch_slots=batch)
            for m, h in zip(mean, half, strict=True)
        ]


@dataclass(frozen=True, kw_only=True)
class LoggedWeights:
    """The control cost's inputs from a logged configuration (docs/theory.md §The control cost).

    Attributes
    ----------
    Q, R : (d, d) and (q, q) arrays or None
        The logged LQR weights; None when the log has none (no cost is averaged).
    lq : LqCost or None
        P, W and tr(PΣ), when the logged K is the LQR gain of the logged (Q, R); None otherwise
        (the cost has no closed form through the AoI).
    system : System or None
        The logged system rebuilt from (Q, R), with ``lq``.
    note : str or None
        Why there is no cost, or no cost theory.
    """

    Q: FloatArray | None = None
    R: FloatArray | None = None
    lq: LqCost | None = None
    system: System | None = None
    note: str | None = None


def logged_weights(config: dict[str, Any] | None) -> LoggedWeights:
    """Q, R and, when the logged K is their LQR gain, P and W, from a log's (checked) configuration."""
    cfg = config or {}
    if "Q" not in cfg or "R" not in cfg:
        return LoggedWeights(
            note="the log's configuration holds no LQR weights Q and R (K was given, or another tool wrote the "
            "log): no control cost"
        )
    Q, R = np.atleast_2d(np.asarray(cfg["Q"], dtype=float)), np.atleast_2d(np.asarray(cfg["R"], dtype=float))
    if any(key not in cfg for key in ("A", "B", "Sigma", "K")):
        return LoggedWeights(
            Q=Q, R=R, note="the log's configuration lacks A, B, Sigma or K: no theory of the control cost"
        )
    try:
        system = System.build(A=cfg["A"], B=cfg["B"], sigma=cfg["Sigma"], Q=Q, R=R)
    except AoiTraceError as exc:
        return LoggedWeights(Q=Q, R=R, note=f"the LQR gain of the logged Q and R cannot be computed: {exc}")
    if not same_gain(np.atleast_2d(np.asarray(cfg["K"], dtype=float)), system.K):
        return LoggedWeights(
            Q=Q,
            R=R,
            note="the logged K is not the LQR gain of the logged Q and R: the cost is averaged from the log but has "
            "no closed form through the AoI (docs/theory.md §The control cost)",
        )
    return LoggedWeights(Q=Q, R=R, lq=system.lq_cost(), system=system)


@dataclass
class LogMetrics:
    """Accumulate the metrics of one log block by block (docs/theory.md §The renewal formula, §Confidence intervals).

    Parameters
    ----------
    A, Sigma : (d, d) arrays
        From the log's configuration; f(Δ) is built from them.
    Q, R : (d, d) and (q, q) arrays, optional
        The LQR weights of the log: with both, the per-slot cost ``XᵀQX + UᵀRU`` is averaged.
    lq : LqCost, optional
        P, W and tr(PΣ) when K is the LQR gain of (Q, R): the decomposition ``tr(PΣ) + f_W(Δ)`` is
        averaged next to the cost (the analogue of E[f(Δ)] next to the error).
    """

    A: FloatArray
    Sigma: FloatArray
    Q: FloatArray | None = None
    R: FloatArray | None = None
    lq: LqCost | None = None
    f: FTable = field(init=False)
    series: BatchMeans = field(init=False)
    f_w: FTable | None = field(init=False, default=None)
    cost_series: BatchMeans | None = field(init=False, default=None)
    slots: int = 0
    packets: int = 0
    aoi_mismatches: int = 0
    first_mismatch: int | None = None
    renewal_sum: float = 0.0
    renewal_slots: int = 0
    first_slot: int | None = None
    _last_generated: int = 0  # S of the newest departure so far (the estimator knows X[0]: T = 0)
    _last_departure: int = 0  # D_{k-1}
    _last_transmission: int = 0  # Y_{k-1}

    def __post_init__(self) -> None:
        self.f = FTable(self.A, self.Sigma)
        # columns: ||x - x̂||², f(Δ), Δ, ||x - x̂||² - f(Δ)
        self.series = BatchMeans(4)
        if self.Q is not None and self.R is not None:
            # columns: xᵀQx + uᵀRu, tr(PΣ) + f_W(Δ), their difference (the last two NaN without lq);
            # the same slots as ``series``, so the same batches
            self.cost_series = BatchMeans(3)
            if self.lq is not None:
                self.f_w = FTable(self.A, self.Sigma, weight=self.lq.W)

    def add(self, block: Block) -> None:
        n = len(block)
        if n == 0:
            return
        if self.first_slot is None:
            self.first_slot = block.first_slot
        # one row per series (||x - x̂||², f(Δ), Δ, ||x - x̂||² - f(Δ)), each contiguous
        rows = np.empty((4, n))
        e = block.x - block.x_hat
        np.einsum("ij,ij->i", e, e, out=rows[0])
        rows[1] = self.f(block.aoi)
        rows[2] = block.aoi
        np.subtract(rows[0], rows[1], out=rows[3])
        self.series.add_rows(rows)
        if self.cost_series is not None:
            self._cost(block)
        self._check_aoi(block)
        self._renewal(block)
        self.slots += n
        self.packets += len(block.departures)

    def _cost(self, block: Block) -> None:
        """The per-slot LQ cost ``x[n]ᵀQx[n] + u[n]ᵀRu[n]`` and, with lq, ``tr(PΣ) + f_W(Δ[n])``."""
        assert self.cost_series is not None and self.Q is not None and self.R is not None
        rows = np.empty((3, len(block)))
        np.einsum("ij,jk,ik->i", block.x, self.Q, block.x, out=rows[0])
        rows[0] += np.einsum("ij,jk,ik->i", block.u, self.R, block.u)
        if self.f_w is not None and self.lq is not None:
            np.add(self.f_w(block.aoi), self.lq.offset, out=rows[1])
        else:
            rows[1] = np.nan
        np.subtract(rows[0], rows[1], out=rows[2])
        self.cost_series.add_rows(rows)

    def _check_aoi(self, block: Block) -> None:
        """Δ[n] = n - S of the newest departure at or before n, recomputed from the departures."""
        dep = block.departures
        # S of that departure, slot by slot: the departures (in slot order, inside the block) cut the
        # block into runs; before its first departure, S is the newest one of earlier blocks
        cuts = np.asarray(dep.slot, dtype=np.int64) - block.first_slot
        runs = np.diff(cuts, prepend=0, append=len(block))
        generated = np.repeat(np.concatenate(([self._last_generated], dep.generated_slot)), runs)
        bad = np.flatnonzero(block.slot - generated != block.aoi)
        if bad.size:
            self.aoi_mismatches += int(bad.size)
            if self.first_mismatch is None:
                self.first_mismatch = int(block.slot[bad[0]])
        if len(dep):
            self._last_generated = int(dep.generated_slot[-1])

    def _renewal(self, block: Block) -> None:
        """ζ_k = F(Y_{k-1} + D_k - D_{k-1}) - F(Y_{k-1}) summed over complete cycles (Theorem 1's proof)."""
        dep = block.departures
        if not len(dep):
            return
        prev_d = np.concatenate(([self._last_departure], dep.slot[:-1]))
        prev_y = np.concatenate(([self._last_transmission], dep.transmission[:-1]))
        cycle = dep.slot - prev_d
        self.renewal_sum += float(np.sum(self.f.F(prev_y + cycle) - self.f.F(prev_y)))
        self.renewal_slots += int(np.sum(cycle))
        self._last_departure, self._last_transmission = int(dep.slot[-1]), int(dep.transmission[-1])

    def _merges(self) -> int:
        """How many times the batches are merged: on a short log until each spans about
        DEPARTURES_PER_BATCH departures (down to MIN_FINAL_BATCHES batches)."""
        merges, batches = 0, len(self.series.full)
        per_batch = self.packets / max(self.slots, 1) * self.series.batch
        while per_batch < DEPARTURES_PER_BATCH and batches // 2 >= MIN_FINAL_BATCHES:
            merges, batches, per_batch = merges + 1, batches // 2, per_batch * 2
        return merges

    def estimates(self) -> tuple[Estimate, Estimate, Estimate, Estimate]:
        """||x - x̂||², f(Δ), Δ and their difference ||x - x̂||² - f(Δ), each with its interval.

        On a short log, batches are merged (down to MIN_FINAL_BATCHES) until each spans about
        DEPARTURES_PER_BATCH departures, so that adjacent batch means are nearly independent.
        """
        sq, fa, aoi, diff = self.series.estimates(self._merges())
        return sq, fa, aoi, diff

    def cost_estimates(self) -> tuple[Estimate, Estimate, Estimate] | None:
        """The LQ cost ``XᵀQX + UᵀRU``, ``tr(PΣ) + f_W(Δ)`` and their difference, on the batches of
        :meth:`estimates`; None without Q and R (the second and third are NaN without ``lq``)."""
        if self.cost_series is None:
            return None
        cost, decomposition, diff = self.cost_series.estimates(self._merges())
        return cost, decomposition, diff

    def cost_report(self) -> dict[str, Any]:
        """The cost's keys of ``analyze --json``, without the theory: ``lq_cost`` (the time average
        with its interval), ``lq_cost_from_aoi`` (``tr(PΣ) + E[f_W(Δ)]`` with the logged AoI) and
        ``lq_cost_consistent``: whether their 95 % intervals overlap, as Theorem 1's check asks of the
        error and E[f(Δ)] (None where either is unknown)."""
        estimates = self.cost_estimates()
        if estimates is None:
            return {"lq_cost": None, "lq_cost_from_aoi": None, "lq_cost_consistent": None}
        cost, decomposition, _ = estimates
        ends = (cost.ci95_low, cost.ci95_high, decomposition.ci95_low, decomposition.ci95_high)
        finite = all(math.isfinite(v) for v in ends)
        consistent = (
            (cost.ci95_low <= decomposition.ci95_high and decomposition.ci95_low <= cost.ci95_high) if finite else None
        )
        return {
            "lq_cost": cost.to_json(),
            "lq_cost_from_aoi": decomposition.to_json() if self.lq is not None else None,
            "lq_cost_consistent": consistent,
        }

    def report(self) -> dict[str, Any]:
        """The metrics as ``analyze --json`` prints them (without the theory columns)."""
        sq, fa, aoi, diff = self.estimates()
        warnings = []
        if self.first_slot not in (None, 0):
            warnings.append(f"the log starts at slot {self.first_slot}, not 0: the AoI check assumes T = 0 before it")
        per_batch = self.packets * sq.batch_slots / max(self.slots, 1)
        if sq.batches >= 2 and per_batch < DEPARTURES_PER_BATCH:
            warnings.append(
                f"a batch holds about {per_batch:.0f} departures (< {DEPARTURES_PER_BATCH}): the confidence "
                f"intervals may be too narrow; record more slots"
            )
        # Theorem 1 as the issue states it: the error average and E[f(Δ)] agree within their 95 %
        # intervals (the intervals overlap). The paired interval of their difference, reported as
        # sq_error_minus_ef_delta, is the sharper test, but as a 95 % test it fails one correct
        # run in twenty
        finite = all(math.isfinite(v) for v in (sq.ci95_low, sq.ci95_high, fa.ci95_low, fa.ci95_high))
        theorem1 = (sq.ci95_low <= fa.ci95_high and fa.ci95_low <= sq.ci95_high) if finite else None
        return {
            "slots": self.slots,
            "packets": self.packets,
            "time_avg_sq_error": sq.to_json(),
            "ef_delta_empirical": fa.to_json(),
            "e_delta_empirical": aoi.to_json(),
            "ef_delta_renewal": self.renewal_sum / self.renewal_slots if self.renewal_slots else None,
            "aoi_consistent": self.aoi_mismatches == 0,
            "aoi_mismatches": self.aoi_mismatches,
            "theorem1_consistent": theorem1,
            "sq_error_minus_ef_delta": diff.to_json(),
            "batches": sq.batches,
            "batch_slots": sq.batch_slots,
            "warnings": warnings,
        }
