"""Replay: a recorded run again, under another policy or gain, on the same draws.

A log holds the two random inputs of its run, and replay feeds them to the simulator (the
:class:`~aoi_trace.simulator.Draws` protocol) in the order it consumes them:

- the plant noise ``w[n]``, slot by slot: the ``/plant/noise`` topic, or, without it, recovered
  from the state and control, ``w[n-1] = x[n] - A x[n-1] - B u[n-1]`` (what makes replay work on
  a test bed's log). The last slot's ``w`` drives ``x[N]``, past the log's end; it changes no
  slot of the run and is taken as 0.
- the transmission times ``Y_k``, packet by packet, from ``/channel/departure``.

The replayed run is then the same run under the other policy (common random numbers): slot n
sees the same noise, and packet k takes the same time, so two policies differ only by what they
do. The replay of a log under its own policy (and the simulator's default block size) reproduces
the log's per-slot data and events bit for bit.

Packets past the log. The log knows ``Y_1 .. Y_K``, the transmissions that departed before its
end, and that the packet in flight at the end, ``K + 1`` (if it was sampled, at ``S_{K+1}``),
takes at least ``N - S_{K+1}`` slots. A policy that samples more often needs more: those are
drawn afresh (seeded) from the logged channel, packet ``K + 1`` from the channel's distribution
conditioned on what the log knows of it (``Y >= N - S_{K+1}``), and the replay says how many it
drew. A trace channel continues its sequence instead (packet k takes delay k). Whether any fresh
draw is needed is known before the run, from the recorded ``Y_k`` and the new wait table alone;
a log without a usable channel in its configuration then fails before anything is written.

The draw model (:class:`~aoi_trace.analysis.replay_draws.LogDraws`, the pre-pass
:func:`~aoi_trace.analysis.replay_draws.survey`) is :mod:`aoi_trace.analysis.replay_draws`; this
module builds the replay's configuration, runs it and writes the new log.

A network log (docs/many-loops.md) is replayed under another schedule (:func:`replay_network_log`):
each loop's noise slot by slot and its delays packet by packet (loop i's k-th packet keeps the
log's k-th delay of loop i), with the draws of
:mod:`aoi_trace.analysis.network_replay`. Its log is the one ``record`` writes for that schedule
(the configuration is the source's with the new schedule), so a replay under the log's own
schedule is the log byte for byte.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from aoi_trace.analysis.draws import sha256_of
from aoi_trace.analysis.metrics import logged_weights
from aoi_trace.analysis.network import logged_network
from aoi_trace.analysis.network_replay import network_log_draws
from aoi_trace.analysis.replay_draws import log_draws, survey
from aoi_trace.block import Block
from aoi_trace.channels import Channel, Trace
from aoi_trace.commands.record import check_output, record, record_network
from aoi_trace.config import RunConfig, parse_matrix
from aoi_trace.control import parse_objective
from aoi_trace.errors import AoiTraceError, ConfigError, LogError
from aoi_trace.network.optimal import optimal_schedule
from aoi_trace.network.search import KKT_TOL, parse_search, run_search
from aoi_trace.network.simulator import simulate_network
from aoi_trace.recorders.log_delays import channel_of, log_trace, logged_channel
from aoi_trace.recorders.mcaplog.network_reader import is_network_file, open_network_log
from aoi_trace.recorders.mcaplog.reader import LogReader, open_log
from aoi_trace.recorders.mcaplog.schema import DEFAULT_SLOT_NS
from aoi_trace.simulator import simulate

#: Policies whose wait table is computed from the channel's pmf.
PMF_POLICIES = ("meas", "optimal")


# --------------------------------------------------------------------------- replay
@dataclass(frozen=True, kw_only=True)
class ReplayResult:
    """What a replay wrote."""

    path: Path
    source: Path
    slots: int
    packets: int  # departures of the replayed run
    recorded_packets: int  # K, the transmission times the log holds
    fresh_packets: int  # packets past the log that the replayed run depends on
    noise: str  # "recorded" or "recovered"
    policy: str
    channel: str
    seconds: float
    interrupted: str | None
    warnings: list[str]

    def to_json(self) -> dict[str, Any]:
        """``replay --json``."""
        return {
            "path": str(self.path),
            "source": str(self.source),
            "slots": self.slots,
            "packets": self.packets,
            "recorded_packets": self.recorded_packets,
            "fresh_packets": self.fresh_packets,
            "noise": self.noise,
            "policy": self.policy,
            "channel": self.channel,
            "seconds": self.seconds,
            "interrupted": self.interrupted,
            "warnings": self.warnings,
        }

    def text(self) -> str:
        """The summary line of ``replay``."""
        fresh = f", {self.fresh_packets:,} drawn past the log" if self.fresh_packets else ""
        return (
            f"replayed {self.source} under {self.policy}: {self.slots:,} slots, {self.packets:,} packets "
            f"({self.recorded_packets:,} transmission times from the log{fresh}; noise {self.noise}) to {self.path} "
            f"({self.seconds:.2f} s)"
        )


def _needs_pmf(policy: str) -> bool:
    return policy.strip().partition(":")[0].strip().lower() in PMF_POLICIES


def replay_config(
    log: LogReader,
    *,
    policy: str | None = None,
    K: Any = None,
    max_wait: int | None = None,
    channel: str | None = None,
    objective: str | None = None,
) -> tuple[RunConfig, Channel | None, list[str]]:
    """The RunConfig of a replay, the channel to draw packets past the log from (None: none), and notes.

    Without ``K``, where the logged K is the LQR gain of the logged Q and R, the loop is rebuilt from Q
    and R (the same K), so that the replay's log holds them and ``objective="control"`` works.
    """
    config = log.config
    where = str(log.path)
    if not config:
        raise LogError(f"{where} has no aoi_trace.config metadata: replay needs at least A, B and Sigma from it")
    missing = [k for k in ("A", "B", "Sigma") if k not in config] + (["K"] if K is None and "K" not in config else [])
    if missing:
        raise LogError(
            f"the configuration of {where} has no {', '.join(missing)}: replay cannot rebuild the loop"
            + (" (give the gain with --K)" if missing == ["K"] else "")
        )
    policy_text = policy if policy is not None else config.get("policy")
    if not isinstance(policy_text, str) or not policy_text:
        raise LogError(f"the configuration of {where} names no policy; give one with --policy")
    notes: list[str] = []
    fresh: Channel | None = None
    why = ""
    if channel is not None:
        fresh = channel_of(channel)
    elif isinstance(config.get("channel"), str):
        try:
            fresh = logged_channel(config, log.path)
        except AoiTraceError as exc:
            why = f"its channel {config['channel']!r} cannot be rebuilt ({exc})"
    else:
        why = "its configuration names no channel"
    if fresh is None:
        hint = f"give one with --channel SPEC (--channel trace:path={where} is the log's own transmission times)"
        if _needs_pmf(policy_text):
            raise ConfigError(f"policy {policy_text!r} needs the channel's pmf, but {where}: {why}; {hint}")
        notes.append(f"{where}: {why}; the replay runs on the log's own transmission times and can draw no more")
    table_channel = fresh if fresh is not None else log_trace(where)
    max_wait = max_wait if max_wait is not None else config.get("max_wait")
    lqr = K is None and logged_weights(config).lq is not None
    gain = {"Q": config["Q"], "R": config["R"]} if lqr else {"K": K if K is not None else config["K"]}
    cfg = RunConfig.build(
        {
            "A": config["A"],
            "B": config["B"],
            "sigma": config["Sigma"],
            **gain,
            "channel": table_channel,
            "policy": policy_text,
            "max_wait": max_wait,
            "objective": objective if objective is not None else config.get("objective"),
        }
    )
    return cfg, fresh, notes


def replay_log(
    source: str | Path,
    *,
    out: str | Path,
    policy: str | None = None,
    K: Any = None,
    max_wait: int | None = None,
    channel: str | None = None,
    seed: int | None = None,
    force: bool = False,
    progress: bool = False,
    objective: str | None = None,
    validate_crc: bool = True,
) -> ReplayResult:
    """Replay a recorded log under another policy and/or gain, and record the result.

    Parameters
    ----------
    source : path
        The recorded log (an MCAP file that follows the topic contract, docs/log-format.md).
    out : path
        The new log; its ``aoi_trace.config`` has a ``replay_of`` entry naming the source (path,
        SHA-256, its policy and gain, where the noise came from, fresh draws).
    policy : str, optional
        The policy's CLI form; default the log's own.
    K : matrix-like, optional
        The control gain; default the log's own. (The estimation error does not depend on it.)
    max_wait : int, optional
        M; default the log's.
    channel : str, optional
        The channel for the policy's pmf and for packets past the log; default the log's.
    seed : int, optional
        Seed of the fresh draws; default the log's seed (0 if it has none).
    objective : str, optional
        What ``optimal`` minimizes, ``error`` or ``control`` (docs/theory.md §The control cost); default
        the log's (``error`` if it names none).
    force, progress :
        As for ``record``.
    validate_crc : bool
        Check each chunk's CRC (False reads a damaged log's chunks as they are).
    """

    source, out = Path(source), Path(out)
    same = "the output {out} is the log being replayed; write the replay to another file"
    check_output(out, force=force, inputs=[source], same=same)
    with open_log(source, validate_crc=validate_crc) as log:
        notes = list(log.warnings)
        cfg, fresh, more = replay_config(
            log, policy=policy, K=K, max_wait=max_wait, channel=channel, objective=objective
        )
        notes += more
        config = log.config or {}
        info = survey(log, cfg.policy)
        if info.needs_fresh and fresh is None:
            raise ConfigError(
                f"under policy {cfg.policy.spec!r} the replay samples packet {info.packets + 1} at slot "
                f"{info.replay_next_sample}, before {source} knows its transmission time (it holds "
                f"{info.packets} packets), and there is no channel to draw more from; give one with --channel SPEC"
            )
        if info.first_state_norm != 0.0:
            notes.append(
                f"{source} starts from x[0] != 0 (norm {info.first_state_norm:.3g}); the replay starts from 0 "
                f"(the estimation error is the same, the state differs by a decaying transient)"
            )
        A, B = cfg.system.A, cfg.system.B
        logged_seed = config.get("seed")
        fresh_seed: int = seed if seed is not None else (logged_seed if isinstance(logged_seed, int) else 0)
        draws = log_draws(log, A, B, info, fresh=fresh, seed=fresh_seed)
        noise = "recorded" if log.has_noise else "recovered"
        replay_of = {
            "path": str(source),
            "sha256": sha256_of(source),
            "policy": config.get("policy"),
            "K": config.get("K"),
            "noise": noise,
            "recorded_packets": info.packets,
            "fresh_packets_needed": info.needs_fresh,
            "fresh_channel": None if fresh is None else fresh.spec,
            "fresh_seed": fresh_seed,
        }
        newest = [0]

        def watch(block: Block) -> None:
            if len(block.samples):
                newest[0] = int(block.samples.packet[-1])

        logged_ns = config.get("slot_ns")
        slot_ns: int = logged_ns if isinstance(logged_ns, int) else DEFAULT_SLOT_NS
        res = record(
            cfg,
            out=out,
            slots=info.slots,
            seed=fresh_seed,
            slot_ns=slot_ns,
            with_noise=log.has_noise,
            force=force,
            progress=progress,
            blocks=simulate(cfg, slots=info.slots, draws=draws, record_noise=log.has_noise),
            on_block=watch,
            config_extra={"replay_of": replay_of},
        )
    fresh_packets = max(0, newest[0] - info.packets) if info.needs_fresh else 0
    if fresh_packets and fresh is not None:
        how = (
            f"taken from {fresh.spec} (packet k takes its delay k, cycled)"
            if isinstance(fresh, Trace)
            else f"drawn from {fresh.spec} with seed {fresh_seed}"
        )
        notes.append(
            f"the replay depends on {fresh_packets:,} packets past the {info.packets:,} that {source} recorded "
            f"(from packet {info.packets + 1:,} on), {how}"
        )
    return ReplayResult(
        path=res.path,
        source=source,
        slots=res.slots,
        packets=res.packets,
        recorded_packets=info.packets,
        fresh_packets=fresh_packets,
        noise=noise,
        policy=cfg.policy.spec,
        channel=cfg.channel.spec,
        seconds=res.seconds,
        interrupted=res.interrupted,
        warnings=notes,
    )


# --------------------------------------------------------------------------- a network log
@dataclass(frozen=True, kw_only=True)
class NetworkReplayResult:
    """What the replay of a network log wrote."""

    path: Path
    source: Path
    slots: int
    packets: int  # departures of the replayed run, every loop's
    schedule: str  # the replay's (a search's result)
    source_schedule: str | None
    recorded_packets: tuple[int, ...]  # per loop: the transmission times the log holds
    past_packets: tuple[int, ...]  # per loop: packets sent past them (their delays from the loop's stream)
    noise: str  # "recorded" or "recovered"
    seconds: float
    interrupted: str | None
    warnings: list[str]

    def to_json(self) -> dict[str, Any]:
        """``replay --json`` of a network log."""
        return {
            "path": str(self.path),
            "source": str(self.source),
            "slots": self.slots,
            "packets": self.packets,
            "schedule": self.schedule,
            "source_schedule": self.source_schedule,
            "loops": [
                {"loop": i, "recorded_packets": k, "past_packets": p}
                for i, (k, p) in enumerate(zip(self.recorded_packets, self.past_packets, strict=True), start=1)
            ],
            "noise": self.noise,
            "seconds": self.seconds,
            "interrupted": self.interrupted,
            "warnings": self.warnings,
        }

    def text(self) -> str:
        """The summary line of ``replay`` of a network log."""
        held = ", ".join(f"loop {i} {k:,}" for i, k in enumerate(self.recorded_packets, start=1))
        return (
            f"replayed {self.source} ({self.source_schedule or '—'}) under {self.schedule}: {self.slots:,} slots, "
            f"{self.packets:,} packets (transmission times from the log: {held}; noise {self.noise}) "
            f"to {self.path} ({self.seconds:.2f} s)"
        )


def replay_network_log(
    source: str | Path,
    *,
    out: str | Path,
    schedule: str | None = None,
    objective: str | None = None,
    force: bool = False,
    progress: bool = False,
    validate_crc: bool = True,
) -> NetworkReplayResult:
    """Replay a network log under another schedule (default the log's own) and record the result.

    Each loop keeps its noise slot by slot and its delays packet by packet; packets past the log's
    delays of a loop take that loop's own stream of the log's seed
    (:mod:`aoi_trace.analysis.network_replay`). A search schedule (``best-cyclic``, ``best-random``)
    is run on the logged loops and replayed as the schedule it found. ``objective``: what
    ``max-error``, ``optimal``, ``index`` and the searches minimize (default the log's).
    """
    source, out = Path(source), Path(out)
    same = "the output {out} is the log being replayed; write the replay to another file"
    check_output(out, force=force, inputs=[source], same=same)
    with open_network_log(source, validate_crc=validate_crc) as log:
        notes = list(log.warnings)
        config = log.config or {}
        network, why = logged_network(config)
        if network is None:
            raise LogError(f"{source}: {why.removeprefix('the ')}" if why else f"{source} has no configuration")
        if network.size != log.loops:
            raise LogError(f"{source} has {log.loops} loops, but its configuration describes {network.size}")
        objective_text = objective if objective is not None else config.get("objective", "error")
        chosen = parse_objective(objective_text if isinstance(objective_text, str) else "error")
        spec = schedule if schedule is not None else str(config["schedule"])
        search = parse_search(spec)
        if search is None:
            network = network.with_schedule(spec)
        else:
            found = run_search(network, search, chosen)
            if found.kkt_residual is not None and found.kkt_residual > KKT_TOL:
                notes.append(
                    f"best-random: the KKT residual {found.kkt_residual:.2g} is above {KKT_TOL:g}: the probabilities "
                    "found may not be the optimum to the stated tolerance"
                )
            network = network.with_schedule(found.schedule)
        draws = network_log_draws(log, network)
        with_noise = all(log.has_noise)
        logged_ns = config.get("slot_ns")
        slot_ns: int = logged_ns if isinstance(logged_ns, int) else DEFAULT_SLOT_NS
        table = None
        if network.schedule.kind == "optimal":  # solved once, for the run and for the log's configuration
            table = optimal_schedule(network, idle=network.schedule.idle, objective=chosen).table
        blocks = simulate_network(
            network, slots=log.slots, seed=draws.seed or 0, objective=chosen, record_noise=with_noise, draws=draws,
            table=table,
        )  # fmt: skip
        res = record_network(
            network,
            out=out,
            slots=log.slots,
            seed=draws.seed or 0,
            slot_ns=slot_ns,
            with_noise=with_noise,
            force=force,
            progress=progress,
            objective=chosen,
            table=table,
            blocks=draws.checked(blocks),
            keep_partial=False,
        )
    recorded = tuple(int(y.size) for y in draws.logged)
    past = tuple(max(0, s - k) for s, k in zip(draws.sent, recorded, strict=True))
    for i, (p, k) in enumerate(zip(past, recorded, strict=True), start=1):
        if p:
            notes.append(
                f"the replay sends loop {i} {p:,} packets past the {k:,} delays {source} holds of it; they take "
                f"loop {i}'s own delay stream of seed {draws.seed} (what record with that seed draws)"
            )
    if not with_noise:
        notes.append(f"{source} has no noise topic for every loop: the noise is recovered from the states and controls")
    source_schedule = config.get("schedule")
    return NetworkReplayResult(
        path=res.path,
        source=source,
        slots=res.slots,
        packets=res.packets,
        schedule=network.schedule.spec,
        source_schedule=source_schedule if isinstance(source_schedule, str) else None,
        recorded_packets=recorded,
        past_packets=past,
        noise="recorded" if with_noise else "recovered",
        seconds=res.seconds,
        interrupted=res.interrupted,
        warnings=notes,
    )


_SINGLE_LOOP_FLAGS = (("policy", "--policy"), ("K", "--K"), ("max_wait", "--max-wait"), ("channel", "--channel"))


# --------------------------------------------------------------------------- the command
def run(
    file: str | Path,
    *,
    output: str | Path,
    policy: str | None = None,
    K: str | None = None,
    max_wait: int | None = None,
    channel: str | None = None,
    seed: int | None = None,
    force: bool = False,
    progress: bool = False,
    objective: str | None = None,
    validate_crc: bool = True,
    schedule: str | None = None,
) -> ReplayResult | NetworkReplayResult:
    """``aoi-trace replay``: :func:`replay_log` (or :func:`replay_network_log` for a network log) with ``--K``
    parsed, the Python warnings it raised among the result's warnings, and ``seconds`` the whole command's."""
    t0 = time.perf_counter()
    if is_network_file(file):
        given = {"policy": policy, "K": K, "max_wait": max_wait, "channel": channel}
        for key, flag in _SINGLE_LOOP_FLAGS:
            if given[key] is not None:
                raise ConfigError(
                    f"{flag} does not apply to the network log {file}: replay it under another schedule with "
                    "--schedule SPEC"
                )
        if seed is not None:
            raise ConfigError(
                f"--seed does not apply to the network log {file}: the delays past the log continue each loop's "
                "own stream of the log's seed"
            )
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            net = replay_network_log(
                file,
                out=output,
                schedule=schedule,
                objective=objective,
                force=force,
                progress=progress,
                validate_crc=validate_crc,
            )
        notes = net.warnings + [str(w.message) for w in caught]
        return replace(net, warnings=notes, seconds=time.perf_counter() - t0)
    if schedule is not None:
        raise ConfigError(
            f"--schedule needs a network log, but {file} is a single-loop log: replay it under another policy with "
            "--policy SPEC"
        )
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = replay_log(
            file,
            out=output,
            policy=policy,
            K=None if K is None else parse_matrix(K, "K"),
            max_wait=max_wait,
            channel=channel,
            seed=seed,
            force=force,
            progress=progress,
            objective=objective,
            validate_crc=validate_crc,
        )
    notes = res.warnings + [str(w.message) for w in caught]
    return replace(res, warnings=notes, seconds=time.perf_counter() - t0)
