"""Model/theory: ``aoi-trace policy``, the wait table g(y) of a sampling policy (the paper's Fig. 2 as numbers).

Of a network (``--loops``), its schedule as a spec that ``--schedule`` takes back: the one a
``best-cyclic``/``best-random`` search found, or the fixed schedule itself; for ``optimal``, its
decision table (ages → loop), printed and, with ``--table-out``, written as the file that
``record --table`` follows (:meth:`aoi_trace.network.optimal.DecisionTable.to_json`).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from aoi_trace.commands.args.policy import COUNT
from aoi_trace.commands.model_config import NetworkConfig
from aoi_trace.commands.theory import optimal_json, optimal_line, search_json, search_line, tolerance_digits
from aoi_trace.config import RunConfig
from aoi_trace.control import lq_cost
from aoi_trace.errors import ConfigError
from aoi_trace.network.optimal import OptimalResult
from aoi_trace.network.search import SearchResult
from aoi_trace.network.theory import network_theory
from aoi_trace.policies import require_closed_form, table_spec
from aoi_trace.recorders.output import Output, check_output


@dataclass(frozen=True, kw_only=True)
class PolicyResult:
    """A policy's waits ``[[y, g(y)], ...]``: y = 0 and the first points of the channel's support."""

    policy: str
    beta: float | None
    waits: list[list[int]]
    channel: str
    max_wait: int
    law: str = "i.i.d."  # the law of consecutive delays the table was computed for
    table: str = ""  # the whole table as a policy string, table:0=g,y=g,… (to run it on another channel)
    objective: str = "error"
    lq_cost: float | None = None  # --objective control: the policy's tr(PΣ) + E[f_W(Δ)] (None: infinite)

    def to_json(self) -> dict[str, Any]:
        """``policy --json`` (with ``--objective control``, its objective and ``lq_cost`` too)."""
        cost = {} if self.objective == "error" else {"objective": self.objective, "lq_cost": self.lq_cost}
        head = {"policy": self.policy, "beta": self.beta, "waits": self.waits, "law": self.law, "table": self.table}
        return {**head, **cost}

    def text(self) -> str:
        beta = "" if self.beta is None else f"   β = {self.beta:.6g}"
        cost = ""
        if self.objective == "control":
            cost = "   cost " + ("infinite" if self.lq_cost is None else f"{self.lq_cost:.10g}")
            cost += " (optimal for the control cost)" if self.policy == "optimal" else ""
        law = "" if self.law == "i.i.d." else f"   law {self.law}"
        head = f"policy {self.policy} on {self.channel}, max wait {self.max_wait}{beta}{cost}{law}"
        lines = [head, f"{'y':>6}  {'g(y)':>6}"]
        lines += [f"{y:>6d}  {g:>6d}" for y, g in self.waits]
        if self.law != "i.i.d.":  # to fit on one part of a trace and run on another: --policy TABLE
            lines.append(f"as a table: {self.table}")
        return "\n".join(lines)


def run(cfg: RunConfig, *, count: int = COUNT) -> PolicyResult:
    """``aoi-trace policy``: ``count`` rows of the wait table."""
    require_closed_form(cfg.policy)  # a state-aware policy (error-threshold) has no table
    cost = None
    if cfg.cost_terms is not None:  # --objective control
        value = lq_cost(cfg.system, cfg.cost_terms, cfg.policy.waits)
        cost = value if math.isfinite(value) else None
    return PolicyResult(
        policy=cfg.policy.spec,
        beta=cfg.policy.beta,
        waits=[list(pair) for pair in cfg.policy.table(cfg.channel.pmf(), count=count)],
        channel=cfg.channel.spec,
        max_wait=cfg.max_wait,
        law=cfg.channel.pair_law().kind,
        table=table_spec(cfg.policy.waits),
        objective=cfg.objective,
        lq_cost=cost,
    )


@dataclass(frozen=True, kw_only=True)
class SchedulePolicyResult:
    """A network's schedule as a spec (``--schedule`` of it gives the same theory), found by a search or given."""

    schedule: str
    objective: str
    ef_delta: float | None  # the weighted total Σ weight_i J_i (None: infinite, or no closed form)
    lq_cost: float | None  # --objective control: Σ weight_i cost_i
    reason: str = ""  # max-error, index: why there is no total
    search: SearchResult | None = None
    optimal: OptimalResult | None = None  # optimal: its bracket and decision table
    table_out: str | None = None  # where --table-out wrote the decision table

    def to_json(self) -> dict[str, Any]:
        """``policy --json`` of a network: the schedule spec, the search that found it, the weighted total.

        ``optimal`` adds ``optimal`` (as ``theory --json``'s), ``table`` (the decision table's
        ``cap``, ``loops`` and ``action``, as the ``--table-out`` file holds it) and ``table_out``.
        """
        total: dict[str, Any] | None = None
        if not self.reason:
            total = {"ef_delta": self.ef_delta, **({"lq_cost": self.lq_cost} if self.objective == "control" else {})}
        extra: dict[str, Any] = {}
        if self.optimal is not None:
            extra = {
                "optimal": optimal_json(self.optimal),
                "table": json.loads(self.optimal.table.to_json()),
                "table_out": self.table_out,
            }
        return {
            "schedule": self.schedule,
            "objective": self.objective,
            "total": total,
            "search": search_json(self.search),
            **extra,
            **({"reason": self.reason} if self.reason else {}),
        }

    def text(self) -> str:
        lines = [f"schedule  {self.schedule}", *search_line(self.search)]
        if self.reason:
            lines.append(f"total     none: {self.reason}")
            return "\n".join(lines)
        digits = 10 if self.optimal is None else tolerance_digits(self.optimal.rtol)
        ef = "infinite" if self.ef_delta is None else f"{self.ef_delta:.{digits}g}"
        lines.append(f"total     E[f(Δ)] = {ef}   (Σ weight_i J_i)")
        if self.objective == "control":
            cost = "infinite" if self.lq_cost is None else f"{self.lq_cost:.{digits}g}"
            lines.append(f"total     cost = {cost}   (Σ weight_i cost_i, the weighted LQ cost)")
        if self.optimal is not None:
            table = self.optimal.table
            lines.append(optimal_line(self.optimal))
            if self.table_out is not None:
                lines.append(
                    f"table     {self.table_out}   (ages 1..{table.cap} of {table.loops} loops; "
                    f"record --table {self.table_out} follows it)"
                )
            lines.append(table.text())
        return "\n".join(lines)


