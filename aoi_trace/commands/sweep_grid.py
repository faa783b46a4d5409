"""Sweep: a sweep description's points, and one point's task (simulate → record → analyze → one row).

The description is the TOML file of :mod:`aoi_trace.commands.sweep`; every point's configuration
is built (and so validated) by :func:`load_sweep`, before anything is submitted. :func:`run_point`
is the Dask task: it runs on a worker, and never raises. A network point (``[[base.loop]]`` tables
in ``[base]``) records a network log and analyzes it as ``analyze`` does: one row per loop and the total.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import tempfile
import time
import tomllib
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from aoi_trace.analysis.network import NetworkAnalyzeResult, analyze_network_log
from aoi_trace.analysis.report import Interval, analyze_log, flat
from aoi_trace.commands.args.sweep import LOOP_KEYS, NETWORK_BASE_KEYS, NETWORK_GRID_KEYS, TOTAL_LOOP
from aoi_trace.commands.model_config import NetworkConfig, network_of
from aoi_trace.commands.record import record, record_network
from aoi_trace.config import DEFAULTS, MATRIX_KEYS, RunConfig, parse_matrix
from aoi_trace.errors import AoiTraceError, ConfigError
from aoi_trace.network.search import parse_search
from aoi_trace.recorders.log_delays import run_config
from aoi_trace.recorders.mcaplog.schema import DEFAULT_SLOT_NS
from aoi_trace.recorders.mcaplog.writer import Compression, check_log_time

DEFAULT_SLOTS = 1_000_000
TEMP_COMPRESSION: Compression = "none"  # for the logs that are not kept
TOP_KEYS = ("slots", "seeds", "keep_logs", "base", "grid")

ESTIMATES = ("time_avg_sq_error", "ef_delta_empirical", "e_delta_empirical")
METRIC_COLUMNS = (
    *(f"{k}{s}" for k in ESTIMATES for s in ("", "_ci95_low", "_ci95_high")),
    "ef_delta_renewal",
    "ef_delta_theory",
    "e_delta_theory",
    *(f"lq_cost{s}" for s in ("", "_ci95_low", "_ci95_high")),  # the control cost (NaN without Q and R)
    "lq_cost_theory",
)
CHECK_COLUMNS = ("aoi_consistent", "theorem1_consistent", "corollary_consistent", "lq_cost_consistent")
#: why ef_delta_empirical has no interval (analyze --csv's column; empty where it has one, and in older results)
REASON_COLUMNS = ("ef_delta_no_interval",)
#: a network point's row of one loop: which loop, and that loop's name, weight, channel and p (then the metrics)
LOOP_COLUMNS = ("loop", "name", "weight", "channel", "p")


# ---------------------------------------------------------------------------- the description
@dataclass(frozen=True, kw_only=True)
class Point:
    """One task: a grid point's model keys and one seed.

    ``values`` are the keys of :data:`aoi_trace.config.DEFAULTS` as given (for RunConfig.build), or
    for a ``network`` point a network file's table (its schedule the one a search found);
    ``params`` their canonical forms, the row's parameter columns; ``key`` the resume key.
    """

    index: int
    values: dict[str, Any]
    params: dict[str, Any]
    seed: int
    slots: int
    key: str
    network: bool = False

    @property
    def log_name(self) -> str:
        return f"point-{hashlib.sha1(self.key.encode()).hexdigest()[:12]}.mcap"


@dataclass(frozen=True, kw_only=True)
class Sweep:
    """A parsed and validated sweep description: the points in grid order (seeds innermost)."""

    path: Path
    slots: int
    seeds: tuple[int, ...]
    keep_logs: bool | Path
    base: dict[str, Any]
    grid: dict[str, list[Any]]
    points: tuple[Point, ...]
    network: bool = False  # [base] holds [[base.loop]] tables: one row per point and loop, and the total


def _canonical_matrix(value: Any) -> Any:
    """Numbers as floats, recursively, so that ``1`` and ``1.0`` key the same point."""
    if isinstance(value, list):
        return [_canonical_matrix(v) for v in value]
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"expected a number or a matrix of numbers, got {value!r}")
    return float(value)


def _describe(values: dict[str, Any], keys: Sequence[str]) -> str:
    return ", ".join(f"{k}={values[k]!r}" for k in keys) or "the base point"


def describe_point(point: Point, sweep: Sweep) -> str:
    """The point's grid values, canonical (``--dry-run``)."""
    return _describe(point.params, list(sweep.grid))


