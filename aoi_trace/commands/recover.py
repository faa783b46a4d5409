"""Read → recover: ``aoi-trace recover``, a valid log from a truncated or damaged one (the work is in
:func:`aoi_trace.recorders.mcaplog.doctor.recover`)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from aoi_trace.commands.progress import byte_progress
from aoi_trace.recorders.mcaplog import doctor as mcap_doctor
from aoi_trace.recorders.mcaplog.doctor import recover


@dataclass(frozen=True, kw_only=True)
class RecoverResult:
    """What ``recover`` wrote (``result``), and from which input (``source``, as the user named it)."""

    source: str
    result: mcap_doctor.RecoverResult

    def to_json(self) -> dict[str, Any]:
        """``recover --json``."""
        r = self.result
        return {
            "path": str(r.path),
            "slots": r.slots,
            "first_slot": r.first_slot,
            "chunks_kept": r.chunks_kept,
            "chunks_found": r.chunks_found,
            "dropped": list(r.dropped),
            "reencoded": r.reencoded,
            "bytes": r.bytes,
        }

    def text(self) -> str:
        r = self.result
        first = r.first_slot or 0
        span = f" ({first:,} .. {first + r.slots - 1:,})" if r.slots else ""
        how = ", re-encoded" if r.reencoded else ""
        lines = [
            f"recovered {r.slots:,} slots{span} in {r.chunks_kept:,} of {r.chunks_found:,} chunks{how}: "
            f"{self.source} -> {r.path} ({r.bytes:,} bytes)"
        ]
        if r.dropped:
            lines += [f"  dropped: {d}" for d in r.dropped]
        else:
            lines.append("  nothing dropped: every chunk was sound (the summary is rewritten)")
        return "\n".join(lines)


def run(input: str | Path, *, output: str | Path, force: bool = False) -> RecoverResult:
    """``aoi-trace recover BROKEN.mcap -o FIXED.mcap``."""
    with byte_progress(f"recover {Path(input).name}") as progress:
        res = recover(Path(input), Path(output), force=force, progress=progress)
    return RecoverResult(source=str(input), result=res)
