"""Record/analyze/sweep: progress bars on stderr, and only when stdout is a terminal.

A script that pipes or redirects a command's output gets no bar (and nothing on stderr but
warnings and errors); ``--quiet`` turns the bar off on a terminal too.
"""

from __future__ import annotations

import contextlib
import sys
from typing import Any


def wanted(quiet: bool = False) -> bool:
    """Whether a command should show a bar: stdout is a terminal and the user did not ask for quiet."""
    return sys.stdout.isatty() and not quiet


def bar(total: int, unit: str, *, desc: str | None = None) -> Any:
    """A tqdm bar of ``total`` units on stderr (close it when done)."""
    from tqdm import tqdm  # imported here: tqdm pulls in more than a command without a bar should pay for

    return tqdm(total=total, unit=unit, unit_scale=True, desc=desc, file=sys.stderr, dynamic_ncols=True)


class CountProgress:
    """A ``progress(done, total)`` callback that draws a bar of ``unit``, created at the first call.

    For the record walks of :mod:`aoi_trace.recorders.mcaplog.doctor`, which learn the total only
    once they have scanned the file, and for analyze's slots. Use it as a context manager, so the
    bar is closed.
    """

    def __init__(self, desc: str | None = None, unit: str = "B") -> None:
        self.desc, self.unit = desc, unit
        self._bar: Any = None

    def __call__(self, done: int, total: int) -> None:
        if self._bar is None:
            self._bar = bar(total, self.unit, desc=self.desc)
        self._bar.update(max(0, done - self._bar.n))

    def __enter__(self) -> CountProgress:
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        if self._bar is not None:
            if exc_type is None:  # the walk reports where each chunk starts: the end is the total
                self._bar.update(self._bar.total - self._bar.n)
            self._bar.close()


def byte_progress(desc: str, unit: str = "B") -> CountProgress | contextlib.nullcontext[None]:
    """A :class:`CountProgress` when a bar is wanted, else a context that gives None (no callback)."""
    return CountProgress(desc, unit) if wanted() else contextlib.nullcontext()


def say(message: str) -> None:
    """A progress line on stderr, on a terminal only (table's and figure's simulated cells)."""
    if sys.stderr.isatty():
        print(f"  {message}", file=sys.stderr)
