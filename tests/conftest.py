"""Shared helpers for the tests: independent, plain implementations to check the fast paths against, and the
small logs several test modules read (the fixtures `small` and `logs`)."""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
from logs import SAMPLE_LOGS, plain_log, small_chunk_log


def pytest_configure(config: pytest.Config) -> None:
    """The command line keeps its solved Riccati equations (aoi_trace/commands/solved_riccati.py) in a folder of
    the test run's own, never in the user's cache, in this process and the processes it starts."""
    config.aoi_trace_cache = tempfile.mkdtemp(prefix="aoi-trace-cache-")  # type: ignore[attr-defined]
    os.environ["AOI_TRACE_CACHE"] = config.aoi_trace_cache  # type: ignore[attr-defined]


def pytest_unconfigure(config: pytest.Config) -> None:
    shutil.rmtree(getattr(config, "aoi_trace_cache", ""), ignore_errors=True)


def wait_for_size(path: Path, size: int, timeout: float) -> None:
    """Wait until ``path`` (a running record's .partial) holds ``size`` bytes, or ``timeout`` seconds pass."""
    deadline = time.time() + timeout
    while time.time() < deadline and (not path.exists() or path.stat().st_size < size):
        time.sleep(0.02)


def f_by_powers(A: np.ndarray, Sigma: np.ndarray, j: int) -> float:
    """f(j) = Σ_{i<j} tr(A^iᵀ A^i Σ), the paper's Theorem 1 formula, by explicit matrix powers."""
    total, Ai = 0.0, np.eye(A.shape[0])
    for _ in range(j):
        total += float(np.trace(Ai.T @ Ai @ Sigma))
        Ai = A @ Ai
    return total


def ef_delta_brute(A, Sigma, support, prob, waits) -> float:
    """E[f(Δ)] straight from the paper's equation (ExpfDelta): a double sum over (Y_{k-1}, Y_k).

    ``waits`` maps y -> g(y).
    """
    A, Sigma = np.atleast_2d(A).astype(float), np.atleast_2d(Sigma).astype(float)
    mean_y = float(np.dot(support, prob))
    top = max(support) * 2 + max(waits.values()) + 1
    f = [f_by_powers(A, Sigma, j) for j in range(top)]
    num = 0.0
    den = 0.0
    for y, py in zip(support, prob, strict=True):
        g = waits[y]
        den += py * (g + mean_y)
        for y2, py2 in zip(support, prob, strict=True):
            num += py * py2 * sum(f[j] for j in range(y, y + g + y2))
    return num / den


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    tmp = tmp_path_factory.mktemp("logs")
    return {
        "sample": SAMPLE_LOGS[0],  # 2 chunks of 1 MiB, the recorder's default
        "small": small_chunk_log(tmp / "small.mcap", slots=3_000),  # 8 KiB chunks: dozens
        "plain": plain_log(tmp / "plain.mcap"),
    }


@pytest.fixture(scope="module")
def small(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A recorder log of 3,000 slots in 8 KiB chunks (dozens of chunks)."""
    return small_chunk_log(tmp_path_factory.mktemp("small") / "small.mcap", slots=3_000)
