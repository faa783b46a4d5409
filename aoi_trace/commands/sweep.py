"""``aoi-trace sweep``: parameter grids run on Dask (``dask.distributed``), one Parquet row per point.

A sweep description is a TOML file::

    slots = 200000          # slots per run (default 1000000)
    seeds = [1, 2]          # every grid point runs once per seed (default [0])
    keep_logs = false       # true: keep each run's MCAP log in RESULTS-logs/; or a directory
    [base]                  # fixed model keys: the names of the CLI flags and of --config files
    A = 0.9
    [grid]                  # the axes: the sweep is their product times the seeds
    channel = ["geometric:p=0.1", "geometric:p=0.2"]
    policy = ["zero-wait", "optimal"]

Each (grid point, seed) is one Dask task: build the :class:`~aoi_trace.config.RunConfig`, simulate
and record the run to MCAP, and analyze that file with
:func:`~aoi_trace.analysis.report.analyze_log` (so every number comes from the log, as with
``aoi-trace analyze``). The task returns one flat row: the point's parameters, the analysis and
theory columns of ``analyze --csv``, and ``error`` (null, or the message of a point that failed; a
failure never stops the sweep). Rows are gathered as they complete and the Parquet file is
rewritten atomically every second or so, so an interrupted sweep keeps what it finished; running
the same command again runs only the points that are missing (or failed), keyed by the ``point``
column: the canonical JSON of every model key, the seed and the slot count.

Every point's configuration is built (and so validated) before anything is submitted. Without a
scheduler address the sweep starts a ``LocalCluster`` of worker *processes* (the simulation holds
the GIL, so threads would not run in parallel), one per available core unless ``--workers``.
"""

from __future__ import annotations

import argparse
import hashlib
import itertools
import json
import math
import os
import sys
import tempfile
import time
import tomllib
import uuid
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from aoi_trace.analysis.figures import figure_sweep
from aoi_trace.analysis.report import analyze_log, flat
from aoi_trace.commands.progress import bar as progress_bar
from aoi_trace.commands.progress import wanted
from aoi_trace.commands.record import record, sigterm_as_interrupt
from aoi_trace.config import DEFAULTS, MATRIX_KEYS, RunConfig, parse_matrix
from aoi_trace.errors import AoiTraceError, ClusterError, ConfigError, RecordError
from aoi_trace.recorders.log_delays import logged_transmissions
from aoi_trace.recorders.mcap_writer import check_log_time
from aoi_trace.recorders.schema import DEFAULT_SLOT_NS

DEFAULT_SLOTS = 1_000_000
DEFAULT_TIMEOUT = 10.0  # seconds to reach a scheduler (and to see its first worker)
FLUSH_SECONDS = 1.0  # rewrite the Parquet file at most this often while results arrive
FLUSH_ROWS = 50  # ... or after this many new rows, whichever comes first
TEMP_COMPRESSION = "none"  # for the logs that are not kept
TOP_KEYS = ("slots", "seeds", "keep_logs", "base", "grid")
EXTRA_HINT = "install the distributed extra: pip install 'aoi-trace[distributed]'"

ESTIMATES = ("time_avg_sq_error", "ef_delta_empirical", "e_delta_empirical")
METRIC_COLUMNS = (
    *(f"{k}{s}" for k in ESTIMATES for s in ("", "_ci95_low", "_ci95_high")),
    "ef_delta_renewal",
    "ef_delta_theory",
    "e_delta_theory",
)
CHECK_COLUMNS = ("aoi_consistent", "theorem1_consistent", "corollary_consistent")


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


def canonical_params(cfg: RunConfig, values: dict[str, Any]) -> dict[str, Any]:
    """The model keys of a built configuration in canonical form (the spec strings of channel and policy)."""
    out: dict[str, Any] = {}
    for key in MATRIX_KEYS:
        raw = values.get(key, DEFAULTS[key])
        out[key] = None if raw is None else _canonical_matrix(parse_matrix(raw, key))
    out["channel"] = cfg.channel.spec
    out["policy"] = cfg.policy.spec
    out["max_wait"] = cfg.max_wait
    p = getattr(cfg.channel, "p", None)
    out["p"] = None if p is None else float(p)
    return out


