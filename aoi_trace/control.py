"""Model/theory: the LQG control cost through the AoI, ``tr(PΣ) + E[f_W(Δ)]`` (docs/theory.md §The control cost).

With K the LQR gain of (A, B, Q, R), P the DARE solution and ``U = -K X̂``, completing the square
gives ``E[XᵀQX + UᵀRU] = tr(PΣ) + E[eᵀWe]`` with ``W = Kᵀ(R + BᵀPB)K`` (since ``U + KX = Ke``), and
``E[eᵀWe | Δ] = f_W(Δ) = tr(W P_Δ)``. So the cost of a policy is Theorem 1 with the weighted
``f_W`` for f (the same renewal tables, :func:`aoi_trace.theory.renewal` with a weight), plus a
constant; the cost-optimal policy is Dinkelbach's iteration on those tables.
"""

from __future__ import annotations

import math

from aoi_trace.arrays import IntArray
from aoi_trace.channels import Channel
from aoi_trace.defaults import OBJECTIVES as OBJECTIVES
from aoi_trace.defaults import Objective as Objective
from aoi_trace.errors import ConfigError
from aoi_trace.model import System
from aoi_trace.theory import Renewal, ef_delta, renewal


def parse_objective(text: object) -> Objective:
    """``error`` (the squared estimation error, E[f(Δ)]) or ``control`` (the LQ cost), from a flag or a key."""
    value = str(text).strip().lower() if isinstance(text, str) else None
    for objective in OBJECTIVES:
        if value == objective:
            return objective
    raise ConfigError(f"objective must be one of {', '.join(OBJECTIVES)}, got {text!r}")


def cost_renewal(system: System, channel: Channel, max_wait: int) -> Renewal:
    """The renewal tables of ``f_W`` for ``system``: E[f_W(Δ)] and the cost-optimal policy come from them.

    Raises ConfigError when K is not the LQR gain of a (Q, R) of the system (K given).
    """
    return renewal(system, channel, max_wait, weight=system.lq_cost().W)


def lq_cost(system: System, cost_terms: Renewal, waits: IntArray) -> float:
    """The exact time-average cost ``tr(PΣ) + E[f_W(Δ)]`` of a wait table (inf when infinite)."""
    value = ef_delta(cost_terms, waits)
    return system.lq_cost().offset + value if math.isfinite(value) else math.inf
