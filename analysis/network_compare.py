"""Compare two network logs: per loop what ``compare`` gives for two logs, and the weighted total.

Everything is the second log minus the first. The two logs must be of the same loops (the same
number, and each loop's A, Σ, channel and weight): a schedule is better than another only for
the same network. Under two schedules on the same draws (a log and its ``aoi-trace replay
--schedule``, or two ``record`` runs with the same seed), loop i sees the same noise slot by slot
and its k-th packet the same delay, so:

- **per loop**, loop i's blocks of the two logs are compared as two single-loop logs
  (:func:`aoi_trace.analysis.compare.compare_readers`): its squared error paired by slot, its
  E[f(Δ)] by the renewal estimate over its cycles paired by packet index (loop i's cycle k sees
  the same ``Y_{k-1}`` and ``Y_k`` in both, only the other loops' airtime between them differs),
  beside the loop's exact J_i under each schedule (:func:`aoi_trace.network.theory.network_theory`);
- **the weighted total**, as ``analyze`` gives it for one network: the per-slot series
  ``Σ_i w_i ||x_i - x̂_i||²`` and ``Σ_i w_i f_i(Δ_i)``, their time averages and the difference
  paired by slot (one series' batch means, so the loops' correlation through the channel is
  accounted for), beside ``Σ_i w_i J_i``. Paired when every loop shares its noise and delays;
  else the Welch difference of the two averages.

``better`` (per loop and for the total) is decided on E[f(Δ)], as for one loop; on the squared error
when a schedule is state-aware (``max-error-state``), whose loops' error is not E[f(Δ)]. Under such
a schedule a loop with ρ(A) >= 1 may have an infinite E[f(Δ)]: its E[f(Δ)] (and the difference) get
no interval, and so do the total's Σ w E[f(Δ)] and its difference when such a loop is in it
(``ef_delta_no_interval`` says why, :func:`~aoi_trace.analysis.network.total_no_interval`).
A loop whose J is infinite by the exact theory (docs/theory.md §Finiteness), or, under a schedule
without one, by its delays or a served loop's (:func:`~aoi_trace.analysis.network.delays_infinite`), has no
interval for its squared error and E[f(Δ)] (as for one loop, :mod:`aoi_trace.analysis.compare`), and a total
with such a loop of positive weight none for either of its sums (``sq_error_no_interval``,
``ef_delta_no_interval``); a difference without an interval ranks nothing (``better`` null,
``unranked`` says why).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from aoi_trace.analysis.compare import CompareResult, Difference, compare_readers, different_systems, series_comparison
from aoi_trace.analysis.draws import aligned
from aoi_trace.analysis.metrics import BatchMeans
from aoi_trace.analysis.network import (
    delays_infinite,
    logged_network,
    loop_label,
    schedule_reads_state,
    total_infinite,
    total_no_interval,
)
from aoi_trace.analysis.report import Interval, format_estimate, no_interval_note
from aoi_trace.block import Block
from aoi_trace.errors import AoiTraceError, ConfigError
from aoi_trace.model import FTable
from aoi_trace.network.theory import NetworkTheory, network_theory
from aoi_trace.recorders.mcaplog.network_reader import NetworkLogReader, open_network_log


class _LoopLog:
    """Loop i of an open network log, seen as a single-loop log (what :func:`compare_readers` reads)."""

    def __init__(self, log: NetworkLogReader, loop: int, entry: dict[str, Any], schedule: str | None) -> None:
        self.path = Path(f"{log.path}#loop={loop}")
        self.config: dict[str, Any] = {**entry, "policy": schedule}
        self.d, self.q = log.dims[loop - 1]
        self.has_noise = log.has_noise[loop - 1]
        self.slots = log.slots
        self.warnings: list[str] = []  # the log's own are said once, for the whole log
        self._log, self._loop = log, loop

    def blocks(self) -> Iterator[Block]:
        return self._log.loop_blocks(self._loop)


@dataclass(frozen=True, kw_only=True)
class NetworkSide:
    """One network log of a comparison, and its weighted totals."""

    path: str
    schedule: str | None
    seed: int | None
    slots: int
    time_avg_sq_error: Interval  # Σ w ||x - x̂||², averaged over the slots
    ef_delta_empirical: Interval  # Σ w f(Δ), averaged over the slots
    ef_delta_theory: float | None  # Σ w J
    ef_delta_no_interval: str | None = None  # why Σ w E[f(Δ)] has no interval (total_no_interval)
    sq_error_no_interval: str | None = None  # why Σ w ||x - x̂||² has no interval (a loop's J is infinite)

    def to_json(self) -> dict[str, Any]:
        return {
            "path": self.path,
            "schedule": self.schedule,
            "seed": self.seed,
            "slots": self.slots,
            "time_avg_sq_error": self.time_avg_sq_error.to_json(),
            "ef_delta_empirical": self.ef_delta_empirical.to_json(),
            "ef_delta_theory": self.ef_delta_theory,
            "ef_delta_no_interval": self.ef_delta_no_interval,
            "sq_error_no_interval": self.sq_error_no_interval,
        }


@dataclass(frozen=True, kw_only=True)
class LoopComparison:
    """Loop i's comparison: its number, name and weight, and the single-loop comparison of its blocks."""

    loop: int
    name: str
    weight: float
    result: CompareResult

    def to_json(self) -> dict[str, Any]:
        """``loop``, ``name``, ``weight``, then every key of the single-loop ``compare --json``."""
        return {"loop": self.loop, "name": self.name, "weight": self.weight, **self.result.to_json()}