def canonical_params(cfg: RunConfig, values: dict[str, Any]) -> dict[str, Any]:
    """The model keys of a built configuration in canonical form (the spec strings of channel and policy)."""
    out: dict[str, Any] = {}
    for key in MATRIX_KEYS:
        raw = values.get(key, DEFAULTS[key])
        out[key] = None if raw is None else _canonical_matrix(parse_matrix(raw, key))
    out["channel"] = cfg.channel.spec
    out["policy"] = cfg.policy.spec
    out["max_wait"] = cfg.max_wait
    out["objective"] = cfg.objective
    p = getattr(cfg.channel, "p", None)
    out["p"] = None if p is None else float(p)
    return out


def point_key(params: dict[str, Any], seed: int, slots: int) -> str:
    """The resume key: every model key (defaults filled in), the seed and the slot count, as JSON.

    The objective is left out when it is the default ``error``, so the points of results written
    before the key existed are still found."""
    keyed = {k: params[k] for k in DEFAULTS if not (k == "objective" and params.get(k, "error") == "error")}
    return json.dumps({**keyed, "seed": seed, "slots": slots}, sort_keys=True, separators=(",", ":"))


def _int(value: Any, what: str, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise ConfigError(f"{what} must be an integer >= {low}, got {value!r}")
    return value


def load_sweep(path: str | Path) -> Sweep:
    """Read and validate a sweep description; every point's configuration is built here.

    Raises
    ------
    ConfigError
        The file cannot be read, has an unknown key, an empty or non-list axis, or a point whose
        configuration is invalid (the message names the point).
    """
    path = Path(path)
    try:
        with path.open("rb") as fh:
            data = tomllib.load(fh)
    except OSError as exc:
        raise ConfigError(f"cannot read the sweep file {str(path)!r}: {exc.strerror or exc}") from exc
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"the sweep file {str(path)!r} is not valid TOML: {exc}") from exc
    where = f"the sweep file {str(path)!r}"
    unknown = sorted(set(data) - set(TOP_KEYS))
    if unknown:
        raise ConfigError(
            f"{where} has an unknown key {unknown[0]!r} (known: {', '.join(TOP_KEYS)}; "
            "model keys go in [base] or [grid])"
        )
    slots = _int(data.get("slots", DEFAULT_SLOTS), f"slots in {where}", 1)

    check_log_time(slots, DEFAULT_SLOT_NS, context=f"slots in {where}: ")
    seeds_raw = data.get("seeds", [0])
    if not isinstance(seeds_raw, list) or not seeds_raw:
        raise ConfigError(f"seeds in {where} must be a non-empty list of integers, got {seeds_raw!r}")
    seeds = tuple(_int(s, f"each seed in {where}", 0) for s in seeds_raw)
    if len(set(seeds)) != len(seeds):
        raise ConfigError(f"seeds in {where} repeat a value: {list(seeds)}")
    keep = data.get("keep_logs", False)
    if isinstance(keep, str) and keep:
        keep_logs: bool | Path = Path(keep)  # relative to the current directory, like every path here
    elif isinstance(keep, bool):
        keep_logs = keep
    else:
        raise ConfigError(f"keep_logs in {where} must be true, false or a directory, got {keep!r}")
    tables = {}
    for name in ("base", "grid"):
        table = data.get(name, {})
        if not isinstance(table, dict):
            raise ConfigError(f"{name} in {where} must be a table ([{name}]), got {table!r}")
        tables[name] = table
    base, grid = tables["base"], tables["grid"]
    network = "loop" in base
    for name, table in tables.items():
        if network:
            _check_network_keys(name, table, base["loop"], where)
            continue
        bad = sorted(set(table) - set(DEFAULTS))
        if bad:
            loop_key = next((k for k in bad if k.startswith("loop.")), None)
            if loop_key is not None:
                raise ConfigError(
                    f"{loop_key!r} in [{name}] of {where} names a loop's key, but [base] has no [[base.loop]] tables "
                    f"(a network of loops); a single-loop sweep's keys are {', '.join(DEFAULTS)}"
                )
            raise ConfigError(f"[{name}] in {where} has an unknown key {bad[0]!r} (known: {', '.join(DEFAULTS)})")
    both = sorted(set(base) & set(grid))
    if both:
        raise ConfigError(f"{both[0]!r} is both in [base] and in [grid] of {where}; keep it in one")
    for key, axis in grid.items():
        if not isinstance(axis, list):
            raise ConfigError(f"the axis {key!r} in [grid] of {where} must be a list of values, got {axis!r}")
        if not axis:
            raise ConfigError(f"the axis {key!r} in [grid] of {where} is empty: give it at least one value")
    points: list[Point] = []
    seen: set[str] = set()
    axes = list(grid)
    for combo in itertools.product(*(grid[k] for k in axes)):
        chosen = dict(zip(axes, combo, strict=True))
        values = {**base, **chosen}
        try:
            if network:
                values, params = network_point(values)
            else:
                cfg = run_config(values)
                params = canonical_params(cfg, values)
        except AoiTraceError as exc:
            raise ConfigError(f"grid point {_describe(chosen, axes)} in {where} is invalid: {exc}") from exc
        for seed in seeds:
            key = network_key(params, seed, slots) if network else point_key(params, seed, slots)
            if key in seen:
                raise ConfigError(
                    f"grid point {_describe(chosen, axes)} in {where} repeats another point "
                    f"(same configuration once canonical): remove the duplicate axis value"
                )
            seen.add(key)
            points.append(
                Point(
                    index=len(points), values=values, params=params, seed=seed, slots=slots, key=key, network=network
                )
            )
    return Sweep(
        path=path, slots=slots, seeds=seeds, keep_logs=keep_logs, base=base, grid=grid, points=tuple(points),
        network=network,
    )  # fmt: skip


