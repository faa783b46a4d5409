"""Age: ``aoi-trace age``, the delays, the AoI and E[f(Δ)] of any MCAP topic (ROS 2 bags included).

The stamps are read by :func:`aoi_trace.recorders.bags.stamps.read_stamps`, the figures computed by
:mod:`aoi_trace.analysis.age` (docs/theory.md §The age of foreign logs); this module puts them
together and in words.
"""

from __future__ import annotations

import csv
import io
import math
import os
import time
from collections.abc import Callable, Generator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from aoi_trace.analysis.age import Age, age, ef_delta, slotted_events
from aoi_trace.commands.signals import sigterm_as_interrupt
from aoi_trace.commands.view_target import open_recording, target_of
from aoi_trace.config import parse_matrix
from aoi_trace.defaults import DEFAULT_ROS_DISTRO
from aoi_trace.errors import ConfigError
from aoi_trace.model import FTable, System
from aoi_trace.recorders.bags.live import Span, follow_stamps
from aoi_trace.recorders.bags.stamps import Recording, TopicStamps, read_stamps
from aoi_trace.recorders.viewer import DEFAULT_MAX_POINTS
from aoi_trace.recorders.viewer.age import AgeSeries, AgeStream, age_blueprint, send_age, send_blueprint
from aoi_trace.recorders.viewer.processes import LOCALHOST, ServedViewer
from aoi_trace.recorders.viewer.sink import FLUSH_TIMEOUT

CSV_COLUMNS = (
    "topic", "messages", "stamp", "mean_delay_s", "min_delay_s", "max_delay_s", "p50_delay_s", "p90_delay_s",
    "p99_delay_s", "negative_delays", "mean_aoi_s", "mean_peak_aoi_s", "mean_inter_reception_s", "ef_delta",
)  # fmt: skip


@dataclass(frozen=True, kw_only=True)
class Plant:
    """The plant whose estimation error E[f(Δ)] is asked for: A, Σ and the slot length that counts Δ in slots."""

    A: NDArray[np.float64]
    Sigma: NDArray[np.float64]
    slot_ns: int

    @classmethod
    def build(cls, A: str | float | None, sigma: str | float | None, slot_ns: int | None) -> Plant | None:
        """From the flags ``--A``, ``--sigma``, ``--slot-ns`` (None when none is given)."""
        if A is None and sigma is None and slot_ns is None:
            return None
        if A is None or slot_ns is None:
            raise ConfigError("E[f(Δ)] needs the plant and the slot length: give --A and --slot-ns (--sigma: 1)")
        if slot_ns < 1:
            raise ConfigError(f"--slot-ns must be >= 1 (nanoseconds per slot), got {slot_ns}")
        system = System.build(A=parse_matrix(A, "A"), sigma=parse_matrix(1.0 if sigma is None else sigma, "sigma"), K=0)
        return cls(A=system.A, Sigma=system.Sigma, slot_ns=slot_ns)

    def describe(self) -> str:
        def m(x: NDArray[np.float64]) -> str:
            return f"{x[0, 0]:g}" if x.shape == (1, 1) else str(np.round(x, 6).tolist())

        return f"A = {m(self.A)}, Σ = {m(self.Sigma)}, {_dur(self.slot_ns / 1e9)} slots"


@dataclass(frozen=True, kw_only=True)
class TopicAge:
    """One topic's figures (``age`` None when it has no stamp or no message)."""

    topic: str
    schema: str
    encoding: str
    messages: int
    stamp: str | None
    reason: str
    age: Age | None
    ef_delta: float | None = None
    slots: int = 0  # slots of the slotted age, n = u_first .. u_last
    decoded: int = 0

    @property
    def warnings(self) -> tuple[str, ...]:
        return () if self.age is None else tuple(f"{self.topic}: {w}" for w in self.age.warnings)

    def to_json(self) -> dict[str, Any]:
        a = self.age
        out: dict[str, Any] = {
            "topic": self.topic,
            "messages": self.messages,
            "stamp": self.stamp,
            "mean_delay_s": None if a is None else _num(a.delays.mean_s),
            "min_delay_s": None if a is None else _num(a.delays.min_s),
            "max_delay_s": None if a is None else _num(a.delays.max_s),
            "mean_aoi_s": None if a is None else a.mean_aoi_s,
            "mean_peak_aoi_s": None if a is None else a.mean_peak_aoi_s,
            "schema": self.schema,
            "encoding": self.encoding,
        }
        if self.stamp is None:
            out["reason"] = self.reason
        if a is not None:
            out.update(
                delay_quantiles_s=a.delays.quantiles_s,
                negative_delays=a.delays.negative,
                peaks=a.peaks,
                stale=a.stale,
                out_of_order=a.out_of_order,
                span_s=a.span_s,
                inter_reception=a.inter_reception.to_json(),
                constant_stamps=a.constant_stamps,
                decoded=self.decoded,
                warnings=list(a.warnings),
            )
        return out


