"""The RunConfig of the model flags (``--config FILE.toml`` and ``--A`` ... ``--objective``, flags win), the
NetworkConfig of ``--loops``/``--config`` with ``[[loop]]`` tables and ``--schedule`` (DESIGN §10), and the
decision table of ``record --table`` (:func:`read_table`)."""

from __future__ import annotations

import argparse
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from aoi_trace.commands.args.common import MODEL_KEYS, warn
from aoi_trace.config import RunConfig, load_toml
from aoi_trace.control import Objective, parse_objective
from aoi_trace.errors import ConfigError
from aoi_trace.network.model import LOOP_KEYS, NETWORK_KEYS, Network
from aoi_trace.network.optimal import DecisionTable
from aoi_trace.network.search import KKT_TOL, SearchResult, parse_search, run_search
from aoi_trace.recorders.log_delays import read_network, run_config


def model_config(args: argparse.Namespace) -> RunConfig:
    """The RunConfig from ``--config`` and the model flags (flags win); a ``trace:`` log's delays are read
    by :func:`aoi_trace.recorders.log_delays.run_config`."""
    values: dict[str, Any] = load_toml(args.config) if args.config else {}
    for key in MODEL_KEYS:
        flag = vars(args)[key]
        if flag is not None:
            values[key] = flag
    return run_config(values)


#: keys a network file may hold: the network's (:data:`aoi_trace.network.model.NETWORK_KEYS`) and ``objective``
NETWORK_FILE_KEYS = (*NETWORK_KEYS, "objective")
_NO_WAITS = "each loop samples when the channel serves it, and waits belong to the schedule"


@dataclass(frozen=True, kw_only=True)
class NetworkConfig:
    """A network read from ``--loops``/``--config`` with its schedule resolved (a search run), and the objective.

    ``search`` is what a ``best-cyclic``/``best-random`` schedule found (``network.schedule`` is then its result).
    """

    network: Network
    objective: Objective
    search: SearchResult | None = None


def _read_toml(path: str, what: str) -> dict[str, Any]:
    """A TOML file's table; ``what`` names it in the errors (``config file``, as :func:`load_toml` says)."""
    try:
        with Path(path).open("rb") as fh:
            return tomllib.load(fh)
    except OSError as exc:
        raise ConfigError(f"cannot read the {what} {path!r}: {exc.strerror or exc}") from exc
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"the {what} {path!r} is not valid TOML: {exc}") from exc


def network_config(args: argparse.Namespace) -> NetworkConfig | None:
    """The network of ``--loops FILE.toml`` or of a ``--config`` file with ``[[loop]]`` tables; None for one loop.

    For the commands with :func:`aoi_trace.commands.args.common.add_network_flags` (theory, policy).

    A key given in both files is refused, naming it; ``--schedule`` overrides the file's ``schedule``
    (a search spec is run here, :mod:`aoi_trace.network.search`), ``--objective`` its ``objective``.
    ``--policy``/``--max-wait`` and the one-loop model flags are refused in a sentence.
    """
    loops_path: str | None = args.loops
    schedule_flag: str | None = args.schedule
    config = _read_toml(args.config, "config file") if args.config else {}
    if loops_path is not None:
        loops = _read_toml(loops_path, "--loops file")
        if "loop" not in loops:
            raise ConfigError(f"the --loops file {loops_path!r} has no [[loop]] tables (a network needs one per loop)")
        both = sorted(set(config) & set(loops))
        if both:
            raise ConfigError(
                f"{both[0]} is given both in --loops {loops_path} and in --config {args.config}; give it in one of them"
            )
        data = {**config, **loops}
    elif "loop" in config:
        data = config
    else:
        if schedule_flag is not None:
            raise ConfigError(
                "--schedule needs a network of loops: --loops FILE.toml, or a --config file with [[loop]] tables"
            )
        return None
    for key in ("policy", "max_wait"):
        if vars(args)[key] is not None:
            raise ConfigError(f"--{key.replace('_', '-')} does not apply to a network of loops: {_NO_WAITS}")
    for key in MODEL_KEYS:
        if key not in ("policy", "max_wait", "objective") and vars(args)[key] is not None:
            raise ConfigError(
                f"--{key} does not apply to a network of loops: give {key} in each [[loop]] table, or once at the top "
                "level of the network file"
            )
    return network_of(data, schedule_flag=schedule_flag, objective_flag=args.objective)


