"""Compare: ``aoi-trace compare``, the command over :func:`aoi_trace.analysis.compare.compare_logs`."""

from __future__ import annotations

from pathlib import Path

from aoi_trace.analysis.compare import CompareResult, compare_logs


def run(first: str | Path, second: str | Path, *, validate_crc: bool = True) -> CompareResult:
    """``aoi-trace compare A.mcap B.mcap``: the second log minus the first."""
    return compare_logs(first, second, validate_crc=validate_crc)
