"""Analyze: ``aoi-trace analyze``, one row of :func:`aoi_trace.analysis.report.analyze_log` per log.

A network log (docs/log-format.md §Network logs) is one :class:`~aoi_trace.analysis.network.NetworkAnalyzeResult`:
a row per loop and the weighted total.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from aoi_trace.analysis.network import NetworkAnalyzeResult, analyze_network_log
from aoi_trace.analysis.report import CSV_COLUMNS, AnalyzeResult, analyze_log, flat, format_row
from aoi_trace.commands.progress import byte_progress
from aoi_trace.errors import AoiTraceError
from aoi_trace.recorders.mcaplog.network_reader import is_network_file


@dataclass(frozen=True, kw_only=True)
class AnalyzeRun:
    """The rows of the logs that could be read, and one sentence for each that could not."""

    rows: list[AnalyzeResult | NetworkAnalyzeResult]
    errors: list[str]  # "FILE: what is wrong with it", in the order of the files
    single: bool  # one file was given: --json prints an object, not a list

    @property
    def exit_code(self) -> int:
        return 2 if self.errors else 0

    def to_json(self) -> Any:
        """``analyze --json``: one object for one file, else a list."""
        if self.single:
            return self.rows[0].to_json()
        return [r.to_json() for r in self.rows]

    def csv(self) -> str:
        """``analyze --csv``: a header and one row per log."""
        out = io.StringIO()
        writer = csv.DictWriter(out, fieldnames=CSV_COLUMNS, lineterminator="\n")
        writer.writeheader()
        for row in self.rows:
            for one in row.csv_rows() if isinstance(row, NetworkAnalyzeResult) else [row]:
                writer.writerow(flat(one))
        return out.getvalue()

    def text(self) -> str:
        """The readable rows, without their warnings: the command prints those on stderr, once."""
        return "\n\n".join(
            r.text(warnings=False) if isinstance(r, NetworkAnalyzeResult) else format_row(r, warnings=False)
            for r in self.rows
        )


def run(files: Sequence[str | Path], *, validate_crc: bool = True) -> AnalyzeRun:
    """Analyze each log; a log that cannot be read is one sentence in ``errors``, and the rest go on."""
    rows: list[AnalyzeResult | NetworkAnalyzeResult] = []
    errors = []
    for path in files:
        analyze = analyze_network_log if is_network_file(path) else analyze_log
        try:
            with byte_progress(Path(path).name, unit="slot") as bar:
                rows.append(analyze(path, validate_crc=validate_crc, progress=bar))
        except AoiTraceError as exc:
            where = "" if str(path) in str(exc) else f"{path}: "  # the reader's sentences name the file
            errors.append(f"{where}{exc}")
    return AnalyzeRun(rows=rows, errors=errors, single=len(files) == 1)
