"""The ``aoi-trace`` argument parser: the registry of commands by name (parsing only).

:data:`COMMANDS` maps each command's name to its light module in :mod:`aoi_trace.commands.args`,
which owns the command's flags (``add``) and its run (``invoke``); nothing here knows a flag. A
new command: its module there, a run module ``aoi_trace.commands.<name>`` with ``run(...)``
returning a frozen dataclass with ``to_json()``, and one line in :data:`COMMANDS`.
"""

from __future__ import annotations

import argparse
from types import ModuleType

from aoi_trace import __version__
from aoi_trace.commands.args import (
    age,
    analyze,
    common,
    compare,
    demo,
    figure,
    info,
    policy,
    record,
    recover,
    replay,
    sweep,
    table,
    theory,
    view,
)

#: Each command's light module (its flags and its run), in the order ``aoi-trace --help`` lists them.
COMMANDS: dict[str, ModuleType] = {
    "theory": theory,
    "policy": policy,
    "record": record,
    "analyze": analyze,
    "table": table,
    "figure": figure,
    "demo": demo,
    "view": view,
    "replay": replay,
    "compare": compare,
    "sweep": sweep,
    "info": info,
    "recover": recover,
    "age": age,
}


def build_parser() -> argparse.ArgumentParser:
    """The ``aoi-trace`` parser: every sub-command and its flags."""
    parser = common.Parser(
        prog="aoi-trace",
        description="Networked control over random-delay links: the exact theory of the Age of Information in a "
        "single-loop NCS (Champati et al.) and its exact optimal sampling policy; simulation recorded to MCAP; "
        "analysis of any log; Rerun views; replay under other policies; parameter sweeps on Dask.",
        epilog="environment: AOI_TRACE_CACHE, the directory where solved Riccati equations (a default "
        "controller's DARE) are kept between runs, so that a later run need not import scipy; default "
        "$XDG_CACHE_HOME/aoi-trace or ~/.cache/aoi-trace; 'off' keeps none.",
    )
    parser.add_argument("--version", action="version", version=f"aoi-trace {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for module in COMMANDS.values():
        module.add(sub)
    return parser


__all__ = ["COMMANDS", "build_parser"]