@dataclass(frozen=True, kw_only=True)
class AgeResult:
    """What ``aoi-trace age`` found: one :class:`TopicAge` per topic of the recording."""

    paths: tuple[Path, ...]
    topics: tuple[TopicAge, ...]
    warnings: tuple[str, ...]
    plant: Plant | None = None
    chunks: int = 0
    recording: Recording | None = field(default=None, repr=False, compare=False)

    def to_json(self) -> list[dict[str, Any]]:
        rows = []
        for t in self.topics:
            row = t.to_json()
            if self.plant is not None:
                row["ef_delta"] = t.ef_delta if t.ef_delta is None or math.isfinite(t.ef_delta) else None
                row["ef_delta_finite"] = t.ef_delta is None or math.isfinite(t.ef_delta)
            rows.append(row)
        return rows

    def csv(self) -> str:
        out = io.StringIO()
        writer = csv.DictWriter(out, fieldnames=CSV_COLUMNS, lineterminator="\n", extrasaction="ignore")
        writer.writeheader()
        for t, row in zip(self.topics, self.to_json(), strict=True):
            q = t.age.delays.quantiles_s if t.age is not None else {}
            row.update(
                {f"{k}_delay_s": v for k, v in q.items()},
                mean_inter_reception_s=None if t.age is None else t.age.inter_reception.mean_s,
            )
            writer.writerow({k: ("" if row.get(k) is None else row.get(k)) for k in CSV_COLUMNS})
        return out.getvalue()

    def text(self) -> str:
        stamped = sum(t.age is not None for t in self.topics)
        files = "" if len(self.paths) == 1 else f" and {len(self.paths) - 1} more file(s), one recording"
        lines = [
            f"{self.paths[0]}{files}: {len(self.topics)} topic{'s' * (len(self.topics) != 1)}, {stamped} with a stamp"
        ]
        width = max((len(t.topic) for t in self.topics), default=0)
        for t in self.topics:
            head = f"{t.topic:<{width}}   {t.schema} ({t.encoding})   {t.messages:,} message{'s' * (t.messages != 1)}"
            a = t.age
            if t.messages == 0:
                lines.append(f"{head}: nothing was received on it")
                continue
            if a is None:
                lines.append(f"{head}, no stamp ({t.reason})" if t.stamp is None else f"{head}, stamp {t.stamp}")
                continue
            lines.append(f"{head}, stamp {t.stamp}")
            d = a.delays
            qs = "   ".join(f"{k} {_dur(v)}" for k, v in d.quantiles_s.items())
            neg = f"   ({d.negative:,} negative)" if d.negative else ""
            lines.append(
                f"  delay             mean {_dur(d.mean_s)}   min {_dur(d.min_s)}   max {_dur(d.max_s)}   {qs}{neg}"
            )
            if a.mean_aoi_s is None:
                lines.append("  AoI               (one reception time: no interval to average over)")
            else:
                peak = (
                    "none lowers it" if a.mean_peak_aoi_s is None else f"{_dur(a.mean_peak_aoi_s)} ({a.peaks:,} peaks)"
                )
                stale = f"; {a.stale:,} reception(s) not fresher than one before" if a.stale else ""
                lines.append(
                    f"  AoI               mean {_dur(a.mean_aoi_s)}   mean peak {peak}   over {_dur(a.span_s)}{stale}"
                )
            g = a.inter_reception
            if g.mean_s is not None and g.min_s is not None and g.max_s is not None:
                lines.append(f"  inter-reception   mean {_dur(g.mean_s)}   min {_dur(g.min_s)}   max {_dur(g.max_s)}")
            if self.plant is not None and t.ef_delta is not None:
                ef = f"{t.ef_delta:.10g}" if math.isfinite(t.ef_delta) else "infinite"
                lines.append(f"  E[f(Δ)]           {ef}   ({self.plant.describe()}; {t.slots:,} slots)")
        return "\n".join(lines)


