"""Sweep: parameter grids run on Dask (``dask.distributed``), one Parquet row per point.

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
theory columns of ``analyze --csv`` (with its ``ef_delta_no_interval``), and ``error`` (null, or the
message of a point that failed; a failure never stops the sweep). Rows are gathered as they
complete and the Parquet file is rewritten atomically every second or so, so an interrupted sweep
keeps what it finished; running the same command again runs only the points that are missing (or
failed), keyed by the ``point`` column: the canonical JSON of every model key, the seed and the
slot count. Rows read back from an older results file without a column have it empty.

A ``[base]`` with ``[[base.loop]]`` tables is a network of loops (docs/sweeps.md §Sweeping a network):
its axes are ``schedule``, ``objective`` and ``"loop.N.KEY"``; each point's network log is analyzed
with :func:`~aoi_trace.analysis.network.analyze_network_log`, and the point has one row per loop
(``loop`` = 1 .. N) and one for the weighted total (``loop`` = 0), all under its one resume key.

Every point's configuration is built (and so validated) before anything is submitted. Without a
scheduler address the sweep starts a ``LocalCluster`` of worker *processes* (the simulation holds
the GIL, so threads would not run in parallel), one per available core unless ``--workers``.
"""

from __future__ import annotations

import json
import logging
import math
import multiprocessing.resource_tracker
import os
import time
import uuid
import warnings
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from aoi_trace.commands.args.sweep import DEFAULT_TIMEOUT
from aoi_trace.commands.progress import bar as progress_bar
from aoi_trace.commands.signals import sigint_blocked, sigterm_as_interrupt
from aoi_trace.commands.sweep_grid import (
    CHECK_COLUMNS,
    LOOP_COLUMNS,
    METRIC_COLUMNS,
    REASON_COLUMNS,
    Point,
    PointRow,
    Sweep,
    describe_point,
    load_sweep,
    loop_axis,
    run_point,
)
from aoi_trace.config import DEFAULTS, MATRIX_KEYS
from aoi_trace.errors import ClusterError, ConfigError
from aoi_trace.recorders.output import Output, check_output

FLUSH_SECONDS = 1.0  # rewrite the Parquet file at most this often while results arrive, and
FLUSH_SHARE = 20  # ... no sooner than this many times the last rewrite's duration after it: each rewrite
# holds every row so far, so a fixed row count or period would make a long sweep's rewrites quadratic
EXTRA_HINT = "install the distributed extra: pip install 'aoi-trace[distributed]'"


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
        *REASON_COLUMNS,
        "error",
        "seconds",
        "cpu_seconds",
        "worker",
        "log",
        "finished",
    ]


def _network_column_order(rows: list[dict[str, Any]]) -> list[str]:
    """A network sweep's columns: the schedule, the objective and every loop's keys, then a row's loop and its figures.

    The loop.N.B, K, Q, R columns appear only when some row sets them, loop.N.p when a channel has a p.
    """
    keys = {k: axis for r in rows for k in r if (axis := loop_axis(k)) is not None}
    loop_keys = [*MATRIX_KEYS, "channel", "name", "weight", "p"]
    optional = ("B", "K", "Q", "R", "p")
    shown = sorted(
        (k for k, (_, key) in keys.items() if key not in optional or any(r.get(k) is not None for r in rows)),
        key=lambda k: (keys[k][0], loop_keys.index(keys[k][1]) if keys[k][1] in loop_keys else len(loop_keys)),
    )
    order = _column_order(["schedule", "schedule_found", "objective", *shown])
    return [*order[: order.index("p")], *LOOP_COLUMNS, *order[order.index("p") + 1 :]]


def _is_matrix_column(col: str) -> bool:
    axis = loop_axis(col)
    return col in MATRIX_KEYS if axis is None else axis[1] in MATRIX_KEYS