def point_key(params: dict[str, Any], seed: int, slots: int) -> str:
    """The resume key: every model key (defaults filled in), the seed and the slot count, as JSON."""
    keyed = {k: params[k] for k in DEFAULTS}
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
            cfg = RunConfig.build(values, log_delays=logged_transmissions)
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
        from distributed import get_worker

        return str(get_worker().address)
    except (ImportError, ValueError):
        return None


def run_point(point: Point, log_dir: str | None = None) -> dict[str, Any]:
    """The task: build, simulate, record, analyze the log; one flat row. Never raises.

    With ``log_dir`` the log is kept there (a directory every worker can write); otherwise it is
    written to a temporary directory and removed after the analysis.
    """

    t0, c0 = time.perf_counter(), time.process_time()
    row: dict[str, Any] = {"point": point.key, **point.params, "seed": point.seed, "slots": point.slots}
    row["error"] = None
    row["log"] = None
    try:
        cfg = RunConfig.build(point.values, log_delays=logged_transmissions)
        if log_dir is not None:
            out = Path(log_dir) / point.log_name
            record(cfg, out=out, slots=point.slots, seed=point.seed, force=True)
            analysis = flat(analyze_log(out))
            row["log"] = str(out)
        else:
            with tempfile.TemporaryDirectory(prefix="aoi-sweep-") as tmp:
                out = Path(tmp) / point.log_name
                # a log read once and deleted: no noise topic and no compression, which would cost
                # CPU twice (and in extra threads, which compete with the other workers' tasks)
                record(cfg, out=out, slots=point.slots, seed=point.seed, with_noise=False, compression=TEMP_COMPRESSION)
                analysis = flat(analyze_log(out))
        row["packets"] = analysis["packets"]
        for col in (*METRIC_COLUMNS, *CHECK_COLUMNS):
            row[col] = analysis[col]
    except Exception as exc:  # a failed point is data, never the end of the sweep
        row["error"] = _error_text(exc)
    row["seconds"] = time.perf_counter() - t0
    row["cpu_seconds"] = time.process_time() - c0  # of the worker process: well below seconds = an oversubscribed host
    row["worker"] = _worker_address()
    row["finished"] = datetime.now(UTC)
    return row


def _error_text(exc: BaseException) -> str:
    text = str(exc).strip() or repr(exc)
    return f"{type(exc).__name__}: {text}"


# ---------------------------------------------------------------------------- the results table


def _column_order(sweep_keys: Sequence[str]) -> list[str]:
    return [
        "point",
        *sweep_keys,
        "seed",
        "slots",
        "p",
        "packets",
        *METRIC_COLUMNS,
        *CHECK_COLUMNS,
        "error",
        "seconds",
        "cpu_seconds",
        "worker",
        "log",
        "finished",
    ]


def results_frame(rows: list[dict[str, Any]], order: dict[str, int]) -> Any:
    """The rows as a typed DataFrame, in the sweep's order (rows of other sweeps last).

    Matrix keys are float columns when every value is a number, else JSON strings; the columns
    B, K, Q, R appear only when some row sets them.
    """
    import pandas as pd

    model = [k for k in DEFAULTS if k in ("A", "sigma", "channel", "policy", "max_wait")]
    model += [k for k in ("B", "K", "Q", "R") if any(r.get(k) is not None for r in rows)]
    model.sort(key=list(DEFAULTS).index)
    rows = sorted(rows, key=lambda r: order.get(r["point"], len(order)))
    columns: dict[str, Any] = {}
    for col in _column_order(model):
        values = [_clean(r.get(col)) for r in rows]
        if col in MATRIX_KEYS:
            if all(v is None or (isinstance(v, float | int) and not isinstance(v, bool)) for v in values):
                columns[col] = pd.array([math.nan if v is None else float(v) for v in values], dtype="float64")
            else:
                columns[col] = pd.array([None if v is None else _matrix_text(v) for v in values], dtype="object")
        elif col in ("p", *METRIC_COLUMNS, "seconds", "cpu_seconds"):
            columns[col] = pd.array([math.nan if v is None else float(v) for v in values], dtype="float64")
        elif col in ("seed", "slots", "max_wait", "packets"):
            columns[col] = pd.array(values, dtype="Int64")
        elif col in CHECK_COLUMNS:
            columns[col] = pd.array(values, dtype="boolean")
        elif col == "finished":
            columns[col] = pd.to_datetime(pd.Series(values, dtype="object"), utc=True).array
        else:
            columns[col] = pd.array([None if v is None else str(v) for v in values], dtype="object")
    return pd.DataFrame(columns)


