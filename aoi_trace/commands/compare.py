"""Compare: ``aoi-trace compare``, the command over :func:`aoi_trace.analysis.compare.compare_logs` (two
single-loop logs) and :func:`aoi_trace.analysis.network_compare.compare_network_logs` (two network logs)."""

from __future__ import annotations

from pathlib import Path

from aoi_trace.analysis.compare import CompareResult, compare_logs
from aoi_trace.analysis.network_compare import NetworkCompareResult, compare_network_logs
from aoi_trace.errors import ConfigError
from aoi_trace.recorders.mcaplog.network_reader import is_network_file


def run(first: str | Path, second: str | Path, *, validate_crc: bool = True) -> CompareResult | NetworkCompareResult:
    """``aoi-trace compare A.mcap B.mcap``: the second log minus the first."""
    net_a, net_b = is_network_file(first), is_network_file(second)
    if net_a != net_b:
        network, single = (first, second) if net_a else (second, first)
        raise ConfigError(
            f"{network} is a network log and {single} a single-loop log: compare compares two network logs "
            "(schedules) or two single-loop logs (policies)"
        )
    if net_a:
        return compare_network_logs(first, second, validate_crc=validate_crc)
    return compare_logs(first, second, validate_crc=validate_crc)
