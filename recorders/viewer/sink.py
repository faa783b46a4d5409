"""The Rerun sink: blocks of slots in, a Rerun recording out (docs/log-format.md §Blocks).

Blocks come from a log (:func:`aoi_trace.recorders.mcaplog.reader.open_log`) or live from the
simulator; each block becomes a few ``send_columns`` calls, one per entity, never one ``rr.log``
per slot. Every row is indexed on two timelines: ``slot`` (a sequence) and ``time`` (a duration,
``log_time = slot × slot_ns`` as in the MCAP contract, docs/log-format.md §Time).

Entities (the names the blueprint and the tests refer to):

========================== ====================================================================
``/plant/x/<i>``            state X[n], dimension i
``/estimator/x_hat/<i>``    estimate X̂[n], dimension i
``/estimator/aoi``          AoI Δ[n] (slots), the saw-tooth
``/estimator/sq_error``     ||X[n] - X̂[n]||²
``/estimator/sq_error_avg`` running time average of ||e||² from the first slot of the window
``/estimator/f_aoi_avg``    running time average of f(Δ) (docs/theory.md §The function f)
``/theory/ef_delta``        the exact E[f(Δ)] of the logged configuration, a constant line
``/control/cost_avg``       running time average of the LQ cost XᵀQX + UᵀRU (logs with Q and R)
``/theory/lq_cost``         the exact cost tr(PΣ) + E[f_W(Δ)] (docs/theory.md §The control cost)
``/sampler/samples``        one point per sample at S_k, value G_k (the wait, slots)
``/channel/departures``     one point per departure at D_k, value Y_k (the transmission time)
``/config``                 the configuration as a Markdown text document (static)
========================== ====================================================================

Styling (names, colours, widths, point markers) is logged once with ``static=True``; the layout
is :func:`default_blueprint`, built from the plain data in :data:`VIEWS`.

Decimation: a long window is cut into buckets of ``b`` slots and every series keeps, per bucket,
the row of its minimum and the row of its maximum (in time order), so a series has at most
``max_points`` rows and a spike of one slot is still drawn. The running averages are computed at
full resolution before decimation. Memory is O(block): a bucket that straddles two blocks is
carried over.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from aoi_trace.arrays import FloatArray, IntArray
from aoi_trace.block import Block
from aoi_trace.errors import ConfigError
from aoi_trace.model import FTable
from aoi_trace.recorders.mcaplog.schema import DEFAULT_SLOT_NS
from aoi_trace.recorders.output import Output

from . import DEFAULT_MAX_POINTS  # rows per series above which a window is decimated

if TYPE_CHECKING:
    import rerun as rr
    import rerun.blueprint as rrb

APPLICATION_ID = "aoi-trace"
FLUSH_TIMEOUT = 120.0  # seconds a recording may take to encode what was logged

TIMELINE_SLOT = "slot"
TIMELINE_TIME = "time"

ENTITY_STATE = "/plant/x"  # /plant/x/<i>
ENTITY_ESTIMATE = "/estimator/x_hat"  # /estimator/x_hat/<i>
ENTITY_AOI = "/estimator/aoi"
ENTITY_SQ_ERROR = "/estimator/sq_error"
ENTITY_SQ_ERROR_AVG = "/estimator/sq_error_avg"
ENTITY_F_AOI_AVG = "/estimator/f_aoi_avg"
ENTITY_THEORY = "/theory/ef_delta"
ENTITY_COST_AVG = "/control/cost_avg"
ENTITY_COST_THEORY = "/theory/lq_cost"
ENTITY_SAMPLES = "/sampler/samples"
ENTITY_DEPARTURES = "/channel/departures"
ENTITY_CONFIG = "/config"

Rgb = tuple[int, int, int]

#: The AoI saw-tooth's colour; no other series uses a red (the browser test looks for it).
AOI_COLOR: Rgb = (230, 25, 75)
_STATE_COLORS: tuple[Rgb, ...] = ((0, 92, 171), (0, 128, 64), (120, 60, 160), (90, 90, 90))
_ESTIMATE_COLORS: tuple[Rgb, ...] = ((86, 180, 233), (110, 200, 120), (190, 150, 220), (170, 170, 170))


# --------------------------------------------------------------------------- styling and layout (data)
@dataclass(frozen=True, kw_only=True)
class LineStyle:
    """A line series' static styling."""

    name: str
    color: Rgb
    width: float = 1.5


