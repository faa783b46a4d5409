"""Compare: the difference of two logs' errors, paired when they share their draws.

Everything is the second log minus the first, from the logs alone.

**Are the draws shared?** The noise is compared slot by slot (``/plant/noise``, or recovered from
the state and control as replay does; recorded against recorded must be equal, a recovered value
agree to 1e-9 relative), the transmission times packet by packet over the packets both logs hold.
Two replays of one log share both, and so do two ``record`` runs with the same seed and channel
(the simulator draws the noise and the channel from separate streams). Otherwise the comparison
says so and falls back, estimate by estimate, to the unpaired one.

**Time-average squared error.** Per slot, ``s[n] = ||x[n] - x̂[n]||²``. Paired (the noise is
shared), the estimate is the time average of ``s_B[n] - s_A[n]`` over the common slots, with the
batch-means interval of that one series. Unpaired, it is the difference of the two logs' own
averages, with a Welch interval: ``se² = se_A² + se_B²`` from each log's batch means,
Welch–Satterthwaite degrees of freedom.

**E[f(Δ)], by cycles.** Cycle k is the slots ``D_{k-1} .. D_k - 1``; over it the AoI runs
``Y_{k-1}, ..., Y_{k-1} + L_k - 1`` with ``L_k = D_k - D_{k-1} = G_k + Y_k``, so it contributes
``ζ_k = F(Y_{k-1} + L_k) - F(Y_{k-1})`` to the sum of f(Δ). E[f(Δ)] = E[ζ] / E[L] (Theorem 1) is
estimated by the ratio ``R = Σ ζ_k / Σ L_k`` (analyze's renewal estimate). Paired (the transmission
times are shared, so both runs' cycle k see the same ``Y_{k-1}`` and ``Y_k``), the cycles
1 .. K that both logs hold are batched by packet index into b batches of m consecutive cycles with
sums ``Z^A_j, L^A_j, Z^B_j, L^B_j``, and ``θ = R_B - R_A`` with R over those K cycles. By the
delta method, ``R_X - r_X ≈ mean_j(Z^X_j - r_X L^X_j) / mean_j(L^X_j)``, so
``θ̂ - θ ≈ mean_j u_j`` with

    u_j = (Z^B_j - R_B L^B_j) / mean(L^B) - (Z^A_j - R_A L^A_j) / mean(L^A),

and the 95 % interval is ``θ̂ ± t_{0.975, b-1} sd(u) / √b``. The pairing acts through ``u_j``: the
same delays move both runs' ζ and L together, so ``u_j`` varies far less than either of its
terms. Unpaired, each log's R has the interval of its own residuals (one term of ``u_j``), over
all its cycles, and the two are combined by Welch. (The jackknife on the same batch sums gives
the same interval to first order; the tests check that, and the coverage over seeds.)

Batches double as in :class:`~aoi_trace.analysis.metrics.BatchMeans` (32 to 63 full batches); on a
short log they are merged, down to 8, until each spans 50 departures (or cycles), as analyze does.

**better** is decided on E[f(Δ)], the lower-variance estimate of the same J (Theorem 1):
``"second"`` when the whole interval of the difference is below 0, ``"first"`` when above, else
null. When either log's policy is state-aware (``error-threshold``), Theorem 1 does not hold for
it and E[f(Δ)] is not its error: **better** is then decided on the squared error, and
``ranked_on`` says which (``"ef_delta"`` or ``"sq_error"``). If such a log's A has ρ(A) >= 1, its
E[f(Δ)] may moreover be infinite: that log's E[f(Δ)] and the difference of E[f(Δ)] get no interval,
and ``ef_delta_no_interval`` says why (:func:`~aoi_trace.analysis.report.state_aware_no_interval`).

**Where J is infinite** (docs/theory.md §Finiteness: by the exact theory of the logged
configuration, or for ``error-threshold`` past the same boundary, as ``analyze`` decides), the
time averages of ||x - x̂||² and f(Δ) do not converge: that log's averages, and the differences
(paired and unpaired) of both, get no interval and no width ratio, and ``sq_error_no_interval`` and
``ef_delta_no_interval`` say why. A difference without an interval ranks nothing: ``better`` is
then null and ``unranked`` says that the data show neither log better.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from aoi_trace.analysis.draws import aligned, sha256_of, slot_noise
from aoi_trace.analysis.metrics import DEPARTURES_PER_BATCH, MIN_FINAL_BATCHES, BatchMeans, t_quantile_975
from aoi_trace.analysis.report import (
    INFINITE_WHY,
    IS_INFINITE,
    J_INFINITE,
    Interval,
    format_estimate,
    logged_run,
    no_interval_note,
    state_aware_no_interval,
    theory_of,
)
from aoi_trace.arrays import FloatArray
from aoi_trace.errors import LogError
from aoi_trace.model import FTable
from aoi_trace.policies import is_state_aware_spec
from aoi_trace.recorders.mcaplog.reader import LogReader, open_log

NOISE_RTOL = 1e-9  # a recovered noise value agrees with the other log's to this, relative


@dataclass(frozen=True, kw_only=True)
class Difference:
    """The second log's value minus the first's, with its 95 % interval.

    ``batch_length`` is in slots for the squared error and in cycles for E[f(Δ)].
    """

    mean: float
    ci95_low: float
    ci95_high: float
    paired: bool
    batches: int
    batch_length: int | None  # None for an unpaired difference: each log has its own batches

    @property
    def width(self) -> float:
        return self.ci95_high - self.ci95_low

    def better(self) -> str | None:
        """``"second"`` if the whole interval is below 0 (lower is better), ``"first"`` if above."""
        if not math.isfinite(self.width):
            return None
        if self.ci95_high < 0.0:
            return "second"
        if self.ci95_low > 0.0:
            return "first"
        return None

    def to_json(self) -> dict[str, Any]:
        return {
            "mean": _num(self.mean),
            "ci95_low": _num(self.ci95_low),
            "ci95_high": _num(self.ci95_high),
            "paired": self.paired,
            "batches": self.batches,
            "batch_length": self.batch_length,
        }


def _num(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


@dataclass(frozen=True, kw_only=True)
class LogSummary:
    """One side of a comparison."""

    path: str
    policy: str | None
    channel: str | None
    slots: int
    packets: int
    noise: str  # "recorded", "recovered" or "unknown"
    time_avg_sq_error: Interval
    ef_delta: Interval  # the renewal estimate Σζ/ΣL over cycles
    ef_delta_theory: float | None
    ef_delta_no_interval: str | None = None  # why ef_delta has no interval (J infinite, or a state-aware rule, ρ >= 1)
    sq_error_no_interval: str | None = None  # why time_avg_sq_error has no interval (J infinite)

    def to_json(self) -> dict[str, Any]:
        return {
            "path": self.path,
            "policy": self.policy,
            "channel": self.channel,
            "slots": self.slots,
            "packets": self.packets,
            "noise": self.noise,
            "time_avg_sq_error": self.time_avg_sq_error.to_json(),
            "ef_delta": self.ef_delta.to_json(),
            "ef_delta_theory": self.ef_delta_theory,
            "ef_delta_no_interval": self.ef_delta_no_interval,
            "sq_error_no_interval": self.sq_error_no_interval,
        }


@dataclass(frozen=True, kw_only=True)
class CompareResult:
    """What ``aoi-trace compare`` finds: the second log minus the first (see the module docstring)."""

    first: LogSummary
    second: LogSummary
    paired: bool
    noise_shared: bool
    channel_shared: bool
    relation: str | None
    paired_slots: int
    paired_cycles: int
    sq_error_difference: Difference
    ef_delta_difference: Difference
    sq_error_difference_unpaired: Difference
    ef_delta_difference_unpaired: Difference
    sq_error_width_ratio: float | None
    ef_delta_width_ratio: float | None
    ef_delta_theory_difference: float | None
    better: str | None  # "first", "second" or None, on E[f(Δ)]; None too when ``unranked``
    better_by_sq_error: str | None
    warnings: list[str]
    # why the logs are not ranked: different systems or channels, or no interval for the difference ranked on
    unranked: str | None = None
    ranked_on: str = "ef_delta"  # what ``better`` is decided on: "sq_error" when a policy is state-aware
    # why the differences of E[f(Δ)] have no interval: a log's E[f(Δ)] is or may be infinite (LogSummary's)
    ef_delta_no_interval: str | None = None
    sq_error_no_interval: str | None = None  # why the differences of the squared error have no interval

    def to_json(self) -> dict[str, Any]:
        """``compare --json``."""
        out: dict[str, Any] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            out[f.name] = value.to_json() if isinstance(value, LogSummary | Difference) else value
        return out

    def text(self) -> str:
        return format_comparison(self)


# --------------------------------------------------------------------------- interval arithmetic
def _merges(batch_length: int, batches: int, events_per_unit: float) -> int:
    """How often to merge adjacent batches so each spans DEPARTURES_PER_BATCH events (analyze's rule)."""

    merges, per_batch = 0, events_per_unit * batch_length
    while per_batch < DEPARTURES_PER_BATCH and batches // 2 >= MIN_FINAL_BATCHES:
        merges, batches, per_batch = merges + 1, batches // 2, per_batch * 2
    return merges


def _batch_sums(bm: BatchMeans, events_per_unit: float) -> tuple[FloatArray, int]:
    """The full batches' sums (b, k), merged by the short-log rule, and the batch length."""
    sums, length = np.asarray(bm.full, dtype=np.float64).reshape(-1, bm.k), bm.batch
    for _ in range(_merges(length, sums.shape[0], events_per_unit)):
        even = sums.shape[0] // 2 * 2
        sums, length = sums[0:even:2] + sums[1:even:2], length * 2
    return sums, length


def _half(se: float, dof: float) -> float:

    if not (dof >= 1 and math.isfinite(se)):
        return math.nan
    return t_quantile_975(int(dof)) * se  # Welch dof rounded down: the interval only widens


def _interval(mean: float, se: float, dof: float, *, paired: bool, batches: int, length: int | None) -> Difference:
    h = _half(se, dof)
    return Difference(
        mean=mean, ci95_low=mean - h, ci95_high=mean + h, paired=paired, batches=batches, batch_length=length
    )


def _welch(se_a: float, dof_a: int, se_b: float, dof_b: int) -> tuple[float, float]:
    """(se, dof) of a difference of two independent estimates (Welch–Satterthwaite)."""
    se2 = se_a**2 + se_b**2
    if not (dof_a >= 1 and dof_b >= 1) or not math.isfinite(se2):
        return math.nan, math.nan
    if se2 == 0.0:
        return 0.0, float(min(dof_a, dof_b))
    return math.sqrt(se2), se2**2 / (se_a**4 / dof_a + se_b**4 / dof_b)


@dataclass(frozen=True)
class _MeanSE:
    mean: float
    se: float
    dof: int
    batches: int
    length: int


def _plain(bm: BatchMeans, events_per_unit: float) -> _MeanSE:
    """Mean of a per-slot series and the standard error of its batch means."""
    mean = float(bm.total[0] / bm.n) if bm.n else math.nan
    sums, length = _batch_sums(bm, events_per_unit)
    b = sums.shape[0]
    se = float(np.std(sums[:, 0] / length, ddof=1) / math.sqrt(b)) if b >= 2 else math.nan
    return _MeanSE(mean, se, b - 1, b, length)


def _ratio_residuals(z: FloatArray, length: FloatArray, ratio: float) -> FloatArray:
    """Delta-method residuals of a ratio estimate ``Σz / Σl`` per batch: ``(z_j - R l_j) / mean(l)``."""
    return (z - ratio * length) / float(np.mean(length))


def _ratio(bm: BatchMeans) -> _MeanSE:
    """E[f(Δ)] of one log by the ratio Σζ/ΣL over its cycles, with its delta-method standard error."""
    ratio = float(bm.total[0] / bm.total[1]) if bm.n and bm.total[1] > 0 else math.nan
    sums, length = _batch_sums(bm, 1.0)
    b = sums.shape[0]
    if b < 2:
        return _MeanSE(ratio, math.nan, b - 1, b, length)
    u = _ratio_residuals(sums[:, 0], sums[:, 1], ratio)
    return _MeanSE(ratio, float(np.std(u, ddof=1) / math.sqrt(b)), b - 1, b, length)


def paired_ratio_difference(bm: BatchMeans) -> Difference:
    """``R_B - R_A`` from cycles paired by packet index: columns ζ_A, L_A, ζ_B, L_B (module docstring)."""
    tot = bm.total
    r_a = float(tot[0] / tot[1]) if tot[1] > 0 else math.nan
    r_b = float(tot[2] / tot[3]) if tot[3] > 0 else math.nan
    sums, length = _batch_sums(bm, 1.0)
    b = sums.shape[0]
    se = math.nan
    if b >= 2:
        u = _ratio_residuals(sums[:, 2], sums[:, 3], r_b) - _ratio_residuals(sums[:, 0], sums[:, 1], r_a)
        se = float(np.std(u, ddof=1) / math.sqrt(b))
    return _interval(r_b - r_a, se, b - 1, paired=True, batches=b, length=length)


def series_comparison(
    first: BatchMeans, second: BatchMeans, paired: BatchMeans, events_per_slot: float, *, is_paired: bool
) -> tuple[Interval, Interval, Difference, Difference]:
    """Two logs' time averages of a per-slot series and their difference, paired by slot and unpaired (Welch).

    ``first``, ``second`` and ``paired`` hold the series and its per-slot difference (one column);
    ``events_per_slot`` sets the short-log batch merges as for the squared error. The paired
    difference is the one ``is_paired`` says (the unpaired one is returned either way).
    """
    ea, eb = _plain(first, events_per_slot), _plain(second, events_per_slot)
    se, dof = _welch(ea.se, ea.dof, eb.se, eb.dof)
    unpaired = _interval(eb.mean - ea.mean, se, dof, paired=False, batches=min(ea.batches, eb.batches), length=None)
    ed = _plain(paired, events_per_slot)
    diff = _interval(ed.mean, ed.se, ed.dof, paired=True, batches=ed.batches, length=ed.length)
    return _estimate(ea), _estimate(eb), diff if is_paired else unpaired, unpaired


# --------------------------------------------------------------------------- one log
@dataclass
class _Side:
    path: Path
    log: LogReader
    f: FTable
    A: FloatArray | None  # for recovering the noise (None: not possible)
    B: FloatArray | None
    notes: list[str] = field(default_factory=list)


def _side(path: Path, log: LogReader) -> _Side:

    config = log.config or {}  # checked by the reader: A, Sigma and B, where present, have the messages' shapes
    notes = list(log.warnings)
    if "A" in config and "Sigma" in config:
        A = np.asarray(config["A"], dtype=float)
        f = FTable(A, np.asarray(config["Sigma"], dtype=float))
    else:
        notes.append("the log has no usable A and Sigma in its configuration: f(Δ) is taken as Δ (A = 1, Σ = 1)")
        A, f = None, FTable(np.eye(log.d), np.eye(log.d) / log.d)
    B = None
    if A is not None and not log.has_noise:
        if "B" in config:
            B = np.asarray(config["B"], dtype=float)
        else:
            notes.append("the log has no noise topic and no usable B: its noise cannot be recovered")
    return _Side(path=path, log=log, f=f, A=A, B=B, notes=notes)


def _slot_rows(side: _Side) -> Any:

    for block, w in slot_noise(side.log, side.A, side.B, last=math.nan):
        e = block.x - block.x_hat
        yield np.einsum("ij,ij->i", e, e), (w if w is not None else np.full(block.x.shape, math.nan))


def _cycle_rows(side: _Side) -> Any:
    last_d = last_y = 0
    for block in side.log.blocks():
        dep = block.departures
        if not len(dep):
            continue
        prev_d = np.concatenate(([last_d], dep.slot[:-1]))
        prev_y = np.concatenate(([last_y], dep.transmission[:-1]))
        cycle = dep.slot - prev_d
        zeta = side.f.F(prev_y + cycle) - side.f.F(prev_y)
        yield zeta, cycle.astype(np.float64), dep.transmission
        last_d, last_y = int(dep.slot[-1]), int(dep.transmission[-1])


def _noise_agrees(wa: FloatArray, wb: FloatArray, exact: bool) -> tuple[bool, int]:
    """(agree, rows compared) over the rows where both are known."""
    if wa.shape != wb.shape:
        return False, 0
    known = np.all(np.isfinite(wa), axis=1) & np.all(np.isfinite(wb), axis=1)
    a, b = wa[known], wb[known]
    ok = bool(np.array_equal(a, b)) if exact else bool(np.all(np.abs(a - b) <= NOISE_RTOL * (1.0 + np.abs(a))))
    return ok, int(known.sum())


# --------------------------------------------------------------------------- the comparison
def compare_logs(first: str | Path, second: str | Path, *, validate_crc: bool = True) -> CompareResult:
    """Compare two logs (see the module docstring)."""

    with open_log(first, validate_crc=validate_crc) as log_a, open_log(second, validate_crc=validate_crc) as log_b:
        return compare_readers(log_a, log_b)


def compare_readers(
    log_a: LogReader,
    log_b: LogReader,
    *,
    theories: tuple[float | None, float | None] | None = None,
    readers: tuple[str | None, str | None] | None = None,
    finite: tuple[bool | None, bool | None] | None = None,
    rank_on: str | None = None,
) -> CompareResult:
    """:func:`compare_logs` on two open logs (anything with a LogReader's ``path``, ``config``, ``d``,
    ``q``, ``has_noise``, ``slots``, ``warnings`` and ``blocks()``: each log is read twice).

    ``theories``: the two logs' exact E[f(Δ)] when their configurations do not give it (a loop of a
    network, whose theory is the network's); by default from each configuration. ``readers``: what
    reads the state in each log (``"policy"``, ``"schedule"`` or None, as for
    :func:`~aoi_trace.analysis.report.state_aware_no_interval`); by default ``"policy"`` for a
    state-aware logged policy. ``finite``: whether each log's J is finite by its exact theory (None:
    not known), by default from each configuration. ``rank_on``: what ``better`` is decided on
    (``"ef_delta"``, ``"sq_error"``), by default the squared error when a logged policy is state-aware."""

    pa, pb = Path(log_a.path), Path(log_b.path)
    a, b = _side(pa, log_a), _side(pb, log_b)
    slots = _slot_pass(a, b, exact=log_a.has_noise and log_b.has_noise)
    cycles = _cycle_pass(a, b)
    sq_a, sq_b, sq_d = slots.first, slots.second, slots.paired
    cy_a, cy_b, cy_p = cycles.first, cycles.second, cycles.paired
    notes = [f"first: {n}" for n in a.notes] + [f"second: {n}" for n in b.notes]
    config_a, config_b = log_a.config or {}, log_b.config or {}
    noise_a = "recorded" if log_a.has_noise else ("recovered" if a.B is not None else "unknown")
    noise_b = "recorded" if log_b.has_noise else ("recovered" if b.B is not None else "unknown")

    if cy_a.n == 0 or cy_b.n == 0:
        empty = pa if cy_a.n == 0 else pb
        raise LogError(f"{empty} has no departures: E[f(Δ)] cannot be estimated by cycles")
    noise_shared = slots.same and slots.compared > 0
    channel_shared = cycles.same and cycles.compared > 0
    if not noise_shared:
        if "unknown" in (noise_a, noise_b):
            why = f"the noise of the {'first' if noise_a == 'unknown' else 'second'} log is unknown"
        elif log_a.d != log_b.d:
            why = f"their states have {log_a.d} and {log_b.d} dimensions"
        else:
            why = "their noise differs"
        notes.append(f"the logs do not share their noise ({why}): the squared error is compared unpaired")
    if not channel_shared:
        notes.append(
            "the logs do not share their transmission times: E[f(Δ)] is compared unpaired"
            if cycles.compared
            else "the logs have no packets in common: E[f(Δ)] is compared unpaired"
        )
    if noise_shared and sq_a.n != sq_b.n:
        notes.append(f"the logs differ in length: the squared error is paired over their first {sq_d.n:,} slots")

    rate_a, rate_b = cy_a.n / max(sq_a.n, 1), cy_b.n / max(sq_b.n, 1)  # departures per slot
    # the squared error
    ea, eb = _plain(sq_a, rate_a), _plain(sq_b, rate_b)
    se, dof = _welch(ea.se, ea.dof, eb.se, eb.dof)
    sq_unpaired = _interval(eb.mean - ea.mean, se, dof, paired=False, batches=min(ea.batches, eb.batches), length=None)
    ed = _plain(sq_d, min(rate_a, rate_b))
    sq_paired = _interval(ed.mean, ed.se, ed.dof, paired=True, batches=ed.batches, length=ed.length)
    # E[f(Δ)]
    ra_, rb_ = _ratio(cy_a), _ratio(cy_b)
    se, dof = _welch(ra_.se, ra_.dof, rb_.se, rb_.dof)
    ef_unpaired = _interval(
        rb_.mean - ra_.mean, se, dof, paired=False, batches=min(ra_.batches, rb_.batches), length=None
    )
    ef_paired = paired_ratio_difference(cy_p) if cycles.compared else None

    sq_diff = sq_paired if noise_shared else sq_unpaired
    ef_diff = ef_paired if channel_shared and ef_paired is not None else ef_unpaired
    reader_a, reader_b = (
        ("policy" if is_state_aware_spec(c.get("policy")) else None for c in (config_a, config_b))
        if readers is None
        else readers
    )
    finite_a, finite_b = (
        (_finite_j(config_a, log_a.path), _finite_j(config_b, log_b.path)) if finite is None else finite
    )
    (sq_why_a, why_a), (sq_why_b, why_b) = (
        _no_interval(side, config, log.path, reader, finite_j)
        for side, log, config, reader, finite_j in (
            (a, log_a, config_a, reader_a, finite_a),
            (b, log_b, config_b, reader_b, finite_b),
        )
    )
    for key, sq_why, why_side in (("first", sq_why_a, why_a), ("second", sq_why_b, why_b)):
        if sq_why is not None:
            notes.append(f"{key}: {sq_why}: {INFINITE_WHY}, and neither do the differences of them")
        elif why_side is not None:
            notes.append(f"{key}: {no_interval_note(why_side, 'its E[f(Δ)] and the difference of E[f(Δ)]')}")
    why_diff = _joined(why_a, why_b)
    sq_why_diff = _joined(sq_why_a, sq_why_b)
    if why_diff is not None:  # a difference with a possibly infinite term: no interval
        ef_diff, ef_unpaired = (replace(d, ci95_low=math.nan, ci95_high=math.nan) for d in (ef_diff, ef_unpaired))
    if sq_why_diff is not None:  # a difference of averages that do not converge: no interval
        sq_diff, sq_unpaired = (replace(d, ci95_low=math.nan, ci95_high=math.nan) for d in (sq_diff, sq_unpaired))
    if theories is None:
        theory_a, theory_b = theory_of(config_a, log=log_a.path)[0], theory_of(config_b, log=log_b.path)[0]
    else:
        theory_a, theory_b = theories
    relation = _relation(pa, pb, config_a, config_b)
    systems = different_systems(config_a, config_b, log_a.d, log_b.d)
    aware = [c.get("policy") for c in (config_a, config_b) if is_state_aware_spec(c.get("policy"))]
    on = rank_on or ("sq_error" if aware else "ef_delta")
    ranked, why_ranked = (sq_diff, sq_why_diff) if on == "sq_error" else (ef_diff, why_diff)
    unranked = systems
    if unranked is None and why_ranked is not None:
        whose = (
            _whose(sq_why_a, sq_why_b, "J = E[f(Δ)] is infinite")
            if on == "sq_error"
            else _whose(why_a, why_b, _ef_what(why_a, why_b))
        )
        unranked = (
            f"the difference of {'||x - x̂||²' if on == 'sq_error' else 'E[f(Δ)]'} has no interval ({whose}), "
            "so the data show neither log better"
        )
    if unranked:
        notes.append(f"the logs are not ranked: {unranked}")
    if relation and not (noise_shared and channel_shared):
        notes.append(f"{relation} by its replay_of metadata, but the draws differ")
    if aware:
        notes.append(
            f"{aware[0]} decides when to sample from the state, so Theorem 1 does not hold for it and E[f(Δ)] is "
            f"not its error: the logs {'would be' if unranked else 'are'} ranked on the squared error"
        )
    return CompareResult(
        first=_summary(a, config_a, cy_a.n, ea, ra_, noise_a, theory_a, why_a, sq_why_a),
        second=_summary(b, config_b, cy_b.n, eb, rb_, noise_b, theory_b, why_b, sq_why_b),
        paired=noise_shared and channel_shared,
        noise_shared=noise_shared,
        channel_shared=channel_shared,
        relation=relation,
        paired_slots=sq_d.n if noise_shared else 0,
        paired_cycles=cycles.compared if channel_shared else 0,
        sq_error_difference=sq_diff,
        ef_delta_difference=ef_diff,
        sq_error_difference_unpaired=sq_unpaired,
        ef_delta_difference_unpaired=ef_unpaired,
        sq_error_width_ratio=_num(sq_unpaired.width / sq_diff.width) if sq_diff.width > 0 else None,
        ef_delta_width_ratio=_num(ef_unpaired.width / ef_diff.width) if ef_diff.width > 0 else None,
        ef_delta_theory_difference=None if theory_a is None or theory_b is None else theory_b - theory_a,
        better=None if unranked else ranked.better(),
        better_by_sq_error=None if systems else sq_diff.better(),
        warnings=notes,
        unranked=unranked,
        ranked_on=on,
        ef_delta_no_interval=why_diff,
        sq_error_no_interval=sq_why_diff,
    )


@dataclass(frozen=True)
class _Pass:
    """One pass over both logs: each side's batch means, the paired ones, whether the draws agreed
    where both logs have them, and how many rows (slots or packets) were compared."""

    first: BatchMeans
    second: BatchMeans
    paired: BatchMeans
    same: bool
    compared: int


def _slot_pass(a: _Side, b: _Side, *, exact: bool) -> _Pass:
    """Slot by slot: the squared error, and whether the noise is the same (``exact`` when both logs
    recorded it; recovered noise agrees to NOISE_RTOL)."""
    sq_a, sq_b, sq_d = BatchMeans(1), BatchMeans(1), BatchMeans(1)
    noise_same, noise_rows = True, 0
    for ra, rb in aligned(_slot_rows(a), _slot_rows(b)):
        if ra is not None:
            sq_a.add(ra[0][:, None])
        if rb is not None:
            sq_b.add(rb[0][:, None])
        if ra is not None and rb is not None:
            sq_d.add((rb[0] - ra[0])[:, None])
            if noise_same:
                ok, rows = _noise_agrees(ra[1], rb[1], exact)
                noise_same, noise_rows = ok, noise_rows + rows
    return _Pass(sq_a, sq_b, sq_d, noise_same, noise_rows)


def _cycle_pass(a: _Side, b: _Side) -> _Pass:
    """Packet by packet: the cycles (reward, length), and whether the transmission times are the same."""
    cy_a, cy_b, cy_p = BatchMeans(2), BatchMeans(2), BatchMeans(4)
    channel_same, packets_compared = True, 0
    for ra, rb in aligned(_cycle_rows(a), _cycle_rows(b)):
        if ra is not None:
            cy_a.add(np.column_stack(ra[:2]))
        if rb is not None:
            cy_b.add(np.column_stack(rb[:2]))
        if ra is not None and rb is not None:
            cy_p.add(np.column_stack((ra[0], ra[1], rb[0], rb[1])))
            channel_same = channel_same and bool(np.array_equal(ra[2], rb[2]))
            packets_compared += len(ra[0])
    return _Pass(cy_a, cy_b, cy_p, channel_same, packets_compared)


def _summary(
    side: _Side,
    config: dict[str, Any],
    packets: int,
    e: _MeanSE,
    r: _MeanSE,
    noise: str,
    ef_t: float | None,
    no_interval: str | None,
    sq_no_interval: str | None,
) -> LogSummary:
    ef, sq = _estimate(r), _estimate(e)
    return LogSummary(
        path=str(side.path),
        policy=config.get("policy"),
        channel=config.get("channel"),
        slots=side.log.slots,
        packets=packets,
        noise=noise,
        time_avg_sq_error=sq if sq_no_interval is None else sq.without_interval(),
        ef_delta=ef if no_interval is None else ef.without_interval(),
        ef_delta_theory=ef_t,
        ef_delta_no_interval=no_interval,
        sq_error_no_interval=sq_no_interval,
    )


def _finite_j(config: dict[str, Any], log: str | Path) -> bool | None:
    """Whether J = E[f(Δ)] is finite by the exact theory of a logged age-based policy (None: not known,
    or a state-aware policy, which :func:`_finite_terms` decides)."""
    if is_state_aware_spec(config.get("policy")):
        return None
    cfg, _ = logged_run(config, log=log)
    return None if cfg is None else cfg.terms.finite


def _no_interval(
    side: _Side, config: dict[str, Any], log: str | Path, reader: str | None, finite_j: bool | None
) -> tuple[str | None, str | None]:
    """Why one log's squared error and why its E[f(Δ)] have no interval (None: they keep one).

    Both have none where J is infinite by the exact theory (``finite_j`` False) or, for a
    state-aware policy, past the same boundary (analyze's rule); E[f(Δ)] alone where a state-aware
    rule may make it infinite (:func:`~aoi_trace.analysis.report.state_aware_no_interval`)."""
    if finite_j is False:
        return J_INFINITE, J_INFINITE
    why = state_aware_no_interval(side.f.A, side.f.Sigma, reader, finite=_finite_terms(config, log))
    if why is not None and why.startswith(IS_INFINITE):
        return why, why
    return None, why


def _whose(first: str | None, second: str | None, what: str) -> str:
    """``what`` said of the log(s) with a reason: "the first log's ...", "the second log's ...", "both logs' ..."."""
    whose = "both logs'" if first and second else ("the first log's" if first else "the second log's")
    return f"{whose} {what}"


def _ef_what(*reasons: str | None) -> str:
    """What the reasons say of E[f(Δ)]: that it is infinite, or that it may be."""
    given = [w == J_INFINITE or w.startswith(IS_INFINITE) for w in reasons if w is not None]
    said = "is infinite" if all(given) else "may be infinite" if not any(given) else "is or may be infinite"
    return f"E[f(Δ)] {said}"


def _joined(*reasons: str | None) -> str | None:
    """The distinct reasons, in order, joined by "; " (None when there are none)."""
    return "; ".join(dict.fromkeys(w for w in reasons if w is not None)) or None


def _finite_terms(config: dict[str, Any], log: str | Path) -> bool | None:
    """Whether E[f(Δ)] is finite for the logged configuration's A, channel and largest wait (None: unknown)."""
    if not is_state_aware_spec(config.get("policy")):
        return None  # a loop of a network: its schedule's waits have no bound
    cfg, _ = logged_run(config, log=log)
    return None if cfg is None else cfg.terms.finite


def different_systems(config_a: dict[str, Any], config_b: dict[str, Any], d_a: int, d_b: int) -> str | None:
    """Why two logs' J are not comparable (None when they are): a policy is better than another only for
    the same plant and noise (A, Σ; K and B do not enter the error) over the same channel."""
    if d_a != d_b:
        return f"they are of different systems (d = {d_a} and d = {d_b}), whose errors measure different things"
    for key, name in (("A", "A"), ("Sigma", "Σ")):
        if key in config_a and key in config_b:
            ma, mb = np.asarray(config_a[key], dtype=np.float64), np.asarray(config_b[key], dtype=np.float64)
            if ma.shape != mb.shape or not np.allclose(ma, mb, rtol=1e-12, atol=0.0):
                return f"they are of different systems ({name} differs), whose errors measure different things"
    ch_a, ch_b = config_a.get("channel"), config_b.get("channel")
    if ch_a is not None and ch_b is not None and ch_a != ch_b:
        return f"they ran over different channels ({ch_a} and {ch_b}): a policy's merit depends on its channel"
    return None


def _estimate(e: _MeanSE) -> Interval:
    """One log's interval of a non-negative average (||e||², E[f(Δ)]): cut at 0."""
    h = _half(e.se, e.dof)
    return Interval(mean=_num(e.mean), ci95_low=_num(max(e.mean - h, 0.0)), ci95_high=_num(e.mean + h))


def _relation(pa: Path, pb: Path, config_a: dict[str, Any], config_b: dict[str, Any]) -> str | None:
    """What the replay_of metadata says about the two logs (hashes read only when there is some)."""

    of_a, of_b = config_a.get("replay_of"), config_b.get("replay_of")
    if isinstance(of_b, dict) and of_b.get("sha256") == sha256_of(pa):
        return "the second is a replay of the first"
    if isinstance(of_a, dict) and of_a.get("sha256") == sha256_of(pb):
        return "the first is a replay of the second"
    if isinstance(of_a, dict) and isinstance(of_b, dict) and of_a.get("sha256") == of_b.get("sha256"):
        return "both are replays of the same log"
    return None


# --------------------------------------------------------------------------- the text
def format_comparison(rep: CompareResult) -> str:
    """A readable report of :func:`compare_logs`."""

    lines = []
    for key, side in (("first", rep.first), ("second", rep.second)):
        lines.append(
            f"{key:<7} {side.path}   {side.policy or '—'} on {side.channel or '—'}, {side.slots:,} slots, "
            f"{side.packets:,} packets, noise {side.noise}"
        )
    if rep.relation:
        lines.append(f"        ({rep.relation})")
    if rep.paired:
        lines.append(
            f"paired: the same noise in {rep.paired_slots:,} slots and the same transmission times for the "
            f"{rep.paired_cycles:,} packets both logs hold"
        )
    else:
        shared = [w for w, s in (("noise", rep.noise_shared), ("transmission times", rep.channel_shared)) if s]
        lines.append(
            "unpaired: the logs do not share their noise and transmission times"
            + (f" (only their {shared[0]})" if shared else "")
        )

    def block(
        title: str, diff: Difference, unpaired: Difference, first: Interval, second: Interval, how: str,
        ratio: float | None, theory: bool, why: tuple[str | None, str | None, str | None],
        what: Callable[[str | None, str | None], str],
    ) -> None:  # fmt: skip
        lines.append(title)
        lines.append(f"  first            {format_estimate(first, no_interval=why[0])}")
        lines.append(f"  second           {format_estimate(second, no_interval=why[1])}")
        tail = ""
        if diff.paired and why[2] is None:
            tail = f"   {how}; unpaired [{_g(_num(unpaired.ci95_low))}, {_g(_num(unpaired.ci95_high))}]"
            if ratio is not None:
                tail += f", {ratio:.3g}× wider"
        elif diff.paired:
            tail = f"   {how}"
        shown = Interval(mean=_num(diff.mean), ci95_low=_num(diff.ci95_low), ci95_high=_num(diff.ci95_high))
        diff_why = None if why[2] is None else _whose(why[0], why[1], what(why[0], why[1])) + ", above"
        lines.append(f"  second − first   {format_estimate(shown, signed=True, no_interval=diff_why)}{tail}")
        t_a, t_b, t_d = rep.first.ef_delta_theory, rep.second.ef_delta_theory, rep.ef_delta_theory_difference
        if theory and t_a is not None and t_b is not None and t_d is not None:
            lines.append(f"  theory           {t_a:.6g}, {t_b:.6g}; difference {t_d:+.6g}")

    block(
        "time-average squared error ||x - x̂||²",
        rep.sq_error_difference,
        rep.sq_error_difference_unpaired,
        rep.first.time_avg_sq_error,
        rep.second.time_avg_sq_error,
        "paired by slot",
        rep.sq_error_width_ratio,
        False,
        (rep.first.sq_error_no_interval, rep.second.sq_error_no_interval, rep.sq_error_no_interval),
        lambda a, b: "averages do not converge" if a and b else "average does not converge",
    )
    block(
        "E[f(Δ)], the renewal estimate Σζ/ΣL over cycles",
        rep.ef_delta_difference,
        rep.ef_delta_difference_unpaired,
        rep.first.ef_delta,
        rep.second.ef_delta,
        "paired by packet",
        rep.ef_delta_width_ratio,
        True,
        (rep.first.ef_delta_no_interval, rep.second.ef_delta_no_interval, rep.ef_delta_no_interval),
        _ef_what,
    )
    names = {"first": rep.first.policy, "second": rep.second.policy}
    better = rep.better
    if rep.unranked:
        lines.append(f"not ranked: {rep.unranked}")
        return "\n".join(lines)
    on = "||x - x̂||²" if rep.ranked_on == "sq_error" else "E[f(Δ)]"
    lines.append(
        f"better at 95 % (on {on}): the {better} ({names[better] or 'its policy'})"
        if better
        else f"better at 95 % (on {on}): neither (the interval of the difference contains 0)"
    )
    return "\n".join(lines)


def _g(x: float | None) -> str:
    return "—" if x is None else f"{x:+.6g}"