# ---------------------------------------------------------------------------- a network's points


def loop_axis(key: str) -> tuple[int, str] | None:
    """``loop.N.KEY`` as (N, KEY); None for any other key (N and KEY are checked by the caller)."""
    parts = key.split(".")
    if len(parts) != 3 or parts[0] != "loop":
        return None
    try:
        return int(parts[1]), parts[2]
    except ValueError:
        return None


def _check_network_keys(name: str, table: dict[str, Any], loops: Any, where: str) -> None:
    """Refuse, in one sentence, a key a network's [base] or [grid] does not take (a loop that is not there)."""
    if not isinstance(loops, list) or not loops or not all(isinstance(t, dict) for t in loops):
        raise ConfigError(f"loop in [base] of {where} must be [[base.loop]] tables, one per loop, got {loops!r}")
    if name == "base":
        bad = sorted(set(table) - set(NETWORK_BASE_KEYS))
        if bad:
            raise ConfigError(
                f"[base] in {where} has an unknown key {bad[0]!r} (a network's [base] takes [[base.loop]] tables "
                f"and {', '.join(k for k in NETWORK_BASE_KEYS if k != 'loop')})"
            )
        return
    have = f"{len(loops)} loop{'s' * (len(loops) != 1)}"
    for key in table:
        if key in NETWORK_GRID_KEYS:
            continue
        axis = loop_axis(key)
        if axis is None:
            raise ConfigError(
                f"[grid] in {where} has an unknown key {key!r} (a network's axes are {', '.join(NETWORK_GRID_KEYS)} "
                f'and loop.N.KEY, such as "loop.2.A")'
            )
        number, loop_key = axis
        if not 1 <= number <= len(loops):
            raise ConfigError(
                f"{key!r} in [grid] of {where} names loop {number}, but [base] has {have} (numbered from 1)"
            )
        if loop_key not in LOOP_KEYS:
            raise ConfigError(
                f"{key!r} in [grid] of {where}: a loop has no key {loop_key!r} (a [[base.loop]] takes "
                f"{', '.join(LOOP_KEYS)})"
            )
        if loop_key in loops[number - 1]:
            raise ConfigError(
                f"{key!r} is both in [grid] and in loop {number} of [base] of {where}; keep it in one "
                f"(leave {loop_key} out of that [[base.loop]])"
            )


