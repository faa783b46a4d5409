"""View: ``aoi-trace view`` streams a log (or a live run) into Rerun.

The blocks of a log go through :class:`~aoi_trace.recorders.viewer.sink.RerunSink` (a network log's,
through :class:`~aoi_trace.recorders.viewer.network.NetworkSink`: every loop under ``/loop/<i>`` and
the channel, docs/many-loops.md §Viewing a network) into one of four targets:

- ``save``: an ``.rrd`` file, kept in memory and written as ``OUT.rrd.partial``, renamed, when complete;
- ``spawn``: the native viewer (needs a display);
- ``serve``: the web viewer and a gRPC server hosted by the Rerun binary on 127.0.0.1 (another
  address only when the user names one with ``--bind``); the process serves until Ctrl-C;
- ``connect``: a viewer (or server) that is already running, by its ``rerun+http://…/proxy`` URL.

Without a target: spawn where a display exists, otherwise save ``FILE.rrd`` next to the log.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Generator, Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Protocol

from aoi_trace.analysis.metrics import logged_weights
from aoi_trace.analysis.network import logged_network, logged_theory
from aoi_trace.analysis.report import lq_theory_of, theory_of
from aoi_trace.block import Block
from aoi_trace.commands.progress import bar as progress_bar
from aoi_trace.commands.view_target import Target, TargetKind, default_target, open_recording, target_of
from aoi_trace.errors import ConfigError, ViewerError
from aoi_trace.network.simulator import NetworkBlock
from aoi_trace.recorders.mcaplog.network_reader import is_network_file, open_network_log
from aoi_trace.recorders.mcaplog.reader import open_log
from aoi_trace.recorders.viewer import DEFAULT_MAX_POINTS
from aoi_trace.recorders.viewer.network import LoopView, NetworkSink, network_blueprint
from aoi_trace.recorders.viewer.processes import (
    LOCALHOST,
    ServedViewer,
    has_display,
    rerun_binary,
)
from aoi_trace.recorders.viewer.sink import (
    FLUSH_TIMEOUT,
    RerunSink,
    SinkStats,
    default_blueprint,
)


# --------------------------------------------------------------------------- the log's slots
def parse_slots(text: str | None) -> tuple[int | None, int | None]:
    """``A:B`` (slots A <= slot < B), ``A:`` or ``:B``; None for no window."""
    if text is None:
        return None, None
    a, sep, b = text.partition(":")
    try:
        start = int(a) if a.strip() else None
        end = int(b) if b.strip() else None
    except ValueError:
        start = end = -1
    if not sep or (start is not None and start < 0) or (end is not None and end < 0):
        raise ConfigError(f"--slots must be A:B with integers 0 <= A < B (either may be left out), got {text!r}")
    if start is not None and end is not None and end <= start:
        raise ConfigError(f"--slots {text}: the end must be greater than the start")
    return start, end


# --------------------------------------------------------------------------- a viewing session
@dataclass(frozen=True, kw_only=True)
class ViewResult:
    """What a view sent, and where (``session``: the viewer, for :func:`serve` after the summary)."""

    target: TargetKind
    path: Path | None
    url: str | None
    slots: int
    first_slot: int | None
    last_slot: int | None
    bucket: int
    max_points: int | None
    rows: dict[str, int] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    source: str = ""  # the log viewed
    bind: str = LOCALHOST  # where a served viewer listens
    named: bool = True  # the .rrd was named by the user (not chosen for want of a display)
    loops: int = 0  # a network log's loops (0: a single loop's log)
    session: ViewSession | None = field(default=None, compare=False, repr=False)

    @property
    def decimated(self) -> bool:
        return self.bucket > 1

    def to_json(self) -> dict[str, Any]:
        """``view --json``; a network log's has ``loops`` too."""
        out = {
            "target": self.target,
            "rrd": None if self.path is None else str(self.path),
            "url": self.url,
            "slots": self.slots,
            "first_slot": self.first_slot,
            "last_slot": self.last_slot,
            "decimated": self.decimated,
            "bucket_slots": self.bucket,
            "max_points": self.max_points,
            "rows": self.rows,
            "warnings": self.warnings,
        }
        if self.loops:
            out["loops"] = self.loops
        return out

    def text(self) -> str:
        """The line ``aoi-trace view`` prints (a served viewer: three lines)."""
        points = sum(self.rows.values())
        loops = f" ({self.loops} loops)" if self.loops else ""
        what = f"slots {self.first_slot:,} to {self.last_slot:,} of {self.source}{loops}, {points:,} points"
        if self.target == "save":
            assert self.path is not None
            reason = "" if self.named else " (no display here)"
            return f"wrote {self.path}{reason}: {what} ({_size(self.path)}); open it with: rerun {self.path}"
        if self.target == "serve":
            return f"serving {what}\nopen {self.url}\n(web viewer and gRPC on {self.bind}; Ctrl-C stops)"
        if self.target == "spawn":
            return f"sent {what} to the native viewer"
        return f"sent {what} to {self.url}"

    @property
    def note(self) -> str | None:
        """The note on decimation, when the window had more slots than ``max_points``."""
        if not self.decimated:
            return None
        return (
            f"{self.slots:,} slots is more than --max-points {self.max_points or 0:,}: each series keeps the "
            f"minimum and maximum of every {self.bucket:,}-slot bucket (--max-points 0 keeps every slot)"
        )


