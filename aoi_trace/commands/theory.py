"""Model/theory: ``aoi-trace theory``, the exact E[f(Δ)] (= J) and E[Δ] of a configuration (Theorem 1).

With ``--objective control``, also the LQ cost tr(PΣ) + E[f_W(Δ)] (docs/theory.md §The control cost).
Of a network (``--loops``), each loop's figures under the schedule and the weighted total (DESIGN §10),
``optimal``'s bracket, ``index``'s indexability check, and the lower bound on any schedule (DESIGN §11).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from aoi_trace.commands.model_config import NetworkConfig
from aoi_trace.config import RunConfig
from aoi_trace.control import lq_cost
from aoi_trace.errors import ConfigError
from aoi_trace.model import excited_spectral_radius, spectral_radius
from aoi_trace.network.bound import LowerBound, lower_bound
from aoi_trace.network.index import LoopIndex, index_top, network_index
from aoi_trace.network.model import Network
from aoi_trace.network.optimal import OptimalResult
from aoi_trace.network.search import SearchResult
from aoi_trace.network.theory import LoopTheory, network_theory
from aoi_trace.policies import require_closed_form
from aoi_trace.theory import e_delta, ef_delta


def _number(x: float) -> float | None:
    return x if math.isfinite(x) else None


def waits_lines(waits: list[list[int]], per_row: int = 10) -> list[str]:
    """A wait table ``[[y, g(y)], ...]`` as pairs of text rows, ``per_row`` columns each."""
    lines = []
    for i in range(0, len(waits), per_row):
        row = waits[i : i + per_row]
        lines.append("  y " + " ".join(f"{y:>4d}" for y, _ in row))
        lines.append("  g " + " ".join(f"{g:>4d}" for _, g in row))
    return lines


def _objective_note(objective: str, policy: str) -> str:
    """What an ``optimal`` policy minimizes, when it is not the error."""
    return "   (minimizes the control cost)" if objective == "control" and policy == "optimal" else ""


@dataclass(frozen=True, kw_only=True)
class TheoryResult:
    """The exact values of a configuration (``d`` and ``q`` are for the text only)."""

    ef_delta: float | None  # None: infinite
    e_delta: float
    finite: bool
    mean_y: float
    policy: str
    beta: float | None
    channel: str
    max_wait: int
    rho: float
    rho_excited: float
    trace_sigma: float
    waits: list[list[int]]
    d: int
    q: int
    law: str = "i.i.d."  # the law of consecutive delays the theory used (docs/theory.md §Delays with memory)
    objective: str = "error"
    lq_cost: float | None = None  # --objective control: tr(PΣ) + E[f_W(Δ)] (None: infinite)
    trace_p_sigma: float | None = None  # --objective control: tr(PΣ)

    def to_json(self) -> dict[str, Any]:
        """``theory --json`` (with ``--objective control``, ``lq_cost`` beside ``ef_delta``)."""
        cost = {} if self.objective == "error" else {"lq_cost": self.lq_cost, "trace_p_sigma": self.trace_p_sigma}
        return {
            "ef_delta": self.ef_delta,
            **cost,
            "e_delta": self.e_delta,
            "finite": self.finite,
            "mean_y": self.mean_y,
            "policy": self.policy,
            "beta": self.beta,
            "channel": self.channel,
            "law": self.law,
            "max_wait": self.max_wait,
            "rho": self.rho,
            "rho_excited": self.rho_excited,
            "trace_sigma": self.trace_sigma,
            "waits": self.waits,
            **({} if self.objective == "error" else {"objective": self.objective}),
        }

    def text(self) -> str:
        beta = "" if self.beta is None else f"   β = {self.beta:.6g}"
        ef = "infinite" if self.ef_delta is None else f"{self.ef_delta:.10g}"
        lines = [
            f"system    d = {self.d}, q = {self.q}, ρ(A) = {self.rho:.6g}, tr Σ = {self.trace_sigma:.6g}",
            f"channel   {self.channel}   E[Y] = {self.mean_y:.10g}",
            f"policy    {self.policy}{beta}   max wait {self.max_wait}{_objective_note(self.objective, self.policy)}",
        ]
        if self.law != "i.i.d.":
            lines.insert(2, f"law       {self.law}: Theorem 1 under the law of consecutive delays (Y_k-1, Y_k)")
        if self.objective == "control":
            cost = "infinite" if self.lq_cost is None else f"{self.lq_cost:.10g}"
            lines.append(
                f"cost      {cost}   (the time-average LQ cost E[x'Qx + u'Ru] = tr(PΣ) + E[f_W(Δ)], "
                f"tr(PΣ) = {self.trace_p_sigma:.10g})"
            )
        lines += [
            f"E[f(Δ)]   {ef}   (the time-average squared estimation error J)",
            f"E[Δ]      {self.e_delta:.10g}",
        ]
        if not self.finite:
            lines.append(f"          J is infinite: E[ρ^(2Y)] diverges for ρ = {self.rho_excited:.6g} on this channel")
        lines.append("waits g(y), y = 0 and the first points of the support:")
        lines += waits_lines(self.waits[:30])
        return "\n".join(lines)


def run(cfg: RunConfig) -> TheoryResult:
    """``aoi-trace theory``: E[f(Δ)] by the renewal formula, with the finiteness test (docs/theory.md)."""
    require_closed_form(cfg.policy)  # a state-aware policy (error-threshold) has none
    pmf, law = cfg.channel.pmf(), cfg.channel.pair_law()
    cost = trace_p_sigma = None
    if cfg.cost_terms is not None:  # --objective control
        cost = _number(lq_cost(cfg.system, cfg.cost_terms, cfg.policy.waits))
        trace_p_sigma = cfg.system.lq_cost().offset
    return TheoryResult(
        ef_delta=_number(ef_delta(cfg.terms, cfg.policy.waits)),
        e_delta=e_delta(law, cfg.policy.waits),
        finite=bool(cfg.terms.finite),
        mean_y=pmf.mean,
        policy=cfg.policy.spec,
        beta=cfg.policy.beta,
        channel=cfg.channel.spec,
        max_wait=cfg.max_wait,
        rho=spectral_radius(cfg.system.A),
        rho_excited=excited_spectral_radius(cfg.system.A, cfg.system.Sigma),
        trace_sigma=float(np.trace(cfg.system.Sigma)),
        waits=[list(pair) for pair in cfg.policy.table(pmf)],
        d=cfg.system.d,
        q=cfg.system.q,
        law=law.kind,
        objective=cfg.objective,
        lq_cost=cost,
        trace_p_sigma=trace_p_sigma,
    )


def _value(x: float | None) -> str:
    return "infinite" if x is None or not math.isfinite(x) else f"{x:.10g}"


def search_line(search: SearchResult | None) -> list[str]:
    """The line saying what a ``best-cyclic``/``best-random`` search found (none for a fixed schedule)."""
    if search is None:
        return []
    what = "cost" if search.objective == "control" else "E[f(Δ)]"
    if search.search.kind == "best-cyclic":
        how = (
            f"the least weighted {what} of {search.candidates:,} periods of length <= {search.search.period}, "
            "up to rotation, repetition and reversal"
        )
    else:
        how = f"the least weighted {what} by SLSQP on the simplex, KKT residual {search.kkt_residual:.2g}"
    return [f"search    {search.search.spec} found {search.schedule.spec}   ({how})"]


def search_json(search: SearchResult | None) -> dict[str, Any] | None:
    """``--json``'s ``search``: the spec searched, the schedule found, and its figures of merit."""
    if search is None:
        return None
    return {
        "spec": search.search.spec,
        "schedule": search.schedule.spec,
        "objective": search.objective,
        "total": _number(search.total),
        "candidates": search.candidates,
        "kkt_residual": search.kkt_residual,
    }