def results_frame(rows: list[dict[str, Any]], order: dict[str, int]) -> Any:
    """The rows as a typed DataFrame, in the sweep's order (rows of other sweeps last).

    Matrix keys are float columns when every value is a number, else JSON strings; the columns
    B, K, Q, R appear only when some row sets them, the objective when some row's is not ``error``.
    The rows of a network sweep (with a ``loop`` column) have the columns of :func:`_network_column_order`,
    a point's loops in order and its total (loop 0) last.
    """
    import pandas as pd  # imported here: pandas takes a second, and only a sweep needs it

    model = [k for k in DEFAULTS if k in ("A", "sigma", "channel", "policy", "max_wait")]
    model += [k for k in ("B", "K", "Q", "R") if any(r.get(k) is not None for r in rows)]
    model += ["objective"] if any(r.get("objective") not in (None, "error") for r in rows) else []
    model.sort(key=list(DEFAULTS).index)
    network = any("loop" in r or "schedule" in r for r in rows)  # a failed network point has no loop

    def place(r: dict[str, Any]) -> tuple[int, int]:
        loop = r.get("loop")
        return order.get(r["point"], len(order)), (loop or 1 << 30) if isinstance(loop, int) else 0

    rows = sorted(rows, key=place)
    columns: dict[str, Any] = {}
    for col in _network_column_order(rows) if network else _column_order(model):
        values = [_clean(r.get(col)) for r in rows]
        if _is_matrix_column(col):
            if all(v is None or (isinstance(v, float | int) and not isinstance(v, bool)) for v in values):
                columns[col] = pd.array([math.nan if v is None else float(v) for v in values], dtype="float64")
            else:
                columns[col] = pd.array([None if v is None else _matrix_text(v) for v in values], dtype="object")
        elif col in ("p", "weight", *METRIC_COLUMNS, "seconds", "cpu_seconds") or col.endswith((".p", ".weight")):
            columns[col] = pd.array([math.nan if v is None else float(v) for v in values], dtype="float64")
        elif col in ("seed", "slots", "max_wait", "packets", "loop"):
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
    import pandas as pd  # imported here: pandas takes a second, and only a sweep needs it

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
    import pandas as pd  # imported here: pandas takes a second, and only a sweep needs it

    try:
        df = pd.read_parquet(path)
    except Exception as exc:  # pyarrow raises many types for a file that is not Parquet
        raise ConfigError(f"{path} exists and is not a readable Parquet file ({exc}); choose another -o") from exc
    if "point" not in df.columns:
        raise ConfigError(f"{path} exists and is not an aoi-trace sweep result (no point column); choose another -o")
    rows = []
    for rec in df.to_dict(orient="records"):
        row = {k: _clean(v) for k, v in rec.items()}
        for key in [k for k in row if _is_matrix_column(k)]:  # JSON text back to a matrix, so that a rewrite keeps it
            if isinstance(row.get(key), str):
                try:
                    row[key] = json.loads(row[key])
                except ValueError:
                    pass  # not JSON (an edited file): kept as the text it is
        rows.append(row)
    return rows


def write_results(path: Path, rows: list[dict[str, Any]], order: dict[str, int]) -> None:
    """Rewrite ``path`` atomically: ``PATH.partial``, then a rename (the output rule, :class:`Output`)."""
    frame = results_frame(rows, order)
    with Output(path) as out:
        frame.to_parquet(out.partial, index=False)


def _key_fields(key: str) -> dict[str, Any]:
    try:
        fields = json.loads(key)
    except (TypeError, ValueError):
        return {}
    return fields if isinstance(fields, dict) else {}


def _difference(foreign: list[dict[str, Any]], sweep: Sweep) -> str:
    """What sets rows that are no point of ``sweep`` apart from its design, for a sentence."""
    ours = [_key_fields(p.key) for p in sweep.points]
    network = sorted({k for f in ours for k in f} - {"slots", "seed", *DEFAULTS})  # a network's keys
    for name in ("slots", "seed", *DEFAULTS, *network):
        values = {json.dumps(f.get(name), sort_keys=True) for f in ours}
        theirs = [f.get(name) for f in map(_key_fields, (r["point"] for r in foreign)) if name in f]
        other = next((v for v in theirs if json.dumps(v, sort_keys=True) not in values), None)
        if other is None:
            continue
        if name == "slots":
            return f"slots {other:,} there, {sweep.slots:,} in {sweep.path}"
        if name == "seed":
            return f"seed {other} there, seeds {list(sweep.seeds)} in {sweep.path}"
        return f"{name} = {json.dumps(other)} there, which no point of {sweep.path} has"
    return f"points that {sweep.path} does not have"


