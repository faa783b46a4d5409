"""View/compare/replay/sweep and every other command: the ``aoi-trace`` argument parser (parsing only).

Each sub-command sets ``command`` (the name :mod:`aoi_trace.commands.cli` runs); ``figure`` also
sets ``figure``, the kind. A new command: its sub-parser here, a module with ``run(...)`` returning a
frozen dataclass with ``to_json()``, and one runner in :data:`aoi_trace.commands.cli.RUNNERS`.
"""

from __future__ import annotations

import argparse
import re
from collections.abc import Callable
from typing import Any, NoReturn, TypeAlias

from aoi_trace import __version__
from aoi_trace.commands.sweep import DEFAULT_TIMEOUT
from aoi_trace.config import DEFAULT_MAX_WAIT, RunConfig, load_toml, seed_arg
from aoi_trace.control import OBJECTIVES
from aoi_trace.errors import ConfigError
from aoi_trace.recorders.log_delays import run_config
from aoi_trace.recorders.mcaplog.chunks import ZSTD_LEVEL, parse_compression
from aoi_trace.recorders.viewer import DEFAULT_MAX_POINTS
from aoi_trace.recorders.viewer.processes import LOCALHOST

MODEL_KEYS = ("A", "B", "sigma", "K", "Q", "R", "channel", "policy", "max_wait", "objective")
Subparsers: TypeAlias = "argparse._SubParsersAction[Parser]"

CHANNEL_HELP = (
    "transmission-time distribution, in slots >= 1: geometric:p=P | deterministic:y=Y | "
    "uniform:low=L,high=H | poisson:mean=M (1 + Poisson(M-1)) | negbin:r=R,p=P (shifted to 1) | "
    "pmf:1=0.2,3=0.8 | empirical:path=FILE[,slot_ns=NS] (their distribution, i.i.d.) | trace:path=FILE[,slot_ns=NS] "
    "(the delays in order, the theory under their cyclic pair law; FILE a delay file or an MCAP log; both take "
    "start=I,end=J to keep delays I..J-1; a foreign MCAP log, a ROS 2 bag, with topic=T[,stamp=FIELD],slot_ns=NS: "
    "that topic's delays log time - stamp) | markov:path=FILE.toml (a hidden Markov chain: transition, states) | "
    "iid:SPEC (the i.i.d. channel of SPEC's marginal) (default geometric:p=0.1)"
)
POLICY_HELP = (
    "sampling policy g(y): zero-wait | constant:g=G | threshold:beta=B (g = max(ceil(B-y), 0), the ceiling) | "
    "meas (the paper's Algorithm 1, on the marginal law of one delay; g = floor(max(β-y, 0)), the floor, as the "
    "paper rounds; threshold:beta=β is MEAS with the ceiling) | optimal (exact optimum, Dinkelbach, under "
    "the pair law of consecutive delays) | table:0=G,Y=G,... (g of the largest listed y <= y; policy prints it) "
    "(default zero-wait)"
)
OBJECTIVE_HELP = (
    "what optimal minimizes and theory reports: error (the squared estimation error E[f(Δ)]) | control (the LQ "
    "cost E[x'Qx + u'Ru] = tr(PΣ) + E[f_W(Δ)], which needs the LQR weights Q, R, not --K) (default error)"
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
    g.add_argument("--objective", choices=OBJECTIVES, help=OBJECTIVE_HELP)


def model_config(args: argparse.Namespace) -> RunConfig:
    """The RunConfig from ``--config`` and the model flags (flags win); a ``trace:`` log's delays are read
    by :func:`aoi_trace.recorders.log_delays.run_config`."""
    values: dict[str, Any] = load_toml(args.config) if args.config else {}
    for key in MODEL_KEYS:
        flag = getattr(args, key)
        if flag is not None:
            values[key] = flag
    return run_config(values)


def _port(text: str) -> int:
    try:
        port = int(text)
    except ValueError:
        port = -1
    if not 0 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"a port number 0..65535 (0 picks a free one), got {text!r}")
    return port


