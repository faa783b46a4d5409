"""Analyze → figures: ``aoi-trace figure waits | error-vs-p | sweep | schedules | schedules-vs-n``, written to
PNG, SVG or PDF."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from aoi_trace.analysis import figures, network_figures
from aoi_trace.commands.args.figure import SCHEDULES_PERIOD, SEED, SLOTS, WAITS_A
from aoi_trace.commands.model_config import _read_toml
from aoi_trace.errors import ConfigError
from aoi_trace.network.model import Network, read_network

FigureKind = Literal["waits", "error-vs-p", "sweep", "schedules", "schedules-vs-n"]
EXTRA_HINT = "install the distributed extra: pip install 'aoi-trace[distributed]'"


def _quiet(_message: str) -> None:
    pass


@dataclass(frozen=True, kw_only=True)
class FigureResult:
    """The figure written."""

    kind: FigureKind
    path: Path

    def to_json(self) -> dict[str, Any]:
        return {"figure": self.kind, "path": str(self.path)}

    def text(self) -> str:
        return f"wrote {self.path}"


def read_parquet(path: Path) -> Any:
    """A sweep's results as a DataFrame (a missing or unreadable file is a ConfigError)."""
    try:
        import pandas as pd  # imported here: pandas and pyarrow take a second, and only the sweep figure reads Parquet
        import pyarrow  # noqa: F401
    except ImportError as exc:
        raise ConfigError(f"reading Parquet needs pyarrow: {EXTRA_HINT}") from exc
    try:
        return pd.read_parquet(path)
    except FileNotFoundError as exc:
        raise ConfigError(f"{path} does not exist") from exc
    except Exception as exc:  # pyarrow raises many types for a file that is not Parquet
        raise ConfigError(f"{path} is not a readable Parquet file: {exc}") from exc


def read_loops(path: str | Path) -> Network:
    """The network of a ``--loops`` file (its schedule is not used: the figure compares schedules)."""
    data = _read_toml(str(path), "--loops file")
    if "loop" not in data:
        raise ConfigError(f"the --loops file {str(path)!r} has no [[loop]] tables (a network needs one per loop)")
    objective = data.pop("objective", "error")
    if objective != "error":
        raise ConfigError(
            f"figure schedules draws each loop's estimation error J_i; the file's objective {objective!r} is not drawn"
        )
    return read_network(data)


def run(
    kind: FigureKind,
    *,
    output: str | Path,
    slots: int = SLOTS,
    seed: int = SEED,
    results: str | Path | None = None,
    x: str | None = None,
    y: str | None = None,
    hue: str | None = None,
    theory: bool = True,
    say: Callable[[str], None] = _quiet,
    channel: str | None = None,
    A: float = WAITS_A,
    loops: str | Path | None = None,
    period: int = SCHEDULES_PERIOD,
) -> FigureResult:
    """``aoi-trace figure KIND``: ``slots`` and ``seed`` for error-vs-p's simulated points; ``results``,
    ``x``, ``y``, ``hue`` and ``theory`` for a sweep's; ``say`` gets a line before each simulated point;
    ``channel`` and ``A`` for waits on one channel (its pair-law optimum beside the i.i.d. one); ``loops``
    (a network's file) and ``period`` for schedules, whose ``slots`` are max-error's."""
    out = Path(output)
    if kind == "waits":
        figures.figure_waits(out, channel=channel, A=A)
    elif kind == "error-vs-p":
        figures.figure_error_vs_p(out, slots=slots, seed=seed, progress=say)
    elif kind == "schedules":
        if loops is None:
            raise ConfigError("figure schedules needs --loops FILE.toml")
        figures.check_figure_path(out)
        network_figures.figure_schedules(out, read_loops(loops), period=period, slots=slots, seed=seed)
    elif kind == "schedules-vs-n":
        network_figures.figure_schedules_vs_n(out, slots=slots, seed=seed, progress=say)
    else:
        if results is None or x is None or y is None:
            raise ConfigError("figure sweep needs RESULTS.parquet, --x and --y")
        df = read_parquet(Path(results))
        figures.figure_sweep(df, out, x=x, y=y, hue=hue, theory=theory)
    return FigureResult(kind=kind, path=out)