def _matrix_text(value: Any) -> str:
    if isinstance(value, str):
        return value
    return json.dumps(value)


def _clean(value: Any) -> Any:
    """A DataFrame cell back to a plain Python value (NaN and NA to None)."""
    import numpy as np
    import pandas as pd

    if value is None or value is pd.NA or value is pd.NaT:
        return None
    if isinstance(value, float) and math.isnan(value):
        return None
    if isinstance(value, np.generic):
        return value.item()
    return value


def read_results(path: Path) -> list[dict[str, Any]]:
    """The rows of an existing results file (to resume), as dicts; [] when it does not exist."""
    try:
        if not path.exists():
            return []
    except OSError as exc:  # a name too long, a component that is a file
        raise ConfigError(f"cannot use {path} as the results file: {exc.strerror or exc}") from None
    import pandas as pd

    try:
        df = pd.read_parquet(path)
    except Exception as exc:  # pyarrow raises many types for a file that is not Parquet
        raise ConfigError(f"{path} exists and is not a readable Parquet file ({exc}); choose another -o") from exc
    if "point" not in df.columns:
        raise ConfigError(f"{path} exists and is not an aoi-trace sweep result (no point column); choose another -o")
    rows = []
    for rec in df.to_dict(orient="records"):
        row = {k: _clean(v) for k, v in rec.items()}
        for key in MATRIX_KEYS:  # JSON text back to a matrix, so that a rewrite keeps it
            if isinstance(row.get(key), str):
                try:
                    row[key] = json.loads(row[key])
                except ValueError:
                    pass  # not JSON (an edited file): kept as the text it is
        rows.append(row)
    return rows


def write_results(path: Path, rows: list[dict[str, Any]], order: dict[str, int]) -> None:
    """Rewrite ``path`` atomically: a partial file, then a rename."""
    part = path.with_name(path.name + ".partial")
    try:
        results_frame(rows, order).to_parquet(part, index=False)
        part.replace(path)
    except OSError as exc:
        raise RecordError(f"cannot write {path}: {exc.strerror or exc}") from exc


# ---------------------------------------------------------------------------- running on Dask


@dataclass(frozen=True, kw_only=True)
class SweepResult:
    """What a sweep run did."""

    output: Path
    points: int  # in the sweep description
    skipped: int  # already in the output
    ran: int  # computed by this run
    failed: int  # of those, with an error
    seconds: float
    interrupted: str | None
    ran_keys: tuple[str, ...]

    def to_json(self) -> dict[str, Any]:
        return {
            "output": str(self.output),
            "points": self.points,
            "skipped": self.skipped,
            "ran": self.ran,
            "failed": self.failed,
            "remaining": self.points - self.skipped - self.ran,
            "seconds": self.seconds,
            "interrupted": self.interrupted,
        }


def _import_distributed() -> Any:
    try:
        import distributed
        import pyarrow  # noqa: F401  (Parquet)
    except ImportError as exc:
        raise ConfigError(f"aoi-trace sweep needs {exc.name}: {EXTRA_HINT}") from exc
    return distributed


def available_cores() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


