"""Simulate → record: the ``record`` command and its job, the file lifecycle and signal handling.

``record --view`` is :mod:`aoi_trace.commands.record_live`, which streams this job's blocks to Rerun:
the viewer, the log reader and the analysis a live view needs are imported there, not here.

The log is written to ``FILE.mcap.partial`` and renamed to ``FILE.mcap`` when it is finished. On
SIGINT or SIGTERM the run stops at the next block boundary and the file is finished properly with
the slots done so far. On an error the finished-but-incomplete file stays as ``.partial``, so that
nothing recorded is lost and nothing incomplete passes for a complete log. Each finished chunk is
on disk at once, so a hard crash (SIGKILL) loses at most the chunk in flight.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from aoi_trace import __version__
from aoi_trace.block import Block
from aoi_trace.commands.args.record import COMPRESSION, SEED, SLOTS
from aoi_trace.commands.progress import bar as progress_bar
from aoi_trace.commands.progress import wanted
from aoi_trace.commands.signals import stop_on_signals
from aoi_trace.config import RunConfig
from aoi_trace.errors import AoiTraceError, ConfigError, RecordError
from aoi_trace.network.model import Network
from aoi_trace.network.optimal import DecisionTable, optimal_schedule
from aoi_trace.network.simulator import NetworkBlock, simulate_network
from aoi_trace.network.theory import logged_table
from aoi_trace.recorders.mcaplog.network_writer import NetworkRecorder, network_log_config
from aoi_trace.recorders.mcaplog.schema import DEFAULT_SLOT_NS
from aoi_trace.recorders.mcaplog.writer import McapRecorder, check_log_time
from aoi_trace.recorders.output import Output
from aoi_trace.recorders.output import check_output as check_output_file
from aoi_trace.simulator import simulate

SAME = "the output {out} is also an input; write to another file"
KEPT = "; the slots written before are kept"  # the writer's words, which record replaces by what it kept


@dataclass(frozen=True, kw_only=True)
class RecordResult:
    """What a record run wrote."""

    path: Path
    slots: int
    slots_requested: int
    packets: int
    bytes: int
    seconds: float
    interrupted: str | None  # the signal's name when stopped early

    def to_json(self) -> dict[str, Any]:
        """``record --json``."""
        return {
            "path": str(self.path),
            "slots": self.slots,
            "packets": self.packets,
            "bytes": self.bytes,
            "seconds": self.seconds,
            "interrupted": self.interrupted,
        }

    def text(self) -> str:
        """The summary line of ``record``."""
        rate = self.slots / self.seconds if self.seconds > 0 else float("inf")
        speed = f"{rate / 1e6:.2f} M" if rate >= 1e5 else f"{rate / 1e3:.1f} k"
        return (
            f"recorded {self.slots:,} slot{'s' * (self.slots != 1)}, {self.packets:,} "
            f"packet{'s' * (self.packets != 1)} to {self.path} ({self.bytes / 1e6:.1f} MB, {self.seconds:.2f} s, "
            f"{speed} slots/s)"
        )


def log_config(cfg: RunConfig, *, seed: int, slots: int, slot_ns: int) -> dict[str, Any]:
    """The ``aoi_trace.config`` Metadata of a simulated log (docs/log-format.md)."""
    return {
        **cfg.to_json(),
        "seed": seed,
        "slots": slots,
        "slot_ns": slot_ns,
        "tool": {"name": "aoi-trace", "version": __version__},
    }


def check_output(out: Path, *, force: bool, inputs: Sequence[Path] = (), same: str = "") -> None:
    """Refuse an output that exists (unless ``force``), is a directory, whose directory is missing, or
    that is one of ``inputs`` (``same``: the sentence); an existing ``.partial`` of an interrupted
    record is refused too (unless ``force``)."""
    check_output_file(out, force=force, example="run.mcap", partial_of="record", inputs=inputs, same=same or SAME)


def record(
    cfg: RunConfig,
    *,
    out: Path,
    slots: int,
    seed: int,
    slot_ns: int = DEFAULT_SLOT_NS,
    compression: str = "zstd",  # zstd, zstd:LEVEL, lz4 or none
    with_noise: bool = True,
    force: bool = False,
    progress: bool = False,
    on_block: Callable[[Block], None] | None = None,
    blocks: Iterator[Block] | None = None,
    config_extra: dict[str, Any] | None = None,
    keep_partial: bool = True,
) -> RecordResult:
    """Simulate ``slots`` slots (or consume ``blocks``) and record them to ``out``.

    ``on_block`` sees every block after it is written (a live viewer, for example). On an error the
    slots recorded are kept in ``OUT.partial``, unless ``keep_partial`` is False (the demo's logs).
    """
    check_log_time(slots, slot_ns, hint="; record fewer slots or give a shorter --slot-ns")  # before any work
    check_output(out, force=force)
    config = {**log_config(cfg, seed=seed, slots=slots, slot_ns=slot_ns), **(config_extra or {})}
    source = blocks if blocks is not None else simulate(cfg, slots=slots, seed=seed, record_noise=with_noise)

    def writer(part: Path) -> McapRecorder:
        return McapRecorder(
            part,
            config=config,
            d=cfg.system.d,
            q=cfg.system.q,
            with_noise=with_noise,
            slot_ns=slot_ns,
            compression=compression,
            overwrite=force,
        )

    def packets_of(block: Block) -> int:
        if on_block is not None:
            on_block(block)
        return len(block.departures)

    return _record(out, slots, source, writer, packets_of, progress=progress, keep_partial=keep_partial)


def _record(
    out: Path,
    slots: int,
    source: Iterator[Any],
    open_writer: Callable[[Path], McapRecorder],
    packets_of: Callable[[Any], int],
    *,
    progress: bool,
    keep_partial: bool,
) -> RecordResult:
    """Write the blocks of ``source`` to ``out``: the ``.partial`` lifecycle, signals and the summary.

    ``packets_of(block)`` is called after each block is written and gives its departures.
    """
    bar = progress_bar(slots, "slot") if progress else None
    packets, t0 = 0, time.perf_counter()
    # The .partial outlives an error (unless keep_partial is False): it holds what was recorded.
    with Output(out, keep_partial=keep_partial, what="the log") as output, stop_on_signals() as stop:
        part = output.partial
        try:
            recorder = open_writer(part)
        except RecordError as exc:  # not even the header was written: nothing to keep
            output.discard()
            raise type(exc)(f"{str(exc).removesuffix(KEPT)}; no slot was recorded") from exc
        with recorder as writer:
            try:
                for block in source:
                    writer.write(block)
                    packets += packets_of(block)
                    if bar is not None:
                        bar.update(len(block.slot))
                    if stop:
                        break
                writer.finish()
            except AoiTraceError as exc:
                # Keep what was recorded, under the .partial name: a finished log when the disk
                # still takes the summary, else its whole chunks, which `recover` makes valid.
                try:
                    writer.finish()
                    kept = f"{part}, a complete log of them"
                except RecordError:
                    kept = f"{part} without its summary (aoi-trace recover {part} -o {out} makes it a valid log)"
                message = str(exc).removesuffix(KEPT)
                done = writer.slots_written
                if not keep_partial:
                    output.discard()
                    raise type(exc)(f"{message}; nothing is kept") from exc
                if done == 0:  # nothing to keep: no empty log is left behind
                    output.discard()
                    raise type(exc)(f"{message}; no slot was recorded") from exc
                raise type(exc)(f"{message}; the {done:,} slots recorded before are kept in {kept}") from exc
            written = writer.slots_written
        if bar is not None:
            bar.close()
    return RecordResult(
        path=out,
        slots=written,
        slots_requested=slots,
        packets=packets,
        bytes=out.stat().st_size,
        seconds=time.perf_counter() - t0,
        interrupted=stop[0] if stop else None,
    )


def record_network(
    network: Network,
    *,
    out: Path,
    slots: int,
    seed: int,
    slot_ns: int = DEFAULT_SLOT_NS,
    compression: str = "zstd",
    with_noise: bool = True,
    force: bool = False,
    progress: bool = False,
    objective: str = "error",
    on_block: Callable[[NetworkBlock], None] | None = None,
    table: DecisionTable | None = None,
    blocks: Iterator[NetworkBlock] | None = None,
    keep_partial: bool = True,
) -> RecordResult:
    """Simulate a network for ``slots`` slots (or consume ``blocks``: a replay's, simulated with ``table``);
    record each loop and the decisions (docs/log-format.md §Network logs).

    ``on_block`` sees every network block after it is written (a live viewer, for example).
    ``optimal`` follows ``table`` (a table read by ``--table``), else the table solved here; the
    configuration records which (``table``: its cap, loops and digest,
    :func:`aoi_trace.network.theory.logged_table`).
    """
    check_log_time(slots, slot_ns, hint="; record fewer slots or give a shorter --slot-ns")
    check_output(out, force=force)
    config = network_log_config(network, seed=seed, slots=slots, slot_ns=slot_ns, objective=objective)
    if network.schedule.kind == "optimal":
        if table is None:
            table = optimal_schedule(network, idle=network.schedule.idle, objective=objective).table
        config["table"] = logged_table(table)
    source = (
        blocks
        if blocks is not None
        else simulate_network(
            network, slots=slots, seed=seed, objective=objective, record_noise=with_noise, table=table
        )
    )
    dims = [(lp.system.d, lp.system.q) for lp in network.loops]

    def writer(part: Path) -> McapRecorder:
        return NetworkRecorder(
            part, config=config, dims=dims, with_noise=with_noise, slot_ns=slot_ns, compression=compression,
            overwrite=force,
        )  # fmt: skip

    def packets_of(block: NetworkBlock) -> int:
        if on_block is not None:
            on_block(block)
        return sum(len(b.departures) for b in block.loops)

    return _record(out, slots, iter(source), writer, packets_of, progress=progress, keep_partial=keep_partial)


def check_run(slots: int, slot_ns: int) -> None:
    """The checks of ``record``'s --slots and --slot-ns (before anything is opened)."""
    if slots < 1:
        raise ConfigError(f"--slots must be >= 1, got {slots}")
    if slot_ns < 1:
        raise ConfigError(f"--slot-ns must be >= 1 (nanoseconds per slot), got {slot_ns}")


def run_network(
    network: Network,
    *,
    output: str | Path,
    slots: int = SLOTS,
    seed: int = SEED,
    slot_ns: int = DEFAULT_SLOT_NS,
    compression: str = COMPRESSION,
    no_noise: bool = False,
    force: bool = False,
    quiet: bool = False,
    objective: str = "error",
    table: DecisionTable | None = None,
    on_block: Callable[[NetworkBlock], None] | None = None,
) -> RecordResult:
    """``aoi-trace record`` of a network (``--loops`` or a ``--config`` file with ``[[loop]]`` tables).

    ``table``: the ``optimal`` schedule's decision table to follow (``--table``) instead of solving.
    ``on_block`` sees every network block after it is written (``record --view``'s live viewer,
    :mod:`aoi_trace.commands.record_live`).
    """
    check_run(slots, slot_ns)
    return record_network(
        network,
        out=Path(output),
        slots=slots,
        seed=seed,
        slot_ns=slot_ns,
        compression=compression,
        with_noise=not no_noise,
        force=force,
        progress=wanted(quiet),
        objective=objective,
        on_block=on_block,
        table=table,
    )


def run(
    cfg: RunConfig,
    *,
    output: str | Path,
    slots: int = SLOTS,
    seed: int = SEED,
    slot_ns: int = DEFAULT_SLOT_NS,
    compression: str = COMPRESSION,  # zstd, zstd:LEVEL, lz4 or none
    no_noise: bool = False,
    force: bool = False,
    quiet: bool = False,
    on_block: Callable[[Block], None] | None = None,
) -> RecordResult:
    """``aoi-trace record``: :func:`record` with the command's checks and its progress bar.

    ``on_block`` sees every block after it is written (``record --view``'s live viewer,
    :mod:`aoi_trace.commands.record_live`).
    """
    check_run(slots, slot_ns)
    return record(
        cfg,
        out=Path(output),
        slots=slots,
        seed=seed,
        slot_ns=slot_ns,
        compression=compression,
        with_noise=not no_noise,
        force=force,
        progress=wanted(quiet),
        on_block=on_block,
    )
