"""Analyze: the metrics of a log next to the exact theory of its configuration (``aoi-trace analyze``).

:func:`analyze_log` returns an :class:`AnalyzeResult`, whose :meth:`~AnalyzeResult.to_json` is one
object of ``analyze --json``: its fields in order, an :class:`Interval` as ``{"mean", "ci95_low",
"ci95_high"}``. A new metric is one more field (with a default, so that nothing else changes
shape), filled in by :func:`analyze_log`; ``to_json`` follows, and ``CSV_COLUMNS`` and
:func:`format_row` say where it shows in the CSV and the text.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from aoi_trace.analysis.metrics import Estimate, LoggedWeights, LogMetrics, logged_weights
from aoi_trace.config import RunConfig
from aoi_trace.control import cost_renewal, lq_cost
from aoi_trace.errors import AoiTraceError
from aoi_trace.model import excited_spectral_radius
from aoi_trace.policies import is_state_aware_spec, state_aware_reason
from aoi_trace.recorders.log_delays import logged_channel, run_config
from aoi_trace.recorders.mcaplog.reader import open_log
from aoi_trace.theory import e_delta, ef_delta

ESTIMATE_KEYS = ("time_avg_sq_error", "ef_delta_empirical", "e_delta_empirical")
RHO_TOL = 1e-9  # ρ within this of 1 counts as 1: f(Δ) is then unbounded (a marginal mode)
IS_INFINITE = "E[f(Δ)] is infinite"  # how state_aware_no_interval's reason starts when it is not merely possible
J_INFINITE = "J = E[f(Δ)] is infinite for the logged configuration (docs/theory.md §Finiteness)"  # by the exact theory


def state_aware_no_interval(
    A: NDArray[np.float64], Sigma: NDArray[np.float64], reader: str | None, *, finite: bool | None = None
) -> str | None:
    """Why the time average of f(Δ) gets no interval under a state-aware rule, or None: it keeps one.

    ``reader`` is what reads the state, ``"policy"`` (``error-threshold``) or ``"schedule"``
    (``max-error-state``), or None for an age-based rule (None is returned: its finiteness is the
    theory's). ρ is A's spectral radius on the subspace the noise excites (the growth rate of f,
    :func:`aoi_trace.model.excited_spectral_radius`; ρ(A) where Σ is of full rank). With ρ < 1, f is
    bounded and its average converges. With ρ >= 1, f(Δ) grows like ρ^{2Δ}:

    - a schedule that reads the state bounds no loop's wait: a loop waits while its error is small,
      and its error can stay small at a large age (when the noise happens to cancel), so the age's
      tail follows the errors, which nothing in the log bounds; E[f(Δ)] may be infinite.
    - ``error-threshold`` waits at most M slots after a delivery, so Δ <= Y_{k-1} + M + Y_k and E[f(Δ)]
      is finite exactly when it is for the age-based policies with waits <= M (docs/theory.md
      §Finiteness): ``finite`` says whether (the logged configuration's renewal terms); True, the
      interval stays; False, E[f(Δ)] is infinite; None (not known), it may be.
    """
    if reader is None:
        return None
    rho = excited_spectral_radius(np.atleast_2d(A), np.atleast_2d(Sigma))
    if rho < 1.0 - RHO_TOL or (reader == "policy" and finite is True):
        return None
    if reader == "policy" and finite is False:
        return (
            f"{IS_INFINITE}: with ρ(A) = {rho:.3g}, the channel's delays are too long for any waits, "
            "the policy's of at most --max-wait slots included (docs/theory.md §Finiteness)"
        )
    return f"under a {reader} that reads the state, E[f(Δ)] may be infinite (ρ(A) = {rho:.3g})"


NO_INTERVAL_WHY = (
    "with ρ(A) >= 1, f(Δ) is unbounded (it grows like ρ^{2Δ}, like a power of Δ at ρ = 1) and, when the sampling "
    "follows the state with no bound on the waits, the age's tail is not bounded by anything the log can show, so "
    "the time average of f(Δ) may not converge (the squared error keeps its interval)"
)
INFINITE_WHY = (
    "the time averages of ||x - x̂||² and f(Δ) do not converge (the error during a transmission grows as f(Δ) "
    "does, whatever the sampling), so they get no interval"
)


def no_interval_note(reason: str, figures: str = "E[f(Δ)], ||x - x̂||² - f(Δ) and tr(PΣ) + E[f_W(Δ)]") -> str:
    """The warning that says why ``figures`` get no interval (``reason``: :func:`state_aware_no_interval`)."""
    return f"{figures} get no interval: {reason}; {NO_INTERVAL_WHY}"


@dataclass(frozen=True, kw_only=True)
class Interval:
    """A mean and its 95 % interval, None where not finite (too few batches, an empty log)."""

    mean: float | None
    ci95_low: float | None
    ci95_high: float | None

    @classmethod
    def of(cls, e: Estimate) -> Interval:
        j = e.to_json()
        return cls(mean=j["mean"], ci95_low=j["ci95_low"], ci95_high=j["ci95_high"])

    def to_json(self) -> dict[str, float | None]:
        return {"mean": self.mean, "ci95_low": self.ci95_low, "ci95_high": self.ci95_high}

    def without_interval(self) -> Interval:
        """The mean alone: for an average the data give no interval (one that may not converge)."""
        return Interval(mean=self.mean, ci95_low=None, ci95_high=None)


def _json(value: Any) -> Any:
    if isinstance(value, Interval):
        return value.to_json()
    if isinstance(value, tuple):
        return list(value)
    return value


@dataclass(frozen=True, kw_only=True)
class AnalyzeResult:
    """One log's row of ``aoi-trace analyze`` (the fields in the order of ``--json``)."""

    path: str
    slots: int
    packets: int
    time_avg_sq_error: Interval
    ef_delta_empirical: Interval
    e_delta_empirical: Interval
    ef_delta_renewal: float | None
    aoi_consistent: bool
    aoi_mismatches: int
    theorem1_consistent: bool | None
    sq_error_minus_ef_delta: Interval
    batches: int
    batch_slots: int
    warnings: tuple[str, ...]
    ef_delta_theory: float | None
    e_delta_theory: float | None
    channel: str | None
    policy: str | None
    seed: int | None
    corollary_consistent: bool | None
    # the control cost (docs/theory.md §The control cost): None without the logged Q and R
    lq_cost: Interval | None = None
    lq_cost_from_aoi: Interval | None = None  # tr(PΣ) + f_W(Δ) averaged with the logged AoI
    lq_cost_theory: float | None = None  # tr(PΣ) + E[f_W(Δ)] of the logged policy
    lq_cost_consistent: bool | None = None  # the cost's and lq_cost_from_aoi's 95 % intervals overlap
    # why Theorem 1 does not apply (the sampling depends on the state), or None: then it is tested
    theorem1_not_applicable: str | None = None
    # why the E[f(Δ)] figures (ef_delta_empirical, sq_error_minus_ef_delta, lq_cost_from_aoi) have no
    # interval under a state-aware rule (ρ(A) >= 1: E[f(Δ)] may be, or is, infinite), or under a network
    # schedule without a theory for a loop whose own delays make it infinite (metrics_result's infinite), or None
    ef_delta_no_interval: str | None = None

    def to_json(self) -> dict[str, Any]:
        """One object of ``analyze --json``: every field, in order."""
        return {f.name: _json(getattr(self, f.name)) for f in dataclasses.fields(self)}

    def text(self) -> str:
        return format_row(self)


def logged_run(
    config: dict[str, Any] | None, weights: LoggedWeights | None = None, *, log: str | Path | None = None
) -> tuple[RunConfig | None, str | None]:
    """The RunConfig of a logged configuration, or why there is none.

    ``log`` is the log's path: measured delays the channel names are looked for beside it too
    (:func:`aoi_trace.recorders.log_delays.logged_channel`).

    Where the logged K is the LQR gain of the logged Q and R (``weights.lq``), the system is rebuilt
    from Q and R, so that a policy optimal for the control cost is rebuilt as it was recorded.
    """
    if not config or "channel" not in config or "policy" not in config:
        return None, "the log's configuration names no channel and policy: no theory columns"
    weights = logged_weights(config) if weights is None else weights
    gain = {"Q": config["Q"], "R": config["R"]} if weights.lq is not None else {"K": config.get("K", 0)}
    try:
        cfg = run_config(
            {
                "A": config["A"],
                "B": config.get("B"),
                "sigma": config["Sigma"],
                **gain,
                "channel": logged_channel(config, log),
                "policy": config["policy"],
                "max_wait": config.get("max_wait"),
                "objective": config.get("objective"),
            }
        )
    except (AoiTraceError, KeyError, TypeError) as exc:
        return None, f"the theory of the logged configuration cannot be computed: {exc}"
    return cfg, None


def theory_of(
    config: dict[str, Any] | None, *, log: str | Path | None = None
) -> tuple[float | None, float | None, str | None]:
    """(E[f(Δ)], E[Δ], why-not) of a logged configuration (of the log ``log``); None where not finite or computable."""
    cfg, why = logged_run(config, log=log)
    if cfg is None:
        return None, None, why
    if cfg.policy.state_aware:
        return None, None, theorem1_reason(cfg)
    ef = ef_delta(cfg.terms, cfg.policy.waits)
    return (ef if math.isfinite(ef) else None), e_delta(cfg.channel.pair_law(), cfg.policy.waits), None


def theorem1_reason(cfg: RunConfig) -> str:
    """Why Theorem 1 does not hold for a run of a state-aware policy, saying whether its error's average
    has an interval (not where E[f(Δ)] is infinite, past docs/theory.md §Finiteness's boundary)."""
    return state_aware_reason(cfg.policy.spec, error_converges=cfg.terms.finite)


def cost_theory_of(cfg: RunConfig | None, weights: LoggedWeights) -> tuple[float | None, str | None]:
    """(tr(PΣ) + E[f_W(Δ)], why-not) of a logged run; None where there is no closed form or it is infinite."""
    if weights.lq is None or cfg is None:
        return None, weights.note
    if cfg.policy.state_aware:
        return None, theorem1_reason(cfg)
    terms = cfg.cost_terms if cfg.cost_terms is not None else cost_renewal(cfg.system, cfg.channel, cfg.max_wait)
    value = lq_cost(cfg.system, terms, cfg.policy.waits)
    if not math.isfinite(value):
        return None, "the control cost of the logged configuration is infinite (E[f_W(Δ)] diverges)"
    return value, None


def lq_theory_of(config: dict[str, Any] | None, *, log: str | Path | None = None) -> tuple[float | None, str | None]:
    """(tr(PΣ) + E[f_W(Δ)], why-not) of a logged configuration (the Rerun sink's theory line of the cost)."""
    weights = logged_weights(config)
    if weights.lq is None:
        return None, weights.note
    cfg, why = logged_run(config, weights, log=log)
    return cost_theory_of(cfg, weights) if cfg is not None else (None, why)


def nonnegative(i: Interval) -> Interval:
    """The interval of a non-negative quantity, cut at 0 (docs/theory.md §Confidence intervals)."""
    if i.ci95_low is None or i.ci95_low >= 0.0:
        return i
    return Interval(mean=i.mean, ci95_low=0.0, ci95_high=i.ci95_high)


def _cost_interval(value: dict[str, float | None] | None, *, converges: bool) -> Interval | None:
    """A cost average's interval: non-negative, and none where the average does not converge."""
    if value is None:
        return None
    i = nonnegative(Interval(**value))
    return i if converges else i.without_interval()


def is_orthogonal(A: NDArray[np.float64]) -> bool:
    return bool(np.allclose(A.T @ A, np.eye(A.shape[0]), atol=1e-12))


def analyze_log(
    path: str | Path, *, validate_crc: bool = True, progress: Callable[[int, int], None] | None = None
) -> AnalyzeResult:
    """Read a log and compute every metric of ``analyze --json`` (one row).

    ``progress(slots_done, slots_total)``, if given, is called after each block.
    """
    with open_log(path, validate_crc=validate_crc) as log:
        config = log.config
        notes: list[str] = []
        if config is None or "A" not in config or "Sigma" not in config:
            notes.append("the log has no aoi_trace.config with A and Sigma: f(Δ) is taken as Δ (A = 1, Σ = 1)")
            A, Sigma = np.eye(log.d), np.eye(log.d) / log.d
        else:
            A, Sigma = np.array(config["A"], dtype=float), np.array(config["Sigma"], dtype=float)
        weights = logged_weights(config)
        metrics = LogMetrics(A=A, Sigma=Sigma, Q=weights.Q, R=weights.R, lq=weights.lq)
        done = 0
        for block in log.blocks():
            metrics.add(block)
            done += len(block)
            if progress is not None:
                progress(done, log.slots)
        notes = list(log.warnings) + notes
    cfg, why = logged_run(config, weights, log=path)
    exact = None
    state_aware: str | None = None
    if cfg is not None and cfg.policy.state_aware:
        state_aware = why = theorem1_reason(cfg)
    elif cfg is not None:
        ef = ef_delta(cfg.terms, cfg.policy.waits)
        exact = Exact(ef_delta=ef, e_delta=e_delta(cfg.channel.pair_law(), cfg.policy.waits), finite=cfg.terms.finite)
    lq_theory, why_lq = cost_theory_of(cfg, weights)
    given = config or {}
    return metrics_result(
        str(path),
        metrics,
        notes=notes,
        A=A,
        Sigma=Sigma,
        weights=weights,
        exact=exact,
        why=why,
        lq_theory=lq_theory,
        why_lq=why_lq,
        channel=given.get("channel"),
        policy=given.get("policy"),
        seed=given.get("seed"),
        theorem1_not_applicable=state_aware,
        state_reader="policy" if state_aware or is_state_aware_spec(given.get("policy")) else None,
        state_finite=cfg.terms.finite if cfg is not None and cfg.policy.state_aware else None,
    )


@dataclass(frozen=True, kw_only=True)
class Exact:
    """The exact figures of a logged configuration: E[f(Δ)] (inf when infinite), E[Δ], and whether J is finite."""

    ef_delta: float
    e_delta: float | None
    finite: bool


def metrics_result(
    path: str,
    metrics: LogMetrics,
    *,
    notes: list[str],
    A: NDArray[np.float64],
    Sigma: NDArray[np.float64],
    weights: LoggedWeights,
    exact: Exact | None,
    why: str | None,
    lq_theory: float | None,
    why_lq: str | None,
    channel: str | None,
    policy: str | None,
    seed: int | None,
    theorem1_not_applicable: str | None = None,
    state_reader: str | None = None,
    state_finite: bool | None = None,
    infinite: str | None = None,
) -> AnalyzeResult:
    """One row of ``analyze`` from the metrics of one loop's blocks and its theory (``why`` there is none).

    ``theorem1_not_applicable`` is why Theorem 1 does not hold for the run (a state-aware policy or
    schedule): it is then not tested, and the error keeps its interval. ``state_reader`` is what
    reads the state (``"policy"``, ``"schedule"``) or None, ``state_finite`` whether the logged
    policy's E[f(Δ)] is finite: with them and ρ(A) >= 1 the E[f(Δ)] figures may get no interval
    (:func:`state_aware_no_interval`), and where E[f(Δ)] is infinite the squared error none either.
    ``infinite`` is why E[f(Δ)] is infinite whatever the sampling where no exact theory of the logged
    rule says so (a loop of a network whose own delays are past docs/theory.md §Finiteness's
    boundary, :func:`aoi_trace.analysis.network.own_delays_infinite`; it starts with
    :data:`IS_INFINITE`), or None: given, it is the row's ``ef_delta_no_interval``, and the error,
    E[f(Δ)] and the cost get no interval.
    """
    report = metrics.report()
    sq, fa, aoi, diff = (Interval.of(e) for e in metrics.estimates())
    sq, fa, aoi = (nonnegative(i) for i in (sq, fa, aoi))  # ||e||², f(Δ), Δ: no negative end
    notes += report["warnings"]
    theorem1 = None if theorem1_not_applicable else report["theorem1_consistent"]
    ef_theory: float | None = None
    ed_theory: float | None = None
    if theorem1_not_applicable:
        notes.append(f"Theorem 1 not applicable: {theorem1_not_applicable}")
    elif exact is None:
        notes.append(str(why))
    else:
        ef_theory = exact.ef_delta if math.isfinite(exact.ef_delta) else None
        ed_theory = exact.e_delta
        if not exact.finite:
            # the averages grow with the log's length: an interval would claim a limit that does not exist
            sq, fa, diff = (i.without_interval() for i in (sq, fa, diff))
            theorem1 = None
            notes.append(
                f"{J_INFINITE}: the time averages of ||x - x̂||² and f(Δ) do not converge, so they get no interval "
                "and Theorem 1 is not checked"
            )
    no_interval = infinite or state_aware_no_interval(A, Sigma, state_reader, finite=state_finite)
    if no_interval is not None and no_interval.startswith(IS_INFINITE):
        sq, fa, diff = (i.without_interval() for i in (sq, fa, diff))
        theorem1 = None  # no converging averages to compare
        notes.append(f"{no_interval}: {INFINITE_WHY}")
    elif no_interval is not None:
        fa, diff = (i.without_interval() for i in (fa, diff))
        notes.append(no_interval_note(no_interval))
    cost = metrics.cost_report()
    if why_lq and why_lq != why:
        notes.append(why_lq)
    # no converging average to check
    unchecked = weights.lq is not None and ((exact is not None and lq_theory is None) or infinite is not None)
    corollary = None
    if is_orthogonal(A):
        # Corollary 1: f(j) = tr(Σ) j, so E[f(Δ)] = tr(Σ) E[Δ] and J = tr(Σ) E[Δ]
        ef, ed = fa.mean, aoi.mean
        corollary = bool(
            ef is not None and ed is not None and math.isclose(ef, float(np.trace(Sigma)) * ed, rel_tol=1e-9)
        )
    converges = (exact is None or exact.finite) and state_finite is not False and infinite is None
    return AnalyzeResult(
        path=path,
        slots=report["slots"],
        packets=report["packets"],
        time_avg_sq_error=sq,
        ef_delta_empirical=fa,
        e_delta_empirical=aoi,
        ef_delta_renewal=report["ef_delta_renewal"],
        aoi_consistent=report["aoi_consistent"],
        aoi_mismatches=report["aoi_mismatches"],
        theorem1_consistent=theorem1,
        sq_error_minus_ef_delta=diff,
        batches=report["batches"],
        batch_slots=report["batch_slots"],
        warnings=tuple(notes),
        ef_delta_theory=ef_theory,
        e_delta_theory=ed_theory,
        channel=channel,
        policy=policy,
        seed=seed,
        corollary_consistent=corollary,
        lq_cost=_cost_interval(cost["lq_cost"], converges=converges),
        lq_cost_from_aoi=_cost_interval(cost["lq_cost_from_aoi"], converges=converges and no_interval is None),
        lq_cost_theory=lq_theory,
        lq_cost_consistent=None if unchecked or theorem1_not_applicable else cost["lq_cost_consistent"],
        theorem1_not_applicable=theorem1_not_applicable,
        ef_delta_no_interval=no_interval,
    )


CSV_COLUMNS = (
    "path", "slots", "packets",
    "time_avg_sq_error", "time_avg_sq_error_ci95_low", "time_avg_sq_error_ci95_high",
    "ef_delta_empirical", "ef_delta_empirical_ci95_low", "ef_delta_empirical_ci95_high",
    "e_delta_empirical", "e_delta_empirical_ci95_low", "e_delta_empirical_ci95_high",
    "ef_delta_renewal", "ef_delta_theory", "e_delta_theory",
    "aoi_consistent", "theorem1_consistent", "corollary_consistent", "channel", "policy", "seed",
    "lq_cost", "lq_cost_ci95_low", "lq_cost_ci95_high", "lq_cost_theory", "lq_cost_consistent",
    "ef_delta_no_interval",
)  # fmt: skip


def flat(row: AnalyzeResult) -> dict[str, Any]:
    """One flat dict of ``CSV_COLUMNS``: each estimate as ``name``, ``name_ci95_low``, ``name_ci95_high``."""
    out = row.to_json()
    for key in ESTIMATE_KEYS:
        est = out[key]
        out[key], out[f"{key}_ci95_low"], out[f"{key}_ci95_high"] = est["mean"], est["ci95_low"], est["ci95_high"]
    cost = out["lq_cost"] or {}  # None without Q and R
    out["lq_cost"], out["lq_cost_ci95_low"], out["lq_cost_ci95_high"] = (
        cost.get(k) for k in ("mean", "ci95_low", "ci95_high")
    )
    return {k: out.get(k) for k in CSV_COLUMNS}


def _fmt(x: Any) -> str:
    if x is None:
        return "—"
    if isinstance(x, bool):
        return "yes" if x else "NO"
    if isinstance(x, float):
        return f"{x:.6g}"
    if isinstance(x, int):
        return f"{x:,}"
    return str(x)


def format_estimate(e: Interval, *, signed: bool = False, no_interval: str | None = None) -> str:
    """``mean  [low, high]`` of an interval (— when there is no mean); ``mean  (no interval: why)`` given why."""
    if e.mean is None:
        return "—"
    fmt = "+.6g" if signed else ".6g"
    if no_interval is not None:
        return f"{e.mean:{fmt}}  (no interval: {no_interval})"
    if e.ci95_low is None or e.ci95_high is None:
        return f"{e.mean:{fmt}}"
    return f"{e.mean:{fmt}}  [{e.ci95_low:{fmt}}, {e.ci95_high:{fmt}}]"


def format_row(row: AnalyzeResult, *, warnings: bool = True) -> str:
    """A readable report of one log."""
    lines = [
        f"{row.path}",
        f"  slots {_fmt(row.slots)}, packets {_fmt(row.packets)}, channel {_fmt(row.channel)}, "
        f"policy {_fmt(row.policy)}",
        f"  time-average ||x - x̂||²   {format_estimate(row.time_avg_sq_error)}",
        f"  E[f(Δ)] empirical         {format_estimate(row.ef_delta_empirical, no_interval=row.ef_delta_no_interval)}",
        f"  E[f(Δ)] renewal estimate  {_fmt(row.ef_delta_renewal)}",
        f"  E[f(Δ)] theory            {_fmt(row.ef_delta_theory)}",
        f"  E[Δ] empirical            {format_estimate(row.e_delta_empirical)}",
        f"  E[Δ] theory               {_fmt(row.e_delta_theory)}",
        f"  AoI consistent with departures: {_fmt(row.aoi_consistent)}; Theorem 1 (error = E[f(Δ)]): "
        f"{'not applicable (sampling on the state)' if row.theorem1_not_applicable else _fmt(row.theorem1_consistent)}"
        + ("" if row.corollary_consistent is None else f"; corollary: {_fmt(row.corollary_consistent)}"),
        f"  95 % intervals from {row.batches} batch means of {row.batch_slots:,} slots",
    ]
    if row.theorem1_consistent is False:
        lines.insert(-1, "  (Theorem 1: the 95 % intervals of ||x - x̂||² and of E[f(Δ)] do not overlap)")
    if row.lq_cost is not None:
        as_ef = None
        if row.ef_delta_no_interval is not None:
            is_ = "is" if row.ef_delta_no_interval.startswith(IS_INFINITE) else "may be"
            as_ef = f"as E[f(Δ)], E[f_W(Δ)] {is_} infinite"
        aoi_part = "—" if row.lq_cost_from_aoi is None else format_estimate(row.lq_cost_from_aoi, no_interval=as_ef)
        lines[-1:-1] = [
            f"  cost x'Qx + u'Ru          {format_estimate(row.lq_cost)}",
            f"  tr(PΣ) + E[f_W(Δ)] from Δ {aoi_part}",
            f"  cost theory               {_fmt(row.lq_cost_theory)}",
            f"  control cost (cost = tr(PΣ) + E[f_W(Δ)]): {_fmt(row.lq_cost_consistent)}",
        ]
    if warnings:  # analyze prints them on stderr instead, once
        lines += [f"  warning: {w}" for w in row.warnings]
    return "\n".join(lines)
