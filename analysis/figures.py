"""Analyze → figures: the paper's Fig. 2 (the waits g(y)) and Fig. 3 (J against p), and a sweep's columns."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from aoi_trace.analysis.metrics import BatchMeans, LogMetrics, t_quantile_975
from aoi_trace.channels import Iid
from aoi_trace.config import RunConfig
from aoi_trace.errors import ConfigError
from aoi_trace.recorders.log_delays import run_config
from aoi_trace.recorders.output import Output, check_output
from aoi_trace.simulator import simulate
from aoi_trace.theory import ef_delta

POLICY_STYLE = {
    "zero-wait": {"color": "#1f77b4", "marker": "o", "label": "zero-wait"},
    "meas": {"color": "#d62728", "marker": "s", "label": "MEAS (Algorithm 1)"},
    "optimal": {"color": "#2ca02c", "marker": "^", "label": "exact optimum"},
}
FIGURE_SUFFIXES = (".png", ".svg", ".pdf")


def _pyplot() -> Any:
    # imported here: matplotlib is slow to import (docs/performance.md), and only the figures need it
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # after use("Agg"), so that no display is needed

    return plt


def check_figure_path(out: Path) -> None:
    """Refuse, before any work, a figure file of another format or one that cannot be written (one is replaced)."""
    if out.suffix.lower() not in FIGURE_SUFFIXES:
        raise ConfigError(f"the figure file must end in {', '.join(FIGURE_SUFFIXES)}, got {out.name!r}")
    check_output(out, force=True, example="figure.png")


def save_figure(fig: Any, out: Path, **options: Any) -> None:
    """Save ``fig`` in the format of ``out``'s suffix, through the output rule: ``OUT.partial``, renamed
    when complete, removed on an error (a full disk, a read-only directory) or an interrupt."""
    with Output(out) as file:
        fig.savefig(file.open(), format=out.suffix[1:].lower(), **options)


def figure_waits(
    out: Path,
    ps: Sequence[float] = (0.05, 0.1, 0.2, 0.4),
    y_max: int = 20,
    *,
    channel: str | None = None,
    A: float = 1.0,
) -> Path:
    """Fig. 2: the wait g(y) after a transmission of y slots, MEAS (solid) and the optimum (dashed), A = 1.

    With ``channel`` (any spec, typically a ``trace:`` or ``markov:`` channel with memory), the
    exact optimum under its pair law instead, next to the i.i.d. optimum of its marginal (the
    paper's model of the same delays), for the given A, each with its J on the channel
    (docs/theory.md §Delays with memory: the pair law).
    """
    check_figure_path(out)
    if channel is not None:
        return _figure_waits_of(out, channel, A=A, y_max=y_max)
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    colors = plt.cm.viridis(np.linspace(0.0, 0.85, len(ps)))
    y = np.arange(1, y_max + 1)
    for p, color in zip(ps, colors, strict=True):
        # the optimum sits 0.2 slot to the right of MEAS (equal tables stay visible side by side), and each
        # curve stops at its first zero wait, so that the zero tails do not hide a table that is all zeros
        for policy, style, shift, marker in (("meas", "-", 0.0, "o"), ("optimal", "--", 0.2, "D")):
            cfg = RunConfig.build({"A": 1.0, "channel": f"geometric:p={p}", "policy": policy})
            g = cfg.policy(y)
            upto = int(np.argmax(g == 0)) + 1 if np.any(g == 0) else y.size
            ax.step(y[:upto] + shift, g[:upto], where="mid", linestyle=style, color=color, linewidth=1.6,
                    marker=marker, markersize=4, markerfacecolor=color if policy == "meas" else "white",
                    label=f"p = {p:g}, {'MEAS' if policy == 'meas' else 'optimal'}")  # fmt: skip
    ax.set_xlabel("transmission time of the previous packet y (slots)")
    ax.set_ylabel("wait before the next sample g(y) (slots)")
    ax.set_title(
        "Wait g(y): MEAS (solid, ●) and the exact optimum (dashed, ◇, 0.2 to the right); A = 1, geometric(p)\n"
        "each curve drawn to its first zero wait; g(y) = 0 beyond",
        fontsize=9,
    )
    ax.yaxis.set_major_locator(plt.MaxNLocator(integer=True))
    ax.set_xticks(y[:: max(1, y_max // 10)])
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=2)
    fig.tight_layout()
    save_figure(fig, out)
    plt.close(fig)
    return out


def _figure_waits_of(out: Path, spec: str, *, A: float, y_max: int) -> Path:
    """``figure waits --channel``: the pair-law optimum of a channel and the i.i.d. optimum of its marginal."""
    pair = run_config({"A": A, "channel": spec, "policy": "optimal"})
    iid = RunConfig.build({"A": A, "channel": Iid(base=pair.channel), "policy": "optimal"})
    j_pair = ef_delta(pair.terms, pair.policy.waits)
    j_iid = ef_delta(pair.terms, iid.policy.waits)  # the i.i.d. optimum, on the channel as it is
    j_pred = ef_delta(iid.terms, iid.policy.waits)  # what the i.i.d. theory predicts for it
    law = pair.channel.pair_law()
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    y = np.arange(1, y_max + 1)
    seen = np.isin(y, law.marginal.support)  # the delays the channel gives; g elsewhere is the nearest one's
    for cfg, style, shift, color, label in (
        (pair, "-", 0.0, "#2ca02c", f"optimum under the pair law ({law.kind}): J = {j_pair:.5g}"),
        (iid, "--", 0.2, "#d62728", f"i.i.d. optimum of the marginal: J = {j_iid:.5g} (i.i.d. theory: {j_pred:.5g})"),
    ):
        g = cfg.policy(y)
        ax.step(y + shift, g, where="mid", linestyle=style, color=color, linewidth=1.6, label=label)
        ax.plot(y[seen] + shift, g[seen], "o", color=color, markersize=4)
    ax.plot([], [], "o", color="0.4", markersize=4, label="markers: delays the channel gives")
    shown = spec if len(spec) <= 70 else f"{spec[:67]}…"
    ax.set_xlabel("transmission time of the previous packet y (slots)")
    ax.set_ylabel("wait before the next sample g(y) (slots)")
    ax.set_title(f"Wait g(y) on {shown}, A = {A:g}\nthe i.i.d. optimum drawn 0.2 slot to the right", fontsize=9)
    ax.yaxis.set_major_locator(plt.MaxNLocator(integer=True))
    ax.set_xticks(y[:: max(1, y_max // 10)])
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, out)
    plt.close(fig)
    return out


#: Horizontal offsets of the three policies' markers, as a fraction of the p axis's span, so that
#: equal values stay visible side by side.
_MARKER_OFFSET = {"zero-wait": -0.012, "meas": 0.0, "optimal": 0.012}
_LOG_RANGE = 10.0  # a panel whose J spans more than this factor gets a log axis


@dataclass(frozen=True)
class ErrorVsPPoint:
    """One (A, p) of Fig. 3: each policy's theory and simulated J, and J relative to zero-wait."""

    theory: dict[str, float]
    mean: dict[str, float]
    half: dict[str, float]  # half-width of the 95 % batch-means interval
    ratio: dict[str, float]  # simulated J / simulated J of zero-wait on the same draws
    ratio_half: dict[str, float]  # its paired 95 % half-width


def error_vs_p_point(a: float, p: float, *, slots: int, seed: int) -> ErrorVsPPoint:
    """The three policies on the same seed, hence the same noise slot by slot and the same transmission
    times packet by packet (common random numbers), simulated in lockstep.

    The ratio to zero-wait R = m_j / m_0 gets a paired (delta-method) interval from the batch means of
    ``||e_j||² - R ||e_0||²``: much narrower than the unpaired intervals, as the runs' errors are correlated.
    """
    policies = list(POLICY_STYLE)
    cfgs = [RunConfig.build({"A": a, "channel": f"geometric:p={p}", "policy": name}) for name in policies]
    metrics = [LogMetrics(A=c.system.A, Sigma=c.system.Sigma) for c in cfgs]
    paired = BatchMeans(len(policies))
    runs = [simulate(c, slots=slots, seed=seed, record_noise=False) for c in cfgs]
    for blocks in zip(*runs, strict=True):
        columns = []
        for m, block in zip(metrics, blocks, strict=True):
            m.add(block)
            e = block.x - block.x_hat
            columns.append(np.einsum("ij,ij->i", e, e))
        paired.add(np.column_stack(columns))
    sums = np.asarray(paired.full).reshape(-1, len(policies)) / paired.batch  # batch means, (k, policies)
    k = sums.shape[0]
    means = paired.total / paired.n
    out = ErrorVsPPoint(theory={}, mean={}, half={}, ratio={}, ratio_half={})
    for j, (name, c, m) in enumerate(zip(policies, cfgs, metrics, strict=True)):
        sq = m.estimates()[0]
        out.theory[name] = ef_delta(c.terms, c.policy.waits)
        out.mean[name], out.half[name] = sq.mean, (sq.ci95_high - sq.ci95_low) / 2
        r = float(means[j] / means[0])
        out.ratio[name] = r
        spread = float(np.std(sums[:, j] - r * sums[:, 0], ddof=1)) if k >= 2 else math.nan
        out.ratio_half[name] = t_quantile_975(k - 1) * spread / math.sqrt(k) / float(means[0]) if k >= 2 else math.nan
    return out


def figure_error_vs_p(
    out: Path,
    *,
    As: Sequence[float] = (0.5, 0.7, 0.9, 1.0),
    ps: Sequence[float] = (0.05, 0.1, 0.2, 0.3, 0.4, 0.6, 0.8),
    slots: int = 200_000,
    seed: int = 1,
    progress: Callable[[str], None] | None = None,
) -> Path:
    """Fig. 3, as a comparison: J against p for each A (top row, the paper's panels) and J relative to
    zero-wait in % (bottom row); theory as lines, simulations as markers with 95 % intervals.

    The three policies run on common random numbers (one seed), so the bottom row's simulated ratios
    have paired intervals that resolve differences of a fraction of a per cent. Markers are offset
    sideways so that equal values do not hide one another; a panel whose J spans more than a factor
    of 10 (A = 1, where p = 0.05 dominates) has a log axis.
    """
    check_figure_path(out)
    plt = _pyplot()
    fig, axes = plt.subplots(2, len(As), figsize=(4.0 * len(As) + 1.0, 8.0), squeeze=False)
    span = max(ps) - min(ps)
    pv = np.asarray(ps, dtype=np.float64)
    for col, a in enumerate(As):
        top, rel = axes[0, col], axes[1, col]
        points = []
        for p in ps:
            if progress:
                progress(f"A = {a}, p = {p}: zero-wait, MEAS and the optimum on the same draws")
            points.append(error_vs_p_point(a, p, slots=slots, seed=seed))
        base = np.array([pt.theory["zero-wait"] for pt in points])
        gaps = []
        for policy, style in POLICY_STYLE.items():
            x = pv + _MARKER_OFFSET[policy] * span
            theory = np.array([pt.theory[policy] for pt in points])
            top.plot(ps, theory, color=style["color"], linewidth=1.3, label=f"{style['label']} (theory)")
            top.errorbar(x, [pt.mean[policy] for pt in points], yerr=[pt.half[policy] for pt in points],
                         fmt=style["marker"], color=style["color"], markersize=4, capsize=2, linestyle="none",
                         label=f"{style['label']} (simulated)")  # fmt: skip
            gap = 100.0 * (theory / base - 1.0)
            gaps.append(gap)
            rel.plot(ps, gap, color=style["color"], linewidth=1.3, label=f"{style['label']} (theory)")
            if policy != "zero-wait":  # zero-wait against itself is 0 exactly
                rel.errorbar(x, [100.0 * (pt.ratio[policy] - 1.0) for pt in points],
                             yerr=[100.0 * pt.ratio_half[policy] for pt in points], fmt=style["marker"],
                             color=style["color"], markersize=4, capsize=2, linestyle="none",
                             label=f"{style['label']} (simulated, paired)")  # fmt: skip
        values = [pt.theory[name] for pt in points for name in POLICY_STYLE]
        if max(values) > _LOG_RANGE * min(values):
            top.set_yscale("log")
            top.yaxis.set_major_locator(plt.LogLocator(subs=(1.0, 2.0, 5.0)))
            top.yaxis.set_major_formatter(plt.FuncFormatter(lambda v, _pos: f"{v:g}"))  # 2, 5, 10, not 2×10⁰
            top.yaxis.set_minor_formatter(plt.NullFormatter())
        top.set_title(f"A = {a:g}" + ("  (log axis)" if top.get_yscale() == "log" else ""))
        rel.set_title(f"A = {a:g}: J relative to zero-wait", fontsize=10)
        rel.axhline(0.0, color="0.5", linewidth=0.8)
        for ax in (top, rel):
            ax.set_xlabel("success probability p of the geometric channel")
            ax.grid(alpha=0.3, which="both")
        top.set_ylabel("time-average squared error J")
        rel.set_ylabel("J / J(zero-wait) − 1 (%)")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    more = axes[1, 0].get_legend_handles_labels()
    extra = [(h, lab) for h, lab in zip(*more, strict=True) if "paired" in lab]
    fig.legend(handles + [h for h, _ in extra], labels + [lab for _, lab in extra], loc="lower center", ncol=4,
               fontsize=8, frameon=False)  # fmt: skip
    fig.suptitle(
        f"J against p: theory (lines) and {slots:,}-slot simulations on common random numbers "
        "(markers offset sideways, 95 % intervals)"
    )
    fig.tight_layout(rect=(0.0, 0.07, 1.0, 1.0))
    save_figure(fig, out)
    plt.close(fig)
    return out


# ---------------------------------------------------------------------------- figure sweep

LABELS = {
    "p": "p (success probability per slot; E[Y] = 1/p)",
    "A": "A",
    "sigma": "Σ",
    "max_wait": "max wait M (slots)",
    "seed": "seed",
    "slots": "slots",
    "time_avg_sq_error": "time-average squared error J = (1/n) Σ ||x − x̂||²",
    "ef_delta_empirical": "E[f(Δ)], empirical",
    "e_delta_empirical": "E[Δ], empirical (slots)",
    "ef_delta_renewal": "E[f(Δ)], renewal estimate",
    "ef_delta_theory": "E[f(Δ)], theory",
    "e_delta_theory": "E[Δ], theory (slots)",
    "seconds": "task time (s)",
    "cpu_seconds": "task CPU time (s)",
}
THEORY_OF = {
    "time_avg_sq_error": "ef_delta_theory",
    "ef_delta_empirical": "ef_delta_theory",
    "e_delta_empirical": "e_delta_theory",
}


def _label(col: str) -> str:
    return LABELS.get(col, col)


def figure_sweep(df: Any, out: Path, *, x: str, y: str, hue: str | None = None, theory: bool = True) -> Any:
    """Plot column ``y`` against ``x``, one series per value of ``hue``; returns the Figure.

    Each row is a marker, with the 95 % interval of ``y`` as an error bar when the
    ``y_ci95_low``/``_high`` columns exist; a line joins the mean over rows (seeds) at each x.
    For a measured E[f(Δ)], E[Δ] or error column the matching theory is drawn dashed.
    Failed rows (with an error) are left out. The rows of a network sweep (a ``loop`` column
    with several values, docs/sweeps.md §Sweeping a network) are drawn one panel per loop, the
    weighted total (loop 0) last, unless ``x`` or ``hue`` is ``loop``.
    """
    check_figure_path(out)
    plt = _pyplot()
    hue = hue or None  # --hue "" is no hue
    for col in (x, y, *([hue] if hue else [])):
        if col not in df.columns:
            raise ConfigError(f"no column {col!r} in the results (columns: {', '.join(map(str, df.columns))})")
    if "error" in df.columns:
        df = df[df["error"].isna()]
    df = df[df[y].notna() & df[x].notna()]
    if df.empty:
        raise ConfigError(f"no row has both {x!r} and {y!r} (every point failed, or the columns are empty)")
    th = THEORY_OF.get(y) if theory else None
    th = th if th in df.columns and df[th].notna().any() else None
    loops: list[Any] = []
    if "loop" in df.columns and "loop" not in (x, hue) and df["loop"].nunique() > 1:
        loops = sorted(df["loop"].dropna().unique(), key=lambda n: (n == 0, n))  # the total (0) last
    if not loops:
        fig, ax = plt.subplots(figsize=(7, 4.5))
        _sweep_axes(ax, df, x=x, y=y, hue=hue, th=th, legend=True)
        ax.set_title(f"{_label(y)} against {x}" + (f", by {hue}" if hue else ""), fontsize=10)
    else:
        cols = min(2, len(loops))
        rows = math.ceil(len(loops) / cols)
        fig, grid = plt.subplots(rows, cols, figsize=(5.5 * cols, 3.6 * rows), sharex=True, squeeze=False)
        axes = list(grid.flat)
        for k, (number, ax) in enumerate(zip(loops, axes, strict=False)):
            part = df[df["loop"] == number]
            name = part["name"].dropna().iloc[0] if "name" in part.columns and part["name"].notna().any() else None
            title = "total (weighted)" if number == 0 else f"loop {number}"
            title += f" ({name})" if number != 0 and name and name != title else ""
            _sweep_axes(ax, part, x=x, y=y, hue=hue, th=th, legend=k == 0)
            ax.set_title(title, fontsize=10)
            ax.set_ylabel("")  # said once, beside the panels
            if k < len(loops) - cols:
                ax.set_xlabel("")  # said under the bottom panels
        for ax in axes[len(loops) :]:
            ax.set_visible(False)
        fig.suptitle(f"{_label(y)} against {x}" + (f", by {hue}" if hue else "") + ", per loop", fontsize=10)
        fig.supylabel(_label(y), fontsize=10)
    fig.tight_layout()
    save_figure(fig, out, dpi=150)
    plt.close(fig)
    return fig


def _sweep_axes(ax: Any, df: Any, *, x: str, y: str, hue: str | None, th: str | None, legend: bool) -> None:
    """One panel of :func:`figure_sweep`: a series per value of ``hue``, the theory ``th`` dashed."""
    plt = _pyplot()
    low, high = f"{y}_ci95_low", f"{y}_ci95_high"
    has_ci = low in df.columns and high in df.columns
    th = th if th is not None and df[th].notna().any() else None
    groups = [(None, df)] if hue is None else list(df.groupby(hue, sort=True, dropna=False))
    colors = plt.cm.tab10(np.arange(len(groups)) % 10)
    for (name, g), color in zip(groups, colors, strict=True):
        g = g.sort_values(x)
        label = None if hue is None else (f"{hue} = {name:g}" if isinstance(name, float) else f"{hue} = {name}")
        yv = g[y].to_numpy(dtype=float)
        yerr = None
        if has_ci:
            lo, hi = g[low].to_numpy(dtype=float), g[high].to_numpy(dtype=float)
            yerr = np.vstack((np.nan_to_num(yv - lo), np.nan_to_num(hi - yv)))
        ax.errorbar(g[x], yv, yerr=yerr, fmt="o", color=color, capsize=3, markersize=5, label=label)
        mean = g.groupby(x, sort=True)[y].mean()
        ax.plot(mean.index, mean.to_numpy(), "-", color=color, alpha=0.6, linewidth=1.2)
        if th is not None:
            t = g.groupby(x, sort=True)[th].first()
            ax.plot(t.index, t.to_numpy(), "--", color=color, linewidth=1.0)
    if th is not None:
        ax.plot([], [], "--", color="0.3", label=f"theory ({th})")
    if has_ci:
        ax.plot([], [], " ", label="bars: 95 % batch-means intervals")
    ax.set_xlabel(_label(x))
    ax.set_ylabel(_label(y))
    ax.grid(alpha=0.3)
    if legend and ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
