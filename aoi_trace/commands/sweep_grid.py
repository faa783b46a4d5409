"""Sweep: a sweep description's points, and one point's task (simulate → record → analyze → one row).

The description is the TOML file of :mod:`aoi_trace.commands.sweep`; every point's configuration
is built (and so validated) by :func:`load_sweep`, before anything is submitted. :func:`run_point`
is the Dask task: it runs on a worker, and never raises.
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

from aoi_trace.analysis.report import analyze_log, flat
from aoi_trace.commands.record import record
from aoi_trace.config import DEFAULTS, MATRIX_KEYS, RunConfig, parse_matrix
from aoi_trace.errors import AoiTraceError, ConfigError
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


# ---------------------------------------------------------------------------- the description
@dataclass(frozen=True, kw_only=True)
class Point:
    """One task: a grid point's model keys and one seed.

    ``values`` are the keys of :data:`aoi_trace.config.DEFAULTS` as given (for RunConfig.build);
    ``params`` their canonical forms, the row's parameter columns; ``key`` the resume key.
    """

    index: int
    values: dict[str, Any]
    params: dict[str, Any]
    seed: int
    slots: int
    key: str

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
        bad = sorted(set(table) - set(DEFAULTS))
        if bad:
            raise ConfigError(f"[{name}] in {where} has an unknown key {bad[0]!r} (known: {', '.join(DEFAULTS)})")
        tables[name] = table
    base, grid = tables["base"], tables["grid"]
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
        values = {**base, **dict(zip(axes, combo, strict=True))}
        try:
            cfg = run_config(values)
            params = canonical_params(cfg, values)
        except AoiTraceError as exc:
            raise ConfigError(f"grid point {_describe(values, axes)} in {where} is invalid: {exc}") from exc
        for seed in seeds:
            key = point_key(params, seed, slots)
            if key in seen:
                raise ConfigError(
                    f"grid point {_describe(values, axes)} in {where} repeats another point "
                    f"(same configuration once canonical): remove the duplicate axis value"
                )
            seen.add(key)
            points.append(Point(index=len(points), values=values, params=params, seed=seed, slots=slots, key=key))
    return Sweep(path=path, slots=slots, seeds=seeds, keep_logs=keep_logs, base=base, grid=grid, points=tuple(points))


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

    ``analysis`` holds the ``METRIC_COLUMNS`` and ``CHECK_COLUMNS`` (empty for a failed point);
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
    # The warnings go back with the row: on a worker they would reach its stderr raw, with a source line
    # (one task at a time per worker process: the process-wide catch is the task's own).
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            cfg = run_config(point.values)
            if log_dir is not None:
                out = Path(log_dir) / point.log_name
                record(cfg, out=out, slots=point.slots, seed=point.seed, force=True)
                analysis = flat(analyze_log(out))
                log = str(out)
            else:
                with tempfile.TemporaryDirectory(prefix="aoi-sweep-") as tmp:
                    out = Path(tmp) / point.log_name
                    # a log read once and deleted: no noise topic and no compression, which would cost
                    # CPU twice (and in extra threads, which compete with the other workers' tasks)
                    record(
                        cfg, out=out, slots=point.slots, seed=point.seed, with_noise=False,
                        compression=TEMP_COMPRESSION,
                    )  # fmt: skip
                    analysis = flat(analyze_log(out))
            packets = analysis["packets"]
            columns = {col: analysis[col] for col in (*METRIC_COLUMNS, *CHECK_COLUMNS)}
        except Exception as exc:  # a failed point is data, never the end of the sweep
            error, log, packets, columns = error_text(exc), None, None, {}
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
    )


def error_text(exc: BaseException) -> str:
    text = str(exc).strip() or repr(exc)
    return f"{type(exc).__name__}: {text}"


