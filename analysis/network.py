"""Analyze a network log: per loop what ``analyze`` gives for one loop, and the weighted total (DESIGN §10).

:func:`analyze_network_log` reads a network log (:mod:`aoi_trace.recorders.mcaplog.network_reader`)
once. Each loop's blocks go through the single-loop metrics (:class:`~aoi_trace.analysis.metrics.LogMetrics`:
the error and E[f(Δ)] with their batch-means intervals, the renewal estimate, the AoI check,
Theorem 1, the control cost with Q and R) and its row is the single-loop row
(:func:`~aoi_trace.analysis.report.metrics_result`), with the exact theory of that loop under the
logged schedule (:func:`aoi_trace.network.theory.network_theory`: for ``optimal`` its SMDP solved
again for the logged objective, checked against the digest of the table the run followed; none for
``max-error``, ``max-error-state`` and ``index``, whose pattern of service is not fixed). An age-based
schedule leaves Theorem 1 true loop by loop, so each loop's check is the single-loop one; under a
state-aware schedule (``max-error-state``) it does not hold, and each loop's row says "Theorem 1 not
applicable" instead of testing it; a loop with ρ(A) >= 1 then has no interval for its E[f(Δ)]
figures, which may be infinite (:func:`~aoi_trace.analysis.report.state_aware_no_interval`), nor has
the total's Σ w E[f(Δ)] when such a loop is in it.

A loop whose own delays are past docs/theory.md §Finiteness's boundary (``E[ρ^{2Y}] = ∞``: for
geometric(p), ``(1-p) ρ² >= 1``) has an infinite J under every schedule, its age at a delivery
being at least that packet's delay (:func:`own_delays_infinite`); so has a loop for which the delays
of another loop the log shows served are past it, its age growing by each of their delays
(:func:`delays_infinite`). Where the schedule has no exact
theory, this says so instead, and its error, E[f(Δ)] and cost get no interval (``ef_delta_no_interval``
says why, as for ``error-threshold`` past the same boundary). A total that holds a loop of positive
weight whose J is infinite (by the exact theory or by its delays) has no interval for any of its
sums (``sq_error_no_interval``, ``ef_delta_no_interval``, ``lq_cost_no_interval``).

The total is ``Σ_i weight_i · (per-slot value of loop i)`` averaged over the slots, with its own
batch-means interval (the loops share the channel, so their averages are not independent; the
interval of the sum of the series accounts for that), next to ``Σ_i weight_i J_i``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from aoi_trace.analysis.metrics import BatchMeans, LoggedWeights, LogMetrics, logged_weights
from aoi_trace.analysis.report import (
    IS_INFINITE,
    AnalyzeResult,
    Exact,
    Interval,
    format_estimate,
    format_row,
    metrics_result,
    nonnegative,
)
from aoi_trace.errors import AoiTraceError
from aoi_trace.network.model import Loop, Network, build_loop, parse_schedule
from aoi_trace.network.theory import NetworkTheory, logged_table, network_theory
from aoi_trace.policies import state_aware_reason
from aoi_trace.recorders.log_delays import channel_of
from aoi_trace.recorders.mcaplog.network_reader import open_network_log


def logged_network(config: dict[str, Any] | None) -> tuple[Network | None, str | None]:
    """The :class:`Network` of a network log's configuration (``loops`` and ``schedule``), or why there is none.

    A loop whose logged K is the LQR gain of its logged Q and R is rebuilt from Q and R (as for one
    loop), so that its control cost has a theory.
    """
    entries = (config or {}).get("loops")
    schedule = (config or {}).get("schedule")
    if not isinstance(entries, list) or not entries or not isinstance(schedule, str):
        return None, "the log's configuration names no loops and schedule: no theory columns"
    loops: list[Loop] = []
    try:
        for number, entry in enumerate(entries, start=1):
            if not isinstance(entry, dict) or "A" not in entry or "Sigma" not in entry or "channel" not in entry:
                return None, f"the log's configuration of loop {number} lacks A, Sigma or channel: no theory columns"
            weights = logged_weights(entry)
            gain = {"Q": entry["Q"], "R": entry["R"]} if weights.lq is not None else {"K": entry.get("K", 0)}
            spec = entry["channel"]  # a trace over a log or bag is read again (recorders.log_delays)
            channel = channel_of(spec) if isinstance(spec, str) else spec
            values = {"A": entry["A"], "sigma": entry["Sigma"], "channel": channel, **gain}
            for key in ("B", "name", "weight"):
                if key in entry:
                    values[key] = entry[key]
            loops.append(build_loop(values, number))
        return Network.build(loops, schedule), None
    except (AoiTraceError, KeyError, TypeError, ValueError) as exc:
        return None, f"the theory of the logged network cannot be computed: {exc}"


@dataclass(frozen=True, kw_only=True)
class LoopResult:
    """One loop's row: its number, name and weight, and the single-loop row of its blocks."""

    loop: int
    name: str
    weight: float
    result: AnalyzeResult

    def to_json(self) -> dict[str, Any]:
        """``loop``, ``name``, ``weight``, then every key of the single-loop ``analyze --json``."""
        return {"loop": self.loop, "name": self.name, "weight": self.weight, **self.result.to_json()}