def check_design(rows: list[dict[str, Any]], sweep: Sweep, output: Path) -> None:
    """Refuse to resume into results that hold rows of another design (not points of ``sweep``)."""
    keys = {p.key for p in sweep.points}
    foreign = [r for r in rows if r.get("point") not in keys]
    if foreign:
        n = len(foreign)
        raise ConfigError(
            f"{output} holds {n:,} row{'s' * (n != 1)} of another sweep design ({_difference(foreign, sweep)}); "
            "write these results to another file with -o, or use --force to replace it"
        )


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
    where: str = ""  # the cluster the points ran on

    @property
    def remaining(self) -> int:
        return self.points - self.skipped - self.ran

    def text(self) -> str:
        """The summary line of ``sweep``."""
        if self.ran == 0 and not self.interrupted:
            return f"swept {self.points} points: all already in {self.output}, nothing to run"
        return (
            f"swept {self.points} points: {self.ran} run on {self.where} ({self.failed} failed), "
            f"{self.skipped} already in {self.output}; {self.seconds:.1f} s"
        )

    def to_json(self) -> dict[str, Any]:
        return {
            "output": str(self.output),
            "points": self.points,
            "skipped": self.skipped,
            "ran": self.ran,
            "failed": self.failed,
            "remaining": self.remaining,
            "seconds": self.seconds,
            "interrupted": self.interrupted,
        }


def _import_distributed() -> Any:
    try:
        # imported here: distributed and pyarrow are slow to import (docs/performance.md), and are the optional extra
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


@dataclass(frozen=True, kw_only=True)
class TlsFiles:
    """The PEM files of a TLS connection to a Dask scheduler (``sweep --tls-ca/--tls-cert/--tls-key``).

    Attributes
    ----------
    ca : Path
        The certificate authority that signed the scheduler's and the workers' certificates.
    cert : Path
        This client's certificate (it may hold the key too).
    key : Path or None
        Its private key, when not in ``cert``.
    """

    ca: Path
    cert: Path
    key: Path | None = None

    @classmethod
    def of(cls, ca: str | None, cert: str | None, key: str | None) -> TlsFiles | None:
        """The files of the three flags (None when none is given), each checked to be a readable file."""
        if ca is None and cert is None and key is None:
            return None
        if ca is None or cert is None:
            raise ConfigError("TLS needs --tls-ca and --tls-cert (and --tls-key unless the key is in the cert file)")
        for flag, name in (("--tls-ca", ca), ("--tls-cert", cert), ("--tls-key", key)):
            if name is not None:
                try:
                    with Path(name).open("rb"):
                        pass
                except OSError as exc:
                    raise ConfigError(f"cannot read the {flag} file {name!r}: {exc.strerror or exc}") from None
        return cls(ca=Path(ca), cert=Path(cert), key=None if key is None else Path(key))


def _security(distributed: Any, tls: TlsFiles) -> Any:
    """A ``distributed.security.Security`` that requires encryption, with ``tls``'s files."""
    return distributed.security.Security(
        tls_ca_file=str(tls.ca),
        tls_client_cert=str(tls.cert),
        tls_client_key=None if tls.key is None else str(tls.key),
        require_encryption=True,
    )


def _check_tls_address(scheduler: str | None, tls: TlsFiles | None) -> None:
    if tls is not None and (scheduler is None or not scheduler.startswith("tls://")):
        where = "no --scheduler" if scheduler is None else f"the scheduler {scheduler}"
        raise ConfigError(
            f"--tls-ca/--tls-cert/--tls-key are for a scheduler at a tls:// address, and {where} is not one "
            "(the local cluster needs no TLS: it listens on 127.0.0.1 only)"
        )