@dataclass(frozen=True, kw_only=True)
class NetworkTotalComparison:
    """The weighted totals' differences (second minus first), paired by slot when the draws are shared."""

    paired: bool
    paired_slots: int
    sq_error_difference: Difference
    ef_delta_difference: Difference
    sq_error_difference_unpaired: Difference
    ef_delta_difference_unpaired: Difference
    ef_delta_theory_difference: float | None
    better: str | None
    better_by_sq_error: str | None
    ranked_on: str = "ef_delta"  # what ``better`` is decided on: "sq_error" under a state-aware schedule
    ef_delta_no_interval: str | None = None  # why the differences of Σ w E[f(Δ)] have no interval
    sq_error_no_interval: str | None = None  # why the differences of Σ w ||x - x̂||² have no interval
    unranked: str | None = None  # why the totals are not ranked: the difference ranked on has no interval

    @property
    def sq_error_width_ratio(self) -> float | None:
        """How many times wider the unpaired interval of the squared error's total is."""
        return _ratio(self.sq_error_difference_unpaired, self.sq_error_difference)

    @property
    def ef_delta_width_ratio(self) -> float | None:
        """How many times wider the unpaired interval of Σ w E[f(Δ)] is."""
        return _ratio(self.ef_delta_difference_unpaired, self.ef_delta_difference)

    def to_json(self) -> dict[str, Any]:
        return {
            "paired": self.paired,
            "paired_slots": self.paired_slots,
            "sq_error_difference": self.sq_error_difference.to_json(),
            "ef_delta_difference": self.ef_delta_difference.to_json(),
            "sq_error_difference_unpaired": self.sq_error_difference_unpaired.to_json(),
            "ef_delta_difference_unpaired": self.ef_delta_difference_unpaired.to_json(),
            "sq_error_width_ratio": self.sq_error_width_ratio,
            "ef_delta_width_ratio": self.ef_delta_width_ratio,
            "ef_delta_theory_difference": self.ef_delta_theory_difference,
            "better": self.better,
            "better_by_sq_error": self.better_by_sq_error,
            "ranked_on": self.ranked_on,
            "ef_delta_no_interval": self.ef_delta_no_interval,
            "sq_error_no_interval": self.sq_error_no_interval,
            "unranked": self.unranked,
        }


@dataclass(frozen=True, kw_only=True)
class NetworkCompareResult:
    """``aoi-trace compare`` of two network logs: one comparison per loop and the weighted total."""

    first: NetworkSide
    second: NetworkSide
    paired: bool  # every loop shares its noise and delays
    loops: tuple[LoopComparison, ...]
    total: NetworkTotalComparison
    warnings: list[str]

    def to_json(self) -> dict[str, Any]:
        """``compare --json`` of network logs: ``first``, ``second``, ``loops`` (one object per loop), ``total``."""
        return {
            "first": self.first.to_json(),
            "second": self.second.to_json(),
            "paired": self.paired,
            "loops": [lc.to_json() for lc in self.loops],
            "total": {
                "first": {k: v for k, v in self.first.to_json().items() if k not in ("path", "schedule", "seed")},
                "second": {k: v for k, v in self.second.to_json().items() if k not in ("path", "schedule", "seed")},
                **self.total.to_json(),
            },
            "warnings": self.warnings,
        }

    def text(self) -> str:
        return format_network_comparison(self)


