"""The Rerun view of a network of loops (docs/many-loops.md §Viewing a network): network blocks in, one recording out.

Each loop's blocks go through the single-loop :class:`~.sink.RerunSink` under a :class:`~.sink.Scope`:
loop i's entities are the single-loop ones (:mod:`.sink`) under ``/loop/<i>``, their legend names
start with ``loop i (name)`` and its AoI, error, running average and theory lines are drawn in the
loop's colour. The channel has entities of its own. Every row is on the timelines ``slot`` and
``time``, as for one loop, and the decimation is the single-loop one (the same buckets for every
series, so the loops stay aligned).

Entities (beside each loop's ``/loop/<i>/estimator/aoi``, ``/loop/<i>/estimator/sq_error``, ...):

========================== ====================================================================
``/channel/holder``         per slot, the loop whose packet is in flight (0: none): loop k from
                            the slot its packet is put on the channel to the slot before it departs
``/channel/decisions``      one point per packet put on the channel, at its slot (the
                            ``/channel/schedule`` decision's ``slot``), value the loop served
``/config``                 the network: its schedule, a row per loop with its exact theory, the total
``/loop/<i>/config``        loop i's configuration and theory, as a single loop's ``/config``
========================== ====================================================================

The layout (:func:`network_blueprint`) puts every loop's AoI saw-tooth in one view, every loop's
||x - x̂||² in the next, their running averages with the theory lines in a third, and the channel
in a fourth, on one time axis; each loop's own single-loop views are in a tab of their own.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from aoi_trace.arrays import FloatArray, IntArray
from aoi_trace.errors import ConfigError
from aoi_trace.network.simulator import NetworkBlock
from aoi_trace.recorders.mcaplog.schema import DEFAULT_SLOT_NS

from . import DEFAULT_MAX_POINTS
from .sink import (
    ENTITY_AOI,
    ENTITY_CONFIG,
    ENTITY_SQ_ERROR,
    ENTITY_SQ_ERROR_AVG,
    ENTITY_THEORY,
    TIMELINE_SLOT,
    VIEWS,
    Envelope,
    LineStyle,
    PointStyle,
    RerunSink,
    Rgb,
    Scope,
    SinkStats,
    ViewSpec,
    archetype,
    bucket_slots,
    send_series,
    time_series_view,
    view_markdown,
)

if TYPE_CHECKING:
    import rerun as rr
    import rerun.blueprint as rrb

ENTITY_LOOP = "/loop"  # /loop/<i>/...: loop i's single-loop entities
ENTITY_HOLDER = "/channel/holder"
ENTITY_DECISIONS = "/channel/decisions"

#: One colour per loop (loop i takes the ((i - 1) mod 10)-th), for its AoI, error and theory lines.
LOOP_COLORS: tuple[Rgb, ...] = (
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
    (127, 127, 127),
    (188, 189, 34),
    (23, 190, 207),
    (214, 39, 40),
)

CHANNEL_STYLES: dict[str, LineStyle | PointStyle] = {
    ENTITY_HOLDER: LineStyle(name="loop holding the channel (0: none)", color=(40, 40, 40), width=1.5),
    ENTITY_DECISIONS: PointStyle(name="packet put on the channel: its loop", color=(0, 110, 220), marker="Circle"),
}


def loop_prefix(loop: int) -> str:
    """The entity path of loop ``loop``'s (from 1) subtree: ``/loop/<i>``."""
    return f"{ENTITY_LOOP}/{loop}"


def loop_label(loop: int, name: str | None) -> str:
    """``loop 1 (conveyor)``; ``loop 2`` for a loop without a name of its own (the recorder names it so)."""
    own = name is not None and name != "" and name != f"loop {loop}"
    return f"loop {loop} ({name})" if own else f"loop {loop}"