@dataclass(frozen=True, kw_only=True)
class NetworkTotal:
    """The weighted totals: ``Σ w_i ||x_i - x̂_i||²``, ``Σ w_i f_i(Δ_i)`` (and the cost) averaged, and the theory."""

    time_avg_sq_error: Interval
    ef_delta_empirical: Interval
    ef_delta_theory: float | None
    lq_cost: Interval | None = None
    lq_cost_theory: float | None = None
    # why Σ w E[f(Δ)] has no interval: a loop in it has (total_infinite) or may have (total_no_interval) an
    # infinite E[f(Δ)]
    ef_delta_no_interval: str | None = None
    sq_error_no_interval: str | None = None  # why Σ w ||x - x̂||² has no interval: a loop's J is infinite
    lq_cost_no_interval: str | None = None  # why the cost has no interval: the same

    def to_json(self) -> dict[str, Any]:
        return {
            "time_avg_sq_error": self.time_avg_sq_error.to_json(),
            "ef_delta_empirical": self.ef_delta_empirical.to_json(),
            "ef_delta_theory": self.ef_delta_theory,
            "lq_cost": None if self.lq_cost is None else self.lq_cost.to_json(),
            "lq_cost_theory": self.lq_cost_theory,
            "ef_delta_no_interval": self.ef_delta_no_interval,
            "sq_error_no_interval": self.sq_error_no_interval,
            "lq_cost_no_interval": self.lq_cost_no_interval,
        }


@dataclass(frozen=True, kw_only=True)
class NetworkAnalyzeResult:
    """A network log's ``analyze``: one row per loop (the single-loop keys) and the weighted total."""

    path: str
    slots: int
    schedule: str | None
    seed: int | None
    loops: tuple[LoopResult, ...]
    total: NetworkTotal
    warnings: tuple[str, ...]  # the log's, then each loop's as "loop i: ..." (the loops' rows keep theirs)

    def to_json(self) -> dict[str, Any]:
        """``analyze --json`` of a network log: ``loops`` (one object per loop) and ``total``."""
        return {
            "path": self.path,
            "slots": self.slots,
            "schedule": self.schedule,
            "seed": self.seed,
            "loops": [lr.to_json() for lr in self.loops],
            "total": self.total.to_json(),
            "warnings": list(self.warnings),
        }

    def text(self, *, warnings: bool = True) -> str:
        """A readable report: each loop as one log's, then the total."""
        lines = [f"{self.path}", f"  {len(self.loops)} loops, {self.slots:,} slots, schedule {self.schedule or '—'}"]
        for lr in self.loops:
            row = format_row(lr.result, warnings=warnings).splitlines()
            lines.append(f"loop {lr.loop} ({lr.name}, weight {lr.weight:g})")
            lines += row[1:]  # the path is said once, above
        t = self.total
        theory = "—" if t.ef_delta_theory is None else f"{t.ef_delta_theory:.6g}"
        ef = format_estimate(t.ef_delta_empirical, no_interval=t.ef_delta_no_interval)
        lines += [
            "total (weighted)",
            f"  time-average Σ w ||x - x̂||² {format_estimate(t.time_avg_sq_error, no_interval=t.sq_error_no_interval)}",
            f"  Σ w E[f(Δ)] empirical       {ef}",
            f"  Σ w E[f(Δ)] theory          {theory}",
        ]
        if t.lq_cost is not None:
            cost_theory = "—" if t.lq_cost_theory is None else f"{t.lq_cost_theory:.6g}"
            lines += [
                f"  cost Σ w (x'Qx + u'Ru)      {format_estimate(t.lq_cost, no_interval=t.lq_cost_no_interval)}",
                f"  cost theory                 {cost_theory}",
            ]
        if warnings:
            lines += [f"  warning: {w}" for w in self.warnings if not w.startswith("loop ")]  # said per loop above
        return "\n".join(lines)

    def csv_rows(self) -> list[AnalyzeResult]:
        """One single-loop row per loop, its path ``FILE#loop=i`` (``analyze --csv``)."""
        return [dataclasses.replace(lr.result, path=f"{self.path}#loop={lr.loop}") for lr in self.loops]