def _entries(log: NetworkLogReader) -> list[dict[str, Any]]:
    entries = (log.config or {}).get("loops")
    if isinstance(entries, list) and len(entries) == log.loops:
        return [e if isinstance(e, dict) else {} for e in entries]
    return [{} for _ in range(log.loops)]


def _weight(entry: dict[str, Any]) -> float:
    w = entry.get("weight")
    return float(w) if isinstance(w, int | float) and not isinstance(w, bool) else 1.0


def _loops_finite(
    log: NetworkLogReader, config: dict[str, Any] | None, theory: NetworkTheory | None
) -> list[bool | None]:
    """Whether each loop's J is finite: by the exact theory where there is one, else False for a loop
    whose delays or a served loop's make it infinite (:func:`delays_infinite`), None (not known)."""
    if theory is not None:
        return [lt.finite for lt in theory.loops]
    network, _ = logged_network(config)
    if network is None or network.size != log.loops:
        return [None] * log.loops
    served = log.served()
    return [False if delays_infinite(network, i, served) is not None else None for i in range(network.size)]


def _theory(config: dict[str, Any] | None) -> NetworkTheory | None:
    network, _ = logged_network(config)
    if network is None:
        return None
    try:
        theory = network_theory(network)
    except AoiTraceError:
        return None
    return theory if theory.loops else None


def check_same_loops(log_a: NetworkLogReader, log_b: NetworkLogReader) -> None:
    """Refuse two network logs that are not of the same loops, in one sentence."""
    pa, pb = log_a.path, log_b.path
    if log_a.loops != log_b.loops:
        raise ConfigError(
            f"{pa} has {log_a.loops} loops and {pb} {log_b.loops}: compare ranks schedules of the same loops"
        )
    for i, (ea, eb, (da, _), (db, _)) in enumerate(
        zip(_entries(log_a), _entries(log_b), log_a.dims, log_b.dims, strict=True), start=1
    ):
        why = different_systems(ea, eb, da, db)
        if why is None and _weight(ea) != _weight(eb):
            why = f"it has weight {_weight(ea):g} and {_weight(eb):g}"
        if why is not None:
            raise ConfigError(
                f"loop {i} of {pa} and of {pb} differ ({why}): compare ranks schedules of the same loops"
            )


def compare_network_logs(first: str | Path, second: str | Path, *, validate_crc: bool = True) -> NetworkCompareResult:
    """Compare two network logs (see the module docstring)."""
    with (
        open_network_log(first, validate_crc=validate_crc) as log_a,
        open_network_log(second, validate_crc=validate_crc) as log_b,
    ):
        return compare_network_readers(log_a, log_b)


