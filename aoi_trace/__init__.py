"""Model/theory → simulate → record → read → analyze → view/compare/replay/sweep: aoi-trace.

Networked control over random-delay links, and the Age of Information.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("aoi-trace")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0"

__all__ = ["__version__"]