def _loop_inputs(entry: Any, d: int) -> tuple[np.ndarray, np.ndarray, LoggedWeights, list[str]]:
    """A loop's A, Σ and LQR weights from its logged configuration (f(Δ) taken as Δ without A and Σ)."""
    notes: list[str] = []
    if not isinstance(entry, dict) or "A" not in entry or "Sigma" not in entry:
        notes.append("the log's configuration of this loop has no A and Sigma: f(Δ) is taken as Δ (A = 1, Σ = 1)")
        return np.eye(d), np.eye(d) / d, logged_weights(None), notes
    A, Sigma = np.array(entry["A"], dtype=float), np.array(entry["Sigma"], dtype=float)
    return A, Sigma, logged_weights(entry), notes


def schedule_reads_state(spec: object) -> bool:
    """Whether a logged schedule decides from the loops' states (``max-error-state``)."""
    if not isinstance(spec, str):
        return False
    try:
        return parse_schedule(spec).state_aware
    except AoiTraceError:
        return False


def own_delays_infinite(loop: Loop) -> str | None:
    """Why loop's J = E[f(Δ)] is infinite under every schedule (:meth:`Loop.delays_too_long`), or None: it may be
    finite. The reason starts with :data:`~aoi_trace.analysis.report.IS_INFINITE`.
    """
    rho = loop.delays_too_long()
    if rho is None:
        return None
    return (
        f"{IS_INFINITE}: with ρ(A) = {rho:.3g}, the delays of {loop.channel.spec} are too long for any schedule "
        "(the age at a delivery is at least its delay Y, and E[ρ^{2Y}] = ∞; docs/theory.md §Finiteness)"
    )


def delays_infinite(network: Network, i: int, served: Sequence[bool]) -> str | None:
    """Why loop i's (from 0) J is infinite under the logged schedule, by delays alone, or None: its own
    delays (:func:`own_delays_infinite`), or those of a loop the log shows served (``served[j]``: its
    packets were delivered), during each of which loop i's age grows by the packet's delay.
    """
    loop = network.loops[i]
    own = own_delays_infinite(loop)
    if own is not None:
        return own
    for j, other in enumerate(network.loops):
        if j == i or not served[j]:
            continue
        rho = loop.delays_too_long(other.channel)
        if rho is not None:
            return (
                f"{IS_INFINITE}: with ρ(A) = {rho:.3g}, the delays of loop {j + 1}'s {other.channel.spec}, which the "
                "channel serves, are too long (this loop's age grows by each of its packets' delay Y, and "
                "E[ρ^{2Y}] = ∞; docs/theory.md §Finiteness)"
            )
    return None


def total_infinite(rows: list[tuple[float, str, bool]]) -> str | None:
    """Why a weighted total has no interval for any of its sums, or None: ``rows`` are each loop's (weight,
    label, whether its J is infinite); a loop of positive weight with an infinite J makes the total's."""
    infinite = [label for w, label, inf in rows if w > 0.0 and inf]
    if not infinite:
        return None
    return f"J = E[f(Δ)] of {_listed(infinite)} is infinite for the logged configuration (docs/theory.md §Finiteness)"


def total_no_interval(rows: list[tuple[float, str, str | None]]) -> str | None:
    """Why the weighted total of f(Δ) has no interval, or None: ``rows`` are each loop's (weight,
    label, why its E[f(Δ)] has no interval); a loop of positive weight without one takes the total's."""
    without = [label for w, label, why in rows if w > 0.0 and why is not None]
    if not without:
        return None
    return f"under a schedule that reads the state, E[f(Δ)] of {_listed(without)} may be infinite (ρ(A) >= 1)"


def _listed(labels: list[str]) -> str:
    """``a``, ``a and b``, ``a, b and c``."""
    return labels[0] if len(labels) == 1 else f"{', '.join(labels[:-1])} and {labels[-1]}"


