"""Model/theory: ``aoi-trace theory``, the exact E[f(Δ)] (= J) and E[Δ] of a configuration (Theorem 1).

With ``--objective control``, also the LQ cost tr(PΣ) + E[f_W(Δ)] (docs/theory.md §The control cost).
Of a network (``--loops``), each loop's figures under the schedule and the weighted total (DESIGN §10).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from aoi_trace.commands.model_config import NetworkConfig
from aoi_trace.config import RunConfig
from aoi_trace.control import lq_cost
from aoi_trace.model import excited_spectral_radius, spectral_radius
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
    """

    schedule: str
    size: int
    objective: str
    loops: list[tuple[TheoryResult, LoopTheory]]
    ef_delta: float | None
    lq_cost: float | None
    reason: str = ""
    search: SearchResult | None = None

    def to_json(self) -> dict[str, Any]:
        """``theory --json`` of a network: ``loops`` (the single-loop keys per loop) and ``total``."""
        loops: list[dict[str, Any]] | None = None
        total: dict[str, Any] | None = None
        if not self.reason:
            loops = []
            for single, lt in self.loops:
                body = single.to_json()
                body["e_delta"] = _number(lt.e_delta)
                loops.append({"loop": lt.loop, "name": lt.name, "weight": lt.weight, **body, "note": lt.note})
            total = {"ef_delta": _number(self.ef_delta if self.ef_delta is not None else math.inf)}
            if self.objective == "control":
                total["lq_cost"] = _number(self.lq_cost if self.lq_cost is not None else math.inf)
        return {
            "schedule": self.schedule,
            "loops": loops,
            "total": total,
            "objective": self.objective,
            "search": search_json(self.search),
            **({"reason": self.reason} if self.reason else {}),
        }

    def text(self) -> str:
        plural = "loop" if self.size == 1 else "loops"
        lines = [f"network   {self.size} {plural} on one channel, schedule {self.schedule}", *search_line(self.search)]
        if self.reason:
            lines.append(f"theory    none: {self.reason}")
            return "\n".join(lines)
        for single, lt in self.loops:
            lines.append(f"loop {lt.loop:<4d} {lt.name}   weight {lt.weight:.6g}")
            lines.append(
                f"  system    d = {single.d}, q = {single.q}, ρ(A) = {single.rho:.6g}, tr Σ = {single.trace_sigma:.6g}"
            )
            lines.append(f"  channel   {single.channel}   E[Y] = {single.mean_y:.10g}")
            if self.objective == "control":
                lines.append(
                    f"  cost      {_value(single.lq_cost)}   (tr(PΣ) + E[f_W(Δ)], tr(PΣ) = {single.trace_p_sigma:.10g})"
                )
            error = f"(J_{lt.loop}, the time-average squared estimation error)"
            lines.append(f"  E[f(Δ)]   {_value(single.ef_delta)}   {error}")
            lines.append(f"  E[Δ]      {_value(lt.e_delta)}")
            if lt.note:
                lines.append(f"            {lt.note}")
        lines.append(f"total     E[f(Δ)] = {_value(self.ef_delta)}   (Σ weight_i J_i)")
        if self.objective == "control":
            lines.append(f"total     cost = {_value(self.lq_cost)}   (Σ weight_i cost_i, the weighted LQ cost)")
        return "\n".join(lines)


def run_network(cfg: NetworkConfig) -> NetworkTheoryResult:
    """``aoi-trace theory`` of a network: every loop's exact figures under its schedule (DESIGN §10)."""
    net = cfg.network
    th = network_theory(net)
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
    return NetworkTheoryResult(
        schedule=net.schedule.spec,
        size=net.size,
        objective=cfg.objective,
        loops=loops,
        ef_delta=th.ef_delta,
        lq_cost=th.lq_cost,
        reason=th.reason,
        search=cfg.search,
    )