def compare_network_readers(log_a: NetworkLogReader, log_b: NetworkLogReader) -> NetworkCompareResult:
    """:func:`compare_network_logs` on two open network logs (each read 2N + 1 times for N loops)."""
    check_same_loops(log_a, log_b)
    config_a, config_b = log_a.config or {}, log_b.config or {}
    sched_a, sched_b = (c.get("schedule") if isinstance(c.get("schedule"), str) else None for c in (config_a, config_b))
    th_a, th_b = _theory(config_a), _theory(config_b)
    finite_a, finite_b = _loops_finite(log_a, config_a, th_a), _loops_finite(log_b, config_b, th_b)
    entries_a, entries_b = _entries(log_a), _entries(log_b)
    notes = [f"first: {w}" for w in log_a.warnings] + [f"second: {w}" for w in log_b.warnings]
    aware = next((s for s in (sched_a, sched_b) if schedule_reads_state(s)), None)
    readers = tuple("schedule" if schedule_reads_state(s) else None for s in (sched_a, sched_b))
    loops = []
    for i in range(1, log_a.loops + 1):
        ja = None if th_a is None else th_a.loops[i - 1].ef_delta
        jb = None if th_b is None else th_b.loops[i - 1].ef_delta
        theories = tuple(None if j is None or not math.isfinite(j) else j for j in (ja, jb))
        fa, fb = finite_a[i - 1], finite_b[i - 1]
        res = compare_readers(
            _LoopLog(log_a, i, entries_a[i - 1], sched_a),  # type: ignore[arg-type]
            _LoopLog(log_b, i, entries_b[i - 1], sched_b),  # type: ignore[arg-type]
            theories=(theories[0], theories[1]),
            readers=(readers[0], readers[1]),
            finite=(fa, fb),
            rank_on="sq_error" if aware is not None else "ef_delta",
        )
        notes += [f"loop {i}: {w}" for w in res.warnings]
        entry = entries_a[i - 1]
        name = str(entry["name"]) if isinstance(entry.get("name"), str) else f"loop {i}"
        loops.append(LoopComparison(loop=i, name=name, weight=_weight(entry), result=res))
    paired = all(lc.result.noise_shared and lc.result.channel_shared for lc in loops)
    weights = [_weight(e) for e in entries_a]
    fs = [FTable(np.asarray(e.get("A", np.eye(d)), dtype=float), np.asarray(e.get("Sigma", np.eye(d) / d), dtype=float))
          for e, (d, _) in zip(entries_a, log_a.dims, strict=True)]  # fmt: skip
    sides, diffs = _total_pass(log_a, log_b, weights, fs)
    rate = min(lc.result.first.packets + lc.result.second.packets for lc in loops) / max(
        2 * min(log_a.slots, log_b.slots), 1
    )
    sq = series_comparison(sides[0][0], sides[1][0], diffs[0], rate, is_paired=paired)
    ef = series_comparison(sides[0][1], sides[1][1], diffs[1], rate, is_paired=paired)
    (sq_why_a, why_a), (sq_why_b, why_b) = (_total_why(loops, side) for side in ("first", "second"))
    why_total = "; ".join(dict.fromkeys(w for w in (why_a, why_b) if w is not None)) or None
    sq_why_total = "; ".join(dict.fromkeys(w for w in (sq_why_a, sq_why_b) if w is not None)) or None
    for key, sq_why, why_side in (("first", sq_why_a, why_a), ("second", sq_why_b, why_b)):
        if sq_why is not None:
            notes.append(
                f"{key}: {sq_why}: the totals Σ w ||x - x̂||² and Σ w f(Δ) hold it, so their time averages do not "
                "converge and get no interval, and neither do the differences of them"
            )
        elif why_side is not None:
            notes.append(f"{key}: {no_interval_note(why_side, 'its Σ w E[f(Δ)] and the difference of the totals')}")
    if why_total is not None:  # a difference with a possibly infinite term: no interval
        ef = (_no_interval(ef[0], why_a), _no_interval(ef[1], why_b),
              replace(ef[2], ci95_low=math.nan, ci95_high=math.nan),
              replace(ef[3], ci95_low=math.nan, ci95_high=math.nan))  # fmt: skip
    if sq_why_total is not None:  # a difference of averages that do not converge: no interval
        sq = (_no_interval(sq[0], sq_why_a), _no_interval(sq[1], sq_why_b),
              replace(sq[2], ci95_low=math.nan, ci95_high=math.nan),
              replace(sq[3], ci95_low=math.nan, ci95_high=math.nan))  # fmt: skip
    unranked = None
    if aware is not None and sq_why_total is not None:
        unranked = (
            f"the difference of Σ w ||x - x̂||² has no interval ({_whose(sq_why_a, sq_why_b)} "
            f"{_converges(sq_why_a, sq_why_b)}), so the data show neither log better"
        )
    elif aware is None and why_total is not None:
        unranked = (
            f"the difference of Σ w E[f(Δ)] has no interval ({_whose(why_a, why_b)} Σ w E[f(Δ)] has none), "
            "so the data show neither log better"
        )
        notes.append(f"the totals are not ranked: {unranked}")
    if aware is not None:
        ranked_all = unranked is None and all(lc.result.unranked is None for lc in loops)
        where = "" if ranked_all else " where its difference has an interval"
        notes.append(
            f"{aware} decides from the loops' states, so Theorem 1 does not hold for it and E[f(Δ)] is not their "
            f"error: the loops and the total are ranked on the squared error{where}"
        )
    t_a = None if th_a is None else _finite(th_a.ef_delta)
    t_b = None if th_b is None else _finite(th_b.ef_delta)
    total = NetworkTotalComparison(
        paired=paired,
        paired_slots=diffs[0].n if paired else 0,
        sq_error_difference=sq[2],
        ef_delta_difference=ef[2],
        sq_error_difference_unpaired=sq[3],
        ef_delta_difference_unpaired=ef[3],
        ef_delta_theory_difference=None if t_a is None or t_b is None else t_b - t_a,
        better=None if unranked else (sq[2] if aware is not None else ef[2]).better(),
        better_by_sq_error=sq[2].better(),
        ranked_on="sq_error" if aware is not None else "ef_delta",
        ef_delta_no_interval=why_total,
        sq_error_no_interval=sq_why_total,
        unranked=unranked,
    )
    if not paired:
        notes.append("the logs do not share every loop's noise and delays: the totals are compared unpaired")
    seed_a, seed_b = config_a.get("seed"), config_b.get("seed")
    return NetworkCompareResult(
        first=NetworkSide(
            path=str(log_a.path), schedule=sched_a, seed=seed_a if isinstance(seed_a, int) else None,
            slots=log_a.slots, time_avg_sq_error=sq[0], ef_delta_empirical=ef[0], ef_delta_theory=t_a,
            ef_delta_no_interval=why_a, sq_error_no_interval=sq_why_a,
        ),  # fmt: skip
        second=NetworkSide(
            path=str(log_b.path), schedule=sched_b, seed=seed_b if isinstance(seed_b, int) else None,
            slots=log_b.slots, time_avg_sq_error=sq[1], ef_delta_empirical=ef[1], ef_delta_theory=t_b,
            ef_delta_no_interval=why_b, sq_error_no_interval=sq_why_b,
        ),  # fmt: skip
        paired=paired,
        loops=tuple(loops),
        total=total,
        warnings=notes,
    )