@contextmanager
def dask_client(scheduler: str | None, *, workers: int | None, timeout: float) -> Iterator[Any]:
    """A ``distributed.Client``: to ``scheduler`` (within ``timeout`` s), or to a new LocalCluster.

    With a scheduler, ``workers`` is the number of workers to wait for (default 1).
    """
    distributed = _import_distributed()
    import logging

    if scheduler is None:
        import dask

        n = workers or available_cores()
        # Dask starts worker processes with MALLOC_TRIM_THRESHOLD_ set, which turns off glibc's
        # dynamic mmap threshold: every large numpy temporary is then mapped and unmapped afresh,
        # which makes a task here about 1.5x slower. The thread limits stay.
        environ = dict(dask.config.get("distributed.nanny.pre-spawn-environ", {}))
        environ.pop("MALLOC_TRIM_THRESHOLD_", None)
        with dask.config.set({"distributed.nanny.pre-spawn-environ": environ}):
            cluster = distributed.LocalCluster(
                n_workers=n,
                threads_per_worker=1,
                processes=True,  # the simulation holds the GIL: one single-threaded process per core
                host="127.0.0.1",
                dashboard_address=None,
                scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},  # its HTTP server on a free port
                silence_logs=logging.ERROR,
            )
        try:
            with distributed.Client(cluster) as client:
                yield client
        finally:
            cluster.close()
        return
    try:
        client = distributed.Client(scheduler, timeout=timeout)
    except (OSError, TimeoutError, ValueError) as exc:
        raise ClusterError(
            f"cannot reach the Dask scheduler at {scheduler} within {timeout:g} s ({exc}); "
            "check the address, or leave out --scheduler to run on this machine"
        ) from exc
    try:
        try:
            client.wait_for_workers(workers or 1, timeout=timeout)
        except (TimeoutError, OSError) as exc:
            have = len(client.scheduler_info().get("workers", {}))
            raise ClusterError(
                f"the Dask scheduler at {scheduler} has {have} worker(s), not {workers or 1}, after {timeout:g} s"
            ) from exc
        yield client
    finally:
        client.close()


def run_sweep(
    sweep: Sweep,
    output: Path,
    *,
    client: Any,
    log_dir: Path | None = None,
    force: bool = False,
    limit: int | None = None,
    progress: bool = False,
) -> SweepResult:
    """Run the points of ``sweep`` that ``output`` lacks (or that failed) on ``client``.

    Rows are written to ``output`` as they complete (an atomic rewrite at most every
    ``FLUSH_SECONDS``), and once more at the end or on KeyboardInterrupt, which returns with
    ``interrupted`` set after cancelling the tasks not yet finished.
    """
    distributed = _import_distributed()
    order = {p.key: p.index for p in sweep.points}
    rows = [] if force else read_results(output)
    done = {r["point"] for r in rows if r.get("error") is None}
    todo = [p for p in sweep.points if p.key not in done]
    skipped = len(sweep.points) - len(todo)
    if limit is not None:
        todo = todo[:limit]
    todo_keys = {p.key for p in todo}
    rows = [r for r in rows if r["point"] not in todo_keys]  # a failed point's old row is replaced
    t0 = time.perf_counter()
    ran: list[str] = []
    failed = 0
    interrupted: str | None = None
    bar = None
    if progress:
        bar = progress_bar(len(todo), "point")

    token = uuid.uuid4().hex[:8]
    futures: list[Any] = []
    by_future: dict[Any, Point] = {}
    try:
        with sigterm_as_interrupt():
            try:
                logs = None if log_dir is None else str(log_dir)
                for p in todo:
                    fut = client.submit(run_point, p, logs, key=f"aoi-sweep-{token}-{p.index}", pure=False)
                    futures.append(fut)
                    by_future[fut] = p
                last_write, pending = -math.inf, 0  # the first row is written at once
                for fut in distributed.as_completed(futures) if futures else ():
                    p = by_future.pop(fut)
                    try:
                        row = fut.result()
                    except Exception as exc:  # the task machinery failed (a worker died, say)
                        row = {"point": p.key, **p.params, "seed": p.seed, "slots": p.slots}
                        row |= {"error": _error_text(exc), "finished": datetime.now(UTC)}
                    fut.release()
                    rows.append(row)
                    ran.append(p.key)
                    failed += row.get("error") is not None
                    pending += 1
                    if bar is not None:
                        bar.update(1)
                    if pending >= FLUSH_ROWS or time.monotonic() - last_write >= FLUSH_SECONDS:
                        write_results(output, rows, order)
                        last_write, pending = -math.inf, 0  # the first row is written at once
            except KeyboardInterrupt:
                interrupted = "interrupted"
                client.cancel(list(by_future))
    finally:
        if bar is not None:
            bar.close()
        if ran or force or not output.exists():
            write_results(output, rows, order)
    return SweepResult(
        output=output,
        points=len(sweep.points),
        skipped=skipped,
        ran=len(ran),
        failed=failed,
        seconds=time.perf_counter() - t0,
        interrupted=interrupted,
        ran_keys=tuple(ran),
    )


