"""Every step, model/theory to sweep: the error hierarchy, one root and one class per kind of failure.

Each error is also a subclass of the matching builtin.

The CLI turns every :class:`AoiTraceError` into one sentence on stderr and exit status 2.
"""

from __future__ import annotations


class AoiTraceError(Exception):
    """Root of every error this package raises on purpose."""


class ConfigError(AoiTraceError, ValueError):
    """A system, channel, policy or command-line value is invalid."""


class TheoryError(AoiTraceError, ArithmeticError):
    """An exact value cannot be computed (for example, too close to the finiteness boundary)."""


class RecordError(AoiTraceError, OSError):
    """A log cannot be written."""


class LogError(AoiTraceError, ValueError):
    """A log cannot be read: not an MCAP file, damaged, or not following the topic contract."""


class SimulationError(AoiTraceError, ArithmeticError):
    """A simulation cannot go on (the state left the range of floating point)."""


class ViewerError(AoiTraceError, OSError):
    """A Rerun viewer or server cannot be started or reached."""


class ClusterError(AoiTraceError, ConnectionError):
    """The Dask cluster cannot be reached or has no workers."""