@dataclass(frozen=True, kw_only=True)
class LoopView:
    """What the view of one loop needs: its number, name and weight, its logged configuration, and its theory.

    Attributes
    ----------
    loop : int
        From 1.
    name : str or None
    weight : float
    config : dict or None
        The loop's entry of the log's ``loops`` (docs/log-format.md §Network logs): A and Σ give f(Δ),
        Q and R the control cost (as :class:`~.sink.RerunSink`'s ``config``).
    d : int
        State dimension.
    ef_theory, ed_theory : float or None
        The loop's exact E[f(Δ_i)] and E[Δ_i] under the logged schedule, None where infinite or unknown.
    theory_note : str or None
        Why there is no theory line (no closed form, a loop never served), in the loop's document.
    lq_theory : float or None
        The loop's exact control cost, None where unknown or infinite.
    lq_note : str or None
        Why there is no cost theory.
    """

    loop: int
    name: str | None = None
    weight: float = 1.0
    config: dict[str, Any] | None = None
    d: int
    ef_theory: float | None = None
    ed_theory: float | None = None
    theory_note: str | None = None
    lq_theory: float | None = None
    lq_note: str | None = None

    @property
    def label(self) -> str:
        return loop_label(self.loop, self.name)

    @property
    def scope(self) -> Scope:
        return Scope(
            prefix=loop_prefix(self.loop), label=self.label, color=LOOP_COLORS[(self.loop - 1) % len(LOOP_COLORS)]
        )


# --------------------------------------------------------------------------- layout (data)
def overview_views(loops: Sequence[int]) -> tuple[ViewSpec, ...]:
    """The views that put every loop on one time axis: the AoI, ||x - x̂||², the averages with theory, the channel."""

    def each(*entities: str) -> tuple[str, ...]:
        return tuple(loop_prefix(i) + e for i in loops for e in entities)

    return (
        ViewSpec(name="AoI Δ of every loop", contents=each(ENTITY_AOI)),
        ViewSpec(name="||x - x̂||² of every loop", contents=each(ENTITY_SQ_ERROR)),
        ViewSpec(
            name="Running average ||x - x̂||² and theory E[f(Δ)] of every loop",
            contents=each(ENTITY_SQ_ERROR_AVG, ENTITY_THEORY),
        ),
        ViewSpec(name="The channel: the loop holding it", contents=(ENTITY_HOLDER, ENTITY_DECISIONS)),
    )


def loop_views(loop: int, label: str) -> tuple[ViewSpec, ...]:
    """Loop ``loop``'s own views: the single-loop :data:`~.sink.VIEWS` under ``/loop/<i>``."""
    return tuple(
        replace(v, name=f"{label}: {v.name}", contents=tuple(loop_prefix(loop) + c for c in v.contents)) for v in VIEWS
    )


def network_blueprint(loops: Sequence[LoopView]) -> rrb.Blueprint:
    """The default layout: the overview views stacked, a tab per loop with its own views, the configuration."""
    import rerun.blueprint as rrb  # heavy to import (docs/performance.md): imported only when a view is made

    tabs = [
        rrb.Vertical(
            *[time_series_view(v) for v in loop_views(lv.loop, lv.label)],
            rrb.TextDocumentView(name=f"{lv.label}: configuration", origin=loop_prefix(lv.loop) + ENTITY_CONFIG),
            name=lv.label,
        )
        for lv in loops
    ]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(*[time_series_view(v) for v in overview_views([lv.loop for lv in loops])]),
            rrb.Tabs(*tabs),
            rrb.TextDocumentView(name="Network", origin=ENTITY_CONFIG),
            column_shares=[3, 2, 1],
        ),
        rrb.TimePanel(timeline=TIMELINE_SLOT),
        collapse_panels=True,
    )


# --------------------------------------------------------------------------- the channel
def holder_per_slot(slots: IntArray, start: IntArray, end: IntArray, loop: IntArray) -> IntArray:
    """The loop whose packet is in flight in each slot, 0 where none is.

    Parameters
    ----------
    slots : (n,) int64
        The slots asked about.
    start, end : (m,) int64
        Each packet's slot on the channel ``start <= slot < end`` (its decision's slot and
        slot + transmission, the slot it departs), increasing and not overlapping (one packet in
        flight at a time).
    loop : (m,) int64
        The loop each packet belongs to.
    """
    if start.size == 0:
        return np.zeros(slots.shape, dtype=np.int64)
    k = np.searchsorted(start, slots, side="right") - 1  # the last packet started at or before the slot
    kk = np.maximum(k, 0)
    return np.where((k >= 0) & (slots < end[kk]), loop[kk], 0).astype(np.int64)