@contextmanager
def dask_client(
    scheduler: str | None, *, workers: int | None, timeout: float, tls: TlsFiles | None = None
) -> Iterator[Any]:
    """A ``distributed.Client``: to ``scheduler`` (within ``timeout`` s), or to a new LocalCluster.

    With a scheduler, ``workers`` is the number of workers to wait for (default 1); ``tls`` are the
    certificate files of a ``tls://`` scheduler (without them, Dask's own configuration,
    ``distributed.comm.tls.*``, must hold them).
    """
    _check_tls_address(scheduler, tls)
    distributed = _import_distributed()
    if scheduler is None:
        import dask  # imported here with distributed (the optional extra)

        n = workers or available_cores()
        # Dask starts worker processes with MALLOC_TRIM_THRESHOLD_ set, which turns off glibc's
        # dynamic mmap threshold: every large numpy temporary is then mapped and unmapped afresh,
        # which makes a task slower (docs/performance.md §Memory). The thread limits stay.
        environ = dict(dask.config.get("distributed.nanny.pre-spawn-environ", {}))
        environ.pop("MALLOC_TRIM_THRESHOLD_", None)
        # The workers start with SIGINT blocked: a Ctrl-C in the terminal reaches them too, and would
        # print a KeyboardInterrupt traceback from each; this process handles it (and cancels their tasks).
        # multiprocessing's resource tracker is started first: starting it unblocks SIGINT in the thread
        # that starts it, which would be the cluster's, whose threads start the workers.
        multiprocessing.resource_tracker.ensure_running()
        with sigint_blocked() as unblock:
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
                unblock()  # a Ctrl-C made while the cluster started is raised here, with the cluster to close
                with distributed.Client(cluster) as client:
                    yield client
            finally:
                cluster.close()
        return
    try:
        security = None if tls is None else _security(distributed, tls)
        client = distributed.Client(scheduler, timeout=timeout, security=security)
    except TypeError as exc:  # a tls:// address without certificates: Dask has no SSL context
        raise ClusterError(
            f"the Dask scheduler at {scheduler} speaks TLS and no certificates are given: pass --tls-ca, "
            "--tls-cert and --tls-key (or set distributed.comm.tls.* in Dask's configuration)"
        ) from exc
    except (OSError, TimeoutError, ValueError) as exc:
        reset = "reset by peer" in str(exc) or isinstance(exc, ConnectionResetError)
        if reset and scheduler.startswith("tcp://"):
            raise ClusterError(
                f"the Dask scheduler at {scheduler} closed the plain tcp:// connection: it accepts TLS only "
                "(connect to its tls:// address with --tls-ca, --tls-cert and --tls-key)"
            ) from exc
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


class _SyncCancelFilter(logging.Filter):
    """Drops distributed's own error when Ctrl-C lands inside ``Client.sync``: its ``cancel`` callback reads a
    future not yet assigned (a NameError that tornado logs with a traceback); the interrupt itself is handled."""

    def filter(self, record: logging.LogRecord) -> bool:
        exc = record.exc_info[1] if record.exc_info else None
        return not (isinstance(exc, NameError) and "sync.<locals>.cancel" in record.getMessage())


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
    quiet_cancel = _SyncCancelFilter()
    tornado_log = logging.getLogger("tornado.application")
    tornado_log.addFilter(quiet_cancel)
    try:
        with sigterm_as_interrupt():
            try:
                logs = None if log_dir is None else str(log_dir)
                for p in todo:
                    fut = client.submit(run_point, p, logs, key=f"aoi-sweep-{token}-{p.index}", pure=False)
                    futures.append(fut)
                    by_future[fut] = p
                last_write, interval = -math.inf, FLUSH_SECONDS  # the first row is written at once
                for fut in distributed.as_completed(futures) if futures else ():
                    p = by_future.pop(fut)
                    try:
                        result: PointRow = fut.result()
                    except Exception as exc:  # the task machinery failed (a worker died, say)
                        result = PointRow.failed(p, exc)
                    fut.release()
                    if result.warnings:  # one line per point, through the command's warning line
                        where = f"point {p.index} ({describe_point(p, sweep)}, seed {p.seed})"
                        warnings.warn(f"{where}: {'; '.join(result.warnings)}", stacklevel=1)
                    rows.extend(result.to_rows())
                    ran.append(p.key)
                    failed += result.error is not None
                    if bar is not None:
                        bar.update(1)
                    now = time.monotonic()
                    if now - last_write >= interval:
                        started = time.perf_counter()
                        write_results(output, rows, order)
                        interval = max(FLUSH_SECONDS, FLUSH_SHARE * (time.perf_counter() - started))
                        last_write = now
            except KeyboardInterrupt:
                interrupted = "interrupted"
                client.cancel(list(by_future))
    finally:
        tornado_log.removeFilter(quiet_cancel)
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


# ---------------------------------------------------------------------------- the command


def _log_dir(logs: str | None, sweep: Sweep, output: Path) -> Path | None:
    if logs:
        d: Path | None = Path(logs)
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


@dataclass(frozen=True, kw_only=True)
class PlannedPoint:
    index: int
    done: bool
    seed: int
    description: str