def network_point(values: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """A network grid point's table (the [[base.loop]] tables with its loop.N.KEY values, the top-level keys)
    and its canonical parameters; the network is built, and a search schedule run, here.

    The table returned names the schedule found, so that a worker does not search again.
    """
    table = {k: v for k, v in values.items() if loop_axis(k) is None}
    loops = [dict(t) for t in values["loop"]]
    for key, value in values.items():
        axis = loop_axis(key)
        if axis is not None:
            loops[axis[0] - 1][axis[1]] = value
    table["loop"] = loops
    net = network_of(table)
    given = table.get("schedule", "round-robin")
    search = parse_search(given) if isinstance(given, str) else None
    schedule = net.network.schedule.spec
    params: dict[str, Any] = {
        "schedule": search.spec if search is not None else schedule,
        "schedule_found": schedule if search is not None else None,
        "objective": net.objective,
    }
    shared = {k: v for k, v in table.items() if k not in ("loop", "schedule", "objective")}
    for number, (raw, loop) in enumerate(zip(loops, net.network.loops, strict=True), start=1):
        merged = {**shared, **raw}  # a top-level key applies to every loop without its own (read_network)
        for key in MATRIX_KEYS:
            value = merged.get(key, 1.0 if key == "sigma" else None)
            params[f"loop.{number}.{key}"] = None if value is None else _canonical_matrix(parse_matrix(value, key))
        params[f"loop.{number}.channel"] = loop.channel.spec
        params[f"loop.{number}.name"] = loop.name
        params[f"loop.{number}.weight"] = loop.weight
        p = getattr(loop.channel, "p", None)
        params[f"loop.{number}.p"] = None if p is None else float(p)
    return {**table, "schedule": schedule}, params


def network_key(params: dict[str, Any], seed: int, slots: int) -> str:
    """A network point's resume key: its canonical parameters but the derived ones (the schedule found, p)."""
    keyed = {k: v for k, v in params.items() if k != "schedule_found" and not k.endswith(".p")}
    return json.dumps({**keyed, "seed": seed, "slots": slots}, sort_keys=True, separators=(",", ":"))


def network_rows(result: NetworkAnalyzeResult, network: NetworkConfig) -> tuple[dict[str, Any], ...]:
    """A network log's analysis as rows: each loop's single-loop columns, then the weighted total (loop 0)."""
    rows = []
    for lr, loop in zip(result.loops, network.network.loops, strict=True):
        analysis = flat(lr.result)
        p = getattr(loop.channel, "p", None)
        rows.append(
            {
                "loop": lr.loop, "name": lr.name, "weight": lr.weight, "channel": loop.channel.spec,
                "p": None if p is None else float(p), "packets": analysis["packets"],
                **{col: analysis[col] for col in (*METRIC_COLUMNS, *CHECK_COLUMNS, *REASON_COLUMNS)},
            }
        )  # fmt: skip
    total = result.total
    row: dict[str, Any] = {"loop": TOTAL_LOOP, "name": "total", "packets": sum(r["packets"] for r in rows)}
    estimates: dict[str, Interval | None] = {
        "time_avg_sq_error": total.time_avg_sq_error,
        "ef_delta_empirical": total.ef_delta_empirical,
        "lq_cost": total.lq_cost,
    }
    for name, est in estimates.items():
        row[name] = None if est is None else est.mean
        row[f"{name}_ci95_low"] = None if est is None else est.ci95_low
        row[f"{name}_ci95_high"] = None if est is None else est.ci95_high
    row["ef_delta_theory"], row["lq_cost_theory"] = total.ef_delta_theory, total.lq_cost_theory
    row["ef_delta_no_interval"] = total.ef_delta_no_interval
    return (*rows, row)


# ---------------------------------------------------------------------------- one task (on a worker)


def _worker_address() -> str | None:
    try:
        from distributed import get_worker  # imported here: only a Dask worker has one (distributed is heavy)

        return str(get_worker().address)
    except (ImportError, ValueError):
        return None


@dataclass(frozen=True, kw_only=True)
class PointRow:
    """One point's row of the results: its parameters, the analysis of its log, and how it ran.

    ``analysis`` holds the ``METRIC_COLUMNS``, ``CHECK_COLUMNS`` and ``REASON_COLUMNS`` (empty for a failed point);
    ``error`` is None, or the message of a point that failed.
    """

    point: str
    params: dict[str, Any]
    seed: int
    slots: int
    error: str | None = None
    log: str | None = None
    packets: int | None = None
    analysis: dict[str, Any] = field(default_factory=dict)
    seconds: float | None = None
    cpu_seconds: float | None = None
    worker: str | None = None
    finished: datetime | None = None
    warnings: tuple[str, ...] = ()  # the point's Python warnings, for the client to print (not a column)
    loops: tuple[dict[str, Any], ...] = ()  # a network point: one row's columns per loop, then the total's

    @classmethod
    def failed(cls, point: Point, exc: BaseException) -> PointRow:
        """The row of a point whose task itself failed (a worker died, say)."""
        return cls(point=point.key, params=point.params, seed=point.seed, slots=point.slots,
                   error=error_text(exc), finished=datetime.now(UTC))  # fmt: skip

    def to_row(self) -> dict[str, Any]:
        """The row as the results table holds it (``finished`` a datetime)."""
        row: dict[str, Any] = {"point": self.point, **self.params, "seed": self.seed, "slots": self.slots}
        row["error"], row["log"] = self.error, self.log
        if self.packets is not None:
            row["packets"] = self.packets
        row.update(self.analysis)
        if self.seconds is not None:
            row["seconds"], row["cpu_seconds"], row["worker"] = self.seconds, self.cpu_seconds, self.worker
        row["finished"] = self.finished
        return row

    def to_rows(self) -> list[dict[str, Any]]:
        """The rows of the results table: :meth:`to_row`, or for a network point one per loop and the total."""
        if not self.loops:
            return [self.to_row()]
        row = self.to_row()
        return [{**row, **columns} for columns in self.loops]

    def to_json(self) -> dict[str, Any]:
        """:meth:`to_row` with ``finished`` in ISO 8601."""
        row = self.to_row()
        row["finished"] = None if self.finished is None else self.finished.isoformat()
        return row


def run_point(point: Point, log_dir: str | None = None) -> PointRow:
    """The task: build, simulate, record, analyze the log; one row. Never raises.

    With ``log_dir`` the log is kept there (a directory every worker can write); otherwise it is
    written to a temporary directory and removed after the analysis.
    """

    t0, c0 = time.perf_counter(), time.process_time()
    error = log = packets = None
    columns: dict[str, Any] = {}
    loops: tuple[dict[str, Any], ...] = ()
    # The warnings go back with the row: on a worker they would reach its stderr raw, with a source line
    # (one task at a time per worker process: the process-wide catch is the task's own).
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            if point.network:
                log, loops = _run_network_point(point, log_dir)
                packets = loops[-1]["packets"]
            elif log_dir is not None:
                cfg = run_config(point.values)
                out = Path(log_dir) / point.log_name
                record(cfg, out=out, slots=point.slots, seed=point.seed, force=True)
                analysis = flat(analyze_log(out))
                log = str(out)
            else:
                cfg = run_config(point.values)
                with tempfile.TemporaryDirectory(prefix="aoi-sweep-") as tmp:
                    out = Path(tmp) / point.log_name
                    # a log read once and deleted: no noise topic and no compression, which would cost
                    # CPU twice (and in extra threads, which compete with the other workers' tasks)
                    record(
                        cfg, out=out, slots=point.slots, seed=point.seed, with_noise=False,
                        compression=TEMP_COMPRESSION,
                    )  # fmt: skip
                    analysis = flat(analyze_log(out))
            if not point.network:
                packets = analysis["packets"]
                columns = {col: analysis[col] for col in (*METRIC_COLUMNS, *CHECK_COLUMNS, *REASON_COLUMNS)}
        except Exception as exc:  # a failed point is data, never the end of the sweep
            error, log, packets, columns, loops = error_text(exc), None, None, {}, ()
    return PointRow(
        point=point.key,
        params=point.params,
        seed=point.seed,
        slots=point.slots,
        error=error,
        log=log,
        packets=packets,
        analysis=columns,
        seconds=time.perf_counter() - t0,
        cpu_seconds=time.process_time() - c0,  # of the worker process: well below seconds = an oversubscribed host
        worker=_worker_address(),
        finished=datetime.now(UTC),
        warnings=tuple(dict.fromkeys(str(w.message) for w in caught)),
        loops=loops,
    )


def _run_network_point(point: Point, log_dir: str | None) -> tuple[str | None, tuple[dict[str, Any], ...]]:
    """A network point: record its log (kept in ``log_dir``, else a temporary one) and analyze it as
    ``aoi-trace analyze`` does (:func:`~aoi_trace.analysis.network.analyze_network_log`); the kept log and the rows."""
    net = network_of(point.values)
    if log_dir is not None:
        out = Path(log_dir) / point.log_name
        record_network(net.network, out=out, slots=point.slots, seed=point.seed, force=True, objective=net.objective)
        return str(out), network_rows(analyze_network_log(out), net)
    with tempfile.TemporaryDirectory(prefix="aoi-sweep-") as tmp:
        out = Path(tmp) / point.log_name
        record_network(
            net.network, out=out, slots=point.slots, seed=point.seed, with_noise=False, compression=TEMP_COMPRESSION,
            objective=net.objective,
        )  # fmt: skip
        return None, network_rows(analyze_network_log(out), net)


def error_text(exc: BaseException) -> str:
    text = str(exc).strip() or repr(exc)
    return f"{type(exc).__name__}: {text}"


