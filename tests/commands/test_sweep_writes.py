"""The sweep's results file is rewritten at most once a second, and no sooner than FLUSH_SHARE times
the last rewrite's duration after it (so the rewrites stay a bounded share of the wall time however
long the sweep), not after every finished point: the writes of a sweep counted on a fake clock and
a fake cluster.

The points finish 0.3 s apart on the fake clock (and all at one instant in the second test), so
the expected count follows from the throttle's rule alone: a write for the first row, one
whenever the interval has passed since the last write, and a last one at the end.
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


def expected_writes(finish_times: list[float], write_seconds: float = 0.0) -> int:
    """The throttle's rule, counted independently of the code (each write taking ``write_seconds``)."""
    writes, last = 0, -math.inf
    interval = sweep.FLUSH_SECONDS
    for t in finish_times:
        if t - last >= interval:
            writes, last = writes + 1, t
            interval = max(sweep.FLUSH_SECONDS, sweep.FLUSH_SHARE * write_seconds)
    return writes + 1  # the final write


def count_writes(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, n_points: int, step: float, write_seconds: float | None = None
) -> tuple[int, Path]:
    spec = tmp_path / "s.toml"
    spec.write_text(f"slots = 1000\nseeds = {list(range(n_points))}\n")
    description = sweep.load_sweep(spec)
    clock = iter(i * step for i in range(10**6))  # one tick per finished point (the throttle's only call)
    # write_seconds: each write seems to take that long (two perf_counter calls around it)
    ticks = iter(i * (write_seconds or 0.0) for i in range(10**6))
    perf = time.perf_counter if write_seconds is None else (lambda: next(ticks))
    fake_time = SimpleNamespace(monotonic=lambda: next(clock), perf_counter=perf)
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
    # each write takes no time on the fake clock: on a busy machine (the suite's other worker beside it) a real
    # write's duration could stretch the interval past FLUSH_SECONDS and leave out a write the rule expects
    writes, _ = count_writes(tmp_path, monkeypatch, n, step, write_seconds=0.0)
    assert writes == expected_writes([i * step for i in range(n)]) == 6  # t = 0, 1.2, 2.4, 3.6, 4.8; the end


def test_points_finishing_at_once_are_written_at_the_first_row_and_the_end(tmp_path, monkeypatch):
    n = 120
    writes, _ = count_writes(tmp_path, monkeypatch, n, 0.0)
    assert writes == expected_writes([0.0] * n) == 2  # not 121


def test_slow_rewrites_stretch_the_interval(tmp_path, monkeypatch):
    # a rewrite of 0.2 s waits 20 x 0.2 = 4 s: t = 0, 4.2, 8.4, ... of 40 points 0.3 s apart
    n, step = 40, 0.3
    writes, _ = count_writes(tmp_path, monkeypatch, n, step, write_seconds=0.2)
    assert writes == expected_writes([i * step for i in range(n)], 0.2) == 4  # t = 0, 4.2, 8.4; the end