def loop_label(loop: int, name: str) -> str:
    """``loop i (name)``, or ``loop i`` for a loop without a name (whose name is ``loop i``)."""
    return f"loop {loop}" if name == f"loop {loop}" else f"loop {loop} ({name})"


def _weighted(values: list[tuple[float, float | None]]) -> float | None:
    """``Σ w v`` over the loops of positive weight; None when one of them is unknown or infinite."""
    out = []
    for w, v in values:
        if w <= 0.0:
            continue
        if v is None or not math.isfinite(v):
            return None
        out.append(w * v)
    return math.fsum(out)


def logged_theory(network: Network, config: dict[str, Any]) -> tuple[NetworkTheory | None, str | None]:
    """The theory of the logged network under its logged objective, or why there is none.

    What every reader of a network log should show beside its figures (analyze does; the objective
    matters for ``optimal``, whose table depends on it).

    ``optimal`` is solved again; when the log records the table it followed (``table``, its
    digest), the theory is that of the table only if the table solved now is the same one.
    """
    objective = config.get("objective", "error")
    try:
        theory = network_theory(network, objective=objective if isinstance(objective, str) else "error")
    except AoiTraceError as exc:
        return None, f"the theory of the logged {network.schedule.spec} schedule cannot be computed: {exc}"
    if theory.reason:
        return theory, theory.reason
    logged = config.get("table")
    if theory.optimal is not None and isinstance(logged, dict) and logged != logged_table(theory.optimal.table):
        cap = logged.get("cap")
        return None, (
            f"the log followed a decision table (ages 1..{cap}) other than the optimal schedule of its network "
            "and objective solved now (a --table file written for another network?): no theory columns"
        )
    return theory, None