def _cell(value: float | None, *, known: bool) -> str:
    if not known:
        return "—"
    return "infinite" if value is None else f"{value:.10g}"


def network_markdown(
    config: dict[str, Any] | None,
    *,
    source: str,
    loops: Sequence[LoopView],
    window: tuple[int, int],
    bucket: int,
    total_theory: float | None,
    theory_note: str | None,
) -> str:
    """The ``/config`` document of a network: the schedule, a row per loop with its exact theory, the total."""
    cfg = config or {}
    lines = [f"# {source}", ""]
    schedule = cfg.get("schedule")
    head = f"{len(loops)} loops on one channel" + (f", schedule `{schedule}`" if schedule else "")
    lines += [head, "", "| key | value |", "|---|---|"]
    for key in ("objective", "seed", "slots", "slot_ns"):
        if key in cfg:
            lines.append(f"| {key} | `{cfg[key]}` |")
    tool = cfg.get("tool")
    if isinstance(tool, dict):
        lines.append(f"| tool | {tool.get('name', '?')} {tool.get('version', '')} |")
    lines += ["", "| loop | name | weight | E[f(Δ)] | E[Δ] | channel | d |", "|---|---|---|---|---|---|---|"]
    known = not theory_note
    for lv in loops:
        channel = (lv.config or {}).get("channel")
        lines.append(
            f"| {lv.loop} | {lv.name or '—'} | {lv.weight:g} | {_cell(lv.ef_theory, known=known)} | "
            f"{_cell(lv.ed_theory, known=known)} | {f'`{channel}`' if channel else '—'} | {lv.d} |"
        )
    lines += ["", "## Theory (Theorem 1, loop by loop)"]
    if theory_note:
        lines.append(theory_note)
    else:
        lines.append(f"- Σ weight_i E[f(Δ_i)] = {_cell(total_theory, known=True)} (the weighted total)")
    lines += [
        "",
        "## The channel",
        f"- `{ENTITY_HOLDER}`: in each slot, the loop whose packet is in flight (0: none)",
        f"- `{ENTITY_DECISIONS}`: a point at the slot each packet is put on the channel, its value the loop served",
        "",
        *view_markdown(window, bucket),
    ]
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- the sink
@dataclass
class _InFlight:
    """The last packet put on the channel so far (it may still be in flight in the next block)."""

    start: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    end: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    loop: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))


