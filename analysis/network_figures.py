"""Figures of networks (docs/many-loops.md §Schedules compared): each loop's J_i under several schedules, and
the total of every schedule against the number of loops, with the lower bound and the optimum.

The figures draw what the data functions return (:func:`schedules_data`, :func:`schedules_vs_n_data`), so
that a test can hold the plotted values to the theory. Exact values come from
:mod:`aoi_trace.network.theory` (round-robin, cyclic and randomized schedules; max-age is
round-robin), the searches of :mod:`aoi_trace.network.search`, the optimum of
:mod:`aoi_trace.network.optimal` (its bracket's midpoint, where the state space allows) and the bound of
:mod:`aoi_trace.network.bound`; ``max-error`` and ``index`` have no closed form here and are
simulated, each loop's time-average squared error with its 95 % batch-means interval
(:class:`aoi_trace.analysis.metrics.LogMetrics`; the total's interval is the sum of the loops'
half-widths, a conservative one).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from aoi_trace.analysis.figures import _pyplot, check_figure_path, save_figure
from aoi_trace.analysis.metrics import LogMetrics
from aoi_trace.errors import ConfigError
from aoi_trace.network.bound import lower_bound
from aoi_trace.network.model import Loop, Network, build_loop
from aoi_trace.network.optimal import optimal_schedule
from aoi_trace.network.search import best_cyclic, best_random, lyndon_count
from aoi_trace.network.simulator import simulate_network
from aoi_trace.network.theory import network_theory

SCHEDULES_PERIOD = 6  # the longest period best-cyclic searches in figure schedules
SLOTS = 200_000  # slots of each simulated schedule
SEED = 1
VS_N = (1, 2, 3, 4, 6, 8)  # the numbers of loops of figure schedules-vs-n
VS_N_SLOTS = 50_000
MAX_PERIODS = 2_000  # schedules-vs-n: best-cyclic's period is the longest <= 6 with at most this many candidates
OPTIMAL_LOOPS = 3  # schedules-vs-n: the optimum is solved up to this many loops (3 loops take seconds)
#: schedules-vs-n's loops: identical loops are the first kind; heterogeneous loops cycle through all four
LOOP_KINDS: tuple[dict[str, Any], ...] = (
    {"A": 0.95, "channel": "geometric:p=0.5"},
    {"A": 1.05, "channel": "uniform:low=1,high=3"},
    {"A": 0.8, "channel": "pmf:1=0.5,4=0.5", "weight": 2.0},
    {"A": 1.0, "channel": "poisson:mean=2"},
)
STYLE = {
    "round-robin": {"color": "#1f77b4", "marker": "o"},
    "best cyclic": {"color": "#2ca02c", "marker": "s"},
    "best random": {"color": "#ff7f0e", "marker": "^"},
    "max-error": {"color": "#d62728", "marker": "D"},
    "index": {"color": "#9467bd", "marker": "v"},
    "optimal": {"color": "#000000", "marker": "*"},
    "lower bound": {"color": "#7f7f7f", "marker": "_"},
}


@dataclass(frozen=True, kw_only=True)
class Value:
    """A loop's (or a total's) figure: exact (``half`` 0) or simulated with its 95 % half-width."""

    value: float
    half: float = 0.0
    simulated: bool = False


@dataclass(frozen=True, kw_only=True)
class SchedulesData:
    """Figure schedules: for each schedule (label → its spec), each loop's J_i and the weighted total."""

    names: tuple[str, ...]  # the loops' names, in order
    specs: dict[str, str]  # the schedule each label stands for (a search's as the schedule it found)
    loops: dict[str, tuple[Value, ...]]  # label → one Value per loop
    total: dict[str, Value]


def simulated(network: Network, *, slots: int, seed: int) -> tuple[tuple[Value, ...], Value]:
    """Each loop's time-average squared error with its 95 % interval under the network's schedule, and the
    weighted total (its half-width the weighted sum of the loops')."""
    metrics = [LogMetrics(A=lp.system.A, Sigma=lp.system.Sigma) for lp in network.loops]
    for block in simulate_network(network, slots=slots, seed=seed, record_noise=False):
        for m, b in zip(metrics, block.loops, strict=True):
            m.add(b)
    values = []
    for m in metrics:
        sq = m.estimates()[0]
        half = (sq.ci95_high - sq.ci95_low) / 2 if math.isfinite(sq.ci95_high) else math.nan
        values.append(Value(value=sq.mean, half=half, simulated=True))
    weights = [lp.weight for lp in network.loops]
    total = Value(
        value=math.fsum(w * v.value for w, v in zip(weights, values, strict=True) if w > 0.0),
        half=math.fsum(w * v.half for w, v in zip(weights, values, strict=True) if w > 0.0),
        simulated=True,
    )
    return tuple(values), total