@dataclass(frozen=True, kw_only=True)
class PointStyle:
    """A point-marker series' static styling."""

    name: str
    color: Rgb
    marker: Literal["Circle", "Diamond", "Square", "Cross", "Plus", "Up", "Down", "Left", "Right", "Asterisk"]
    size: float = 4.0


#: The entities a :class:`Scope` with a colour draws in it (the ones a network's overview views compare across loops).
LOOP_COLORED: tuple[str, ...] = (ENTITY_AOI, ENTITY_SQ_ERROR, ENTITY_SQ_ERROR_AVG, ENTITY_THEORY)


@dataclass(frozen=True, kw_only=True)
class Scope:
    """Where one sink's entities go in a recording that holds several loops (docs/many-loops.md §Viewing a network).

    Attributes
    ----------
    prefix : str
        Put before every entity path, e.g. ``/loop/1``; "" for a single loop's recording. A sink
        with a prefix is part of a larger recording, whose owner names it.
    label : str
        Put before every series' legend name, e.g. ``loop 1 (conveyor)``; "" for none.
    color : (int, int, int) or None
        The loop's colour for the series of :data:`LOOP_COLORED`; None keeps the single-loop colours.
    """

    prefix: str = ""
    label: str = ""
    color: Rgb | None = None

    def path(self, entity: str) -> str:
        """The entity path of ``entity`` (a single-loop entity name) in this scope."""
        return self.prefix + entity

    def style(self, entity: str, style: LineStyle | PointStyle) -> LineStyle | PointStyle:
        """A single-loop entity's styling in this scope: its name labelled, its colour the loop's."""
        name = f"{self.label}: {style.name}" if self.label else style.name
        color = self.color if self.color is not None and entity in LOOP_COLORED else style.color
        return replace(style, name=name, color=color)


def state_entities(d: int) -> tuple[list[str], list[str]]:
    """The entity paths of X and X̂, one per dimension: ``/plant/x/<i>``, ``/estimator/x_hat/<i>``."""
    return [f"{ENTITY_STATE}/{i}" for i in range(d)], [f"{ENTITY_ESTIMATE}/{i}" for i in range(d)]


def styles(d: int, *, cost: bool = False) -> dict[str, LineStyle | PointStyle]:
    """The static styling of every series entity of a d-dimensional log (with ``cost``, of the LQ cost's too)."""
    out: dict[str, LineStyle | PointStyle] = {
        ENTITY_AOI: LineStyle(name="AoI Δ (slots)", color=AOI_COLOR, width=2.0),
        ENTITY_SAMPLES: PointStyle(name="sample at S_k: wait G_k", color=(0, 150, 70), marker="Up"),
        ENTITY_DEPARTURES: PointStyle(name="departure at D_k: delay Y_k", color=(0, 110, 220), marker="Down"),
        ENTITY_SQ_ERROR: LineStyle(name="||x - x̂||²", color=(150, 150, 150), width=1.0),
        ENTITY_SQ_ERROR_AVG: LineStyle(name="running avg ||x - x̂||²", color=(245, 130, 0), width=2.0),
        ENTITY_F_AOI_AVG: LineStyle(name="running avg f(Δ)", color=(0, 140, 140), width=2.0),
        ENTITY_THEORY: LineStyle(name="theory E[f(Δ)]", color=(40, 40, 40), width=1.5),
    }
    if cost:
        out[ENTITY_COST_AVG] = LineStyle(name="running avg cost xᵀQx + uᵀRu", color=(200, 0, 160), width=2.0)
        out[ENTITY_COST_THEORY] = LineStyle(name="theory cost tr(PΣ) + E[f_W(Δ)]", color=(110, 0, 90), width=1.5)
    xs, xhats = state_entities(d)
    for i, (x, xh) in enumerate(zip(xs, xhats, strict=True)):
        out[x] = LineStyle(name=f"x[{i}]", color=_STATE_COLORS[i % len(_STATE_COLORS)], width=1.5)
        out[xh] = LineStyle(name=f"x̂[{i}]", color=_ESTIMATE_COLORS[i % len(_ESTIMATE_COLORS)], width=1.5)
    return out