# ---------------------------------------------------------------------------- the CLI


def _log_dir(args: argparse.Namespace, sweep: Sweep, output: Path) -> Path | None:
    if args.logs:
        d: Path | None = Path(args.logs)
    elif sweep.keep_logs is True:
        d = output.with_name(output.stem + "-logs")
    elif isinstance(sweep.keep_logs, Path):
        d = sweep.keep_logs
    else:
        d = None
    if d is None:
        return None
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"cannot create the log directory {str(d)!r}: {exc.strerror or exc}") from exc
    return d.resolve()  # workers may run in another directory


def cmd_sweep(args: argparse.Namespace) -> int:
    sweep = load_sweep(args.sweep)
    output = Path(args.output)
    if not output.parent.is_dir():
        raise ConfigError(f"the output directory {str(output.parent)!r} does not exist")
    if args.workers is not None and args.workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {args.workers}")
    if args.limit is not None and args.limit < 1:
        raise ConfigError(f"--limit must be >= 1, got {args.limit}")
    if not args.timeout > 0:
        raise ConfigError(f"--timeout must be > 0 seconds, got {args.timeout}")
    _import_distributed()
    existing = [] if args.force else read_results(output)
    done = {r["point"] for r in existing if r.get("error") is None}
    todo = [p for p in sweep.points if p.key not in done]
    if args.dry_run:
        for p in sweep.points:
            state = "done" if p.key in done else "to do"
            print(f"{p.index:>5d}  {state:<5}  seed={p.seed}  {_describe(p.params, list(sweep.grid))}")
        print(f"{len(sweep.points)} points, {len(sweep.points) - len(todo)} done, {len(todo)} to do")
        return 0
    log_dir = _log_dir(args, sweep, output)
    scheduler = args.scheduler or os.environ.get("DASK_SCHEDULER_ADDRESS") or None
    show = wanted() and not args.json
    t0 = time.perf_counter()
    client_cm = dask_client(scheduler, workers=args.workers, timeout=args.timeout) if todo else _no_client()
    try:
        with client_cm as client:
            res = run_sweep(
                sweep, output, client=client, log_dir=log_dir, force=args.force, limit=args.limit, progress=show
            )
    except KeyboardInterrupt:  # while the cluster was starting or shutting down
        print(f"aoi-trace: interrupted; the rows finished are in {output}", file=sys.stderr)
        return 130
    wall = time.perf_counter() - t0
    if args.json:
        print(json.dumps({**res.to_json(), "seconds": wall}))
    elif res.ran == 0 and not res.interrupted:
        print(f"swept {res.points} points: all already in {output}, nothing to run")
    else:
        where = scheduler or f"a local cluster of {args.workers or available_cores()} worker process(es)"
        print(
            f"swept {res.points} points: {res.ran} run on {where} ({res.failed} failed), "
            f"{res.skipped} already in {output}; {wall:.1f} s"
        )
    if res.interrupted:
        left = res.points - res.skipped - res.ran
        print(
            f"aoi-trace: interrupted: {res.ran} point(s) written to {output}, {left} left; "
            "run the same command again to finish them",
            file=sys.stderr,
        )
        return 130
    if res.failed:
        print(f"aoi-trace: {res.failed} point(s) failed; their rows in {output} give the error", file=sys.stderr)
        return 1
    return 0