def _num(x: float) -> float | None:
    return x if math.isfinite(x) else None


def _dur(seconds: float) -> str:
    """A duration in s, ms, µs or ns, with 4 significant digits."""
    if not math.isfinite(seconds):
        return str(seconds)
    a = abs(seconds)
    if a >= 1000:
        return f"{seconds:,.0f} s"
    for unit, scale in (("s", 1.0), ("ms", 1e-3), ("µs", 1e-6)):
        if a >= scale:
            return f"{seconds / scale:.4g} {unit}"
    return f"{seconds * 1e9:.4g} ns"


def topic_age(t: TopicStamps, plant: Plant | None, f: FTable | None) -> TopicAge:
    """The figures of one topic's stamps."""
    if t.stamp is None or t.generation_ns.size == 0:
        return TopicAge(
            topic=t.topic, schema=t.schema, encoding=t.encoding, messages=t.messages, stamp=t.stamp,
            reason=t.reason if t.stamp is None else "no messages", age=None, decoded=t.decoded,
        )  # fmt: skip
    a = age(t.generation_ns, t.reception_ns)
    ef, slots = None, 0
    if plant is not None and f is not None:
        ef = ef_delta(t.generation_ns, t.reception_ns, f, plant.slot_ns)
        u, _ = slotted_events(t.generation_ns, t.reception_ns, plant.slot_ns)
        slots = int(u[-1] - u[0]) + 1
    return TopicAge(
        topic=t.topic, schema=t.schema, encoding=t.encoding, messages=t.messages, stamp=t.stamp, reason="",
        age=a, ef_delta=ef, slots=slots, decoded=t.decoded,
    )  # fmt: skip


def run(
    files: Sequence[str | os.PathLike[str]],
    *,
    topics: Sequence[str] | None = None,
    stamp: str | None = None,
    A: str | float | None = None,
    sigma: str | float | None = None,
    slot_ns: int | None = None,
    validate_crc: bool = True,
    ros_distro: str = DEFAULT_ROS_DISTRO,
    msg_dir: str | os.PathLike[str] | None = None,
) -> AgeResult:
    """``aoi-trace age LOG.mcap [LOG2.mcap …]``: every topic's delays and age (one recording).

    Parameters
    ----------
    files : sequence of paths
        The MCAP files of one recording (a split bag), or rosbag2 directories.
    topics : sequence of str, optional
        Topics to analyze (default: every topic; those without a stamp are listed as such).
    stamp : str, optional
        The stamp field (``header.stamp``, any path) or ``publish_time``.
    A, sigma, slot_ns : optional
        A plant, for E[f(Δ)] of the slotted age (``--A``, ``--sigma``, ``--slot-ns``).
    ros_distro, msg_dir : optional
        The types of a rosbag2 ``.db3`` bag that does not define them (``--ros-distro``, ``--msg-dir``).
    """
    plant = Plant.build(A, sigma, slot_ns)
    f = None if plant is None else FTable(plant.A, plant.Sigma)
    rec = read_stamps(
        files, topics=topics, stamp=stamp, validate_crc=validate_crc, ros_distro=ros_distro, msg_dir=msg_dir
    )
    return _result(rec, topics, plant, f)


def _result(rec: Recording, topics: Sequence[str] | None, plant: Plant | None, f: FTable | None) -> AgeResult:
    """The figures of a recording's topics (those asked for, in that order)."""
    selected = [t for t in rec.topics if topics is None or t.topic in topics]
    if topics is not None:
        selected.sort(key=lambda t: list(topics).index(t.topic))
    rows = tuple(topic_age(t, plant, f) for t in selected)
    warnings = [*rec.warnings, *(w for r in rows for w in r.warnings)]
    return AgeResult(
        paths=rec.paths, topics=rows, warnings=tuple(warnings), plant=plant, chunks=rec.chunks, recording=rec
    )


