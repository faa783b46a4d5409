"""Read → recover: ``aoi-trace recover``, a valid log from a truncated or damaged one (the work is in
:func:`aoi_trace.recorders.mcap_doctor.recover`)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from aoi_trace.commands.progress import byte_progress
from aoi_trace.recorders.mcap_doctor import recover


@dataclass(frozen=True, kw_only=True)
class RecoverResult:
    """What ``recover`` wrote."""

    source: str
    path: Path
    slots: int
    first_slot: int | None
    chunks_kept: int
    chunks_found: int
    dropped: list[str]
    reencoded: bool
    bytes: int

    def to_json(self) -> dict[str, Any]:
        """``recover --json``."""
        return {
            "path": str(self.path),
            "slots": self.slots,
            "first_slot": self.first_slot,
            "chunks_kept": self.chunks_kept,
            "chunks_found": self.chunks_found,
            "dropped": self.dropped,
            "reencoded": self.reencoded,
            "bytes": self.bytes,
        }

    def text(self) -> str:
        first = self.first_slot or 0
        span = f" ({first:,} .. {first + self.slots - 1:,})" if self.slots else ""
        how = ", re-encoded" if self.reencoded else ""
        lines = [
            f"recovered {self.slots:,} slots{span} in {self.chunks_kept:,} of {self.chunks_found:,} chunks{how}: "
            f"{self.source} -> {self.path} ({self.bytes:,} bytes)"
        ]
        if self.dropped:
            lines += [f"  dropped: {d}" for d in self.dropped]
        else:
            lines.append("  nothing dropped: every chunk was sound (the summary is rewritten)")
        return "\n".join(lines)


def run(input: str | Path, *, output: str | Path, force: bool = False) -> RecoverResult:
    """``aoi-trace recover BROKEN.mcap -o FIXED.mcap``."""
    with byte_progress(f"recover {Path(input).name}") as progress:
        res = recover(Path(input), Path(output), force=force, progress=progress)
    return RecoverResult(
        source=str(input),
        path=res.path,
        slots=res.slots,
        first_slot=res.first_slot,
        chunks_kept=res.chunks_kept,
        chunks_found=res.chunks_found,
        dropped=list(res.dropped),
        reencoded=res.reencoded,
        bytes=res.bytes,
    )