class Sink(Protocol):
    """What a :class:`ViewSession` feeds: :class:`RerunSink` (blocks) or :class:`NetworkSink` (network blocks)."""

    def add(self, block: Any) -> None: ...

    def finish(self) -> SinkStats: ...


class ViewSession:
    """One recording on its way to a target: feed blocks with :meth:`add`, then :meth:`finish`.

    Made by :func:`loop_session` (a single loop's blocks) or :func:`network_session` (a network's).

    Parameters
    ----------
    target : Target
    blueprint : rerun.blueprint.Blueprint
        The default layout.
    make_sink : callable
        The sink, given the recording stream (called once the recording is open; on an error the
        recording is closed).
    max_points : int or None
        Rows per series at most (for the result).
    """

    def __init__(
        self, target: Target, *, blueprint: Any, make_sink: Callable[[Any], Sink], max_points: int | None
    ) -> None:
        self.target, self.max_points = target, max_points
        self._closed = False
        self.rec, self.viewer, self.url, self.rrd = open_recording(target, blueprint)
        try:
            self.sink = make_sink(self.rec)
        except BaseException:
            self.close()
            raise

    def add(self, block: Block | NetworkBlock) -> None:
        """Send one block (its part inside the window): a :class:`Block`, or a :class:`NetworkBlock` for a network."""
        self.sink.add(block)

    def finish(self) -> ViewResult:
        """Send the last buckets and flush; a saved ``.rrd`` is complete and renamed when this returns.

        A served viewer keeps running: :meth:`wait` serves until Ctrl-C.
        """
        stats = self.sink.finish()
        path = None
        if self.rrd is not None:
            path = self.rrd.write()  # complete: written as .partial and renamed
        else:
            self.rec.flush(timeout_sec=FLUSH_TIMEOUT)
            self.rec.disconnect()  # a served viewer keeps what it was sent
        return ViewResult(
            target=self.target.kind,
            path=path,
            url=self.url,
            slots=stats.slots,
            first_slot=stats.first_slot,
            last_slot=stats.last_slot,
            bucket=stats.bucket,
            max_points=self.max_points,
            rows=dict(stats.rows),
        )

    def wait(self) -> None:
        """A served viewer: serve until Ctrl-C or SIGTERM, then stop it. Other targets: return at once."""
        if self.viewer is not None:
            self.viewer.wait()
        self.close()

    def on_block(self, block: Block | NetworkBlock) -> None:
        """The callback for ``aoi_trace.commands.record.record(..., on_block=...)``."""
        self.add(block)

    def close(self) -> None:
        """Stop everything (idempotent); an unfinished ``.rrd`` was never written."""
        if self._closed:
            return
        self._closed = True
        try:
            self.rec.disconnect()
        finally:
            if self.viewer is not None:
                self.viewer.stop()