@dataclass(frozen=True, kw_only=True)
class LiveAge:
    """One refresh of ``aoi-trace age --follow``: the figures of what the recording held then.

    ``latest_ns`` is the latest reception time in the recording so far (its "now"), and
    ``age_now_s`` each stamped topic's age at that time: how stale the topic is as the recording
    stands, ``latest_ns`` − the freshest stamp received (seconds).
    """

    refresh: int
    closed: bool
    result: AgeResult
    read: tuple[Span, ...]
    latest_ns: int | None
    age_now_s: dict[str, float]

    def to_json(self) -> dict[str, Any]:
        return {
            "refresh": self.refresh,
            "closed": self.closed,
            "latest_log_time_ns": self.latest_ns,
            "age_now_s": self.age_now_s,
            "topics": self.result.to_json(),
        }

    def lines(self) -> list[str]:
        """One line per topic: its messages, its age now, its mean AoI, mean peak AoI and delays so far."""
        rows = self.result.topics
        width = max((len(t.topic) for t in rows), default=0)
        out = []
        for t in rows:
            head = f"{t.topic:<{width}}  {t.messages:>11,} msg{'s' * (t.messages != 1)}"
            a = t.age
            if a is None:
                out.append(f"{head}   {'nothing received yet' if t.messages == 0 else 'no stamp (' + t.reason + ')'}")
                continue
            now = self.age_now_s.get(t.topic)
            aoi = "–" if a.mean_aoi_s is None else _dur(a.mean_aoi_s)
            peak = "–" if a.mean_peak_aoi_s is None else _dur(a.mean_peak_aoi_s)
            d = a.delays
            out.append(
                f"{head}   age now {'–' if now is None else _dur(now)}   AoI mean {aoi}   peak {peak}   "
                f"delay mean {_dur(d.mean_s)}   p99 {_dur(d.quantiles_s.get('p99', math.nan))}"
            )
        state = "closed" if self.closed else "recording"
        out.append(f"({state}; refresh {self.refresh}, {sum(t.messages for t in rows):,} messages)")
        return out


def follow(
    path: str | os.PathLike[str],
    *,
    interval_s: float = 1.0,
    topics: Sequence[str] | None = None,
    stamp: str | None = None,
    A: str | float | None = None,
    sigma: str | float | None = None,
    slot_ns: int | None = None,
    validate_crc: bool = True,
    ros_distro: str = DEFAULT_ROS_DISTRO,
    msg_dir: str | os.PathLike[str] | None = None,
) -> Generator[LiveAge]:
    """``aoi-trace age --follow BAG``: the figures of a recording being written, once per ``interval_s``.

    Each refresh reads only what was appended since the last one
    (:func:`aoi_trace.recorders.bags.live.follow_stamps`) and computes every topic's figures from
    all its stamps so far, by the function the batch command uses (:func:`topic_age`): the figures
    of the refresh that sees the recording closed are those of :func:`run` on the finished
    recording, to the bit. Ends when the recording closes (an MCAP footer, a db3 bag's
    ``metadata.yaml``); Ctrl-C ends it too (KeyboardInterrupt, with nothing left running).
    """
    if not (interval_s > 0 and math.isfinite(interval_s)):
        raise ConfigError(f"--interval must be a positive number of seconds, got {interval_s}")
    plant = Plant.build(A, sigma, slot_ns)
    f = None if plant is None else FTable(plant.A, plant.Sigma)
    with sigterm_as_interrupt(), follow_stamps(
        path, topics=None if topics is None else list(topics), stamp=stamp, validate_crc=validate_crc,
        ros_distro=ros_distro, msg_dir=msg_dir,
    ) as live:  # fmt: skip
        k = 0
        while True:
            due = time.monotonic() + interval_s
            rec = live.refresh()
            res = _result(rec, topics, plant, f)
            stamped = [t for t in rec.topics if t.stamp is not None and t.reception_ns.size]
            latest = max((int(t.reception_ns.max()) for t in rec.topics if t.reception_ns.size), default=None)
            now = {} if latest is None else {t.topic: (latest - int(t.generation_ns.max())) / 1e9 for t in stamped}
            yield LiveAge(
                refresh=k, closed=live.closed, result=res, read=tuple(live.spans[-1]), latest_ns=latest, age_now_s=now
            )
            if live.closed:
                return
            k += 1
            time.sleep(max(0.0, due - time.monotonic()))


