"""Record: the chunk compression choices (``--compression``), with no numerical import (the CLI's flags read them)."""

from __future__ import annotations

from typing import Literal, cast, get_args

import zstandard

from aoi_trace.errors import ConfigError

Compression = Literal["zstd", "lz4", "none"]
COMPRESSIONS: tuple[str, ...] = get_args(Compression)
# The recorder's default zstd level. Level 1 compresses the recorder's chunks faster than
# zstandard's default of 3 (the level mcap's Writer uses) for chunks 0.3 % larger (d = 1 and d = 4,
# benchmarks/bench_record.py); level -1 was faster still but 4 % larger (docs/performance.md).
# ``zstd:LEVEL`` chooses.
ZSTD_LEVEL = 1
ZSTD_LEVELS = range(-(1 << 17), zstandard.MAX_COMPRESSION_LEVEL + 1)  # zstd's own range (0 means 3)


def parse_compression(spec: str) -> tuple[Compression, int]:
    """``zstd``, ``zstd:LEVEL``, ``lz4`` or ``none`` as (compression, zstd level).

    The level is :data:`ZSTD_LEVEL` unless given; it means nothing but for zstd.

    Raises
    ------
    ConfigError
        Anything else, in one sentence.
    """
    name, sep, level_text = str(spec).partition(":")
    if name not in COMPRESSIONS or (sep and name != "zstd"):
        raise ConfigError(f"compression must be zstd, zstd:LEVEL, lz4 or none, got {spec!r}")
    if not sep:
        return cast(Compression, name), ZSTD_LEVEL
    try:
        level = int(level_text, 10)
    except ValueError:
        level = None
    if level is None or level not in ZSTD_LEVELS:
        raise ConfigError(
            f"zstd:LEVEL takes an integer level from {ZSTD_LEVELS[0]} (fastest) to {ZSTD_LEVELS[-1]} "
            f"(smallest), got {level_text!r}"
        )
    return "zstd", level


__all__ = ["COMPRESSIONS", "ZSTD_LEVEL", "ZSTD_LEVELS", "Compression", "parse_compression"]
