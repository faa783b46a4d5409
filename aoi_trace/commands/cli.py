"""View/compare/replay/sweep and every other command: ``aoi-trace``, which parses and prints.

:func:`main` parses the arguments (:mod:`aoi_trace.commands.parser`), calls the command's typed
``run(...)`` with keyword arguments, and prints the frozen result it returns: ``to_json()`` with
``--json``, its text otherwise, its warnings on stderr. Nothing else here decides anything, and
nothing elsewhere prints to stdout. Every :class:`~aoi_trace.errors.AoiTraceError` becomes one
sentence on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import signal
import sys
import warnings
from collections.abc import Callable, Sequence

from aoi_trace.commands import (
    age,
    analyze,
    compare,
    demo,
    encoding,
    figure,
    info,
    policy,
    progress,
    record,
    recover,
    replay,
    sweep,
    table,
    theory,
    view,
)
from aoi_trace.commands.memory import keep_freed_memory
from aoi_trace.commands.parser import build_parser, model_config
from aoi_trace.commands.signals import sigterm_as_interrupt
from aoi_trace.errors import AoiTraceError

EXIT_OK, EXIT_USAGE, EXIT_INTERRUPTED = 0, 2, 130
EXIT_PIPE = 128 + int(getattr(signal, "SIGPIPE", 13))  # 141, as a shell reports a tool that SIGPIPE killed
Runner = Callable[[argparse.Namespace], int]


def _warn(message: str) -> None:
    print(f"aoi-trace: warning: {message}", file=sys.stderr)


def _json(value: object) -> None:
    print(json.dumps(value), flush=True)


def run_theory(args: argparse.Namespace) -> int:
    res = theory.run(model_config(args))
    print(json.dumps(res.to_json()) if args.json else res.text())
    return EXIT_OK


def run_policy(args: argparse.Namespace) -> int:
    res = policy.run(model_config(args), count=args.count)
    print(json.dumps(res.to_json()) if args.json else res.text())
    return EXIT_OK


def run_record(args: argparse.Namespace) -> int:
    res = record.run(
        model_config(args),
        output=args.output,
        slots=args.slots,
        seed=args.seed,
        slot_ns=args.slot_ns,
        compression=args.compression,
        no_noise=args.no_noise,
        force=args.force,
        quiet=args.quiet,
        view=args.view,
        on_url=lambda url: print(f"open {url}", flush=True),
    )
    if args.json:
        _json(res.to_json())
    elif not args.quiet:
        print(res.text())
    record.serve(res)
    if res.interrupted:
        print(
            f"aoi-trace: {res.interrupted}: stopped after {res.slots:,} of {res.slots_requested:,} slots; "
            f"{res.path} is a complete log of those",
            file=sys.stderr,
        )
        return EXIT_INTERRUPTED
    return EXIT_OK


def run_analyze(args: argparse.Namespace) -> int:
    res = analyze.run(args.files, validate_crc=not args.no_crc)
    for message in res.errors:
        print(f"aoi-trace: error: {message}", file=sys.stderr)
    for row in res.rows:
        for w in row.warnings:
            _warn(f"{row.path}: {w}")
    if not res.rows:
        pass
    elif args.json:
        print(json.dumps(res.to_json()))
    elif args.csv:
        print(res.csv(), end="")
    else:
        print(res.text())
    return res.exit_code


def run_table(args: argparse.Namespace) -> int:
    res = table.run(slots=args.slots, seed=args.seed, say=progress.say)
    print(json.dumps(res.to_json()) if args.json else res.text())
    return EXIT_OK


def run_figure(args: argparse.Namespace) -> int:
    res = figure.run(
        args.figure,
        output=args.output,
        slots=getattr(args, "slots", 200_000),
        seed=getattr(args, "seed", 1),
        results=getattr(args, "results", None),
        x=getattr(args, "x", None),
        y=getattr(args, "y", None),
        hue=getattr(args, "hue", None),
        theory=not getattr(args, "no_theory", False),
        say=progress.say,
        channel=getattr(args, "channel", None),
        A=getattr(args, "A", 1.0),
    )
    print(res.text())
    return EXIT_OK


def run_demo(args: argparse.Namespace) -> int:
    demo.run(runs=args.runs, slots=args.slots, table_slots=args.table_slots, say=print)
    return EXIT_OK


def run_view_age(args: argparse.Namespace) -> int:
    with sigterm_as_interrupt():  # SIGTERM cleans up as Ctrl-C does: no .partial, no viewer left running
        res = age.view(
            args.file, topics=args.topic, stamp=args.stamp, save=args.save, spawn=args.spawn, serve=args.serve,
            connect=args.connect, max_points=args.max_points, bind=args.bind, grpc_port=args.grpc_port,
            web_port=args.web_port, force=args.force,
        )  # fmt: skip
        for w in res.warnings:
            _warn(w)
        if args.json:
            _json(res.to_json())
        else:
            print(res.text(), flush=True)  # a script waits for a served viewer's URL
        res.wait()
    return EXIT_OK


def run_view(args: argparse.Namespace) -> int:
    if args.age:
        return run_view_age(args)
    with sigterm_as_interrupt():  # SIGTERM cleans up as Ctrl-C does: no .partial, no viewer left running
        res = view.run(
            args.file,
            save=args.save,
            spawn=args.spawn,
            serve=args.serve,
            connect=args.connect,
            slots=args.slots,
            max_points=args.max_points,
            bind=args.bind,
            grpc_port=args.grpc_port,
            web_port=args.web_port,
            force=args.force,
            progress=progress.wanted(),
        )
        for w in res.warnings:
            _warn(f"{args.file}: {w}")
        if res.note:
            print(f"aoi-trace: note: {res.note}", file=sys.stderr)
        if args.json:
            _json(res.to_json())
        else:
            print(res.text(), flush=True)  # a script waits for a served viewer's URL
        view.serve_until_stopped(res)
    return EXIT_OK


def run_replay(args: argparse.Namespace) -> int:
    res = replay.run(
        args.file,
        output=args.output,
        policy=args.policy,
        K=args.K,
        max_wait=args.max_wait,
        channel=args.channel,
        seed=args.seed,
        force=args.force,
        progress=progress.wanted(args.quiet),
        objective=args.objective,
    )
    for note in res.warnings:
        _warn(note)
    if args.json:
        print(json.dumps(res.to_json()))
    elif not args.quiet:
        print(res.text())
    if res.interrupted:
        print(
            f"aoi-trace: {res.interrupted}: stopped after {res.slots:,} slots; {res.path} holds those", file=sys.stderr
        )
        return EXIT_INTERRUPTED
    return EXIT_OK


def run_compare(args: argparse.Namespace) -> int:
    res = compare.run(args.first, args.second, validate_crc=not args.no_crc)
    for w in res.warnings:
        _warn(w)
    print(json.dumps(res.to_json()) if args.json else res.text())
    return EXIT_OK


def run_sweep(args: argparse.Namespace) -> int:
    options = {"output": args.output, "workers": args.workers, "limit": args.limit, "timeout": args.timeout}
    tls = sweep.TlsFiles.of(args.tls_ca, args.tls_cert, args.tls_key)
    if args.dry_run:
        print(sweep.plan(args.sweep, **options, force=args.force).text())
        return EXIT_OK
    try:
        res = sweep.run(
            args.sweep,
            **options,
            scheduler=args.scheduler,
            tls=tls,
            logs=args.logs,
            force=args.force,
            progress=progress.wanted() and not args.json,
        )
    except KeyboardInterrupt:  # while the cluster was starting or shutting down
        print(f"aoi-trace: interrupted; the rows finished are in {args.output}", file=sys.stderr)
        return EXIT_INTERRUPTED
    print(json.dumps(res.to_json()) if args.json else res.text())
    if res.interrupted:
        print(
            f"aoi-trace: interrupted: {res.ran} point(s) written to {res.output}, {res.remaining} left; "
            "run the same command again to finish them",
            file=sys.stderr,
        )
        return EXIT_INTERRUPTED
    if res.failed:
        print(f"aoi-trace: {res.failed} point(s) failed; their rows in {res.output} give the error", file=sys.stderr)
        return 1
    return EXIT_OK


def run_info(args: argparse.Namespace) -> int:
    res = info.run(args.files, check=args.check)
    print(json.dumps(res.to_json()) if args.json else res.text())
    return res.exit_code


def run_recover(args: argparse.Namespace) -> int:
    res = recover.run(args.input, output=args.output, force=args.force)
    print(json.dumps(res.to_json()) if args.json else res.text())
    return EXIT_OK


def run_age(args: argparse.Namespace) -> int:
    res = age.run(
        args.files, topics=args.topic, stamp=args.stamp, A=args.A, sigma=args.sigma, slot_ns=args.slot_ns,
        validate_crc=not args.no_crc,
    )  # fmt: skip
    for w in res.warnings:
        _warn(w)
    if args.json:
        _json(res.to_json())
    elif args.csv:
        print(res.csv(), end="")
    else:
        print(res.text())
    return EXIT_OK


RUNNERS: dict[str, Runner] = {
    "theory": run_theory,
    "policy": run_policy,
    "record": run_record,
    "analyze": run_analyze,
    "table": run_table,
    "figure": run_figure,
    "demo": run_demo,
    "view": run_view,
    "replay": run_replay,
    "compare": run_compare,
    "sweep": run_sweep,
    "info": run_info,
    "recover": run_recover,
    "age": run_age,
}


def _show_warning(message: Warning | str, category: type[Warning], *_args: object, **_kwargs: object) -> None:
    _warn(str(message))


def _stdout_closed() -> int:
    """stdout's reader went away (``aoi-trace … | head -1``): end quietly, with the status of a tool that
    SIGPIPE killed, as other command-line tools do; stdout now goes to /dev/null, so that the
    interpreter's last flush at exit finds no broken pipe either."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError, io.UnsupportedOperation):  # a stdout without a file descriptor (tests)
        pass
    return EXIT_PIPE


def main(argv: Sequence[str] | None = None) -> int:
    encoding.ascii_names_where_needed()  # Δ, Σ, ρ as Delta, Sigma, rho where stdout or stderr cannot encode them
    warnings.showwarning = _show_warning  # one line per warning, like the errors
    keep_freed_memory()
    args = build_parser().parse_args(argv)
    try:
        try:
            code = RUNNERS[args.command](args)
            sys.stdout.flush()  # a closed pipe shows here, not in the flush at exit
            return code
        except AoiTraceError as exc:
            print(f"aoi-trace: error: {exc}", file=sys.stderr)
            return EXIT_USAGE
        except KeyboardInterrupt:
            print("aoi-trace: interrupted", file=sys.stderr)
            return EXIT_INTERRUPTED
    except BrokenPipeError:
        return _stdout_closed()


__all__ = ["RUNNERS", "build_parser", "main"]

if __name__ == "__main__":
    sys.exit(main())