class NetworkSink:
    """Stream network blocks into a Rerun recording: each loop through a scoped :class:`~.sink.RerunSink`, and the
    channel's holder and decisions.

    Parameters
    ----------
    recording : rerun.RecordingStream
    config : dict or None
        The network log's ``aoi_trace.config`` (docs/log-format.md §Network logs): ``slot_ns`` gives the ``time``
        timeline of every loop (1 ms when absent), ``schedule`` and the rest the network's document.
    loops : sequence of LoopView
        One per loop, in order (loop numbers 1 .. N).
    window : (int, int)
        Slots ``start <= slot < end`` to send (``end`` sizes the decimation buckets, as for one loop).
    max_points : int or None
        At most this many rows per series (min/max envelope per bucket); None or 0 keeps every slot.
    source : str
        The recording's name (the log's file name).
    total_theory : float or None
        Σ weight_i E[f(Δ_i)], None where infinite or unknown.
    theory_note : str or None
        Why the network has no exact theory (``max-error``), in the network's document.
    """

    def __init__(
        self,
        recording: rr.RecordingStream,
        *,
        config: dict[str, Any] | None,
        loops: Sequence[LoopView],
        window: tuple[int, int],
        max_points: int | None = DEFAULT_MAX_POINTS,
        source: str = "aoi-trace",
        total_theory: float | None = None,
        theory_note: str | None = None,
    ) -> None:
        import rerun as rr  # heavy to import (docs/performance.md): imported only when a view is made

        start, end = window
        if end <= start:
            raise ConfigError(f"the slot window {start}:{end} is empty")
        if [lv.loop for lv in loops] != list(range(1, len(loops) + 1)):
            raise ConfigError(f"a network view needs loops 1..{len(loops)} in order, got {[lv.loop for lv in loops]}")
        self.rec, self.start, self.end = recording, start, end
        self.slot_ns = int((config or {}).get("slot_ns") or DEFAULT_SLOT_NS)
        self.stats = SinkStats(bucket=bucket_slots(end - start, max_points))
        self.rec.send_recording_name(source)
        for entity, style in CHANNEL_STYLES.items():
            self.rec.log(entity, archetype(style), static=True)
        doc = network_markdown(
            config, source=source, loops=loops, window=window, bucket=self.stats.bucket,
            total_theory=total_theory, theory_note=theory_note,
        )  # fmt: skip
        self.rec.log(ENTITY_CONFIG, rr.TextDocument(doc, media_type=rr.MediaType.MARKDOWN), static=True)
        self.loops = [
            RerunSink(
                recording,
                config={**(lv.config or {}), "slot_ns": self.slot_ns},
                d=lv.d,
                window=window,
                max_points=max_points,
                source=f"{source}, {lv.label}",
                ef_theory=lv.ef_theory,
                ed_theory=lv.ed_theory,
                theory_note=lv.theory_note,
                lq_theory=lv.lq_theory,
                lq_note=lv.lq_note,
                scope=lv.scope,
            )
            for lv in loops
        ]
        self._envelopes = {e: Envelope(origin=start, bucket=self.stats.bucket) for e in CHANNEL_STYLES}
        self._rows = dict.fromkeys(CHANNEL_STYLES, 0)
        self._last = _InFlight()

    def _series(self, entity: str, slots: IntArray, values: IntArray | FloatArray) -> None:
        s, v = self._envelopes[entity].add(slots, np.ascontiguousarray(values, dtype=np.float64))
        self._rows[entity] += send_series(self.rec, entity, s, v, slot_ns=self.slot_ns)

    def add(self, block: NetworkBlock) -> None:
        """Send the part of one network block inside the window (a block before it still tells what is in flight)."""
        if len(block.loops) != len(self.loops):
            raise ConfigError(f"a network block of {len(block.loops)} loops, in a view of {len(self.loops)}")
        dec = block.decisions
        start = np.concatenate((self._last.start, dec.slot))
        end = np.concatenate((self._last.end, dec.slot + dec.transmission))
        loop = np.concatenate((self._last.loop, dec.loop))
        if start.size:
            self._last = _InFlight(start=start[-1:], end=end[-1:], loop=loop[-1:])
        slots = block.slot
        lo, hi = (int(i) for i in np.searchsorted(slots, [self.start, self.end]))
        if hi > lo:
            inside = slots[lo:hi]
            if self.stats.first_slot is None:
                self.stats.first_slot = int(inside[0])
            self.stats.last_slot = int(inside[-1])
            self.stats.slots += int(inside.size)
            self._series(ENTITY_HOLDER, inside, holder_per_slot(inside, start, end, loop))
            mine = (dec.slot >= self.start) & (dec.slot < self.end)
            self._series(ENTITY_DECISIONS, dec.slot[mine], dec.loop[mine])
        for sink, b in zip(self.loops, block.loops, strict=True):
            sink.add(b)

    def finish(self) -> SinkStats:
        """Send the last partial buckets; the stats hold every entity's rows (the loops' and the channel's)."""
        for entity, env in self._envelopes.items():
            s, v = env.finish()
            self._rows[entity] += send_series(self.rec, entity, s, v, slot_ns=self.slot_ns)
        rows: dict[str, int] = {}
        for sink in self.loops:
            rows.update(sink.finish().rows)
        rows.update(self._rows)
        self.stats.rows = rows
        return self.stats


__all__ = [
    "CHANNEL_STYLES",
    "ENTITY_DECISIONS",
    "ENTITY_HOLDER",
    "ENTITY_LOOP",
    "LOOP_COLORS",
    "LoopView",
    "NetworkSink",
    "holder_per_slot",
    "loop_label",
    "loop_prefix",
    "loop_views",
    "network_blueprint",
    "network_markdown",
    "overview_views",
]
