"""The ``aoi-trace`` command line: a thin layer over typed functions that return an exit code.

Every :class:`~aoi_trace.errors.AoiTraceError` becomes one sentence on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import tempfile
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from aoi_trace import __version__
from aoi_trace.analysis import figures
from aoi_trace.analysis.paper import TABLE1_SLOTS, format_table1, table1
from aoi_trace.analysis.report import CSV_COLUMNS, analyze_log, flat, format_row
from aoi_trace.commands import compare, info, progress, recover, replay, sweep, view
from aoi_trace.commands.record import log_config, record
from aoi_trace.commands.view import live_view, save_rrd
from aoi_trace.config import DEFAULT_MAX_WAIT, RunConfig, load_toml, seed_arg
from aoi_trace.errors import AoiTraceError, ConfigError
from aoi_trace.model import excited_spectral_radius, spectral_radius
from aoi_trace.recorders.log_delays import logged_transmissions
from aoi_trace.theory import e_delta, ef_delta

EXIT_OK, EXIT_USAGE = 0, 2

CHANNEL_HELP = (
    "transmission-time distribution, in slots >= 1: geometric:p=P | deterministic:y=Y | "
    "uniform:low=L,high=H | poisson:mean=M (1 + Poisson(M-1)) | negbin:r=R,p=P (shifted to 1) | "
    "pmf:1=0.2,3=0.8 | empirical:path=FILE[,slot_ns=NS] (their distribution) | trace:path=FILE[,slot_ns=NS] "
    "(the delays in order; FILE a delay file or an MCAP log) (default geometric:p=0.1)"
)
POLICY_HELP = (
    "sampling policy g(y): zero-wait | constant:g=G | threshold:beta=B (g = max(ceil(B-y), 0)) | "
    "meas (the paper's Algorithm 1) | optimal (exact optimum, Dinkelbach) (default zero-wait)"
)


def add_model_flags(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("model (the same keys work in --config FILE.toml)")
    g.add_argument("--config", metavar="FILE.toml", help="TOML file with any of the keys below; flags override it")
    g.add_argument("--A", metavar="MATRIX", help="system matrix A: a number or a JSON matrix (default 1)")
    g.add_argument("--B", metavar="MATRIX", help="input matrix B, d×q (default the d×d identity)")
    g.add_argument(
        "--sigma", metavar="MATRIX", help="noise covariance Σ: a variance s (Σ = s·I) or a JSON matrix (default 1)"
    )
    g.add_argument("--K", metavar="MATRIX", help="control gain K, q×d (0 for no control; default the LQR gain)")
    g.add_argument("--Q", metavar="MATRIX", help="LQR state weight, d×d (default identity)")
    g.add_argument("--R", metavar="MATRIX", help="LQR input weight, q×q (default identity)")
    g.add_argument("--channel", metavar="SPEC", help=CHANNEL_HELP)
    g.add_argument("--policy", metavar="SPEC", help=POLICY_HELP)
    g.add_argument("--max-wait", type=int, metavar="M", help=f"largest wait in slots (default {DEFAULT_MAX_WAIT})")


def run_config(args: argparse.Namespace) -> RunConfig:
    """The RunConfig from ``--config`` and the model flags (flags win)."""
    values: dict[str, Any] = load_toml(args.config) if args.config else {}
    for key in ("A", "B", "sigma", "K", "Q", "R", "channel", "policy", "max_wait"):
        flag = getattr(args, key)
        if flag is not None:
            values[key] = flag
    return RunConfig.build(values, log_delays=logged_transmissions)


def _number(x: float) -> float | None:
    return x if math.isfinite(x) else None


def theory_report(cfg: RunConfig) -> dict[str, Any]:
    """The exact values of a configuration, as ``aoi-trace theory --json`` prints them."""
    pmf = cfg.channel.pmf()
    ef = ef_delta(cfg.terms, cfg.policy.waits)
    return {
        "ef_delta": _number(ef),
        "e_delta": e_delta(pmf, cfg.policy.waits),
        "finite": bool(cfg.terms.finite),
        "mean_y": pmf.mean,
        "policy": cfg.policy.spec,
        "beta": cfg.policy.beta,
        "channel": cfg.channel.spec,
        "max_wait": cfg.max_wait,
        "rho": spectral_radius(cfg.system.A),
        "rho_excited": excited_spectral_radius(cfg.system.A, cfg.system.Sigma),
        "trace_sigma": float(np.trace(cfg.system.Sigma)),
        "waits": [list(pair) for pair in cfg.policy.table(pmf)],
    }


def _waits_lines(waits: list[list[int]], per_row: int = 10) -> list[str]:
    lines = []
    for i in range(0, len(waits), per_row):
        row = waits[i : i + per_row]
        lines.append("  y " + " ".join(f"{y:>4d}" for y, _ in row))
        lines.append("  g " + " ".join(f"{g:>4d}" for _, g in row))
    return lines


def cmd_theory(args: argparse.Namespace) -> int:
    cfg = run_config(args)
    rep = theory_report(cfg)
    if args.json:
        print(json.dumps(rep))
        return EXIT_OK
    beta = "" if rep["beta"] is None else f"   β = {rep['beta']:.6g}"
    ef = "infinite" if rep["ef_delta"] is None else f"{rep['ef_delta']:.10g}"
    print(f"system    d = {cfg.system.d}, q = {cfg.system.q}, ρ(A) = {rep['rho']:.6g}, tr Σ = {rep['trace_sigma']:.6g}")
    print(f"channel   {rep['channel']}   E[Y] = {rep['mean_y']:.10g}")
    print(f"policy    {rep['policy']}{beta}   max wait {rep['max_wait']}")
    print(f"E[f(Δ)]   {ef}   (the time-average squared estimation error J)")
    print(f"E[Δ]      {rep['e_delta']:.10g}")
    if not rep["finite"]:
        print(f"          J is infinite: E[ρ^(2Y)] diverges for ρ = {rep['rho_excited']:.6g} on this channel")
    print("waits g(y), y = 0 and the first points of the support:")
    print("\n".join(_waits_lines(rep["waits"][:30])))
    return EXIT_OK


def cmd_policy(args: argparse.Namespace) -> int:
    cfg = run_config(args)
    waits = [list(pair) for pair in cfg.policy.table(cfg.channel.pmf(), count=args.count)]
    if args.json:
        print(json.dumps({"policy": cfg.policy.spec, "beta": cfg.policy.beta, "waits": waits}))
        return EXIT_OK
    beta = "" if cfg.policy.beta is None else f"   β = {cfg.policy.beta:.6g}"
    print(f"policy {cfg.policy.spec} on {cfg.channel.spec}, max wait {cfg.max_wait}{beta}")
    print(f"{'y':>6}  {'g(y)':>6}")
    for y, g in waits:
        print(f"{y:>6d}  {g:>6d}")
    return EXIT_OK


def cmd_record(args: argparse.Namespace) -> int:
    if args.slots < 1:
        raise ConfigError(f"--slots must be >= 1, got {args.slots}")
    if args.slot_ns < 1:
        raise ConfigError(f"--slot-ns must be >= 1 (nanoseconds per slot), got {args.slot_ns}")
    cfg = run_config(args)
    show = progress.wanted(args.quiet)
    session = None
    if args.view:
        config = log_config(cfg, seed=args.seed, slots=args.slots, slot_ns=args.slot_ns)
        session = live_view(config, d=cfg.system.d, slots=args.slots)
        if session.url:
            print(f"open {session.url}", flush=True)
    try:
        res = record(
            cfg,
            out=Path(args.output),
            slots=args.slots,
            seed=args.seed,
            slot_ns=args.slot_ns,
            compression=args.compression,
            with_noise=not args.no_noise,
            force=args.force,
            progress=show,
            on_block=None if session is None else session.on_block,
        )
    except BaseException:
        if session is not None:
            session.close()
        raise
    rate = res.slots / res.seconds if res.seconds > 0 else float("inf")
    if args.json:
        print(
            json.dumps(
                {
                    "path": str(res.path),
                    "slots": res.slots,
                    "packets": res.packets,
                    "bytes": res.bytes,
                    "seconds": res.seconds,
                    "interrupted": res.interrupted,
                }
            )
        )
    elif not args.quiet:
        speed = f"{rate / 1e6:.2f} M" if rate >= 1e5 else f"{rate / 1e3:.1f} k"
        print(
            f"recorded {res.slots:,} slot{'s' * (res.slots != 1)}, {res.packets:,} packet{'s' * (res.packets != 1)} "
            f"to {res.path} ({res.bytes / 1e6:.1f} MB, {res.seconds:.2f} s, {speed} slots/s)"
        )
    if session is not None:
        session.finish()
        session.wait()  # a served viewer serves until Ctrl-C; the other targets return at once
    if res.interrupted:
        print(
            f"aoi-trace: {res.interrupted}: stopped after {res.slots:,} of {res.slots_requested:,} slots; "
            f"{res.path} is a complete log of those",
            file=sys.stderr,
        )
        return 130
    return EXIT_OK


def _say(message: str) -> None:
    """Progress lines on stderr, on a terminal only."""
    if sys.stderr.isatty():
        print(f"  {message}", file=sys.stderr)


def cmd_analyze(args: argparse.Namespace) -> int:
    rows, failed = [], False
    for path in args.files:
        try:
            with progress.byte_progress(Path(path).name, unit="slot") as bar:
                row = analyze_log(path, validate_crc=not args.no_crc, progress=bar)
        except AoiTraceError as exc:
            where = "" if str(path) in str(exc) else f"{path}: "  # the reader's sentences name the file
            print(f"aoi-trace: error: {where}{exc}", file=sys.stderr)
            failed = True
            continue
        for w in row["warnings"]:
            print(f"aoi-trace: warning: {path}: {w}", file=sys.stderr)
        rows.append(row)
    if not rows:
        pass
    elif args.json:
        print(json.dumps(rows[0] if len(args.files) == 1 else rows))
    elif args.csv:
        writer = csv.DictWriter(sys.stdout, fieldnames=CSV_COLUMNS, lineterminator="\n")
        writer.writeheader()
        for row in rows:
            writer.writerow(flat(row))
    else:
        print("\n\n".join(format_row(r) for r in rows))
    return EXIT_USAGE if failed else EXIT_OK


def recorded_error(
    tmp: Path, *, slots: int = TABLE1_SLOTS, seed: int = 1
) -> Callable[[RunConfig, str], dict[str, float | None]]:
    """Table 1's simulated cells: record each run to an MCAP log in ``tmp``, analyze the file, delete it."""

    def error_of(cfg: RunConfig, label: str) -> dict[str, float | None]:
        _say(f"{label}: recording {slots:,} slots")
        out = tmp / "cell.mcap"
        record(cfg, out=out, slots=slots, seed=seed, with_noise=False, force=True)
        try:
            estimate: dict[str, float | None] = analyze_log(out)["time_avg_sq_error"]
        finally:
            out.unlink()
        return estimate

    return error_of