@dataclass(frozen=True, kw_only=True)
class NetworkTheoryResult:
    """Each loop's exact figures under the network's schedule, and the weighted totals (DESIGN §10).

    ``loops`` holds, per loop, a :class:`TheoryResult` of the loop at zero wait (a loop samples when
    the channel serves it) and its :class:`~aoi_trace.network.theory.LoopTheory`; empty with ``reason``.
    ``optimal`` is the optimal schedule's bracket (its figures are exact to its tolerance),
    ``index`` each loop's index table with its indexability check, ``bound`` the lower bound on any
    schedule's weighted total (``bound_reason`` when it cannot be computed).
    """

    schedule: str
    size: int
    objective: str
    loops: list[tuple[TheoryResult, LoopTheory]]
    ef_delta: float | None
    lq_cost: float | None
    reason: str = ""
    search: SearchResult | None = None
    names: tuple[str, ...] = ()
    optimal: OptimalResult | None = None
    index: tuple[LoopIndex, ...] = ()
    bound: LowerBound | None = None
    bound_reason: str = ""

    def to_json(self) -> dict[str, Any]:
        """``theory --json`` of a network: ``loops`` (the single-loop keys per loop), ``total`` and ``lower_bound``.

        ``optimal`` adds ``optimal`` (the total's bracket, its tolerance, the cap, the states) and
        each loop's ``bracket``; ``index`` adds ``index`` (each loop's indexability check).
        """
        loops: list[dict[str, Any]] | None = None
        total: dict[str, Any] | None = None
        if not self.reason:
            loops = []
            for single, lt in self.loops:
                body = single.to_json()
                body["e_delta"] = _number(lt.e_delta)
                if self.optimal is not None:
                    ol = self.optimal.loops[lt.loop - 1]
                    body["bracket"] = {"lower": ol.lower, "upper": ol.upper}
                loops.append({"loop": lt.loop, "name": lt.name, "weight": lt.weight, **body, "note": lt.note})
            total = {"ef_delta": _number(self.ef_delta if self.ef_delta is not None else math.inf)}
            if self.objective == "control":
                total["lq_cost"] = _number(self.lq_cost if self.lq_cost is not None else math.inf)
        extra: dict[str, Any] = {}
        if self.optimal is not None:
            extra["optimal"] = optimal_json(self.optimal)
        if self.index:
            extra["index"] = [
                {"loop": n, "indexable": ix.indexable, "first_decrease": ix.first_decrease, "ages": ix.values.size - 1}
                for n, ix in enumerate(self.index, start=1)
            ]
        bound: dict[str, Any] = {"value": None, "lambda": None, "channel_share": None, "reason": self.bound_reason}
        if self.bound is not None:
            bound = {"value": self.bound.value, "lambda": self.bound.lam, "channel_share": self.bound.usage}
        return {
            "schedule": self.schedule,
            "loops": loops,
            "total": total,
            "objective": self.objective,
            "search": search_json(self.search),
            **extra,
            "lower_bound": bound,
            **({"reason": self.reason} if self.reason else {}),
        }

    def text(self) -> str:
        plural = "loop" if self.size == 1 else "loops"
        lines = [f"network   {self.size} {plural} on one channel, schedule {self.schedule}", *search_line(self.search)]
        if self.reason:
            lines.append(f"theory    none: {self.reason}")
            lines += self._index_lines()
            lines.append(self._bound_line())
            return "\n".join(lines)
        for single, lt in self.loops:
            lines.append(f"loop {lt.loop:<4d} {lt.name}   weight {lt.weight:.6g}")
            lines.append(
                f"  system    d = {single.d}, q = {single.q}, ρ(A) = {single.rho:.6g}, tr Σ = {single.trace_sigma:.6g}"
            )
            lines.append(f"  channel   {single.channel}   E[Y] = {single.mean_y:.10g}")
            control = self.objective == "control"
            if control:
                lines.append(
                    f"  cost      {self._value(single.lq_cost)}   (tr(PΣ) + E[f_W(Δ)], "
                    f"tr(PΣ) = {single.trace_p_sigma:.10g}){self._loop_bracket(lt.loop)}"
                )
            error = f"(J_{lt.loop}, the time-average squared estimation error)"
            bracket = "" if control else self._loop_bracket(lt.loop)
            lines.append(f"  E[f(Δ)]   {self._value(single.ef_delta)}   {error}{bracket}")
            lines.append(f"  E[Δ]      {self._value(lt.e_delta)}")
            if lt.note:
                lines.append(f"            {lt.note}")
        lines.append(f"total     E[f(Δ)] = {self._value(self.ef_delta)}   (Σ weight_i J_i)")
        if self.objective == "control":
            lines.append(f"total     cost = {self._value(self.lq_cost)}   (Σ weight_i cost_i, the weighted LQ cost)")
        if self.optimal is not None:
            lines.append(optimal_line(self.optimal))
        lines.append(self._bound_line())
        return "\n".join(lines)

    def _value(self, x: float | None) -> str:
        """A figure: 10 digits when exact, the digits its tolerance gives for ``optimal``."""
        if self.optimal is None or x is None or not math.isfinite(x):
            return _value(x)
        return f"{x:.{tolerance_digits(self.optimal.rtol)}g}"

    def _loop_bracket(self, loop: int) -> str:
        """``optimal``: the bracket of loop ``loop``'s figure of the objective, as printed after it."""
        if self.optimal is None:
            return ""
        ol, digits = self.optimal.loops[loop - 1], tolerance_digits(self.optimal.rtol) + 2
        return f"   in [{ol.lower:.{digits}g}, {ol.upper:.{digits}g}]"

    def _what(self) -> str:
        return "cost" if self.objective == "control" else "E[f(Δ)]"

    def _index_lines(self) -> list[str]:
        if not self.index:
            return []
        lines = []
        for (number, ix), name in zip(enumerate(self.index, start=1), self.names, strict=True):
            top = ix.values.size - 1
            check = (
                f"indexable on ages 0..{top} (its index grows with the age)"
                if ix.indexable
                else f"not indexable: its index falls after age {ix.first_decrease} (checked on ages 0..{top})"
            )
            lines.append(f"index     loop {number} ({name}) {check}")
        return lines

    def _bound_line(self) -> str:
        if self.bound is None:
            return f"bound     none: {self.bound_reason}"
        b = self.bound
        return (
            f"bound     {self._what()} >= {b.value:.10g}   (the Lagrangian lower bound on any age-based schedule: "
            f"λ* = {b.lam:.6g}, Σ u_i = {b.usage:.6g} at λ*)"
        )