def loop_session(
    target: Target,
    *,
    config: dict[str, Any] | None,
    d: int,
    window: tuple[int, int],
    max_points: int | None,
    source: str,
    log: Path | None = None,
) -> ViewSession:
    """A session for a single loop's blocks, with the theory lines of its configuration.

    Parameters
    ----------
    target : Target
    config : dict or None
        The ``aoi_trace.config`` of the log (docs/log-format.md §Configuration).
    d : int
        State dimension.
    window : (int, int)
        Slots start <= slot < end to show (end sizes the decimation buckets).
    max_points : int or None
        Rows per series at most (min/max envelope); None or 0 keeps every slot.
    source : str
        The recording's name (the log's file name).
    log : pathlib.Path, optional
        The viewed log's path, where a trace: channel's delay file is looked for beside it.
    """

    def make_sink(rec: Any) -> RerunSink:
        ef_theory, ed_theory, note = theory_of(config, log=log)
        lq_theory, lq_note = lq_theory_of(config, log=log)
        return RerunSink(
            rec, config=config, d=d, window=window, max_points=max_points, source=source,
            ef_theory=ef_theory, ed_theory=ed_theory, theory_note=note, lq_theory=lq_theory, lq_note=lq_note,
        )  # fmt: skip

    return ViewSession(target, blueprint=default_blueprint(), make_sink=make_sink, max_points=max_points)


COST_INFINITE = "the control cost of the logged configuration is infinite (E[f_W(Δ)] diverges)"


def _finite(value: float | None) -> float | None:
    return value if value is not None and math.isfinite(value) else None


def network_views(
    config: dict[str, Any] | None, dims: Sequence[tuple[int, int]]
) -> tuple[list[LoopView], float | None, str | None]:
    """Each loop's :class:`LoopView` (its entry of ``loops``, name, weight and exact theory under the logged
    schedule), the weighted total Σ weight_i E[f(Δ_i)] (None where infinite or unknown), and why there is no theory.

    ``dims`` is each loop's (d, q), as the network reader gives them.
    """
    raw = (config or {}).get("loops")
    entries: list[Any] = raw if isinstance(raw, list) and len(raw) == len(dims) else [None] * len(dims)
    network, why = logged_network(config)
    theory = None
    if network is not None:
        if network.size != len(dims):
            why = f"the configuration has {network.size} loops, the log {len(dims)}: no theory lines"
        else:
            theory, why = logged_theory(network, config or {})
    views = []
    for i, ((d, _), raw_entry) in enumerate(zip(dims, entries, strict=True), start=1):
        entry = raw_entry if isinstance(raw_entry, dict) else None
        name, weight = (entry or {}).get("name"), (entry or {}).get("weight")
        weights = logged_weights(entry)
        ef = ed = lq = None
        note, lq_note = why, weights.note
        if theory is not None and theory.loops:
            lt = theory.loops[i - 1]
            ef, ed, note = _finite(lt.ef_delta) if lt.finite else None, _finite(lt.e_delta), lt.note or None
            if weights.lq is not None and lt.lq_cost is not None:
                lq = _finite(lt.lq_cost)
                lq_note = COST_INFINITE if lq is None else lq_note
        views.append(
            LoopView(
                loop=i,
                name=name if isinstance(name, str) else None,
                weight=float(weight) if isinstance(weight, int | float) and not isinstance(weight, bool) else 1.0,
                config=entry,
                d=d,
                ef_theory=ef,
                ed_theory=ed,
                theory_note=note,
                lq_theory=lq,
                lq_note=lq_note,
            )
        )
    total = _finite(theory.ef_delta) if theory is not None and theory.loops else None
    return views, total, why


def network_session(
    target: Target,
    *,
    config: dict[str, Any] | None,
    dims: Sequence[tuple[int, int]],
    window: tuple[int, int],
    max_points: int | None,
    source: str,
) -> ViewSession:
    """A session for a network's blocks: each loop with its theory line under the logged schedule, and the channel.

    ``config`` is the network log's ``aoi_trace.config`` (docs/log-format.md §Network logs), ``dims`` each
    loop's (d, q); the rest as for :func:`loop_session`.
    """
    loops, total, why = network_views(config, dims)

    def make_sink(rec: Any) -> NetworkSink:
        return NetworkSink(
            rec, config=config, loops=loops, window=window, max_points=max_points, source=source,
            total_theory=total, theory_note=why,
        )  # fmt: skip

    return ViewSession(target, blueprint=network_blueprint(loops), make_sink=make_sink, max_points=max_points)


# --------------------------------------------------------------------------- from a log
def _window(start: int | None, end: int | None, first: int, stop: int, path: Path) -> tuple[int, int]:
    lo = first if start is None else max(start, first)
    hi = stop if end is None else min(end, stop)
    if hi <= lo:
        raise ConfigError(
            f"--slots {'' if start is None else start}:{'' if end is None else end} selects no slot of {path}, "
            f"which has slots {first} to {stop - 1}"
        )
    return lo, hi