def analyze_network_log(
    path: str | Path, *, validate_crc: bool = True, progress: Callable[[int, int], None] | None = None
) -> NetworkAnalyzeResult:
    """Read a network log and compute each loop's row of ``analyze`` and the weighted total.

    ``progress(slots_done, slots_total)``, if given, is called after each block.
    """
    with open_network_log(path, validate_crc=validate_crc) as log:
        config = log.config or {}
        entries = config.get("loops")
        entries = entries if isinstance(entries, list) and len(entries) == log.loops else [None] * log.loops
        inputs = [_loop_inputs(e, d) for e, (d, _) in zip(entries, log.dims, strict=True)]
        metrics = [LogMetrics(A=A, Sigma=S, Q=w.Q, R=w.R, lq=w.lq) for A, S, w, _ in inputs]
        weight = [
            float(e["weight"]) if isinstance(e, dict) and isinstance(e.get("weight"), int | float) else 1.0
            for e in entries
        ]
        with_cost = all(m.cost_series is not None for m in metrics)
        total = BatchMeans(3 if with_cost else 2)  # Σ w ||e||², Σ w f(Δ)[, Σ w cost]
        done = 0
        for nb in log.blocks():
            n = len(nb.slot)
            rows = np.zeros((total.k, n))
            for m, wt, b in zip(metrics, weight, nb.loops, strict=True):
                m.add(b)
                if wt > 0.0:
                    e = b.x - b.x_hat
                    rows[0] += wt * np.einsum("ij,ij->i", e, e)
                    rows[1] += wt * m.f(b.aoi)
                    if with_cost:
                        assert m.Q is not None and m.R is not None
                        rows[2] += wt * (
                            np.einsum("ij,jk,ik->i", b.x, m.Q, b.x) + np.einsum("ij,jk,ik->i", b.u, m.R, b.u)
                        )
            total.add_rows(rows)
            done += n
            if progress is not None:
                progress(done, log.slots)
        warnings = list(log.warnings)
        slots = log.slots
        served = list(log.served())
    network, why = logged_network(config)
    state_aware = None
    if network is not None and network.schedule.state_aware:
        state_aware = state_aware_reason(network.schedule.spec)
    reader = "schedule" if state_aware or schedule_reads_state(config.get("schedule")) else None
    theory: NetworkTheory | None = None
    by_delays: list[str | None] = [None] * len(metrics)  # why a loop's J is infinite by the delays the log serves
    if network is not None:
        if network.size != len(metrics):
            why = f"the configuration has {network.size} loops, the log {len(metrics)}: no theory columns"
        else:
            theory, why = logged_theory(network, config)
            by_delays = [delays_infinite(network, i, served) for i in range(network.size)]
    rows_out = []
    infinite_j = []  # whether each loop's J is infinite (by the exact theory, or by the delays)
    for i, (m, (A, Sigma, w, notes)) in enumerate(zip(metrics, inputs, strict=True), start=1):
        entry = entries[i - 1] if isinstance(entries[i - 1], dict) else {}
        exact = None
        lq_theory: float | None = None
        why_lq = w.note
        infinite = None  # why J is infinite where no exact theory of the schedule says so
        if theory is not None and theory.loops:
            lt = theory.loops[i - 1]
            infinite_j.append(not lt.finite)
            exact = Exact(
                ef_delta=lt.ef_delta, e_delta=lt.e_delta if math.isfinite(lt.e_delta) else None, finite=lt.finite
            )
            if lt.note:
                notes.append(lt.note)
            if w.lq is not None and lt.lq_cost is not None:
                if math.isfinite(lt.lq_cost):
                    lq_theory = lt.lq_cost
                else:
                    why_lq = "the control cost of the logged configuration is infinite (E[f_W(Δ)] diverges)"
        else:
            infinite = by_delays[i - 1]
            infinite_j.append(infinite is not None)
        result = metrics_result(
            str(path),
            m,
            notes=notes,
            A=A,
            Sigma=Sigma,
            weights=w,
            exact=exact,
            why=why,
            lq_theory=lq_theory,
            why_lq=why_lq,
            channel=entry.get("channel") if isinstance(entry.get("channel"), str) else None,
            policy=None,
            seed=config.get("seed"),
            theorem1_not_applicable=state_aware,
            state_reader=reader,
            infinite=infinite,
        )
        name = str(entry["name"]) if isinstance(entry.get("name"), str) else f"loop {i}"
        rows_out.append(LoopResult(loop=i, name=name, weight=weight[i - 1], result=result))
    merges = max((m._merges() for m in metrics), default=0)  # the longest batches any loop needs
    estimates = total.estimates(merges)
    sq, fa = (nonnegative(Interval.of(e)) for e in estimates[:2])
    cost = nonnegative(Interval.of(estimates[2])) if with_cost else None
    # a loop of positive weight whose J is infinite: none of the sums converges
    labelled = [(lr, loop_label(lr.loop, lr.name), inf) for lr, inf in zip(rows_out, infinite_j, strict=True)]
    sq_why = total_infinite([(lr.weight, label, inf) for lr, label, inf in labelled])
    may = total_no_interval(
        [(lr.weight, label, None if inf else lr.result.ef_delta_no_interval) for lr, label, inf in labelled]
    )
    no_interval = "; ".join(w for w in (sq_why, may) if w is not None) or None
    if sq_why is not None:
        sq = sq.without_interval()
        cost = None if cost is None else cost.without_interval()
    if no_interval is not None:
        fa = fa.without_interval()
    totals = NetworkTotal(
        time_avg_sq_error=sq,
        ef_delta_empirical=fa,
        ef_delta_theory=None
        if theory is None or not theory.loops
        else _weighted([(lt.weight, lt.ef_delta) for lt in theory.loops]),
        lq_cost=cost,
        lq_cost_theory=None
        if theory is None or not theory.loops or not with_cost
        else _weighted([(lt.weight, lt.lq_cost) for lt in theory.loops]),
        ef_delta_no_interval=no_interval,
        sq_error_no_interval=sq_why,
        lq_cost_no_interval=sq_why if cost is not None else None,
    )
    warnings += [f"loop {lr.loop}: {w}" for lr in rows_out for w in lr.result.warnings]
    schedule = config.get("schedule")
    seed = config.get("seed")
    return NetworkAnalyzeResult(
        path=str(path),
        slots=slots,
        schedule=schedule if isinstance(schedule, str) else None,
        seed=seed if isinstance(seed, int) and not isinstance(seed, bool) else None,
        loops=tuple(rows_out),
        total=totals,
        warnings=tuple(warnings),
    )


__all__ = [
    "LoopResult",
    "NetworkAnalyzeResult",
    "NetworkTotal",
    "analyze_network_log",
    "delays_infinite",
    "logged_network",
    "logged_theory",
    "loop_label",
    "own_delays_infinite",
    "schedule_reads_state",
    "total_infinite",
    "total_no_interval",
]