@dataclass(frozen=True, kw_only=True)
class ViewSpec:
    """One time-series view of the default layout: a title and the entity expressions it shows."""

    name: str
    contents: tuple[str, ...]


#: The default layout as data: AoI with the events, the error with its averages, state vs estimate.
VIEWS: tuple[ViewSpec, ...] = (
    ViewSpec(name="AoI Δ, samples and departures", contents=(ENTITY_AOI, ENTITY_SAMPLES, ENTITY_DEPARTURES)),
    ViewSpec(
        name="Squared error, control cost, running averages and theory",
        contents=(
            ENTITY_SQ_ERROR,
            ENTITY_SQ_ERROR_AVG,
            ENTITY_F_AOI_AVG,
            ENTITY_THEORY,
            ENTITY_COST_AVG,
            ENTITY_COST_THEORY,
        ),
    ),
    ViewSpec(name="State x against estimate x̂", contents=(f"{ENTITY_STATE}/**", f"{ENTITY_ESTIMATE}/**")),
)


def whole_window() -> list[rrb.VisibleTimeRange]:
    """Show every slot sent (the default follows the time cursor), on both timelines."""
    import rerun.blueprint as rrb  # heavy to import (docs/performance.md): imported only when a view is made

    unbounded = rrb.TimeRangeBoundary.infinite
    return [rrb.VisibleTimeRange(t, start=unbounded(), end=unbounded()) for t in (TIMELINE_SLOT, TIMELINE_TIME)]


def time_series_view(spec: ViewSpec) -> rrb.TimeSeriesView:
    """The Rerun view of one :class:`ViewSpec`, its x axis over every slot sent."""
    import rerun.blueprint as rrb  # heavy to import (docs/performance.md): imported only when a view is made

    unbounded = rrb.TimeRangeBoundary.infinite
    return rrb.TimeSeriesView(
        name=spec.name,
        origin="/",
        contents=list(spec.contents),
        plot_legend=rrb.Corner2D.LeftTop,
        # an explicit range: by default the axis follows the time cursor, showing only part of the window
        axis_x=rrb.TimeAxis(view_range=rrb.TimeRange(start=unbounded(), end=unbounded())),
        time_ranges=whole_window(),
    )


def config_view() -> rrb.TextDocumentView:
    """The configuration document, beside the plots."""
    import rerun.blueprint as rrb  # heavy to import (docs/performance.md): imported only when a view is made

    return rrb.TextDocumentView(name="Configuration", origin=ENTITY_CONFIG)


def default_blueprint(views: Sequence[ViewSpec] = VIEWS) -> rrb.Blueprint:
    """The default layout: the time-series views stacked on the left, the configuration on the right."""
    import rerun.blueprint as rrb  # heavy to import (docs/performance.md): imported only when a view is made

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(*[time_series_view(v) for v in views]),
            config_view(),
            column_shares=[3, 1],
        ),
        rrb.TimePanel(timeline=TIMELINE_SLOT),
        collapse_panels=True,
    )


def archetype(style: LineStyle | PointStyle) -> Any:
    """The static Rerun archetype of a series' styling: ``SeriesLines`` or ``SeriesPoints``."""
    import rerun as rr  # heavy to import (docs/performance.md): imported only when a view is made

    if isinstance(style, LineStyle):
        # MinMax: when the viewer itself aggregates (zoomed out), spikes stay drawn too.
        return rr.SeriesLines(
            colors=[style.color], names=[style.name], widths=[style.width], aggregation_policy="MinMax"
        )
    return rr.SeriesPoints(colors=[style.color], names=[style.name], markers=[style.marker], marker_sizes=[style.size])


