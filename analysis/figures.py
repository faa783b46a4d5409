"""Analyze → figures: the paper's Fig. 2 (the waits g(y)) and Fig. 3 (J against p), and a sweep's columns."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from aoi_trace.analysis.metrics import LogMetrics
from aoi_trace.config import RunConfig
from aoi_trace.errors import ConfigError
from aoi_trace.simulator import simulate
from aoi_trace.theory import ef_delta

POLICY_STYLE = {
    "zero-wait": {"color": "#1f77b4", "marker": "o", "label": "zero-wait"},
    "meas": {"color": "#d62728", "marker": "s", "label": "MEAS (Algorithm 1)"},
    "optimal": {"color": "#2ca02c", "marker": "^", "label": "exact optimum"},
}
FIGURE_SUFFIXES = (".png", ".svg", ".pdf")


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def check_figure_path(out: Path) -> None:
    if out.suffix.lower() not in FIGURE_SUFFIXES:
        raise ConfigError(f"the figure file must end in {', '.join(FIGURE_SUFFIXES)}, got {out.name!r}")
    if not out.parent.is_dir():
        raise ConfigError(f"the output directory {str(out.parent)!r} does not exist")


def figure_waits(out: Path, ps: Sequence[float] = (0.05, 0.1, 0.2, 0.4), y_max: int = 20) -> Path:
    """Fig. 2: the wait g(y) after a transmission of y slots, MEAS (solid) and the optimum (dashed), A = 1."""
    check_figure_path(out)
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    colors = plt.cm.viridis(np.linspace(0.0, 0.85, len(ps)))
    y = np.arange(1, y_max + 1)
    for p, color in zip(ps, colors, strict=True):
        for policy, style in (("meas", "-"), ("optimal", "--")):
            cfg = RunConfig.build({"A": 1.0, "channel": f"geometric:p={p}", "policy": policy})
            ax.step(y, cfg.policy(y), where="mid", linestyle=style, color=color, linewidth=1.8,
                    label=f"p = {p:g}, {'MEAS' if policy == 'meas' else 'optimal'}")  # fmt: skip
    ax.set_xlabel("transmission time of the previous packet y (slots)")
    ax.set_ylabel("wait before the next sample g(y) (slots)")
    ax.set_title("Wait g(y): MEAS (solid) and the exact optimum (dashed); A = 1, geometric(p)", fontsize=10)
    ax.yaxis.set_major_locator(plt.MaxNLocator(integer=True))
    ax.set_xticks(y[:: max(1, y_max // 10)])
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=2)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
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
    """Fig. 3: J against p for several A, theory as lines and simulations as markers with 95 % intervals."""
    check_figure_path(out)
    plt = _pyplot()
    fig, axes = plt.subplots(2, (len(As) + 1) // 2, figsize=(11, 8), squeeze=False)
    for ax, a in zip(axes.flat, As, strict=False):
        for policy, style in POLICY_STYLE.items():
            theory, sim_mean, sim_half = [], [], []
            for p in ps:
                cfg = RunConfig.build({"A": a, "channel": f"geometric:p={p}", "policy": policy})
                theory.append(ef_delta(cfg.terms, cfg.policy.waits))
                if progress:
                    progress(f"A = {a}, p = {p}, {policy}")
                m = LogMetrics(A=cfg.system.A, Sigma=cfg.system.Sigma)
                for block in simulate(cfg, slots=slots, seed=seed, record_noise=False):
                    m.add(block)
                sq = m.estimates()[0]
                sim_mean.append(sq.mean)
                sim_half.append((sq.ci95_high - sq.ci95_low) / 2)
            ax.plot(ps, theory, color=style["color"], linewidth=1.5, label=f"{style['label']} (theory)")
            ax.errorbar(ps, sim_mean, yerr=sim_half, fmt=style["marker"], color=style["color"], markersize=4,
                        capsize=2, linestyle="none", label=f"{style['label']} (simulated)")  # fmt: skip
        ax.set_title(f"A = {a:g}")
        ax.set_xlabel("success probability p of the geometric channel")
        ax.set_ylabel("time-average squared error J")
        ax.grid(alpha=0.3, which="both")
    for ax in list(axes.flat)[len(As) :]:
        ax.set_visible(False)
    axes.flat[0].legend(fontsize=7)
    fig.suptitle(f"J against p: theory (lines) and {slots:,}-slot simulations (markers, 95 % intervals)")
    fig.tight_layout()
    fig.savefig(out)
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
    Failed rows (with an error) are left out.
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
    low, high = f"{y}_ci95_low", f"{y}_ci95_high"
    has_ci = low in df.columns and high in df.columns
    th = THEORY_OF.get(y) if theory else None
    th = th if th in df.columns and df[th].notna().any() else None
    fig, ax = plt.subplots(figsize=(7, 4.5))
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
    ax.set_title(f"{_label(y)} against {x}" + (f", by {hue}" if hue else ""), fontsize=10)
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=150)
    plt.close(fig)
    return fig