@contextmanager
def _no_client() -> Iterator[None]:
    yield None


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "sweep",
        help="run a parameter grid on Dask: record and analyze every point, one Parquet row each",
        description="Run every (grid point, seed) of a TOML sweep description as one Dask task: simulate, "
        "record to MCAP, analyze the log (as aoi-trace analyze), and write one row per point to a Parquet "
        "file: the parameters, the analysis with 95 % intervals, the theory, and error (the message of a "
        "point that failed; a failure never stops the sweep). Rows are written as they complete; running "
        "the same command again runs only the points missing from the output (and those that failed). "
        "Without --scheduler (or DASK_SCHEDULER_ADDRESS) a local cluster of worker processes, one per core. "
        "On a cluster every worker needs aoi-trace installed, and --logs a directory every worker can write. "
        "A log not kept is written uncompressed to the worker's temporary directory (about 190 bytes per "
        "slot) and deleted after its analysis. "
        "Exit status 0, 1 if some point failed, 2 for bad input or an unreachable cluster, 130 if interrupted.",
        epilog='The description: slots = N; seeds = [..]; keep_logs = true|false|"DIR"; [base] fixed model '
        "keys; [grid] model keys with a list of values each (the keys of --config files: A, B, sigma, K, Q, R, "
        "channel, policy, max_wait).",
    )
    p.add_argument("sweep", metavar="SWEEP.toml", help="the sweep description")
    p.add_argument(
        "-o", "--output", required=True, metavar="RESULTS.parquet", help="the results (resumed if it exists)"
    )
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="a running Dask scheduler, e.g. tcp://HOST:8786 (default $DASK_SCHEDULER_ADDRESS, else a local cluster)",
    )
    p.add_argument(
        "--workers",
        type=int,
        metavar="N",
        help="local cluster: N worker processes (default one per core); with --scheduler: wait for N workers",
    )
    p.add_argument(
        "--logs", metavar="DIR", help="keep every run's MCAP log in DIR (overrides keep_logs; default: not kept)"
    )
    p.add_argument(
        "--timeout",
        type=float,
        default=DEFAULT_TIMEOUT,
        metavar="SECONDS",
        help=f"how long to try to reach the scheduler and its workers (default {DEFAULT_TIMEOUT:g})",
    )
    p.add_argument("--limit", type=int, metavar="N", help="run at most N of the missing points this time")
    p.add_argument("--force", action="store_true", help="discard the rows already in the output and run every point")
    p.add_argument("--dry-run", action="store_true", help="validate and list the points (done or to do); run nothing")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.set_defaults(func=cmd_sweep)


def cmd_figure_sweep(args: argparse.Namespace) -> int:
    try:
        import pandas as pd
        import pyarrow  # noqa: F401
    except ImportError as exc:
        raise ConfigError(f"reading Parquet needs pyarrow: {EXTRA_HINT}") from exc
    path = Path(args.results)
    try:
        df = pd.read_parquet(path)
    except FileNotFoundError as exc:
        raise ConfigError(f"{path} does not exist") from exc
    except Exception as exc:  # pyarrow raises many types for a file that is not Parquet
        raise ConfigError(f"{path} is not a readable Parquet file: {exc}") from exc
    out = Path(args.output)
    figure_sweep(df, out, x=args.x, y=args.y, hue=args.hue, theory=not args.no_theory)
    print(f"wrote {out}")
    return 0


def add_figure_parser(figs: argparse._SubParsersAction) -> None:
    f = figs.add_parser(
        "sweep",
        help="any two columns of a sweep's results, one series per --hue",
        description="Plot column Y against column X of an aoi-trace sweep's Parquet results, one series per "
        "value of --hue: each row a marker with its 95 % interval when the Y_ci95_low/_high columns exist, a "
        "line through the mean over seeds, and the exact theory dashed for the measured error, E[f(Δ)] and "
        "E[Δ] columns. Failed points are left out.",
    )
    f.add_argument("results", metavar="RESULTS.parquet", help="the output of aoi-trace sweep")
    f.add_argument("--x", required=True, metavar="COLUMN", help="the horizontal axis, e.g. p")
    f.add_argument("--y", required=True, metavar="COLUMN", help="the vertical axis, e.g. time_avg_sq_error")
    f.add_argument("--hue", metavar="COLUMN", help="one series per value of this column, e.g. policy")
    f.add_argument("--no-theory", action="store_true", help="do not draw the theory lines")
    f.add_argument("-o", "--output", required=True, metavar="FILE.png", help="the image to write (.png, .svg, .pdf)")
    f.set_defaults(func=cmd_figure_sweep)
