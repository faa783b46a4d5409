"""The sweep's results file is rewritten at most once a second (or every FLUSH_ROWS rows), not after
every finished point: the writes of a sweep counted on a fake clock and a fake cluster.

The points finish 0.3 s apart on the fake clock (and all at one instant in the second test), so
the expected count follows from the throttle's rule alone: a write for the first row, one
whenever FLUSH_SECONDS have passed since the last write or FLUSH_ROWS rows are waiting, and a
last one at the end.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pandas as pd
import pytest

pytest.importorskip("pyarrow")

from aoi_trace.commands import sweep  # noqa: E402
from aoi_trace.commands.sweep_grid import Point, PointRow  # noqa: E402


class FakeFuture:
    def __init__(self, point: Point) -> None:
        self.point = point

    def result(self) -> PointRow:
        return PointRow(point=self.point.key, params=self.point.params, seed=self.point.seed,
                        slots=self.point.slots, packets=1)  # fmt: skip

    def release(self) -> None:
        pass


class FakeClient:
    def submit(self, _fn: Any, point: Point, _logs: Any, **_kw: Any) -> FakeFuture:
        return FakeFuture(point)

    def cancel(self, _futures: Any) -> None:
        pass


def expected_writes(finish_times: list[float]) -> int:
    """The throttle's rule, counted independently of the code."""
    writes, last, pending = 0, -math.inf, 0
    for t in finish_times:
        pending += 1
        if pending >= sweep.FLUSH_ROWS or t - last >= sweep.FLUSH_SECONDS:
            writes, last, pending = writes + 1, t, 0
    return writes + 1  # the final write


def count_writes(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, n_points: int, step: float) -> tuple[int, Path]:
    spec = tmp_path / "s.toml"
    spec.write_text(f"slots = 1000\nseeds = {list(range(n_points))}\n")
    description = sweep.load_sweep(spec)
    clock = iter(i * step for i in range(10**6))  # one tick per finished point (the throttle's only call)
    fake_time = SimpleNamespace(monotonic=lambda: next(clock), perf_counter=time.perf_counter)
    monkeypatch.setattr(sweep, "time", fake_time)  # the sweep module's clock only
    monkeypatch.setattr(sweep, "_import_distributed", lambda: SimpleNamespace(as_completed=iter))
    writes = []
    real_write = sweep.write_results

    def counting_write(path: Path, rows: list[dict[str, Any]], order: dict[str, int]) -> None:
        writes.append(len(rows))
        real_write(path, rows, order)

    monkeypatch.setattr(sweep, "write_results", counting_write)
    out = tmp_path / "r.parquet"
    res = sweep.run_sweep(description, out, client=FakeClient())
    assert res.ran == n_points and res.failed == 0
    assert len(pd.read_parquet(out)) == n_points
    return len(writes), out


def test_points_a_third_of_a_second_apart_are_written_about_once_a_second(tmp_path, monkeypatch):
    n, step = 20, 0.3
    writes, _ = count_writes(tmp_path, monkeypatch, n, step)
    assert writes == expected_writes([i * step for i in range(n)]) == 6  # t = 0, 1.2, 2.4, 3.6, 4.8; the end


def test_points_finishing_at_once_are_written_every_flush_rows(tmp_path, monkeypatch):
    n = 120
    writes, _ = count_writes(tmp_path, monkeypatch, n, 0.0)
    assert writes == expected_writes([0.0] * n) == 1 + (n - 1) // sweep.FLUSH_ROWS + 1  # 4, not 121