def _total_why(loops: list[LoopComparison], side: str) -> tuple[str | None, str | None]:
    """Why one log's total Σ w ||x - x̂||² and why its Σ w E[f(Δ)] have no interval (None: they keep one):
    a loop of positive weight whose J is infinite takes both; one whose E[f(Δ)] may be infinite the latter."""
    summaries = [(lc.weight, loop_label(lc.loop, lc.name), getattr(lc.result, side)) for lc in loops]
    sq_why = total_infinite([(w, label, s.sq_error_no_interval is not None) for w, label, s in summaries])
    may = total_no_interval([(w, label, s.ef_delta_no_interval if s.sq_error_no_interval is None else None)
                             for w, label, s in summaries])  # fmt: skip
    return sq_why, "; ".join(w for w in (sq_why, may) if w is not None) or None


def _no_interval(i: Interval, why: str | None) -> Interval:
    """``i`` without its interval when there is a reason (``why``) it has none."""
    return i if why is None else i.without_interval()


def _finite(x: float | None) -> float | None:
    return x if x is not None and math.isfinite(x) else None


def _total_rows(log: NetworkLogReader, weights: list[float], fs: list[FTable]) -> Iterator[tuple[np.ndarray, ...]]:
    """Per slot: ``Σ w ||x - x̂||²`` and ``Σ w f(Δ)`` over the loops of positive weight."""
    for nb in log.blocks():
        sq, f = np.zeros(len(nb.slot)), np.zeros(len(nb.slot))
        for w, table, b in zip(weights, fs, nb.loops, strict=True):
            if w > 0.0:
                e = b.x - b.x_hat
                sq += w * np.einsum("ij,ij->i", e, e)
                f += w * table(b.aoi)
        yield sq, f


def _total_pass(
    log_a: NetworkLogReader, log_b: NetworkLogReader, weights: list[float], fs: list[FTable]
) -> tuple[tuple[tuple[BatchMeans, BatchMeans], tuple[BatchMeans, BatchMeans]], tuple[BatchMeans, BatchMeans]]:
    """Both logs' total series (each side's and their per-slot difference over the common slots)."""
    sides = ((BatchMeans(1), BatchMeans(1)), (BatchMeans(1), BatchMeans(1)))
    diffs = (BatchMeans(1), BatchMeans(1))
    for ra, rb in aligned(_total_rows(log_a, weights, fs), _total_rows(log_b, weights, fs)):
        for side, rows in ((sides[0], ra), (sides[1], rb)):
            if rows is not None:
                for bm, col in zip(side, rows, strict=True):
                    bm.add(col[:, None])
        if ra is not None and rb is not None:
            for bm, ca, cb in zip(diffs, ra, rb, strict=True):
                bm.add((cb - ca)[:, None])
    return sides, diffs