@dataclass(frozen=True, kw_only=True)
class SweepPlan:
    """``sweep --dry-run``: every point, done or to do."""

    points: tuple[PlannedPoint, ...]

    def to_json(self) -> list[dict[str, Any]]:
        return [{"index": p.index, "done": p.done, "seed": p.seed, "point": p.description} for p in self.points]

    def text(self) -> str:
        lines = [
            f"{p.index:>5d}  {'done' if p.done else 'to do':<5}  seed={p.seed}  {p.description}" for p in self.points
        ]
        todo = sum(not p.done for p in self.points)
        lines.append(f"{len(self.points)} points, {len(self.points) - todo} done, {todo} to do")
        return "\n".join(lines)


def _prepare(
    sweep_file: str | Path, output: Path, *, workers: int | None, limit: int | None, timeout: float, force: bool
) -> tuple[Sweep, set[str]]:
    sweep = load_sweep(sweep_file)
    same = "the output {out} is the sweep description; write the results to another file"
    check_output(output, force=True, example="results.parquet", inputs=[sweep_file], same=same)  # it may exist
    if workers is not None and workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {workers}")
    if limit is not None and limit < 1:
        raise ConfigError(f"--limit must be >= 1, got {limit}")
    if not timeout > 0:
        raise ConfigError(f"--timeout must be > 0 seconds, got {timeout}")
    _import_distributed()
    existing = [] if force else read_results(output)
    check_design(existing, sweep, output)
    return sweep, {r["point"] for r in existing if r.get("error") is None}


def plan(
    sweep_file: str | Path,
    *,
    output: str | Path,
    workers: int | None = None,
    limit: int | None = None,
    timeout: float = DEFAULT_TIMEOUT,
    force: bool = False,
) -> SweepPlan:
    """``aoi-trace sweep --dry-run``: validate the description and the options; run nothing."""
    sweep, done = _prepare(sweep_file, Path(output), workers=workers, limit=limit, timeout=timeout, force=force)
    return SweepPlan(
        points=tuple(
            PlannedPoint(index=p.index, done=p.key in done, seed=p.seed, description=describe_point(p, sweep))
            for p in sweep.points
        )
    )


def run(
    sweep_file: str | Path,
    *,
    output: str | Path,
    scheduler: str | None = None,
    workers: int | None = None,
    logs: str | None = None,
    timeout: float = DEFAULT_TIMEOUT,
    limit: int | None = None,
    force: bool = False,
    progress: bool = False,
    tls: TlsFiles | None = None,
) -> SweepResult:
    """``aoi-trace sweep``: the missing points of a description, on ``scheduler`` (or
    ``$DASK_SCHEDULER_ADDRESS``, else a local cluster); ``seconds`` is the whole command's.
    ``tls``: the certificate files of a ``tls://`` scheduler.

    A KeyboardInterrupt while the cluster starts or stops is raised; one while points run returns
    with ``interrupted`` set.
    """
    out = Path(output)
    sweep, done = _prepare(sweep_file, out, workers=workers, limit=limit, timeout=timeout, force=force)
    todo = [p for p in sweep.points if p.key not in done]
    log_dir = _log_dir(logs, sweep, out)
    scheduler = scheduler or os.environ.get("DASK_SCHEDULER_ADDRESS") or None
    _check_tls_address(scheduler, tls)  # before anything runs, even when nothing is left to do
    t0 = time.perf_counter()
    client_cm = dask_client(scheduler, workers=workers, timeout=timeout, tls=tls) if todo else _no_client()
    with client_cm as client:
        res = run_sweep(sweep, out, client=client, log_dir=log_dir, force=force, limit=limit, progress=progress)
    where = scheduler or f"a local cluster of {workers or available_cores()} worker process(es)"
    return SweepResult(
        output=res.output,
        points=res.points,
        skipped=res.skipped,
        ran=res.ran,
        failed=res.failed,
        seconds=time.perf_counter() - t0,
        interrupted=res.interrupted,
        ran_keys=res.ran_keys,
        where=where,
    )


@contextmanager
def _no_client() -> Iterator[None]:
    yield None


__all__ = [
    "Point",
    "PointRow",
    "Sweep",
    "SweepPlan",
    "SweepResult",
    "TlsFiles",
    "dask_client",
    "load_sweep",
    "plan",
    "read_results",
    "run",
    "run_point",
    "run_sweep",
    "write_results",
]