def _table1(slots: int, seed: int) -> list[Any]:
    with tempfile.TemporaryDirectory(prefix="aoi-table1-") as tmp:
        return table1(recorded_error(Path(tmp), slots=slots, seed=seed))


def cmd_table(args: argparse.Namespace) -> int:
    if args.slots < 1000:
        raise ConfigError(f"--slots must be >= 1000, got {args.slots}")
    rows = _table1(args.slots, args.seed)
    if args.json:
        print(json.dumps([r.to_json() for r in rows]))
    else:
        print(format_table1(rows))
    return EXIT_OK


def cmd_figure(args: argparse.Namespace) -> int:
    out = Path(args.output)
    if args.figure == "waits":
        figures.figure_waits(out)
    else:
        figures.figure_error_vs_p(out, slots=args.slots, seed=args.seed, progress=_say)
    print(f"wrote {out}")
    return EXIT_OK


def cmd_demo(args: argparse.Namespace) -> int:
    runs = Path(args.runs)
    runs.mkdir(parents=True, exist_ok=True)
    print(f"The paper's case A = 1, Σ = 1, geometric:p=0.1, {args.slots:,} slots per policy, logs in {runs}/\n")
    for policy in ("zero-wait", "meas", "optimal"):
        cfg = RunConfig.build({"A": 1.0, "channel": "geometric:p=0.1", "policy": policy})
        out = runs / f"{policy}.mcap"
        record(cfg, out=out, slots=args.slots, seed=1, force=True)
        print(format_row(analyze_log(out)))
        rrd = save_rrd(out, out.with_suffix(".rrd"))
        print(f"  Rerun recording: {rrd} (open it with: rerun {rrd})\n")
    print(format_table1(_table1(args.table_slots, 1)) + "\n")
    for name, make in (("waits", figures.figure_waits), ("error-vs-p", figures.figure_error_vs_p)):
        path = runs / f"{name}.png"
        make(path)
        print(f"wrote {path}")
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    # imported here, not at the top: they import the recorders, which the theory commands do not need

    parser = argparse.ArgumentParser(
        prog="aoi-trace",
        description="Networked control over random-delay links: the exact theory of the Age of Information in a "
        "single-loop NCS (Champati et al.) and its exact optimal sampling policy; simulation recorded to MCAP; "
        "analysis of any log; Rerun views; replay under other policies; parameter sweeps on Dask.",
    )
    parser.add_argument("--version", action="version", version=f"aoi-trace {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser(
        "theory",
        help="exact E[f(Δ)] (= J) and E[Δ] of a policy, by Theorem 1",
        description="Exact E[f(Δ)] — the time-average squared estimation error J — and E[Δ] of a "
        "sampling policy, by the renewal formula of Theorem 1, with the finiteness test of DESIGN §3.",
    )
    add_model_flags(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_theory)

    p = sub.add_parser(
        "policy",
        help="the wait table g(y) of a policy (the paper's Fig. 2 as numbers)",
        description="The wait table g(y) of a sampling policy: the wait before the next sample "
        "after a packet whose transmission took y slots.",
    )
    add_model_flags(p)
    p.add_argument(
        "--count", type=int, default=50, help="number of rows: y = 0 and the first COUNT-1 support points (default 50)"
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_policy)

    p = sub.add_parser(
        "record",
        help="simulate the loop and record every slot to an MCAP log",
        description="Simulate the closed loop (plant, sampler, channel, estimator, controller) and record "
        "every slot to MCAP: /plant/state, /estimator/estimate, /sampler/sample, /channel/departure and "
        "/plant/noise, protobuf-encoded, with the configuration as the aoi_trace.config metadata. The file "
        "is written as FILE.partial and renamed when complete; Ctrl-C or SIGTERM stops early with a valid "
        "log of the slots done. The same seed and flags give a byte-identical file.",
    )
    add_model_flags(p)
    p.add_argument("-o", "--output", required=True, metavar="FILE.mcap", help="the log to write")
    p.add_argument("--slots", type=int, default=1_000_000, help="number of slots to simulate (default 1000000)")
    p.add_argument("--seed", type=seed_arg, default=0, help="random seed (default 0)")
    p.add_argument(
        "--slot-ns", type=int, default=1_000_000, help="slot length in ns: log_time = slot × NS (default 1 ms)"
    )
    p.add_argument(
        "--compression", choices=("zstd", "lz4", "none"), default="zstd", help="chunk compression (default zstd)"
    )
    p.add_argument("--no-noise", action="store_true", help="do not record /plant/noise")
    p.add_argument("--force", action="store_true", help="overwrite an existing output")
    p.add_argument("--quiet", action="store_true", help="no progress bar and no summary line")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.add_argument(
        "--view",
        action="store_true",
        help="stream the run live to Rerun: the native viewer where a display exists, else the web viewer on "
        "127.0.0.1 (the URL is printed; it serves until Ctrl-C after the run)",
    )
    p.set_defaults(func=cmd_record)

    p = sub.add_parser(
        "analyze",
        help="recompute the error, E[f(Δ)] and E[Δ] from MCAP logs, next to the theory",
        description="Recompute from each log (never from the simulator) the time-average squared estimation "
        "error, the empirical E[f(Δ)] with f from the logged A and Σ, the renewal estimate from the departures "
        "alone and E[Δ], with 95 % batch-means intervals; the exact theory of the logged configuration; and the "
        "checks: the logged AoI against the AoI recomputed from the departures, Theorem 1 (error average = "
        "E[f(Δ)]) and, for orthogonal A, the corollary. A truncated log is analyzed up to its last complete "
        "chunk, with a warning.",
    )
    p.add_argument("files", nargs="+", metavar="FILE.mcap", help="one or more logs; one row each")
    fmt = p.add_mutually_exclusive_group()
    fmt.add_argument("--json", action="store_true", help="one JSON object (a list for several files)")
    fmt.add_argument("--csv", action="store_true", help="CSV, a header and one row per file")
    p.add_argument("--no-crc", action="store_true", help="skip the chunk CRC checks")
    p.set_defaults(func=cmd_analyze)

    p = sub.add_parser(
        "table",
        help="the paper's Table 1 from theory and from recorded and analyzed runs",
        description="Table 1 of the paper (A = 1, Σ = 1, geometric(p)): zero-wait and MEAS from the exact theory "
        "and from simulated, recorded and analyzed runs (95 % intervals), the exact optimum, and the paper's "
        "printed numbers side by side.",
    )
    p.add_argument("--slots", type=int, default=2_000_000, help="slots per simulated run (default 2000000)")
    p.add_argument("--seed", type=seed_arg, default=1, help="random seed (default 1)")
    p.add_argument("--json", action="store_true", help="a JSON list of rows")
    p.set_defaults(func=cmd_table)

    p = sub.add_parser(
        "figure",
        help="figures: waits (the paper's Fig. 2), error-vs-p (Fig. 3), sweep (any two columns of a sweep)",
        description="Draw a figure; PNG, SVG or PDF by the output file's suffix.",
    )
    figs = p.add_subparsers(dest="figure", metavar="KIND", required=True)
    f = figs.add_parser(
        "waits",
        help="g(y) against y for several p, MEAS and the exact optimum (Fig. 2)",
        description="g(y) against y for p in {0.05, 0.1, 0.2, 0.4}, MEAS and the exact optimum, A = 1.",
    )
    f.add_argument("-o", "--output", required=True, metavar="FILE.png", help="the image to write (.png, .svg, .pdf)")
    f.set_defaults(func=cmd_figure)
    f = figs.add_parser(
        "error-vs-p",
        help="J against p for several A and policies (Fig. 3)",
        description="J against p for A in {0.5, 0.7, 0.9, 1}, zero-wait, MEAS and the exact optimum: "
        "theory as lines, simulations as markers with 95 % intervals.",
    )
    f.add_argument("-o", "--output", required=True, metavar="FILE.png", help="the image to write (.png, .svg, .pdf)")
    f.add_argument("--slots", type=int, default=200_000, help="slots per simulated point (default 200000)")
    f.add_argument("--seed", type=seed_arg, default=1, help="random seed (default 1)")
    f.set_defaults(func=cmd_figure)
    sweep.add_figure_parser(figs)

    p = sub.add_parser(
        "demo",
        help="the main job: the paper's case under three policies, Table 1 and the figures",
        description="Record the paper's case (A = 1, p = 0.1) under zero-wait, MEAS and the exact optimum into "
        "RUNS/, analyze the logs, print Table 1 from theory and simulation, and write both figures.",
    )
    p.add_argument("--runs", default="runs", help="output directory (default runs)")
    p.add_argument("--slots", type=int, default=1_000_000, help="slots per recorded policy (default 1000000)")
    p.add_argument("--table-slots", type=int, default=500_000, help="slots per Table 1 run (default 500000)")
    p.set_defaults(func=cmd_demo)

    for module in (view, replay, compare, sweep, info, recover):  # commands in modules of their own
        module.add_parser(sub)
    return parser


def _show_warning(message: Warning | str, category: type[Warning], *_args: object, **_kwargs: object) -> None:
    print(f"aoi-trace: warning: {message}", file=sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    warnings.showwarning = _show_warning  # one line per warning, like the errors
    parser = build_parser()
    args = parser.parse_args(argv)
    func: Callable[[argparse.Namespace], int] = args.func
    try:
        return func(args)
    except AoiTraceError as exc:
        print(f"aoi-trace: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("aoi-trace: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