# --------------------------------------------------------------------------- the text
def format_network_comparison(rep: NetworkCompareResult) -> str:
    """A readable report of :func:`compare_network_logs`: each loop as two logs', then the total."""
    lines = []
    for key, side in (("first", rep.first), ("second", rep.second)):
        lines.append(
            f"{key:<7} {side.path}   {side.schedule or '—'}, {len(rep.loops)} loops, {side.slots:,} slots"
        )
    lines.append(
        "paired: every loop's noise slot by slot and delays packet by packet"
        if rep.paired
        else "unpaired: the logs do not share every loop's noise and delays"
    )
    for lc in rep.loops:
        lines.append(f"loop {lc.loop} ({lc.name}, weight {lc.weight:g})")
        lines += ["  " + line for line in lc.result.text().splitlines()[2:]]  # the paths are said once, above
    t = rep.total
    lines.append("total (weighted)")
    for title, first, second, diff, unpaired, ratio, theory, why, what in (
        ("time-average Σ w ||x - x̂||²", rep.first.time_avg_sq_error, rep.second.time_avg_sq_error,
         t.sq_error_difference, t.sq_error_difference_unpaired, t.sq_error_width_ratio, False,
         (rep.first.sq_error_no_interval, rep.second.sq_error_no_interval, t.sq_error_no_interval),
         _converges(rep.first.sq_error_no_interval, rep.second.sq_error_no_interval)),
        ("Σ w E[f(Δ)], the per-slot average", rep.first.ef_delta_empirical, rep.second.ef_delta_empirical,
         t.ef_delta_difference, t.ef_delta_difference_unpaired, t.ef_delta_width_ratio, True,
         (rep.first.ef_delta_no_interval, rep.second.ef_delta_no_interval, t.ef_delta_no_interval),
         "Σ w E[f(Δ)] has no interval"),
    ):  # fmt: skip
        lines.append(f"  {title}")
        lines.append(f"    first            {format_estimate(first, no_interval=why[0])}")
        lines.append(f"    second           {format_estimate(second, no_interval=why[1])}")
        shown = Interval(mean=_num(diff.mean), ci95_low=_num(diff.ci95_low), ci95_high=_num(diff.ci95_high))
        tail = ""
        if diff.paired and why[2] is None:
            tail = f"   paired by slot; unpaired [{_g(unpaired.ci95_low)}, {_g(unpaired.ci95_high)}]"
            if ratio is not None:
                tail += f", {ratio:.3g}× wider"
        elif diff.paired:
            tail = "   paired by slot"
        diff_why = None if why[2] is None else f"{_whose(why[0], why[1])} {what}, above"
        lines.append(f"    second − first   {format_estimate(shown, signed=True, no_interval=diff_why)}{tail}")
        t_a, t_b = rep.first.ef_delta_theory, rep.second.ef_delta_theory
        if theory and t_a is not None and t_b is not None and t.ef_delta_theory_difference is not None:
            lines.append(f"    theory           {t_a:.6g}, {t_b:.6g}; difference {t.ef_delta_theory_difference:+.6g}")
    if t.unranked:
        lines.append(f"not ranked: {t.unranked}")
        return "\n".join(lines)
    names = {"first": rep.first.schedule, "second": rep.second.schedule}
    on = "Σ w ||x - x̂||²" if t.ranked_on == "sq_error" else "Σ w E[f(Δ)]"
    lines.append(
        f"better at 95 % (on {on}): the {t.better} ({names[t.better] or 'its schedule'})"
        if t.better
        else f"better at 95 % (on {on}): neither (the interval of the difference contains 0)"
    )
    return "\n".join(lines)


def _whose(first: str | None, second: str | None) -> str:
    """Whose total has a reason: "the first log's", "the second log's" or "both logs'"."""
    return "both logs'" if first and second else ("the first log's" if first else "the second log's")


def _converges(first: str | None, second: str | None) -> str:
    """That the total of the log(s) with a reason does not converge."""
    return "totals do not converge" if first and second else "total does not converge"


def _ratio(unpaired: Difference, paired: Difference) -> float | None:
    if not paired.paired or not paired.width > 0 or not math.isfinite(unpaired.width):
        return None
    return unpaired.width / paired.width


def _num(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _g(x: float) -> str:
    return f"{x:+.6g}" if math.isfinite(x) else "—"


__all__ = [
    "LoopComparison",
    "NetworkCompareResult",
    "NetworkSide",
    "NetworkTotalComparison",
    "check_same_loops",
    "compare_network_logs",
    "compare_network_readers",
]