# --------------------------------------------------------------------------- decimation
def bucket_slots(window_slots: int, max_points: int | None) -> int:
    """Slots per decimation bucket, so that a series of ``window_slots`` rows keeps at most ``max_points``.

    Each bucket keeps up to 2 rows (its minimum and its maximum). 1 means no decimation: a
    ``max_points`` of None or 0, or a window that already fits.
    """
    if max_points is None or max_points == 0 or window_slots <= max_points:
        return 1
    if max_points < 2:
        raise ConfigError(f"--max-points must be 0 (keep every slot) or at least 2, got {max_points}")
    return math.ceil(window_slots / (max_points // 2))


def envelope_indices(groups: IntArray, values: FloatArray) -> IntArray:
    """Row indices of the minimum and the maximum of each group, in increasing order.

    Parameters
    ----------
    groups : (n,) int64
        Non-decreasing group (bucket) number of each row.
    values : (n,) float64
        The series.

    Returns
    -------
    (m,) int64
        Sorted, distinct indices; m <= 2 × the number of groups. Ties keep the first minimum and
        the last maximum.
    """
    n = groups.shape[0]
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    order = np.lexsort((values, groups))  # by group, then by value; stable for ties
    starts = np.flatnonzero(np.concatenate(([True], groups[1:] != groups[:-1])))
    ends = np.concatenate((starts[1:], [n])) - 1
    return np.unique(np.concatenate((order[starts], order[ends]))).astype(np.int64)


class Envelope:
    """Streaming min/max decimation of one series into buckets of ``bucket`` slots from ``origin``.

    Rows are fed in slot order, block by block; a bucket is emitted once a later row shows it is
    complete (or at :meth:`finish`), so the result does not depend on where blocks are cut.
    """

    def __init__(self, *, origin: int, bucket: int) -> None:
        self.origin, self.bucket = origin, bucket
        self._slots = np.zeros(0, dtype=np.int64)
        self._values = np.zeros(0, dtype=np.float64)

    def add(self, slots: IntArray, values: FloatArray) -> tuple[IntArray, FloatArray]:
        """Rows to send now (those of the complete buckets)."""
        if self.bucket == 1:
            return slots, values
        if slots.size == 0:
            return slots, values
        s = np.concatenate((self._slots, slots))
        v = np.concatenate((self._values, values))
        groups = (s - self.origin) // self.bucket
        cut = int(np.searchsorted(groups, groups[-1], side="left"))  # the last bucket may go on
        self._slots, self._values = s[cut:], v[cut:]
        keep = envelope_indices(groups[:cut], v[:cut])
        return s[keep], v[keep]

    def finish(self) -> tuple[IntArray, FloatArray]:
        """The rows of the last, partial bucket."""
        s, v = self._slots, self._values
        self._slots, self._values = s[:0], v[:0]
        if self.bucket == 1 or s.size == 0:
            return s, v
        keep = envelope_indices((s - self.origin) // self.bucket, v)
        return s[keep], v[keep]


# --------------------------------------------------------------------------- the configuration document
def _matrix(m: Any) -> str:
    return "`" + str(m).replace(" ", "") + "`" if m is not None else "—"


def config_markdown(
    config: dict[str, Any] | None,
    *,
    source: str,
    window: tuple[int, int],
    bucket: int,
    ef_theory: float | None,
    ed_theory: float | None,
    why_no_theory: str | None,
    lq_theory: float | None = None,
    why_no_lq: str | None = None,
) -> str:
    """The ``/config`` document: the logged configuration, the theory, the window and the decimation."""
    cfg = config or {}
    lines = [f"# {source}", ""]
    if not cfg:
        lines += ["The log has no `aoi_trace.config` metadata.", ""]
    else:
        lines += ["| key | value |", "|---|---|"]
        for key in ("A", "B", "Sigma", "K", "Q", "R"):
            if key in cfg:
                lines.append(f"| {key} | {_matrix(cfg[key])} |")
        for key in ("channel", "policy", "objective", "max_wait", "seed", "slots", "slot_ns"):
            if key in cfg:
                lines.append(f"| {key} | `{cfg[key]}` |")
        tool = cfg.get("tool")
        if isinstance(tool, dict):
            lines.append(f"| tool | {tool.get('name', '?')} {tool.get('version', '')} |")
        lines.append("")
    lines.append("## Theory (Theorem 1)")
    if why_no_theory:
        lines.append(why_no_theory)
    else:
        ef = "infinite" if ef_theory is None else f"{ef_theory:.10g}"
        lines.append(f"- E[f(Δ)] = {ef} (the time-average squared error J)")
        if ed_theory is not None:
            lines.append(f"- E[Δ] = {ed_theory:.10g} slots")
    if lq_theory is not None or why_no_lq:
        lines += ["", "## The control cost"]
        if lq_theory is not None:
            lines.append(f"- E[xᵀQx + uᵀRu] = tr(PΣ) + E[f_W(Δ)] = {lq_theory:.10g}")
        if why_no_lq:
            lines.append(why_no_lq)
    lines += ["", *view_markdown(window, bucket)]
    return "\n".join(lines) + "\n"


def view_markdown(window: tuple[int, int], bucket: int) -> list[str]:
    """The lines of a configuration document's ``## This view``: the window's slots and the decimation."""
    lines = ["## This view", f"- slots {window[0]:,} to {window[1] - 1:,}"]
    if bucket > 1:
        lines.append(f"- decimated: each series keeps the minimum and maximum of every {bucket:,}-slot bucket")
    else:
        lines.append("- every slot (not decimated)")
    return lines


# --------------------------------------------------------------------------- the sink
def send_series(rec: rr.RecordingStream, path: str, slots: IntArray, values: FloatArray, *, slot_ns: int) -> int:
    """Send one series' rows in one ``send_columns`` call, on the timelines ``slot`` and ``time``; the rows sent."""
    import rerun as rr  # heavy to import (docs/performance.md): imported only when a view is made

    if slots.size == 0:
        return 0
    rec.send_columns(
        path,
        indexes=[
            rr.TimeColumn(TIMELINE_SLOT, sequence=slots),
            rr.TimeColumn(TIMELINE_TIME, duration=(slots * slot_ns).astype("timedelta64[ns]")),
        ],
        columns=rr.Scalars.columns(scalars=values),
    )
    return int(slots.size)


def _weights(config: dict[str, Any] | None) -> tuple[FloatArray, FloatArray] | None:
    """The LQR weights (Q, R) of a configuration, None unless both are there (the reader checked their shapes)."""
    if not config or "Q" not in config or "R" not in config:
        return None
    return np.atleast_2d(np.array(config["Q"], dtype=float)), np.atleast_2d(np.array(config["R"], dtype=float))


@dataclass
class SinkStats:
    """What a :class:`RerunSink` sent."""

    slots: int = 0  # slots of the window seen
    first_slot: int | None = None
    last_slot: int | None = None
    bucket: int = 1
    rows: dict[str, int] = field(default_factory=dict)  # entity -> rows sent

    @property
    def decimated(self) -> bool:
        return self.bucket > 1

    @property
    def points(self) -> int:
        return sum(self.rows.values())


def _slice_block(block: Block, start: int, end: int) -> Block | None:
    """The part of ``block`` with start <= slot < end (None if empty)."""
    first, stop = block.first_slot, block.end_slot
    if stop <= start or first >= end:
        return None
    if first >= start and stop <= end:
        return block
    return block.window(start, end)


class RerunSink:
    """Stream blocks into a Rerun recording, one ``send_columns`` per entity per block.

    Parameters
    ----------
    recording : rerun.RecordingStream
        Where to send (its sink — file, viewer, gRPC — is set by the caller).
    config : dict or None
        The log's ``aoi_trace.config`` (docs/log-format.md §Configuration): A and Σ give f(Δ), channel and policy the
        theory line, ``slot_ns`` the ``time`` timeline (1 ms when absent).
    d : int
        State dimension.
    window : (int, int)
        Slots ``start <= slot < end`` to send; rows outside are dropped. ``end`` also sizes the
        decimation buckets, so give the real end (the log's last slot + 1, or the slots to simulate).
    max_points : int or None
        At most this many rows per series (min/max envelope per bucket); None or 0 keeps every slot.
    source : str
        A name for the recording and the configuration document (the log's file name).
    ef_theory, ed_theory : float or None
        The exact E[f(Δ)] and E[Δ] of the configuration (the theory line), None where unknown.
    theory_note : str or None
        Why there is no theory line, shown in the configuration document.
    lq_theory : float or None
        The exact control cost tr(PΣ) + E[f_W(Δ)] (its theory line), None where unknown. The cost's
        running average is drawn when the configuration holds the LQR weights Q and R.
    lq_note : str or None
        Why there is no cost or no cost theory, shown in the configuration document.
    scope : Scope, optional
        Where the entities go (one loop of a network: ``/loop/<i>``, labelled); by default the
        single-loop names of the module docstring, and the recording is named ``source``.
    """

    def __init__(
        self,
        recording: rr.RecordingStream,
        *,
        config: dict[str, Any] | None,
        d: int,
        window: tuple[int, int],
        max_points: int | None = DEFAULT_MAX_POINTS,
        source: str = "aoi-trace",
        ef_theory: float | None = None,
        ed_theory: float | None = None,
        theory_note: str | None = None,
        lq_theory: float | None = None,
        lq_note: str | None = None,
        scope: Scope | None = None,
    ) -> None:
        scope = scope or Scope()
        start, end = window
        if end <= start:
            raise ConfigError(f"the slot window {start}:{end} is empty")
        self.rec, self.d, self.start, self.end, self.scope = recording, d, start, end, scope
        self.slot_ns = int((config or {}).get("slot_ns") or DEFAULT_SLOT_NS)
        if config and "A" in config and "Sigma" in config:
            A, Sigma = np.array(config["A"], dtype=float), np.array(config["Sigma"], dtype=float)
        else:  # as analyze does: f(Δ) = Δ
            A, Sigma = np.eye(d), np.eye(d) / d
        self.f = FTable(np.atleast_2d(A), np.atleast_2d(Sigma))
        self.ef_theory, self.ed_theory, why = ef_theory, ed_theory, theory_note
        self.lq_theory, self.lq_note = lq_theory, lq_note
        self.weights = _weights(config)  # (Q, R) when logged: the cost's running average
        self.stats = SinkStats(bucket=bucket_slots(end - start, max_points))
        self._sum_sq = 0.0
        self._sum_f = 0.0
        self._sum_cost = 0.0
        self._count = 0
        self._xs, self._xhats = state_entities(d)
        per_slot = [*self._xs, *self._xhats, ENTITY_AOI, ENTITY_SQ_ERROR, ENTITY_SQ_ERROR_AVG, ENTITY_F_AOI_AVG]
        if self.weights is not None:
            per_slot.append(ENTITY_COST_AVG)
        self._envelopes = {
            e: Envelope(origin=start, bucket=self.stats.bucket) for e in [*per_slot, ENTITY_SAMPLES, ENTITY_DEPARTURES]
        }
        lines = [ENTITY_THEORY] + ([ENTITY_COST_THEORY] if self.weights is not None else [])
        self.stats.rows = {scope.path(e): 0 for e in [*self._envelopes, *lines]}
        self._log_static(config, source, why)

    # ----------------------------------------------------------------- static part
    def _log_static(self, config: dict[str, Any] | None, source: str, why: str | None) -> None:
        import rerun as rr  # heavy to import (docs/performance.md): imported only when a view is made

        if not self.scope.prefix:  # a scoped sink is part of a recording its owner names
            self.rec.send_recording_name(source)
        for entity, style in styles(self.d, cost=self.weights is not None).items():
            self.rec.log(self.scope.path(entity), archetype(self.scope.style(entity, style)), static=True)
        doc = config_markdown(
            config,
            source=source,
            window=(self.start, self.end),
            bucket=self.stats.bucket,
            ef_theory=self.ef_theory,
            ed_theory=self.ed_theory,
            why_no_theory=why,
            lq_theory=self.lq_theory,
            why_no_lq=self.lq_note,
        )
        document = rr.TextDocument(doc, media_type=rr.MediaType.MARKDOWN)
        self.rec.log(self.scope.path(ENTITY_CONFIG), document, static=True)
        if self.ef_theory is not None:
            # a constant line over the whole window: its two end points
            ends = np.array([self.start, self.end - 1], dtype=np.int64)
            self._send(ENTITY_THEORY, ends, np.full(2, self.ef_theory))
        if self.lq_theory is not None and self.weights is not None:
            ends = np.array([self.start, self.end - 1], dtype=np.int64)
            self._send(ENTITY_COST_THEORY, ends, np.full(2, self.lq_theory))

    # ----------------------------------------------------------------- columns
    def _send(self, entity: str, slots: IntArray, values: FloatArray) -> None:
        path = self.scope.path(entity)
        self.stats.rows[path] += send_series(self.rec, path, slots, values, slot_ns=self.slot_ns)

    def _series(self, entity: str, slots: IntArray, values: FloatArray | IntArray) -> None:
        s, v = self._envelopes[entity].add(slots, np.ascontiguousarray(values, dtype=np.float64))
        self._send(entity, s, v)

    def add(self, block: Block) -> None:
        """Send the part of one block inside the window."""
        part = _slice_block(block, self.start, self.end)
        if part is None or len(part) == 0:
            return
        n, slots = len(part), part.slot
        if self.stats.first_slot is None:
            self.stats.first_slot = int(slots[0])
        self.stats.last_slot = int(slots[-1])
        self.stats.slots += n
        e = part.x - part.x_hat
        sq = np.einsum("ij,ij->i", e, e)
        fa = self.f(part.aoi)
        count = self._count + np.arange(1, n + 1)
        sq_sum, f_sum = self._sum_sq + np.cumsum(sq), self._sum_f + np.cumsum(fa)
        sq_avg, f_avg = sq_sum / count, f_sum / count
        self._sum_sq, self._sum_f, self._count = float(sq_sum[-1]), float(f_sum[-1]), int(count[-1])
        if self.weights is not None:
            Q, R = self.weights
            cost = np.einsum("ij,jk,ik->i", part.x, Q, part.x) + np.einsum("ij,jk,ik->i", part.u, R, part.u)
            cost_sum = self._sum_cost + np.cumsum(cost)
            self._sum_cost = float(cost_sum[-1])
            self._series(ENTITY_COST_AVG, slots, cost_sum / count)
        for i in range(self.d):
            self._series(self._xs[i], slots, part.x[:, i])
            self._series(self._xhats[i], slots, part.x_hat[:, i])
        self._series(ENTITY_AOI, slots, part.aoi)
        self._series(ENTITY_SQ_ERROR, slots, sq)
        self._series(ENTITY_SQ_ERROR_AVG, slots, sq_avg)
        self._series(ENTITY_F_AOI_AVG, slots, f_avg)
        self._series(ENTITY_SAMPLES, part.samples.slot, part.samples.wait)
        self._series(ENTITY_DEPARTURES, part.departures.slot, part.departures.transmission)

    def finish(self) -> SinkStats:
        """Send the last partial buckets; the recording stays open (the caller flushes it)."""
        for entity, env in self._envelopes.items():
            s, v = env.finish()
            self._send(entity, s, v)
        return self.stats



class RrdFile:
    """A recording saved to an ``.rrd`` file: Rerun's binary stream keeps the encoded bytes in memory,
    and :meth:`write` puts them into the file through the output rule (:class:`~aoi_trace.recorders.output.Output`)
    once the recording is complete.

    Rerun's own file sink (``RecordingStream.save``) reports no failed write to Python: on a full
    disk it hung. The stream is read once, at the end: each read of it is a stream of its own
    (a header and a footer), so pieces read along the way do not make one file.
    """

    def __init__(self, rec: rr.RecordingStream, path: Path, blueprint: rrb.Blueprint | None) -> None:
        self.path = path
        self._rec = rec
        import rerun  # imported here: rerun takes seconds to import, and only a view needs it

        self._stream = rerun.binary_stream(recording=rec)
        if blueprint is not None:  # what save(default_blueprint=...) stores: the default layout
            rec.send_blueprint(blueprint, make_active=False, make_default=True)

    def write(self) -> Path:
        """Encode what was logged, close the recording and write the file (``OUT.partial``, renamed)."""
        data = self._stream.read(flush=True, flush_timeout_sec=FLUSH_TIMEOUT) or b""
        self._rec.disconnect()
        with Output(self.path) as out:
            out.write(data)
        return self.path

__all__ = [
    "APPLICATION_ID",
    "AOI_COLOR",
    "DEFAULT_MAX_POINTS",
    "DEFAULT_SLOT_NS",
    "ENTITY_AOI",
    "ENTITY_CONFIG",
    "ENTITY_COST_AVG",
    "ENTITY_COST_THEORY",
    "ENTITY_DEPARTURES",
    "ENTITY_ESTIMATE",
    "ENTITY_F_AOI_AVG",
    "ENTITY_SAMPLES",
    "ENTITY_SQ_ERROR",
    "ENTITY_SQ_ERROR_AVG",
    "ENTITY_STATE",
    "ENTITY_THEORY",
    "TIMELINE_SLOT",
    "TIMELINE_TIME",
    "VIEWS",
    "Envelope",
    "LOOP_COLORED",
    "LineStyle",
    "PointStyle",
    "RerunSink",
    "RrdFile",
    "Scope",
    "SinkStats",
    "ViewSpec",
    "archetype",
    "bucket_slots",
    "config_markdown",
    "default_blueprint",
    "envelope_indices",
    "send_series",
    "state_entities",
    "styles",
    "view_markdown",
]
