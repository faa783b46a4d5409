"""The paper's reproductions: Table 1 (A = 1, Σ = 1, geometric delays)."""

from __future__ import annotations

from dataclasses import dataclass

from aoi_trace.channels import Geometric
from aoi_trace.config import DEFAULT_MAX_WAIT
from aoi_trace.model import System
from aoi_trace.policies import parse_policy
from aoi_trace.theory import ef_delta, renewal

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


def table1_theory(max_wait: int = DEFAULT_MAX_WAIT) -> list[Table1Row]:
    """Table 1 from the exact theory: zero-wait, MEAS and the exact optimum for each p."""
    system = System.build(A=1.0, sigma=1.0)
    rows = []
    for p, (paper_zw, paper_meas) in PAPER_TABLE1.items():
        channel = Geometric(p=p)
        terms = renewal(system, channel, max_wait)
        value = {
            name: ef_delta(terms, parse_policy(name, terms, channel.pmf()).waits)
            for name in ("zero-wait", "meas", "optimal")
        }
        rows.append(
            Table1Row(
                p=p,
                zero_wait_theory=value["zero-wait"],
                meas_theory=value["meas"],
                optimal_theory=value["optimal"],
                paper_zero_wait=paper_zw,
                paper_meas=paper_meas,
            )
        )
    return rows


def format_table1(rows: list[Table1Row]) -> str:
    head = (
        f"{'p':>5} | {'zero-wait':>10} {'paper':>7} | {'MEAS':>10} {'paper':>7} | {'optimal':>10} {'gain vs MEAS':>12}"
    )
    lines = [
        "Table 1: time-average squared error J = E[f(Δ)], A = 1, Σ = 1, geometric(p) delays",
        head,
        "-" * len(head),
    ]
    for r in rows:
        gain = 100.0 * (r.meas_theory - r.optimal_theory) / r.meas_theory
        lines.append(
            f"{r.p:>5g} | {r.zero_wait_theory:>10.4f} {r.paper_zero_wait:>7g} | {r.meas_theory:>10.4f} "
            f"{r.paper_meas:>7g} | {r.optimal_theory:>10.4f} {gain:>11.2f}%"
        )
    return "\n".join(lines)
