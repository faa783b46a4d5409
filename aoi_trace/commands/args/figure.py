"""``aoi-trace figure KIND``: the flags of each kind and its run (:mod:`aoi_trace.commands.figure`)."""

from __future__ import annotations

import argparse

from aoi_trace.commands import progress
from aoi_trace.commands.args.common import EXIT_OK, Load, Subparsers, count, seed
from aoi_trace.errors import ConfigError

SLOTS = 200_000  # per simulated point of error-vs-p
SEED = 1
WAITS_A = 1.0  # the scalar A of waits --channel
NETWORK_SLOTS = 200_000  # schedules: slots of the simulated max-error
VS_N_SLOTS = 50_000  # schedules-vs-n: slots of each simulated point (max-error, index)
SCHEDULES_PERIOD = 6  # schedules: the longest period of the best cyclic schedule


def _output(p: argparse.ArgumentParser) -> None:
    p.add_argument("-o", "--output", required=True, metavar="FILE.png", help="the image to write (.png, .svg, .pdf)")


def add(sub: Subparsers) -> None:
    p = sub.add_parser(
        "figure",
        help="figures: waits (the paper's Fig. 2), error-vs-p (Fig. 3), sweep (any two columns of a sweep), "
        "schedules and schedules-vs-n (networks of loops)",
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
    _output(f)
    f.add_argument("--channel", metavar="SPEC", help="one channel instead of the geometric ones (any --channel SPEC)")
    f.add_argument("--A", type=float, metavar="A", help=f"the scalar A for --channel (default {WAITS_A:g})")
    f = figs.add_parser(
        "error-vs-p",
        help="J against p for several A and policies (Fig. 3)",
        description="J against p for A in {0.5, 0.7, 0.9, 1}, zero-wait, MEAS and the exact optimum: "
        "theory as lines, simulations as markers with 95 % intervals.",
    )
    _output(f)
    f.add_argument("--slots", type=count(0), default=SLOTS, help=f"slots per simulated point (default {SLOTS})")
    f.add_argument("--seed", type=seed, default=SEED, help=f"random seed (default {SEED})")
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
    _output(f)
    f = figs.add_parser(
        "schedules",
        help="a network's J_i per loop under round-robin, the best cyclic and random schedules and max-error",
        description="Each loop's exact J_i of a network (--loops FILE.toml), bars grouped by loop, under "
        "round-robin, the best cyclic schedule of period <= --period, the best randomized schedule, and max-error "
        "(simulated, with its 95 % interval); the weighted totals beside them. The file's schedule is not used.",
    )
    f.add_argument("--loops", required=True, metavar="FILE.toml", help="the network's [[loop]] tables")
    f.add_argument("--period", type=count(1), default=SCHEDULES_PERIOD,
                   help=f"the longest period best-cyclic searches (default {SCHEDULES_PERIOD})")  # fmt: skip
    f.add_argument("--slots", type=count(1), default=NETWORK_SLOTS,
                   help=f"slots of the simulated max-error (default {NETWORK_SLOTS})")  # fmt: skip
    f.add_argument("--seed", type=seed, default=SEED, help=f"random seed (default {SEED})")
    _output(f)
    f = figs.add_parser(
        "schedules-vs-n",
        help="every schedule's total against the number of loops, with the lower bound and the optimum",
        description="The weighted total of round-robin (= max-age), the best cyclic and randomized schedules, "
        "max-error and index (simulated), the optimum (N <= 3) and the lower bound, against N = 1, 2, 3, 4, 6, 8, "
        "for identical loops and for heterogeneous ones (two panels; tens of seconds).",
    )
    f.add_argument("--slots", type=count(1), default=VS_N_SLOTS,
                   help=f"slots of each simulated point (default {VS_N_SLOTS})")  # fmt: skip
    f.add_argument("--seed", type=seed, default=SEED, help=f"random seed (default {SEED})")
    _output(f)


def invoke(args: argparse.Namespace, load: Load) -> int:
    figure = load("figure")
    kind = args.figure
    if kind == "waits":
        if args.A is not None and args.channel is None:
            raise ConfigError(
                "figure waits --A applies only with --channel (the paper's Fig. 2 is for A = 1); give --channel SPEC"
            )
        A = WAITS_A if args.A is None else args.A
        res = figure.run(kind, output=args.output, channel=args.channel, A=A)
    elif kind == "error-vs-p":
        res = figure.run(kind, output=args.output, slots=args.slots, seed=args.seed, say=progress.say)
    elif kind == "schedules":
        res = figure.run(kind, output=args.output, slots=args.slots, seed=args.seed, loops=args.loops,
                         period=args.period)  # fmt: skip
    elif kind == "schedules-vs-n":
        res = figure.run(kind, output=args.output, slots=args.slots, seed=args.seed, say=progress.say)
    else:
        res = figure.run(
            kind, output=args.output, results=args.results, x=args.x, y=args.y, hue=args.hue,
            theory=not args.no_theory,
        )  # fmt: skip
    print(res.text())
    return EXIT_OK
