"""The command line's store of solved Riccati equations: a file per (A, B, Q, R), kept between runs.

A default controller is the LQR gain, and solving its Riccati equation (the DARE) needs scipy.linalg,
whose import costs a command more than the rest of its start-up (docs/performance.md §Start-up).
The first run with given A, B, Q, R solves it and keeps P here; a later one reads it back, bit for
bit, and imports no scipy.

An entry is named by a SHA-256 of what P depends on: the four matrices' shapes and bytes, the
versions of scipy and numpy, the machine and its processor (OpenBLAS picks its kernels by processor,
and a kernel may round differently), so another installation or machine never takes it. It holds
its own key and a SHA-256 of key and P, so a damaged or truncated entry is ignored (solved again and
rewritten), and :func:`aoi_trace.model.riccati` still checks that a stored P solves the equation.
Entries are written whole (a temporary file renamed); a store that cannot be written costs only the
time of solving.

Where: ``$AOI_TRACE_CACHE`` (a directory; ``off`` keeps nothing), else ``$XDG_CACHE_HOME/aoi-trace``,
else ``~/.cache/aoi-trace``; the entries are in its ``riccati/`` folder, a few hundred bytes each.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import platform
import tempfile
from pathlib import Path

import numpy as np

from aoi_trace.model import Matrix, remember_riccati

FORMAT = "aoi-trace solved riccati 1"
ENV = "AOI_TRACE_CACHE"


def cache_directory() -> Path | None:
    """The cache directory (the module docstring says which), or None when ``$AOI_TRACE_CACHE`` is ``off``."""
    given = os.environ.get(ENV)
    if given:
        return None if given == "off" else Path(given)
    xdg = os.environ.get("XDG_CACHE_HOME")
    if xdg:
        return Path(xdg) / "aoi-trace"
    try:
        return Path.home() / ".cache" / "aoi-trace"
    except RuntimeError:  # no home directory to name
        return None


@functools.cache
def _installation() -> bytes:
    """What a solution depends on beside the matrices: scipy's and numpy's versions, the machine, the processor."""
    import scipy  # the package alone, not scipy.linalg: its version, a few milliseconds

    cpu = platform.processor()
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            lines = [line for line in f.read(1 << 16).splitlines() if line.startswith(("model name", "flags"))]
        cpu = "\n".join(dict.fromkeys(lines))  # the first processor's (the same on every core)
    except OSError:
        pass
    return "\0".join((FORMAT, scipy.__version__, np.__version__, platform.machine(), cpu)).encode()


def key_of(A: Matrix, B: Matrix, Q: Matrix, R: Matrix) -> str:
    """The entry's name: a SHA-256 of the installation and the four matrices (shapes and bytes)."""
    h = hashlib.sha256(_installation())
    for M in (A, B, Q, R):
        M = np.ascontiguousarray(M, dtype=np.float64)
        h.update(repr(M.shape).encode())
        h.update(M.tobytes())
    return h.hexdigest()


def _digest(key: str, P: Matrix) -> str:
    return hashlib.sha256(key.encode() + repr(P.shape).encode() + P.tobytes()).hexdigest()


class SolvedRiccatiFiles:
    """The store :func:`aoi_trace.model.riccati` reads and fills: ``<directory>/riccati/<key>.json``."""

    def __init__(self, directory: Path) -> None:
        self.folder = directory / "riccati"

    def get(self, A: Matrix, B: Matrix, Q: Matrix, R: Matrix) -> Matrix | None:
        """The P kept for these matrices, or None (none kept, or an entry that is not whole and sound)."""
        key = key_of(A, B, Q, R)
        try:
            with open(self.folder / f"{key}.json", "rb") as f:
                entry = json.loads(f.read(1 << 20))
            if entry["format"] != FORMAT or entry["key"] != key:
                return None
            P = np.array([[float.fromhex(v) for v in row] for row in entry["P"]], dtype=np.float64)
            if P.shape != (A.shape[0], A.shape[0]) or entry["sha256"] != _digest(key, P):
                return None
        except (OSError, ValueError, KeyError, TypeError, AttributeError, IndexError, RecursionError):
            return None
        return P

    def put(self, A: Matrix, B: Matrix, Q: Matrix, R: Matrix, P: Matrix) -> None:
        """Keep P, written whole; a store that cannot be written is left as it is."""
        key = key_of(A, B, Q, R)
        P = np.ascontiguousarray(P, dtype=np.float64)
        entry = {"format": FORMAT, "key": key, "P": [[float(v).hex() for v in row] for row in P]}
        entry["sha256"] = _digest(key, P)
        tmp = None
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=self.folder, prefix=f".{key[:16]}.", suffix=".tmp")
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                json.dump(entry, f)
            os.replace(tmp, self.folder / f"{key}.json")
            tmp = None
        except OSError:
            pass
        finally:
            if tmp is not None:
                try:
                    os.unlink(tmp)
                except OSError:
                    pass


def install() -> None:
    """Let this process's Riccati solutions come from, and go to, the cache directory (unless it is ``off``)."""
    directory = cache_directory()
    remember_riccati(None if directory is None else SolvedRiccatiFiles(directory))