def _exact(network: Network) -> tuple[tuple[Value, ...], Value]:
    th = network_theory(network)
    if th.ef_delta is None:
        raise ConfigError(f"the schedule {network.schedule.spec} has no exact theory: {th.reason}")
    return tuple(Value(value=lt.ef_delta) for lt in th.loops), Value(value=th.ef_delta)


def schedules_data(
    network: Network, *, period: int = SCHEDULES_PERIOD, slots: int = SLOTS, seed: int = SEED
) -> SchedulesData:
    """Each loop's J_i under round-robin, the best cyclic schedule of period <= ``period``, the best randomized
    one (exact) and max-error (simulated for ``slots`` slots from ``seed``)."""
    cyclic = best_cyclic(network, period).schedule
    rand = best_random(network).schedule
    specs = {"round-robin": "round-robin", "best cyclic": cyclic.spec, "best random": rand.spec,
             "max-error": "max-error"}  # fmt: skip
    loops: dict[str, tuple[Value, ...]] = {}
    total: dict[str, Value] = {}
    for label, spec in specs.items():
        net = network.with_schedule(spec)
        loops[label], total[label] = simulated(net, slots=slots, seed=seed) if label == "max-error" else _exact(net)
    return SchedulesData(names=tuple(lp.name for lp in network.loops), specs=specs, loops=loops, total=total)


def _short(spec: str) -> str:
    """A spec for a legend: a randomized schedule's probabilities to 4 digits."""
    if not spec.startswith("random:"):
        return spec
    pairs = (part.split("=") for part in spec.split(":", 1)[1].split(","))
    return "random:" + ",".join(f"{i}={float(p):.4g}" for i, p in pairs)


def _bars(ax: Any, groups: Sequence[str], series: Mapping[str, Sequence[Value]], specs: Mapping[str, str]) -> None:
    width = 0.8 / len(series)
    for k, (label, values) in enumerate(series.items()):
        x = [g + (k - (len(series) - 1) / 2) * width for g in range(len(groups))]
        heights = [v.value for v in values]
        yerr = [v.half for v in values] if any(v.simulated for v in values) else None
        suffix = " (simulated, 95 %)" if yerr else ""
        shown = _short(specs[label]) if specs[label] != label else ""
        ax.bar(x, heights, width=width, color=STYLE[label]["color"], yerr=yerr, capsize=3, gid=label,
               label=f"{label}{f': {shown}' if shown else ''}{suffix}")  # fmt: skip
    ax.set_xticks(range(len(groups)), groups)
    ax.grid(alpha=0.3, axis="y")


def figure_schedules(out: Path, network: Network, *, data: SchedulesData | None = None, **kw: Any) -> SchedulesData:
    """Each loop's J_i, bars grouped by loop (left), and the weighted totals (right), of :func:`schedules_data`."""
    check_figure_path(out)
    data = data or schedules_data(network, **kw)
    plt = _pyplot()
    ratios = [max(3, len(data.names)), 1.3]
    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 4.5), gridspec_kw={"width_ratios": ratios})
    names = [f"{i}: {name}" for i, name in enumerate(data.names, start=1)]
    _bars(left, names, data.loops, data.specs)
    left.set_ylabel("J_i = E[f_i(Δ_i)], the loop's time-average squared error")
    left.set_title("each loop's error under each schedule (exact; max-error simulated)", fontsize=10)
    _bars(right, ["Σ weight_i J_i"], {k: (v,) for k, v in data.total.items()}, data.specs)
    right.set_title("weighted total", fontsize=10)
    left.set_ylim(0.0, 1.3 * left.get_ylim()[1])  # room for the legend above the bars
    left.legend(fontsize=8, loc="upper left")
    fig.tight_layout()
    save_figure(fig, out, dpi=110)
    plt.close(fig)
    return data


# ------------------------------------------------------------------ schedules against N
def vs_n_loops(n: int, kind: str) -> list[Loop]:
    """N loops: ``identical`` (the first of :data:`LOOP_KINDS`) or ``heterogeneous`` (cycling through all)."""
    kinds = LOOP_KINDS[:1] if kind == "identical" else LOOP_KINDS
    return [build_loop({**kinds[i % len(kinds)], "name": f"loop {i + 1}"}, i + 1) for i in range(n)]