def _checked_max_points(max_points: int | None) -> int:
    if max_points is None:
        return DEFAULT_MAX_POINTS
    if max_points < 0:
        raise ConfigError(f"--max-points must be 0 (keep every slot) or at least 2, got {max_points}")
    return max_points


def _stream(
    blocks: Iterator[Block | NetworkBlock],
    first: Block | NetworkBlock,
    session: ViewSession,
    window: tuple[int, int],
    *,
    progress: bool,
) -> ViewResult:
    """Send ``first`` and the rest of ``blocks`` up to the window's end, then finish the session (closed on errors)."""
    bar = progress_bar(window[1] - window[0], "slot") if progress else None
    try:
        block: Block | NetworkBlock | None = first
        while block is not None:
            begin, stop = int(block.slot[0]), int(block.slot[-1]) + 1
            if begin >= window[1]:
                break  # past the window: stop reading
            session.add(block)
            if bar is not None:
                bar.update(max(0, min(stop, window[1]) - max(begin, window[0])))
            block = next(blocks, None)
        return session.finish()
    except BaseException:
        session.close()
        raise
    finally:
        if bar is not None:
            bar.close()
        if isinstance(blocks, Generator):  # stop the reader's walk
            blocks.close()


def view_log(
    log_path: str | os.PathLike[str],
    target: Target,
    *,
    slots: tuple[int | None, int | None] = (None, None),
    max_points: int | None = None,
    progress: bool = False,
    validate_crc: bool = True,
) -> tuple[ViewResult, ViewSession]:
    """Stream a log's blocks (those inside ``slots``) to ``target``; a network log goes to :func:`view_network_log`.

    Returns the result and the session; for ``serve``, call ``session.wait()`` to keep serving.
    """

    path = Path(log_path)
    max_points = _checked_max_points(max_points)
    if is_network_file(path):
        return view_network_log(
            path, target, slots=slots, max_points=max_points, progress=progress, validate_crc=validate_crc
        )
    with open_log(path, validate_crc=validate_crc) as log:
        blocks = log.blocks()
        first = next(blocks, None)
        if first is None:
            raise ConfigError(f"{path} has no slots to view")
        window = _window(slots[0], slots[1], first.first_slot, first.first_slot + log.slots, path)
        session = loop_session(
            target, config=log.config, d=log.d, window=window, max_points=max_points, source=path.name, log=path
        )
        result = _stream(blocks, first, session, window, progress=progress)
        result = replace(result, warnings=list(log.warnings), source=str(log_path), session=session)
    return result, session


def view_network_log(
    log_path: str | os.PathLike[str],
    target: Target,
    *,
    slots: tuple[int | None, int | None] = (None, None),
    max_points: int | None = None,
    progress: bool = False,
    validate_crc: bool = True,
) -> tuple[ViewResult, ViewSession]:
    """Stream a network log's blocks (those inside ``slots``) to ``target``: every loop and the channel.

    Returns the result and the session; for ``serve``, call ``session.wait()`` to keep serving.
    """
    path = Path(log_path)
    max_points = _checked_max_points(max_points)
    with open_network_log(path, validate_crc=validate_crc) as log:
        blocks = log.blocks()
        first = next(blocks, None)
        if first is None:
            raise ConfigError(f"{path} has no slots to view")
        begin = int(first.slot[0])
        window = _window(slots[0], slots[1], begin, begin + log.slots, path)
        session = network_session(
            target, config=log.config, dims=log.dims, window=window, max_points=max_points, source=path.name
        )
        result = _stream(blocks, first, session, window, progress=progress)
        result = replace(result, warnings=list(log.warnings), source=str(log_path), loops=log.loops, session=session)
    return result, session


def save_rrd(
    log_path: str | os.PathLike[str],
    rrd_path: str | os.PathLike[str],
    *,
    slots: tuple[int | None, int | None] = (None, None),
    max_points: int | None = None,
    force: bool = True,
) -> Path:
    """Write the Rerun recording of a log to ``rrd_path`` (``make demo``'s ``runs/*.rrd``).

    ``max_points`` None means the default decimation (:data:`~aoi_trace.recorders.viewer.sink.DEFAULT_MAX_POINTS`
    rows per series), 0 keeps every slot. An existing file is replaced unless ``force`` is False.
    """
    target = Target(kind="save", path=Path(rrd_path), force=force)
    result, _ = view_log(log_path, target, slots=slots, max_points=max_points)
    assert result.path is not None
    return result.path


