"""Analyze → the paper: Table 1 (A = 1, Σ = 1, geometric delays), from theory and from logs."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from typing import Any

from aoi_trace.analysis.report import Interval
from aoi_trace.channels import Geometric
from aoi_trace.config import DEFAULT_MAX_WAIT, RunConfig
from aoi_trace.policies import parse_policy
from aoi_trace.theory import ef_delta

# the paper's Table 1 as printed: p -> (zero-wait, MEAS)
PAPER_TABLE1: dict[float, tuple[float, float]] = {
    0.01: (199.0, 189.15),
    0.05: (39.0, 37.22),
    0.1: (19.0, 18.21),
    0.2: (9.0, 8.70),
    0.4: (4.0, 4.0),
    0.8: (1.5, 1.5),
}


@dataclass(frozen=True, kw_only=True)
class Table1Row:
    p: float
    zero_wait_theory: float
    meas_theory: float
    optimal_theory: float
    paper_zero_wait: float
    paper_meas: float
    zero_wait_sim: Interval | None = None  # the simulated time-average ||e||², from a recorded log
    meas_sim: Interval | None = None

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def table1_theory(max_wait: int = DEFAULT_MAX_WAIT) -> list[Table1Row]:
    """Table 1 from the exact theory: zero-wait, MEAS and the exact optimum for each p."""
    rows = []
    for p, (paper_zw, paper_meas) in PAPER_TABLE1.items():
        cfg = RunConfig.build({"A": 1.0, "sigma": 1.0, "channel": Geometric(p=p), "max_wait": max_wait})
        terms = cfg.terms
        value = {
            name: ef_delta(terms, parse_policy(name, terms, cfg.channel.pmf()).waits)
            for name in ("zero-wait", "meas", "optimal")
        }
        rows.append(
            Table1Row(p=p, zero_wait_theory=value["zero-wait"], meas_theory=value["meas"],
                      optimal_theory=value["optimal"], paper_zero_wait=paper_zw, paper_meas=paper_meas)
        )  # fmt: skip
    return rows


ErrorOf = Callable[[RunConfig, str], Interval]
"""Simulate one cell (its configuration and a label) and return its time-average ||e||² estimate."""


def table1(error_of: ErrorOf) -> list[Table1Row]:
    """Table 1 from theory and from simulated runs: ``error_of(cfg, label)`` gives each cell's
    time-average ||e||² (the command records each run to MCAP and analyzes the file)."""
    rows = []
    for row in table1_theory():
        sims = {}
        for policy in ("zero-wait", "meas"):
            cfg = RunConfig.build({"A": 1.0, "sigma": 1.0, "channel": Geometric(p=row.p), "policy": policy})
            sims[policy] = error_of(cfg, f"p = {row.p}, {policy}")
        rows.append(replace(row, zero_wait_sim=sims["zero-wait"], meas_sim=sims["meas"]))
    return rows


def _sim(est: Interval | None) -> str:
    if est is None or est.mean is None:
        return ""
    if est.ci95_low is None or est.ci95_high is None:
        return f"{est.mean:.3f}"
    return f"{est.mean:.3f} ± {(est.ci95_high - est.ci95_low) / 2:.3f}"


def format_table1(rows: list[Table1Row], *, slots: int | None = None) -> str:
    """The table as text; ``slots``, the length of each simulated cell's run, goes in the footnote (the ±
    shrink as its square root)."""
    with_sim = any(r.zero_wait_sim is not None for r in rows)
    sim_w = 17
    head = f"{'p':>5} | {'zero-wait':>9} {'paper':>6}" + (f" {'simulated':>{sim_w}}" if with_sim else "")
    head += f" | {'MEAS':>9} {'paper':>6}" + (f" {'simulated':>{sim_w}}" if with_sim else "")
    head += f" | {'optimal':>9} {'vs MEAS':>8}"
    lines = [
        "Table 1: time-average squared estimation error J = E[f(Δ)], A = 1, Σ = 1, geometric(p) delays",
        head,
        "-" * len(head),
    ]
    for r in rows:
        gain = 100.0 * (r.optimal_theory - r.meas_theory) / r.meas_theory
        gain = 0.0 if abs(gain) < 0.005 else gain  # no "-0.00 %"
        line = f"{r.p:>5g} | {r.zero_wait_theory:>9.4f} {r.paper_zero_wait:>6g}"
        line += f" {_sim(r.zero_wait_sim):>{sim_w}}" if with_sim else ""
        line += f" | {r.meas_theory:>9.4f} {r.paper_meas:>6g}"
        line += f" {_sim(r.meas_sim):>{sim_w}}" if with_sim else ""
        line += f" | {r.optimal_theory:>9.4f} {gain:>7.2f}%"
        lines.append(line)
    if with_sim:
        lines.append("simulated: mean ± half-width of the 95 % batch-means interval, recomputed from each MCAP log")
        if slots is not None:
            lines.append(f"          of a {slots:,}-slot run per cell (the ± shrink as 1/√slots)")
    return "\n".join(lines)