def figures_markdown(t: TopicAge, plant: Plant | None) -> str:
    """The figures of one topic, as the Markdown beside its view."""
    a = t.age
    lines = [f"### {t.topic}", "", f"`{t.schema}` ({t.encoding}), {t.messages:,} messages, stamp `{t.stamp}`", ""]
    if a is not None:
        d = a.delays
        lines += [
            "| | |",
            "|---|---|",
            f"| mean delay | {_dur(d.mean_s)} |",
            f"| min / max delay | {_dur(d.min_s)} / {_dur(d.max_s)} |",
            *(f"| {k} delay | {_dur(v)} |" for k, v in d.quantiles_s.items()),
            f"| mean AoI | {'–' if a.mean_aoi_s is None else _dur(a.mean_aoi_s)} |",
            f"| mean peak AoI | {'–' if a.mean_peak_aoi_s is None else _dur(a.mean_peak_aoi_s)} ({a.peaks:,} peaks) |",
            f"| mean inter-reception | {'–' if a.inter_reception.mean_s is None else _dur(a.inter_reception.mean_s)} |",
            f"| negative delays | {d.negative:,} |",
            f"| out of order | {a.out_of_order:,} |",
        ]
        if plant is not None and t.ef_delta is not None:
            lines.append(f"| E[f(Δ)] ({plant.describe()}) | {t.ef_delta:.6g} |")
        lines += ["", *(f"> {w}" for w in a.warnings)]
    return "\n".join(lines)


@dataclass(frozen=True, kw_only=True)
class AgeView:
    """What ``aoi-trace view --age`` sent, and where (``viewer``: the served viewer, until :meth:`wait`)."""

    target: str
    path: Path | None
    url: str | None
    topics: tuple[str, ...]
    rows: dict[str, int]
    source: str
    bind: str = LOCALHOST
    warnings: tuple[str, ...] = ()
    viewer: ServedViewer | None = field(default=None, repr=False, compare=False)
    note: str | None = None

    def to_json(self) -> dict[str, Any]:
        return {
            "target": self.target,
            "rrd": None if self.path is None else str(self.path),
            "url": self.url,
            "topics": list(self.topics),
            "rows": self.rows,
            "warnings": list(self.warnings),
        }

    def text(self) -> str:
        n = len(self.topics)
        what = f"the AoI of {n} topic{'s' * (n != 1)} of {self.source} ({', '.join(self.topics)})"
        what += f", {sum(self.rows.values()):,} points"
        if self.target == "save":
            assert self.path is not None
            return f"wrote {self.path}: {what}; open it with: rerun {self.path}"
        if self.target == "serve":
            return f"serving {what}\nopen {self.url}\n(web viewer and gRPC on {self.bind}; Ctrl-C stops)"
        if self.target == "spawn":
            return f"sent {what} to the native viewer"
        return f"sent {what} to {self.url}"

    def wait(self) -> None:
        """A served viewer: serve until Ctrl-C or SIGTERM, then stop it. Other targets: return at once."""
        if self.viewer is not None:
            try:
                self.viewer.wait()
            finally:
                self.viewer.stop()


def view(
    file: str | Path,
    *,
    topics: Sequence[str] | None = None,
    stamp: str | None = None,
    save: str | None = None,
    spawn: bool = False,
    serve: bool = False,
    connect: str | None = None,
    max_points: int | None = None,
    bind: str = LOCALHOST,
    grpc_port: int = 0,
    web_port: int = 0,
    force: bool = False,
    validate_crc: bool = True,
    ros_distro: str = DEFAULT_ROS_DISTRO,
    msg_dir: str | os.PathLike[str] | None = None,
) -> AgeView:
    """``aoi-trace view LOG.mcap --age``: each stamped topic's AoI saw-tooth in Rerun, the figures beside it."""
    target = target_of(
        file, save=save, spawn=spawn, serve=serve, connect=connect, bind=bind, grpc_port=grpc_port,
        web_port=web_port, force=force,
    )  # fmt: skip
    res = run([file], topics=topics, stamp=stamp, validate_crc=validate_crc, ros_distro=ros_distro, msg_dir=msg_dir)
    shown = [t for t in res.topics if t.age is not None]
    if not shown:
        reasons = "; ".join(f"{t.topic}: {t.reason}" for t in res.topics) or "it has no topics"
        raise ConfigError(f"no topic of {file} has a stamp to view ({reasons}); name the field with --stamp")
    series = _series(res)
    rec, viewer, url, rrd = open_recording(target, age_blueprint([s.topic for s in series]))
    try:
        rows = send_age(rec, series, max_points=DEFAULT_MAX_POINTS if max_points is None else max_points)
        if rrd is not None:
            rrd.write()  # complete: written as .partial and renamed
        else:
            rec.flush(timeout_sec=FLUSH_TIMEOUT)
            rec.disconnect()
    except BaseException:
        rec.disconnect()
        if viewer is not None:
            viewer.stop()
        raise
    return AgeView(
        target=target.kind, path=target.path if target.kind == "save" else None, url=url,
        topics=tuple(s.topic for s in series), rows=rows, source=str(file), bind=target.bind,
        warnings=res.warnings, viewer=viewer,
    )  # fmt: skip


