"""What every benchmark measures the same way: the best of a few runs, and a command's peak memory."""

from __future__ import annotations

import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

CLI = str(Path(sys.executable).parent / "aoi-trace")


def best_of(fn: Callable[[], object], repeat: int = 3) -> float:
    """The shortest of ``repeat`` runs of ``fn``, in seconds (the machine is shared: the best run is the
    one least disturbed)."""
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def peak_memory(argv: list[str]) -> str:
    """``aoi-trace ARGV``'s peak resident memory and wall time, as ``/usr/bin/time -v`` reports them."""
    if not Path("/usr/bin/time").exists():
        return "n/a (/usr/bin/time is not installed)"
    proc = subprocess.run(["/usr/bin/time", "-v", CLI, *argv], capture_output=True, text=True)
    lines = [ln.strip() for ln in proc.stderr.splitlines()]
    return "; ".join(ln for ln in lines if ln.startswith(("Maximum resident", "Elapsed (wall")))