def search_period(n: int) -> int:
    """The longest period <= 6 whose best-cyclic search compares at most :data:`MAX_PERIODS` candidates."""
    return max(p for p in range(1, 7) if p == 1 or lyndon_count(n, p) <= MAX_PERIODS)


@dataclass(frozen=True, kw_only=True)
class VsNData:
    """Figure schedules-vs-n: for each kind of loops, each schedule's total at each N (None where not computed)."""

    ns: tuple[int, ...]
    totals: dict[str, dict[str, list[Value | None]]] = field(default_factory=dict)  # kind → label → per N


def schedules_vs_n_data(
    ns: Sequence[int] = VS_N,
    *,
    slots: int = VS_N_SLOTS,
    seed: int = SEED,
    optimal_loops: int = OPTIMAL_LOOPS,
    progress: Callable[[str], None] | None = None,
) -> VsNData:
    """The weighted total of round-robin (= max-age), the best cyclic schedule (period :func:`search_period`),
    the best randomized one, max-error and index (simulated), the optimum (up to ``optimal_loops`` loops,
    the midpoint of its bracket) and the lower bound, for N in ``ns``, identical and heterogeneous loops."""
    data = VsNData(ns=tuple(ns))
    for kind in ("identical", "heterogeneous"):
        rows: dict[str, list[Value | None]] = {label: [] for label in STYLE}
        for n in ns:
            if progress:
                progress(f"{kind} loops, N = {n}")
            net = Network.build(vs_n_loops(n, kind), "round-robin")
            rows["round-robin"].append(_exact(net)[1])
            rows["best cyclic"].append(Value(value=best_cyclic(net, search_period(n)).total))
            rows["best random"].append(Value(value=best_random(net).total))
            for label in ("max-error", "index"):
                rows[label].append(simulated(net.with_schedule(label), slots=slots, seed=seed)[1])
            opt = None
            if n <= optimal_loops:
                try:
                    res = optimal_schedule(net)
                    opt = Value(value=res.value, half=(res.upper - res.lower) / 2)
                except ConfigError:  # past the state limit
                    opt = None
            rows["optimal"].append(opt)
            rows["lower bound"].append(Value(value=lower_bound(net).value))
        data.totals[kind] = rows
    return data


def _cyclic_label(ns: Sequence[int]) -> str:
    """The best cyclic line's label: its longest period, and where :func:`search_period` shortens it."""
    short = [f"≤ {search_period(n)} at N = {n}" for n in ns if search_period(n) < 6]
    return "best cyclic (period ≤ 6" + "".join(f", {s}" for s in short) + ")"


def figure_schedules_vs_n(out: Path, *, data: VsNData | None = None, **kw: Any) -> VsNData:
    """The total of every schedule against N, identical loops (left) and heterogeneous loops (right)."""
    check_figure_path(out)
    data = data or schedules_vs_n_data(**kw)
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.6))
    for ax, (kind, rows) in zip(axes, data.totals.items(), strict=True):
        for label, values in rows.items():
            pts = [(n, v) for n, v in zip(data.ns, values, strict=True) if v is not None]
            if not pts:
                continue
            x = [n for n, _ in pts]
            y = [v.value for _, v in pts]
            style = STYLE[label]
            line = "--" if label == "lower bound" else "-"
            name = {"round-robin": "round-robin = max-age", "best cyclic": _cyclic_label(data.ns)}.get(label, label)
            if any(v.simulated for _, v in pts):
                ax.errorbar(x, y, yerr=[v.half for _, v in pts], color=style["color"], marker=style["marker"],
                            linestyle=line, capsize=3, markersize=5, gid=label,
                            label=f"{name} (simulated)")  # fmt: skip
            else:
                ax.plot(x, y, color=style["color"], marker=style["marker"], linestyle=line, markersize=6, gid=label,
                        label=name)  # fmt: skip
        ax.set_yscale("log")
        ax.set_xticks(list(data.ns))
        ax.set_xlabel("number of loops N")
        ax.set_ylabel("weighted total Σ weight_i J_i")
        ax.set_title(f"{kind} loops", fontsize=10)
        ax.grid(alpha=0.3, which="both")
    axes[0].legend(fontsize=8)
    fig.suptitle("Every schedule's total against N, with the lower bound and the optimum (N ≤ 3)", fontsize=11)
    fig.tight_layout()
    save_figure(fig, out, dpi=110)
    plt.close(fig)
    return data
