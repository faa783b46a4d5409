"""Analyze → the paper: ``aoi-trace table``, Table 1 from theory and from recorded and analyzed runs."""

from __future__ import annotations

import math
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from aoi_trace.analysis.metrics import DEPARTURES_PER_BATCH, MIN_FINAL_BATCHES
from aoi_trace.analysis.paper import ErrorOf, Table1Row, format_table1, table1
from aoi_trace.analysis.report import Interval, analyze_log
from aoi_trace.commands.args.table import SEED, SLOTS
from aoi_trace.commands.record import record
from aoi_trace.config import RunConfig
from aoi_trace.errors import ConfigError
from aoi_trace.recorders.output import partial_path

Say = Callable[[str], None]


def _quiet(_message: str) -> None:
    pass


def record_whole(
    cfg: RunConfig, *, out: Path, slots: int, seed: int, with_noise: bool = True, keep_partial: bool = True
) -> None:
    """Record ``slots`` slots to ``out``, or raise KeyboardInterrupt: a run that Ctrl-C (or SIGTERM)
    cut short is no cell of a table and no demo run, so it is kept as ``out.partial`` and the command stops."""
    res = record(cfg, out=out, slots=slots, seed=seed, with_noise=with_noise, force=True, keep_partial=keep_partial)
    if res.interrupted:
        out.replace(partial_path(out))
        raise KeyboardInterrupt


def recorded_error(
    tmp: Path,
    *,
    slots: int = SLOTS,
    seed: int = SEED,
    say: Say = _quiet,
    departures: dict[str, int] | None = None,
) -> ErrorOf:
    """Table 1's simulated cells: record each run to an MCAP log in ``tmp``, analyze the file, delete it.

    ``departures``, if given, gets each cell's departure count under its label.
    """

    def error_of(cfg: RunConfig, label: str) -> Interval:
        say(f"{label}: recording {slots:,} slots")
        out = tmp / "cell.mcap"
        record_whole(cfg, out=out, slots=slots, seed=seed, with_noise=False)
        try:
            row = analyze_log(out)
        finally:
            out.unlink()
        if departures is not None:
            departures[label] = row.packets
        return row.time_avg_sq_error

    return error_of


#: The departures a cell needs for its ± to mean anything: analyze's batch-means interval is made of at
#: least MIN_FINAL_BATCHES batches, each of DEPARTURES_PER_BATCH departures (analysis/metrics.py).
MIN_CELL_DEPARTURES = MIN_FINAL_BATCHES * DEPARTURES_PER_BATCH


def short_cells(departures: dict[str, int], slots: int) -> str | None:
    """The warning for cells too short for their intervals (None when every cell has MIN_CELL_DEPARTURES)."""
    if not departures:
        return None
    label, fewest = min(departures.items(), key=lambda kv: kv[1])
    if fewest >= MIN_CELL_DEPARTURES:
        return None
    short = sum(n < MIN_CELL_DEPARTURES for n in departures.values())
    need = f"; about {math.ceil(slots * MIN_CELL_DEPARTURES / fewest):,} slots would do" if fewest else ""
    return (
        f"{short} of Table 1's {len(departures)} simulated cells are too short for their values and ± to mean "
        f"anything: the {label} cell has {fewest:,} departures in {slots:,} slots, where an interval needs "
        f"{MIN_CELL_DEPARTURES} ({MIN_FINAL_BATCHES} batches of {DEPARTURES_PER_BATCH}){need}"
    )


@dataclass(frozen=True, kw_only=True)
class TableResult:
    """Table 1's rows."""

    rows: list[Table1Row]
    slots: int | None = None  # slots per simulated cell

    def to_json(self) -> list[dict[str, Any]]:
        """``table --json``: a list of rows."""
        return [r.to_json() for r in self.rows]

    def text(self) -> str:
        return format_table1(self.rows, slots=self.slots)


def table_rows(
    slots: int, seed: int, say: Say = _quiet, departures: dict[str, int] | None = None
) -> list[Table1Row]:
    """Table 1 with its simulated cells recorded to (and analyzed from) logs in a temporary directory."""
    with tempfile.TemporaryDirectory(prefix="aoi-table1-") as tmp:
        return table1(recorded_error(Path(tmp), slots=slots, seed=seed, say=say, departures=departures))


def run(*, slots: int = SLOTS, seed: int = SEED, say: Say = _quiet) -> TableResult:
    """``aoi-trace table``; ``say`` gets a line before each simulated cell."""
    if slots < 1000:
        raise ConfigError(f"--slots must be >= 1000, got {slots}")
    return TableResult(rows=table_rows(slots, seed, say), slots=slots)