def _series(res: AgeResult) -> list[AgeSeries]:
    """The stamped topics of a result, with their times and the Markdown of their figures, to view."""
    rec_topics = {t.topic: t for t in (res.recording.topics if res.recording is not None else ())}
    return [
        AgeSeries(
            topic=t.topic,
            generation_ns=rec_topics[t.topic].generation_ns,
            reception_ns=rec_topics[t.topic].reception_ns,
            figures=figures_markdown(t, res.plant),
        )
        for t in res.topics
        if t.age is not None
    ]


def view_follow(
    file: str | Path,
    *,
    interval_s: float = 1.0,
    topics: Sequence[str] | None = None,
    stamp: str | None = None,
    save: str | None = None,
    spawn: bool = False,
    serve: bool = False,
    connect: str | None = None,
    max_points: int | None = None,
    bind: str = LOCALHOST,
    grpc_port: int = 0,
    web_port: int = 0,
    force: bool = False,
    validate_crc: bool = True,
    ros_distro: str = DEFAULT_ROS_DISTRO,
    msg_dir: str | os.PathLike[str] | None = None,
    opened: Callable[[str | None], None] | None = None,
) -> AgeView:
    """``aoi-trace view BAG --age --follow``: the saw-tooth of a recording being written, streamed live.

    Each refresh of :func:`follow` sends what is new of each stamped topic
    (:class:`~aoi_trace.recorders.viewer.age.AgeStream`) and replaces its figures, until the
    recording closes (then a saved ``.rrd`` is written, and a served viewer keeps serving until
    :meth:`AgeView.wait`) or Ctrl-C (then nothing is written and the viewer is stopped).
    ``opened`` is told the viewer's URL (None for ``--save`` and ``--spawn``) as soon as it is up.
    """
    target = target_of(
        file, save=save, spawn=spawn, serve=serve, connect=connect, bind=bind, grpc_port=grpc_port,
        web_port=web_port, force=force,
    )  # fmt: skip
    refreshes = follow(
        file, interval_s=interval_s, topics=topics, stamp=stamp, validate_crc=validate_crc, ros_distro=ros_distro,
        msg_dir=msg_dir,
    )  # fmt: skip
    try:
        live = next(refreshes)
        shown = [s.topic for s in _series(live.result)]
        rec, viewer, url, rrd = open_recording(target, age_blueprint(shown))
    except BaseException:
        refreshes.close()
        raise
    if opened is not None:
        opened(url)
    stream = AgeStream(rec, max_points=DEFAULT_MAX_POINTS if max_points is None else max_points)
    warnings: list[str] = []
    try:
        while True:
            series = _series(live.result)
            new = [s.topic for s in series if s.topic not in shown]
            if new:
                shown += new
                send_blueprint(rec, shown)
            stream.send(series)
            warnings = list(live.result.warnings)
            if live.closed:
                break
            live = next(refreshes)
        if rrd is not None:
            rrd.write()  # complete: written as .partial and renamed
        else:
            rec.flush(timeout_sec=FLUSH_TIMEOUT)
            rec.disconnect()
    except BaseException:
        refreshes.close()
        rec.disconnect()
        if viewer is not None:
            viewer.stop()
        raise
    return AgeView(
        target=target.kind, path=target.path if target.kind == "save" else None, url=url, topics=tuple(shown),
        rows=dict(stream.rows), source=str(file), bind=target.bind, warnings=tuple(warnings), viewer=viewer,
    )  # fmt: skip


__all__ = [
    "AgeResult",
    "AgeView",
    "LiveAge",
    "Plant",
    "TopicAge",
    "figures_markdown",
    "follow",
    "run",
    "topic_age",
    "view",
    "view_follow",
]