# --------------------------------------------------------------------------- live, from the simulator
def live_view(
    config: dict[str, Any],
    *,
    d: int,
    slots: int,
    target: Target | None = None,
    max_points: int | None = None,
    source: str = "live",
) -> ViewSession:
    """A session that streams a live run: pass ``session.on_block`` to ``record(..., on_block=...)``.

    Parameters
    ----------
    config : dict
        The run's ``aoi_trace.config`` (``aoi_trace.commands.record.log_config(cfg, seed=, slots=, slot_ns=)``).
    d : int
        State dimension (``cfg.system.d``).
    slots : int
        Slots the run will simulate (sizes the decimation buckets).
    target : Target, optional
        Default: spawn the native viewer where a display exists, otherwise serve the web viewer on
        127.0.0.1 (``session.url`` is the address to open).
    max_points : int, optional
        As for :func:`view_log`.

    After the run, ``session.finish()`` flushes; for a served viewer ``session.wait()`` then serves
    until Ctrl-C. On an error, ``session.close()``.
    """

    if slots < 1:
        raise ConfigError(f"slots must be >= 1, got {slots}")
    return loop_session(
        target or default_target(None),
        config=config,
        d=d,
        window=(0, slots),
        max_points=DEFAULT_MAX_POINTS if max_points is None else max_points,
        source=source,
    )


def live_network_view(
    config: dict[str, Any],
    *,
    dims: Sequence[tuple[int, int]],
    slots: int,
    target: Target | None = None,
    max_points: int | None = None,
    source: str = "live",
) -> ViewSession:
    """A session that streams a live run of a network: pass ``session.on_block`` to ``record_network(...,
    on_block=...)``.

    ``config`` is the run's ``aoi_trace.config``
    (``aoi_trace.recorders.mcaplog.network_writer.network_log_config(network, seed=, slots=, slot_ns=)``),
    ``dims`` each loop's (d, q); the rest as for :func:`live_view`.
    """
    if slots < 1:
        raise ConfigError(f"slots must be >= 1, got {slots}")
    return network_session(
        target or default_target(None),
        config=config,
        dims=dims,
        window=(0, slots),
        max_points=DEFAULT_MAX_POINTS if max_points is None else max_points,
        source=source,
    )


# --------------------------------------------------------------------------- the command
def _size(path: Path) -> str:
    n = path.stat().st_size
    return f"{n / 1e6:.1f} MB" if n >= 1e5 else f"{n / 1e3:.1f} kB"


def run(
    file: str | Path,
    *,
    save: str | None = None,
    spawn: bool = False,
    serve: bool = False,
    connect: str | None = None,
    slots: str | None = None,
    max_points: int | None = None,
    bind: str = LOCALHOST,
    grpc_port: int = 0,
    web_port: int = 0,
    force: bool = False,
    progress: bool = False,
    validate_crc: bool = True,
) -> ViewResult:
    """``aoi-trace view``: stream ``file`` to one target (none given: see :func:`default_target`).

    Call :func:`serve_until_stopped` with the result after printing it: a served viewer serves until Ctrl-C.
    """
    window = parse_slots(slots)
    target = target_of(
        file, save=save, spawn=spawn, serve=serve, connect=connect, bind=bind, grpc_port=grpc_port,
        web_port=web_port, force=force,
    )  # fmt: skip
    points = DEFAULT_MAX_POINTS if max_points is None else max_points
    result, _ = view_log(file, target, slots=window, max_points=points, progress=progress, validate_crc=validate_crc)
    return replace(result, bind=target.bind, named=save is not None)


def serve_until_stopped(result: ViewResult) -> None:
    """A served viewer: serve until Ctrl-C or SIGTERM, then stop it. Other targets: close at once."""
    if result.session is not None:
        result.session.wait()


__all__ = [
    "ServedViewer",
    "Target",
    "ViewResult",
    "ViewSession",
    "ViewerError",
    "default_target",
    "has_display",
    "live_network_view",
    "live_view",
    "loop_session",
    "network_session",
    "network_views",
    "open_recording",
    "parse_slots",
    "rerun_binary",
    "run",
    "save_rrd",
    "serve_until_stopped",
    "target_of",
    "view_log",
    "view_network_log",
]
