"""Model/theory: ``aoi-trace policy``, the wait table g(y) of a sampling policy (the paper's Fig. 2 as numbers)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from aoi_trace.config import RunConfig


@dataclass(frozen=True, kw_only=True)
class PolicyResult:
    """A policy's waits ``[[y, g(y)], ...]``: y = 0 and the first points of the channel's support."""

    policy: str
    beta: float | None
    waits: list[list[int]]
    channel: str
    max_wait: int

    def to_json(self) -> dict[str, Any]:
        """``policy --json``."""
        return {"policy": self.policy, "beta": self.beta, "waits": self.waits}

    def text(self) -> str:
        beta = "" if self.beta is None else f"   β = {self.beta:.6g}"
        lines = [f"policy {self.policy} on {self.channel}, max wait {self.max_wait}{beta}", f"{'y':>6}  {'g(y)':>6}"]
        lines += [f"{y:>6d}  {g:>6d}" for y, g in self.waits]
        return "\n".join(lines)


def run(cfg: RunConfig, *, count: int = 50) -> PolicyResult:
    """``aoi-trace policy``: ``count`` rows of the wait table."""
    return PolicyResult(
        policy=cfg.policy.spec,
        beta=cfg.policy.beta,
        waits=[list(pair) for pair in cfg.policy.table(cfg.channel.pmf(), count=count)],
        channel=cfg.channel.spec,
        max_wait=cfg.max_wait,
    )
