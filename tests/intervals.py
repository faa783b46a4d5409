"""The averages and 95 % intervals analyze and compare print, recomputed independently from a log read back:
f(Δ) by matrix powers, batch means with Student's t (scipy.stats), and the paired ratio of renewal cycles with its
delta-method interval (compare's module docstring)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import stats

from aoi_trace.block import Block


@dataclass(frozen=True)
class LoggedLoop:
    """One loop of a log read back: its configuration entry (A, Sigma, weight, ...) and its slots."""

    config: dict[str, Any]
    block: Block

    @property
    def A(self) -> np.ndarray:
        return np.atleast_2d(np.asarray(self.config["A"], dtype=float))

    @property
    def Sigma(self) -> np.ndarray:
        return np.atleast_2d(np.asarray(self.config["Sigma"], dtype=float))

    @property
    def weight(self) -> float:
        return float(self.config.get("weight", 1.0))

    @property
    def rho(self) -> float:
        return float(np.max(np.abs(np.linalg.eigvals(self.A))))

    def f(self) -> np.ndarray:
        """f(Δ) at every slot: Σ_{i<Δ} tr(A^i Σ A^iᵀ), by matrix powers."""
        top = int(self.block.aoi.max())
        table, power = np.zeros(top + 1), np.eye(self.A.shape[0])
        for j in range(1, top + 1):
            table[j] = table[j - 1] + float(np.trace(power @ self.Sigma @ power.T))
            power = self.A @ power
        return table[self.block.aoi]

    def sq(self) -> np.ndarray:
        """||x - x̂||² at every slot."""
        e = self.block.x - self.block.x_hat
        return np.einsum("ij,ij->i", e, e)

    def cycles(self) -> tuple[np.ndarray, np.ndarray]:
        """Each cycle's Σ f(Δ) over its slots D_{k-1} .. D_k - 1 (D_0 = 0) and its length L_k."""
        ends = self.block.departures.slot - int(self.block.slot[0])
        cum = np.concatenate(([0.0], np.cumsum(self.f())))
        starts = np.concatenate(([0], ends[:-1]))
        return cum[ends] - cum[starts], (ends - starts).astype(float)


def half_width(batch_values: np.ndarray) -> float:
    """The 95 % half-width of the mean of ``batch_values``: t(0.975, b - 1) · s / √b."""
    b = len(batch_values)
    return float(stats.t.ppf(0.975, b - 1) * batch_values.std(ddof=1) / math.sqrt(b))


def batch_interval(series: np.ndarray, batches: int, length: int, *, cut: bool = False) -> tuple[float, float, float]:
    """The mean of a per-slot series and its 95 % batch-means interval over ``batches`` batches of ``length``
    slots (the low end ``cut`` at 0, as analyze prints it for a series >= 0)."""
    mean = float(series.mean())
    half = half_width(series[: batches * length].reshape(batches, length).mean(axis=1))
    return mean, max(mean - half, 0.0) if cut else mean - half, mean + half


def paired_ratio(a: LoggedLoop, b: LoggedLoop, batches: int, length: int) -> tuple[float, float, float]:
    """R_B - R_A over the cycles both hold, with its delta-method interval (compare's module docstring)."""
    (za, la), (zb, lb) = a.cycles(), b.cycles()
    k = min(len(za), len(zb))
    za, la, zb, lb = za[:k], la[:k], zb[:k], lb[:k]
    ra, rb = za.sum() / la.sum(), zb.sum() / lb.sum()
    n = batches * length

    def sums(x: np.ndarray) -> np.ndarray:
        return x[:n].reshape(batches, length).sum(axis=1)

    u = (sums(zb) - rb * sums(lb)) / sums(lb).mean() - (sums(za) - ra * sums(la)) / sums(la).mean()
    half = half_width(u)
    return float(rb - ra), float(rb - ra - half), float(rb - ra + half)
