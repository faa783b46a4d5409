"""Model/theory → simulate → record → read → analyze → view/compare/replay/sweep: aoi-trace.

Networked control over random-delay links, and the Age of Information.

The Python API (docs/python-api.md): the names in ``__all__``, each an object of one of the
package's modules, listed in :data:`API` as ``name: "module:attribute"``. They are resolved on
first use (PEP 562 module ``__getattr__``), so that ``import aoi_trace`` imports no numerical
library (numpy, scipy, numba, pandas, mcap, rerun) until a name is used; ``--help`` and the
package's own modules pay nothing for the API.

This is the one place where the core layer reaches up the layers (the README's Layout: core ←
recorders ← analysis ← commands): the package root is core, and its table names objects of every
layer. They are imported by name through :func:`importlib.import_module` when a user asks for
one, never by an import statement, so no module of the package depends on them and the layers
still import one way (tests/project/test_layers.py checks that every entry names an existing attribute).
"""

from importlib import import_module as _import_module
from typing import Any as _Any

from aoi_trace._version import VERSION as __version__

#: The public API: name → ``"module:attribute"``. No name is that of a module of the package
#: (``aoi_trace.theory`` is the module; the exact values of a configuration are ``exact_theory``).
API: dict[str, str] = {
    # a configuration: the keys of --config (RunConfig.build({"channel": ..., "policy": ...}))
    "RunConfig": "aoi_trace.config:RunConfig",
    "load_toml": "aoi_trace.config:load_toml",
    "run_config": "aoi_trace.recorders.log_delays:run_config",  # RunConfig.build that also reads trace: logs and bags
    "parse_channel": "aoi_trace.recorders.log_delays:channel_of",  # likewise for one --channel spec
    "Channel": "aoi_trace.laws:Channel",
    "AoiTraceError": "aoi_trace.errors:AoiTraceError",
    # the theory and the policy of a configuration (aoi-trace theory, aoi-trace policy)
    "exact_theory": "aoi_trace.commands.theory:run",
    "TheoryResult": "aoi_trace.commands.theory:TheoryResult",
    "policy": "aoi_trace.commands.policy:run",
    "PolicyResult": "aoi_trace.commands.policy:PolicyResult",
    # a run: blocks of slots in memory, or recorded to an MCAP log (aoi-trace record)
    "simulate": "aoi_trace.simulator:simulate",
    "concat_blocks": "aoi_trace.simulator:concat_blocks",
    "Block": "aoi_trace.block:Block",
    "record": "aoi_trace.commands.record:run",
    "RecordResult": "aoi_trace.commands.record:RecordResult",
    "McapRecorder": "aoi_trace.recorders.mcaplog.writer:McapRecorder",
    # a log: read it, its DataFrame, its metrics next to its theory, two logs compared
    "open_log": "aoi_trace.recorders.mcaplog.reader:open_log",
    "LogReader": "aoi_trace.recorders.mcaplog.reader:LogReader",
    "slots_frame": "aoi_trace.analysis.frames:slots_frame",
    "analyze": "aoi_trace.analysis.report:analyze_log",
    "AnalyzeResult": "aoi_trace.analysis.report:AnalyzeResult",
    "Interval": "aoi_trace.analysis.report:Interval",
    "compare": "aoi_trace.analysis.compare:compare_logs",
    "CompareResult": "aoi_trace.analysis.compare:CompareResult",
    # the age of any MCAP topic, ROS 2 bags included (aoi-trace age)
    "read_stamps": "aoi_trace.recorders.bags.stamps:read_stamps",
    "Recording": "aoi_trace.recorders.bags.stamps:Recording",
    "TopicStamps": "aoi_trace.recorders.bags.stamps:TopicStamps",
    "age": "aoi_trace.analysis.age:age",
    "Age": "aoi_trace.analysis.age:Age",
    # a log's own draws, for a counterfactual run (what aoi-trace replay uses)
    "survey": "aoi_trace.analysis.replay_draws:survey",
    "LogDraws": "aoi_trace.analysis.replay_draws:LogDraws",
}

__all__ = ["__version__", *API]


def __getattr__(name: str) -> _Any:
    """An API name, imported from its module on first use (then kept in the package's namespace)."""
    try:
        where = API[name]
    except KeyError:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
    module, attribute = where.split(":")
    value = getattr(_import_module(module), attribute)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    """The API's names beside the package's own (its imports are private)."""
    return sorted({*(n for n in globals() if not n.startswith("_")), *__all__})