def _compression(text: str) -> str:
    try:
        parse_compression(text)
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def _max_points(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        n = -1
    if n < 0 or n == 1:
        raise argparse.ArgumentTypeError(f"0 (keep every slot) or an integer >= 2, got {text!r}")
    return n


class Parser(argparse.ArgumentParser):
    """argparse whose errors are one sentence (no usage block), as every other error of aoi-trace;
    its sub-parsers are of this class too (``add_subparsers`` makes them with ``type(self)``)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"aoi-trace: error: {message}\n")


_COUNT = r"[0-9]+(_[0-9]+)*([eE]\+?[0-9]{1,2})?"  # 1000000, 1_000_000, 1e6


def count(minimum: int) -> Callable[[str], int]:
    """The type of a count flag (``--slots``, ``--count``, ...): an integer, with ``_`` between digits or a
    power of ten (1000000, 1_000_000, 1e6), at least ``minimum``; 1.5e3 and 2.5 are refused."""

    def parse(text: str) -> int:
        t = text.strip()
        if not re.fullmatch(_COUNT, t):
            if re.fullmatch(r"-[0-9_]+", t):
                raise argparse.ArgumentTypeError(f"must be >= {minimum}, got {text!r}")
            raise argparse.ArgumentTypeError(f"must be a whole number such as 1000000, 1_000_000 or 1e6, got {text!r}")
        digits, _, power = t.lower().partition("e")
        try:
            n: int = int(digits) * 10 ** int(power or "0")
        except ValueError:  # past Python's 4,300-digit limit
            raise argparse.ArgumentTypeError(
                f"must be a whole number of at most 4,300 digits, got {len(t):,} characters"
            ) from None
        if n < minimum:
            raise argparse.ArgumentTypeError(f"must be >= {minimum}, got {text!r}")
        return n

    parse.__name__ = "count"  # argparse names the type in some messages
    return parse


def build_parser() -> argparse.ArgumentParser:
    """The ``aoi-trace`` parser: every sub-command and its flags."""
    parser = Parser(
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
        "sampling policy, by the renewal formula of Theorem 1, with the finiteness test of "
        "docs/theory.md §Finiteness.",
    )
    add_model_flags(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(command="theory")

    p = sub.add_parser(
        "policy",
        help="the wait table g(y) of a policy (the paper's Fig. 2 as numbers)",
        description="The wait table g(y) of a sampling policy: the wait before the next sample "
        "after a packet whose transmission took y slots.",
    )
    add_model_flags(p)
    p.add_argument(
        "--count",
        type=count(1),
        default=50,
        help="number of rows: y = 0 and the first COUNT-1 support points (default 50)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(command="policy")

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
    p.add_argument("--slots", type=count(0), default=1_000_000, help="number of slots to simulate (default 1000000)")
    p.add_argument("--seed", type=seed_arg, default=0, help="random seed (default 0)")
    p.add_argument(
        "--slot-ns", type=int, default=1_000_000, help="slot length in ns: log_time = slot × NS (default 1 ms)"
    )
    p.add_argument(
        "--compression",
        type=_compression,
        default="zstd",
        metavar="{zstd,zstd:LEVEL,lz4,none}",
        help=f"chunk compression (default zstd, at level {ZSTD_LEVEL}; zstd:3 is zstandard's default level)",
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
    p.set_defaults(command="record")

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
    p.set_defaults(command="analyze")

    p = sub.add_parser(
        "table",
        help="the paper's Table 1 from theory and from recorded and analyzed runs",
        description="Table 1 of the paper (A = 1, Σ = 1, geometric(p)): zero-wait and MEAS from the exact theory "
        "and from simulated, recorded and analyzed runs (95 % intervals), the exact optimum, and the paper's "
        "printed numbers side by side.",
    )
    p.add_argument("--slots", type=count(0), default=2_000_000, help="slots per simulated run (default 2000000)")
    p.add_argument("--seed", type=seed_arg, default=1, help="random seed (default 1)")
    p.add_argument("--json", action="store_true", help="a JSON list of rows")
    p.set_defaults(command="table")

    p = sub.add_parser(
        "figure",
        help="figures: waits (the paper's Fig. 2), error-vs-p (Fig. 3), sweep (any two columns of a sweep)",
        description="Draw a figure; PNG, SVG or PDF by the output file's suffix.",
    )
    figs = p.add_subparsers(dest="figure", metavar="KIND", required=True)
    f = figs.add_parser(
        "waits",
        help="g(y) against y for several p, MEAS and the exact optimum (Fig. 2)",
        description="g(y) against y for p in {0.05, 0.1, 0.2, 0.4}, MEAS and the exact optimum, A = 1; with "
        "--channel, the exact optimum of that channel under its pair law (a trace, a Markov channel) next to the "
        "i.i.d. optimum of its marginal, each with its J.",
    )
    f.add_argument("-o", "--output", required=True, metavar="FILE.png", help="the image to write (.png, .svg, .pdf)")
    f.add_argument("--channel", metavar="SPEC", help="one channel instead of the geometric ones (any --channel SPEC)")
    f.add_argument("--A", type=float, default=1.0, metavar="A", help="the scalar A for --channel (default 1)")
    f.set_defaults(command="figure")
    f = figs.add_parser(
        "error-vs-p",
        help="J against p for several A and policies (Fig. 3)",
        description="J against p for A in {0.5, 0.7, 0.9, 1}, zero-wait, MEAS and the exact optimum: "
        "theory as lines, simulations as markers with 95 % intervals.",
    )
    f.add_argument("-o", "--output", required=True, metavar="FILE.png", help="the image to write (.png, .svg, .pdf)")
    f.add_argument("--slots", type=count(0), default=200_000, help="slots per simulated point (default 200000)")
    f.add_argument("--seed", type=seed_arg, default=1, help="random seed (default 1)")
    f.set_defaults(command="figure")
    f = figs.add_parser(
        "sweep",
        help="any two columns of a sweep's results, one series per --hue",
        description="Plot column Y against column X of an aoi-trace sweep's Parquet results, one series per "
        "value of --hue: each row a marker with its 95 % interval when the Y_ci95_low/_high columns exist, a "
        "line through the mean over seeds, and the exact theory dashed for the measured error, E[f(Δ)] and "
        "E[Δ] columns. Failed points are left out.",
    )
    f.add_argument("results", metavar="RESULTS.parquet", help="the output of aoi-trace sweep")
    f.add_argument("--x", required=True, metavar="COLUMN", help="the horizontal axis, e.g. p")
    f.add_argument("--y", required=True, metavar="COLUMN", help="the vertical axis, e.g. time_avg_sq_error")
    f.add_argument("--hue", metavar="COLUMN", help="one series per value of this column, e.g. policy")
    f.add_argument("--no-theory", action="store_true", help="do not draw the theory lines")
    f.add_argument("-o", "--output", required=True, metavar="FILE.png", help="the image to write (.png, .svg, .pdf)")
    f.set_defaults(command="figure")

    p = sub.add_parser(
        "demo",
        help="the main job: the paper's case under three policies, Table 1 and the figures",
        description="Record the paper's case (A = 1, p = 0.1) under zero-wait, MEAS and the exact optimum into "
        "RUNS/, analyze the logs, print Table 1 from theory and simulation, and write both figures.",
    )
    p.add_argument("--runs", default="runs", help="output directory (default runs)")
    p.add_argument("--slots", type=count(0), default=1_000_000, help="slots per recorded policy (default 1000000)")
    p.add_argument("--table-slots", type=count(0), default=500_000, help="slots per Table 1 run (default 500000)")
    p.set_defaults(command="demo")

    for add in (add_view, add_replay, add_compare, add_sweep, add_info, add_recover, add_age):
        add(sub)
    return parser


def add_view(sub: Subparsers) -> None:
    p = sub.add_parser(
        "view",
        help="inspect a log in Rerun: state vs estimate, the AoI saw-tooth, samples and departures",
        description="Stream a log into Rerun: the state x and the estimate x̂ per dimension, the AoI Δ with the "
        "samples (value G_k) and departures (value Y_k) as markers, ||x - x̂||² with the running averages of "
        "||e||² and f(Δ) and the theory E[f(Δ)] as a constant line, and the configuration, laid out by a default "
        "blueprint, on the timelines `slot` and `time` (slot × slot_ns). Without a target: the native viewer "
        "where a display exists, otherwise FILE.rrd next to the log.",
    )
    p.add_argument("file", metavar="FILE.mcap", help="the log to view")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--save", metavar="OUT.rrd", help="write a Rerun recording file (open it with `rerun OUT.rrd`)")
    where.add_argument("--spawn", action="store_true", help="open the native viewer (needs a display)")
    where.add_argument(
        "--serve",
        action="store_true",
        help="host the web viewer and a gRPC server (on 127.0.0.1 unless --bind), print the URL to open, and serve "
        "until Ctrl-C",
    )
    where.add_argument(
        "--connect", metavar="URL", help="stream to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy"
    )
    p.add_argument(
        "--slots", metavar="A:B", help="only slots A <= slot < B (A: or :B for one side); the averages start at A"
    )
    p.add_argument(
        "--max-points",
        type=_max_points,
        metavar="N",
        help=f"at most N rows per series: longer windows keep the min and max of each bucket of slots, so spikes "
        f"stay visible (default {DEFAULT_MAX_POINTS}; 0 keeps every slot)",
    )
    p.add_argument(
        "--bind",
        default=LOCALHOST,
        metavar="ADDR",
        help=f"with --serve: the address to listen on (default {LOCALHOST}, this machine only; 0.0.0.0 opens it to "
        "the network)",
    )
    p.add_argument("--grpc-port", type=_port, default=0, metavar="PORT", help="with --serve: gRPC port (default: free)")
    p.add_argument("--web-port", type=_port, default=0, metavar="PORT", help="with --serve: web port (default: free)")
    p.add_argument("--force", action="store_true", help="overwrite an existing .rrd")
    p.add_argument("--json", action="store_true", help="print what was sent as one JSON object")
    p.add_argument(
        "--age",
        action="store_true",
        help="any MCAP log (a ROS 2 bag): each stamped topic's AoI saw-tooth with its receptions as markers, on the "
        "log_time timeline, one view per topic, the figures of `aoi-trace age` beside it",
    )
    p.add_argument("--topic", action="append", metavar="T", help="with --age: a topic to show (repeat; default all)")
    p.add_argument("--stamp", metavar="FIELD", help="with --age: the stamp field (default header.stamp or stamp)")
    p.set_defaults(command="view")


def add_replay(sub: Subparsers) -> None:
    p = sub.add_parser(
        "replay",
        help="re-run a recorded log under another policy or gain, on the same noise and transmission times",
        description="Counterfactual replay: re-run the loop of a recorded log under another policy (or gain K) "
        "with the same plant noise slot by slot (/plant/noise, or recovered as w[n-1] = x[n] - A x[n-1] - "
        "B u[n-1] when the log has none) and the same transmission times packet by packet (/channel/departure), "
        "and record the result as a new log whose configuration names the source (replay_of: path and SHA-256). "
        "Under the log's own policy the replay reproduces the log bit for bit. A policy that samples more often "
        "than the log's needs transmission times past the recorded ones: they are drawn (seeded) from the "
        "logged channel, and the command says how many. Compare the two logs with `aoi-trace compare`.",
    )
    p.add_argument("file", metavar="FILE.mcap", help="the recorded log")
    p.add_argument("-o", "--output", required=True, metavar="OUT.mcap", help="the replayed log to write")
    p.add_argument("--policy", metavar="SPEC", help="the policy to replay under (default the log's own)")
    p.add_argument("--K", metavar="MATRIX", help="control gain, q×d, a number or a JSON matrix (default the log's)")
    p.add_argument("--max-wait", type=int, metavar="M", help="largest wait in slots (default the log's)")
    p.add_argument(
        "--objective", choices=OBJECTIVES, help="what --policy optimal minimizes: error | control (default the log's)"
    )
    p.add_argument(
        "--channel",
        metavar="SPEC",
        help="channel for the policy's pmf and for packets past the log (default the log's; "
        "trace:path=FILE.mcap is the empirical distribution of FILE's own transmission times)",
    )
    p.add_argument("--seed", type=seed_arg, help="seed of the draws past the log (default the log's seed)")
    p.add_argument("--force", action="store_true", help="overwrite an existing output")
    p.add_argument("--quiet", action="store_true", help="no progress bar and no summary line")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.set_defaults(command="replay")


def add_compare(sub: Subparsers) -> None:
    p = sub.add_parser(
        "compare",
        help="the difference of two logs' squared error and E[f(Δ)], paired when they share their draws",
        description="Compare two logs (second minus first): the time-average squared estimation error and "
        "E[f(Δ)], each with a 95 % interval, and which is better. When the logs share their noise (slot by slot) "
        "and transmission times (packet by packet) — a log and its `aoi-trace replay`, or two records with the "
        "same seed and channel — the differences are paired: the squared error slot by slot, E[f(Δ)] cycle by "
        "cycle (both runs' cycle k see the same Y_{k-1} and Y_k), with intervals from paired batch means (a "
        "delta-method interval for the ratio estimate of E[f(Δ)]); these are far narrower than the unpaired "
        "intervals, which are shown beside them. Otherwise the command says so and compares unpaired (Welch). "
        "'better' is decided on E[f(Δ)].",
    )
    p.add_argument("first", metavar="A.mcap", help="the first log")
    p.add_argument("second", metavar="B.mcap", help="the second log (differences are B - A)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--no-crc", action="store_true", help="skip the chunk CRC checks")
    p.set_defaults(command="compare")


def add_sweep(sub: Subparsers) -> None:
    p = sub.add_parser(
        "sweep",
        help="run a parameter grid on Dask: record and analyze every point, one Parquet row each",
        description="Run every (grid point, seed) of a TOML sweep description as one Dask task: simulate, "
        "record to MCAP, analyze the log (as aoi-trace analyze), and write one row per point to a Parquet "
        "file: the parameters, the analysis with 95 % intervals, the theory, and error (the message of a "
        "point that failed; a failure never stops the sweep). Rows are written as they complete; running "
        "the same command again runs only the points missing from the output (and those that failed). "
        "Without --scheduler (or DASK_SCHEDULER_ADDRESS) a local cluster of worker processes, one per core. "
        "On a cluster every worker needs aoi-trace installed, and --logs a directory every worker can write. "
        "A log not kept is written uncompressed to the worker's temporary directory (about 190 bytes per "
        "slot) and deleted after its analysis. "
        "Exit status 0, 1 if some point failed, 2 for bad input or an unreachable cluster, 130 if interrupted.",
        epilog='The description: slots = N; seeds = [..]; keep_logs = true|false|"DIR"; [base] fixed model '
        "keys; [grid] model keys with a list of values each (the keys of --config files: A, B, sigma, K, Q, R, "
        "channel, policy, max_wait).",
    )
    p.add_argument("sweep", metavar="SWEEP.toml", help="the sweep description")
    p.add_argument(
        "-o", "--output", required=True, metavar="RESULTS.parquet", help="the results (resumed if it exists)"
    )
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="a running Dask scheduler, e.g. tcp://HOST:8786 or tls://HOST:8786 (default $DASK_SCHEDULER_ADDRESS, "
        "else a local cluster). Whoever reaches a scheduler can run code on its workers: plain tcp:// only on a "
        "private network you trust, else tls:// with the --tls-* files",
    )
    tls = p.add_argument_group("TLS, for a tls:// scheduler (else Dask's configuration, distributed.comm.tls.*)")
    tls.add_argument("--tls-ca", metavar="CA.pem", help="the certificate authority of the cluster's certificates")
    tls.add_argument("--tls-cert", metavar="CERT.pem", help="this client's certificate, signed by that authority")
    tls.add_argument("--tls-key", metavar="KEY.pem", help="its private key (unless it is in --tls-cert's file)")
    p.add_argument(
        "--workers",
        type=count(0),
        metavar="N",
        help="local cluster: N worker processes (default one per core); with --scheduler: wait for N workers",
    )
    p.add_argument(
        "--logs", metavar="DIR", help="keep every run's MCAP log in DIR (overrides keep_logs; default: not kept)"
    )
    p.add_argument(
        "--timeout",
        type=float,
        default=DEFAULT_TIMEOUT,
        metavar="SECONDS",
        help=f"how long to try to reach the scheduler and its workers (default {DEFAULT_TIMEOUT:g})",
    )
    p.add_argument("--limit", type=count(0), metavar="N", help="run at most N of the missing points this time")
    p.add_argument("--force", action="store_true", help="discard the rows already in the output and run every point")
    p.add_argument("--dry-run", action="store_true", help="validate and list the points (done or to do); run nothing")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.set_defaults(command="sweep")


def add_info(sub: Subparsers) -> None:
    p = sub.add_parser(
        "info",
        help="what an MCAP log holds (slots, topics, chunks, configuration); --check validates it",
        description="Describe MCAP logs, in the spirit of `mcap info`: slots and duration, packets, topics with "
        "their message counts and encodings, compression and chunks, and the configuration the log was recorded "
        "with. With --check, validate each one like `mcap doctor`: the record structure, the CRCs of the chunks, "
        "of the data section and of the summary, the indexes and statistics against the data, the order of the "
        "messages on each channel, and the topic contract (one message per slot per per-slot topic, contiguous "
        "slots, log_time = slot x slot_ns, publish times, sequence numbers). Exit status 1 when a problem is "
        "found, 0 when every log is sound, 2 when a file is not an MCAP log at all.",
    )
    p.add_argument("files", nargs="+", metavar="FILE.mcap", help="one or more logs")
    p.add_argument("--json", action="store_true", help="one JSON object (a list for several files)")
    p.add_argument("--check", action="store_true", help="validate the log; list every problem, exit 1 if any")
    p.set_defaults(command="info")


def add_recover(sub: Subparsers) -> None:
    p = sub.add_parser(
        "recover",
        help="rewrite a truncated or damaged MCAP log into a valid one of its complete chunks",
        description="Rewrite a log that a crash or a cut left without its summary (a FILE.mcap.partial left by a "
        "killed record, a file cut in transit) or with a damaged chunk into a valid log: every chunk from the "
        "first on that is complete and passes its CRC check, up to the first one that does not, copied as it is "
        "with its message indexes (rebuilt where missing), and a fresh summary. The slots kept are a contiguous "
        "prefix of the run (what analyze needs); what follows the first damaged chunk is dropped and listed. The "
        "input is never modified; the output is written as OUTPUT.partial and renamed when it has been read back "
        "whole.",
    )
    p.add_argument("input", metavar="BROKEN.mcap", help="the damaged or truncated log (only read)")
    p.add_argument("-o", "--output", required=True, metavar="FIXED.mcap", help="the valid log to write")
    p.add_argument("--force", action="store_true", help="overwrite an existing output")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.set_defaults(command="recover")


def add_age(sub: Subparsers) -> None:
    p = sub.add_parser(
        "age",
        help="the delays, the AoI and E[f(Δ)] of any MCAP topic (ROS 2 bags included)",
        description="For each topic of a recording (several files are one split recording; a rosbag2 directory "
        "its .mcap files): the generation time g of each message from its stamp and the reception time r, its "
        "log_time; the delays r - g (count, mean, min, max, quantiles); the time-average AoI, the exact integral "
        "of Δ(t) = t - max{g : r <= t} over [r_first, r_last); the mean peak AoI (the age just before each "
        "reception that lowers it); the inter-reception times; and with a plant (--A, --sigma, --slot-ns) E[f(Δ)] "
        "of the slotted age, the squared estimation error an estimator of that plant would have if the topic "
        "carried its samples. The stamp: --stamp FIELD (a builtin_interfaces/Time, an integer of ns or a float of "
        "seconds, by path) or publish_time; by default header.stamp when the message has a std_msgs/Header, else "
        "a top-level Time field named stamp. Decoded by the log's own schemas: ROS 2 (cdr), ROS 1, protobuf, "
        "json. Use the delays as a channel with --channel trace:path=BAG,topic=T,slot_ns=NS.",
    )
    p.add_argument(
        "files", nargs="+", metavar="LOG.mcap", help="the MCAP files (or rosbag2 directories) of one recording"
    )
    p.add_argument("--topic", action="append", metavar="T", help="a topic to analyze (repeat for several; default all)")
    p.add_argument(
        "--stamp", metavar="FIELD", help="the stamp field, e.g. header.stamp, info.stamp, t_ns, or publish_time"
    )
    g = p.add_argument_group("plant, for E[f(Δ)]")
    g.add_argument("--A", metavar="MATRIX", help="system matrix A: a number or a JSON matrix")
    g.add_argument("--sigma", metavar="MATRIX", help="noise covariance Σ: a variance or a JSON matrix (default 1)")
    g.add_argument("--slot-ns", type=int, metavar="NS", help="slot length in ns that the age is counted in")
    fmt = p.add_mutually_exclusive_group()
    fmt.add_argument("--json", action="store_true", help="a JSON list, one object per topic")
    fmt.add_argument("--csv", action="store_true", help="CSV, a header and one row per topic")
    p.add_argument("--no-crc", action="store_true", help="skip the chunk CRC checks")
    p.set_defaults(command="age")