def optimal_line(res: OptimalResult) -> str:
    """The line of ``theory`` and ``policy`` that gives the optimal schedule's bracket, cap and states."""
    digits = tolerance_digits(res.rtol) + 2
    idle = "idling allowed" if res.idle else "no idling"
    what = "cost" if res.objective == "control" else "E[f(Δ)]"
    return (
        f"optimal   {what} in [{res.lower:.{digits}g}, {res.upper:.{digits}g}] to the tolerance {res.rtol:g}   "
        f"(the optimum with f held at age {res.cap}, and its policy on ages up to {2 * res.cap}: "
        f"{res.states:,} states; {idle})"
    )


def optimal_json(res: OptimalResult) -> dict[str, Any]:
    """``--json``'s ``optimal``: the bracket of the weighted total, its tolerance, the cap and the states."""
    return {
        "value": res.value,
        "lower": res.lower,
        "upper": res.upper,
        "rtol": res.rtol,
        "cap": res.cap,
        "states": res.states,
        "idle": res.idle,
    }


def tolerance_digits(rtol: float) -> int:
    """The significant digits a figure known to ``rtol`` (relative) is printed with: 5 for 1e-3."""
    return max(3, math.ceil(-math.log10(rtol)) + 2)


#: the most (loop, threshold) pairs the bound is computed on: it holds two float arrays of that size and
#: their temporaries (about 200 MB here)
BOUND_CELLS = 5_000_000


