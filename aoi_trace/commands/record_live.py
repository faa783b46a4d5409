"""Record → view: ``aoi-trace record --view``, a run recorded and streamed live to Rerun as it goes.

The run module of ``record --view`` (the registry loads it by name where ``--view`` is given): the
job is :func:`aoi_trace.commands.record.run`, whose blocks a
:func:`~aoi_trace.commands.view.live_view` session also receives. A plain ``record`` imports
:mod:`aoi_trace.commands.record` alone, without the viewer and the theory of the view's reference
lines (the log reader, the analysis).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, fields
from pathlib import Path

from aoi_trace.commands.args.record import COMPRESSION, SEED, SLOTS
from aoi_trace.commands.record import RecordResult, check_run, log_config
from aoi_trace.commands.record import run as record_run
from aoi_trace.commands.record import run_network as record_network_run
from aoi_trace.commands.view import ViewSession, live_network_view, live_view
from aoi_trace.config import RunConfig
from aoi_trace.network.model import Network
from aoi_trace.network.optimal import DecisionTable
from aoi_trace.recorders.mcaplog.network_writer import network_log_config
from aoi_trace.recorders.mcaplog.schema import DEFAULT_SLOT_NS


@dataclass(frozen=True, kw_only=True)
class LiveRecordResult(RecordResult):
    """What a ``record --view`` run wrote, and its viewer (finished and served by :func:`serve`)."""

    session: ViewSession = field(compare=False, repr=False)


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
    on_url: Callable[[str], None] | None = None,
) -> LiveRecordResult:
    """``aoi-trace record --view``: the run streams to a live Rerun viewer while it is recorded.

    ``on_url`` gets the address of a served viewer before the run starts; after the summary,
    :func:`serve` flushes the viewer and keeps a served one up until Ctrl-C.
    """
    check_run(slots, slot_ns)  # before a viewer is opened
    session = live_view(log_config(cfg, seed=seed, slots=slots, slot_ns=slot_ns), d=cfg.system.d, slots=slots)
    return _recorded(
        session,
        on_url,
        lambda: record_run(
            cfg,
            output=output,
            slots=slots,
            seed=seed,
            slot_ns=slot_ns,
            compression=compression,
            no_noise=no_noise,
            force=force,
            quiet=quiet,
            on_block=session.on_block,
        ),
    )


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
    on_url: Callable[[str], None] | None = None,
) -> LiveRecordResult:
    """``aoi-trace record --loops ... --view``: every loop and the channel stream to a live viewer, as in :func:`run`.

    ``table``: the ``optimal`` schedule's decision table to follow (``--table``) instead of solving.
    """
    check_run(slots, slot_ns)  # before a viewer is opened
    config = network_log_config(network, seed=seed, slots=slots, slot_ns=slot_ns, objective=objective)
    dims = [(lp.system.d, lp.system.q) for lp in network.loops]
    session = live_network_view(config, dims=dims, slots=slots)
    return _recorded(
        session,
        on_url,
        lambda: record_network_run(
            network,
            output=output,
            slots=slots,
            seed=seed,
            slot_ns=slot_ns,
            compression=compression,
            no_noise=no_noise,
            force=force,
            quiet=quiet,
            objective=objective,
            table=table,
            on_block=session.on_block,
        ),
    )


def _recorded(
    session: ViewSession, on_url: Callable[[str], None] | None, record: Callable[[], RecordResult]
) -> LiveRecordResult:
    """Run ``record`` (whose blocks go to ``session``) after announcing a served viewer's address; the
    session is closed if the run fails, and kept with the result otherwise."""
    if session.url and on_url is not None:
        on_url(session.url)
    try:
        res = record()
    except BaseException:
        session.close()
        raise
    return LiveRecordResult(**{f.name: getattr(res, f.name) for f in fields(res)}, session=session)


def serve(res: LiveRecordResult) -> None:
    """After the summary is printed: flush the live viewer, and serve a served one until Ctrl-C."""
    res.session.finish()
    res.session.wait()  # a served viewer serves until Ctrl-C; the other targets return at once