def _finite(x: float | None) -> float | None:
    return x if x is not None and math.isfinite(x) else None


def run_network(
    cfg: NetworkConfig, *, table_out: str | Path | None = None, force: bool = False
) -> SchedulePolicyResult:
    """``aoi-trace policy`` of a network: its schedule (a search's result) as a spec, and the weighted total.

    ``table_out``: where to write the ``optimal`` schedule's decision table (refused, before any work,
    for another schedule or an output that :func:`aoi_trace.recorders.output.check_output` refuses).
    """
    if table_out is not None:
        if cfg.network.schedule.kind != "optimal":
            raise ConfigError(
                f"--table-out writes the decision table of the optimal schedule; the schedule is "
                f"{cfg.network.schedule.spec} (give --schedule optimal)"
            )
        check_output(table_out, force=force, example="table.json")
    th = network_theory(cfg.network, objective=cfg.objective, lq_costs=False)  # the costs are not shown
    if table_out is not None and th.optimal is not None:
        with Output(table_out) as out:
            out.write((th.optimal.table.to_json() + "\n").encode())
    return SchedulePolicyResult(
        schedule=cfg.network.schedule.spec,
        objective=cfg.objective,
        ef_delta=_finite(th.ef_delta),
        lq_cost=_finite(th.lq_cost),
        reason=th.reason,
        search=cfg.search,
        optimal=th.optimal,
        table_out=None if table_out is None else str(table_out),
    )