def network_bound(network: Network, objective: str) -> tuple[LowerBound | None, str]:
    """The lower bound on any schedule of ``network`` (:func:`aoi_trace.network.bound.lower_bound`), or why not.

    Refused past :data:`BOUND_CELLS`: ``lower_bound`` evaluates every loop's thresholds 0 .. 4 ·
    ``index_top`` (its default) at once, so its memory grows as N times the loops' total airtime.
    """
    cells = network.size * (4 * index_top(network) + 2)
    if cells > BOUND_CELLS:
        return None, (
            f"the lower bound needs {network.size:,} loops × {cells // network.size:,} thresholds = {cells:,} "
            f"values at once, past the limit of {BOUND_CELLS:,}"
        )
    try:
        return lower_bound(network, objective=objective), ""
    except ConfigError as exc:
        return None, f"the lower bound cannot be computed: {exc}"


def run_network(cfg: NetworkConfig) -> NetworkTheoryResult:
    """``aoi-trace theory`` of a network: every loop's exact figures under its schedule (DESIGN §10)."""
    net = cfg.network
    th = network_theory(net, objective=cfg.objective, lq_costs=cfg.objective == "control")  # costs: only shown then
    loops = []
    for lp, lt in zip(net.loops, th.loops, strict=False):  # no loops when there is no closed form (max-error)
        system = lp.system
        pmf = lp.channel.pmf()
        trace_p_sigma = system.lq_cost().offset if cfg.objective == "control" else None
        single = TheoryResult(
            ef_delta=_number(lt.ef_delta),
            e_delta=lt.e_delta,
            finite=lt.finite,
            mean_y=pmf.mean,
            policy="zero-wait",
            beta=None,
            channel=lp.channel.spec,
            max_wait=0,
            rho=spectral_radius(system.A),
            rho_excited=lt.rho_excited,
            trace_sigma=float(np.trace(system.Sigma)),
            waits=[[int(y), 0] for y in [0, *pmf.support[:49].tolist()]],
            d=system.d,
            q=system.q,
            objective=cfg.objective,
            lq_cost=None if lt.lq_cost is None else _number(lt.lq_cost),
            trace_p_sigma=trace_p_sigma,
        )
        loops.append((single, lt))
    index: tuple[LoopIndex, ...] = ()
    if net.schedule.kind == "index":
        index = network_index(net, objective=cfg.objective)
    bound, bound_reason = network_bound(net, cfg.objective)
    return NetworkTheoryResult(
        schedule=net.schedule.spec,
        size=net.size,
        objective=cfg.objective,
        loops=loops,
        ef_delta=th.ef_delta,
        lq_cost=th.lq_cost,
        reason=th.reason,
        search=cfg.search,
        names=tuple(lp.name for lp in net.loops),
        optimal=th.optimal,
        index=index,
        bound=bound,
        bound_reason=bound_reason,
    )
