"""Model/theory: ``aoi-trace theory``, the exact E[f(Δ)] (= J) and E[Δ] of a configuration (Theorem 1)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from aoi_trace.config import RunConfig
from aoi_trace.model import excited_spectral_radius, spectral_radius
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

    def to_json(self) -> dict[str, Any]:
        """``theory --json``."""
        return {
            "ef_delta": self.ef_delta,
            "e_delta": self.e_delta,
            "finite": self.finite,
            "mean_y": self.mean_y,
            "policy": self.policy,
            "beta": self.beta,
            "channel": self.channel,
            "max_wait": self.max_wait,
            "rho": self.rho,
            "rho_excited": self.rho_excited,
            "trace_sigma": self.trace_sigma,
            "waits": self.waits,
        }

    def text(self) -> str:
        beta = "" if self.beta is None else f"   β = {self.beta:.6g}"
        ef = "infinite" if self.ef_delta is None else f"{self.ef_delta:.10g}"
        lines = [
            f"system    d = {self.d}, q = {self.q}, ρ(A) = {self.rho:.6g}, tr Σ = {self.trace_sigma:.6g}",
            f"channel   {self.channel}   E[Y] = {self.mean_y:.10g}",
            f"policy    {self.policy}{beta}   max wait {self.max_wait}",
            f"E[f(Δ)]   {ef}   (the time-average squared estimation error J)",
            f"E[Δ]      {self.e_delta:.10g}",
        ]
        if not self.finite:
            lines.append(
                f"          J is infinite: E[ρ^(2Y)] diverges for ρ = {self.rho_excited:.6g} on this channel"
            )
        lines.append("waits g(y), y = 0 and the first points of the support:")
        lines += waits_lines(self.waits[:30])
        return "\n".join(lines)


def run(cfg: RunConfig) -> TheoryResult:
    """``aoi-trace theory``: E[f(Δ)] by the renewal formula, with the finiteness test (docs/theory.md)."""
    pmf = cfg.channel.pmf()
    return TheoryResult(
        ef_delta=_number(ef_delta(cfg.terms, cfg.policy.waits)),
        e_delta=e_delta(pmf, cfg.policy.waits),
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
    )