def network_of(
    data: dict[str, Any], *, schedule_flag: str | None = None, objective_flag: str | None = None
) -> NetworkConfig:
    """The network of a network file's table (``[[loop]]`` tables and the top-level keys), its schedule resolved.

    ``schedule_flag`` and ``objective_flag``, when given, override the table's (``--schedule`` and
    ``--objective``); a search spec is run here. Also the sweep's network points.
    """
    for key in ("policy", "max_wait"):
        if key in data:
            raise ConfigError(f"the network file gives {key}, which does not apply to a network of loops: {_NO_WAITS}")
    unknown = sorted(set(data) - set(NETWORK_FILE_KEYS))
    if unknown:
        key = unknown[0]
        if key in LOOP_KEYS:
            raise ConfigError(f"{key} at the top level of a network file: give it in each [[loop]] table")
        raise ConfigError(f"unknown key {key!r} in the network file (known: {', '.join(NETWORK_FILE_KEYS)})")
    data = dict(data)
    in_file = data.pop("objective", "error")
    objective = parse_objective(objective_flag if objective_flag is not None else in_file)
    spec = data.pop("schedule", "round-robin")
    if schedule_flag is not None:
        spec = schedule_flag
    if not isinstance(spec, str):
        raise ConfigError(f"schedule must be a string such as round-robin or cyclic:1,2, not {spec!r}")
    network = read_network(data)  # a loop's channel may be a trace over a log or bag
    if objective == "control":
        for number, loop in enumerate(network.loops, start=1):
            if not loop.system.is_lqr:
                ranks = (
                    "max-error with --objective control serves the loop of largest cost f_W(Δ), which needs every "
                    "loop's LQR weights"
                    if spec.strip().lower() == "max-error"
                    else "the control cost needs every loop's LQR weights"
                )
                raise ConfigError(
                    f"{ranks}: loop {number} gives K, so no Q and R say which cost it minimizes; give Q and R in its "
                    "[[loop]] instead"
                )
    search = parse_search(spec)
    if search is None:
        return NetworkConfig(network=network.with_schedule(spec), objective=objective)
    found = run_search(network, search, objective)
    if found.kkt_residual is not None and found.kkt_residual > KKT_TOL:
        warn(
            f"best-random: the KKT residual {found.kkt_residual:.2g} is above {KKT_TOL:g}: the probabilities found "
            "may not be the optimum to the stated tolerance"
        )
    return NetworkConfig(network=network.with_schedule(found.schedule), objective=objective, search=found)


def read_table(path: str | Path, network: Network) -> DecisionTable:
    """The decision table ``policy --table-out`` wrote to ``path``, for ``network`` (schedule ``optimal``).

    Refused in a sentence: a file that cannot be read or holds no table, a schedule other than
    ``optimal``, a table for another number of loops, a table that idles under ``optimal:idle=false``.
    """
    sched = network.schedule
    if sched.kind != "optimal":
        raise ConfigError(
            f"--table gives the decision table of the optimal schedule; the schedule is {sched.spec} "
            "(give --schedule optimal)"
        )
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"cannot read the --table file {str(path)!r}: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise ConfigError(f"the --table file {str(path)!r} is not a decision table (not UTF-8 text)") from exc
    try:
        table = DecisionTable.from_json(text)
    except ConfigError as exc:
        raise ConfigError(f"the --table file {str(path)!r}: {exc}") from exc
    if table.loops != network.size:
        have = "1 loop" if network.size == 1 else f"{network.size} loops"
        raise ConfigError(
            f"the decision table {str(path)!r} is for {table.loops} loop{'s' * (table.loops != 1)}, but the network "
            f"has {have}; write its own with policy --loops FILE.toml --schedule optimal --table-out FILE.json"
        )
    if not sched.idle and bool((table.action == 0).any()):
        raise ConfigError(
            f"the decision table {str(path)!r} idles the channel, but the schedule is optimal:idle=false; write one "
            "with policy --schedule optimal:idle=false --table-out FILE.json"
        )
    return table
