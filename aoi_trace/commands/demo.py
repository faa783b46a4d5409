"""Simulate → record → analyze → view: ``aoi-trace demo``, the paper's case under three policies,
Table 1 and the figures."""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from aoi_trace.analysis import figures
from aoi_trace.analysis.paper import Table1Row, format_table1
from aoi_trace.analysis.report import AnalyzeResult, analyze_log
from aoi_trace.commands.args.demo import RUNS, SLOTS, TABLE_SLOTS
from aoi_trace.commands.progress import say as progress_line
from aoi_trace.commands.table import record_whole, short_cells, table_rows
from aoi_trace.commands.view import save_rrd
from aoi_trace.config import RunConfig
from aoi_trace.recorders.output import output_directory

POLICIES = ("zero-wait", "meas", "optimal")
FIGURES = ("waits", "error-vs-p")


def demo_files(runs: Path) -> list[Path]:
    """Every file the demo writes in ``runs``: each policy's log and Rerun recording, and the figures."""
    return [runs / f"{p}{s}" for p in POLICIES for s in (".mcap", ".rrd")] + [runs / f"{n}.png" for n in FIGURES]


@dataclass(frozen=True, kw_only=True)
class DemoResult:
    """What the demo wrote: a log, its analysis and its Rerun recording per policy; Table 1; the figures."""

    runs: Path
    logs: list[Path]
    rows: list[AnalyzeResult]
    rrds: list[Path]
    table: list[Table1Row]
    figures: list[Path]

    def to_json(self) -> dict[str, Any]:
        return {
            "runs": str(self.runs),
            "logs": [str(p) for p in self.logs],
            "analyze": [r.to_json() for r in self.rows],
            "rrds": [str(p) for p in self.rrds],
            "table": [r.to_json() for r in self.table],
            "figures": [str(p) for p in self.figures],
        }


def run(
    *, runs: str | Path = RUNS, slots: int = SLOTS, table_slots: int = TABLE_SLOTS, say: Callable[[str], None]
) -> DemoResult:
    """``aoi-trace demo``: each step's text goes to ``say`` as soon as it is done (the demo takes minutes)."""
    with output_directory(runs) as out_dir:  # created, or refused in one sentence before any work
        replaced = [p.name for p in demo_files(out_dir) if p.exists()]
        if replaced:  # record and view keep an existing file unless --force: the demo says what it replaces
            say(f"replacing the earlier demo's {', '.join(replaced)} in {out_dir}/ (--runs DIR writes elsewhere)")
        say(f"The paper's case A = 1, Σ = 1, geometric:p=0.1, {slots:,} slots per policy, logs in {out_dir}/\n")
        logs, rows, rrds = [], [], []
        for policy in POLICIES:
            cfg = RunConfig.build({"A": 1.0, "channel": "geometric:p=0.1", "policy": policy})
            out = out_dir / f"{policy}.mcap"
            # a demo log is made again; Ctrl-C leaves the cut run as .partial, never analyzed
            record_whole(cfg, out=out, slots=slots, seed=1, keep_partial=False)
            row = analyze_log(out)
            say(row.text())
            rrd = save_rrd(out, out.with_suffix(".rrd"))
            say(f"  Rerun recording: {rrd} (open it with: rerun {rrd})\n")
            logs.append(out)
            rows.append(row)
            rrds.append(rrd)
        departures: dict[str, int] = {}
        table = table_rows(table_slots, 1, progress_line, departures)
        short = short_cells(departures, table_slots)
        if short is not None:  # on stderr, one line, as the simulator's warnings
            warnings.warn(f"{short}: give a larger --table-slots", stacklevel=1)
        say(format_table1(table, slots=table_slots) + "\n")
        written = []
        makers: tuple[Callable[[Path], Path], ...] = (figures.figure_waits, figures.figure_error_vs_p)
        for name, make in zip(FIGURES, makers, strict=True):
            path = out_dir / f"{name}.png"
            make(path)
            say(f"wrote {path}")
            written.append(path)
        return DemoResult(runs=out_dir, logs=logs, rows=rows, rrds=rrds, table=table, figures=written)
