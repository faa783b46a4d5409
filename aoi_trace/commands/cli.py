"""``aoi-trace``: the registry's dispatch, the printing of errors and the exit codes.

:func:`main` parses the arguments (:func:`aoi_trace.commands.parser.build_parser`) and hands them
to the command's light module (:data:`aoi_trace.commands.parser.COMMANDS`), whose ``invoke`` calls
the command's typed ``run(...)`` and prints the frozen result it returns. A command's run module,
with its numerical libraries, is imported here and nowhere else, by name, when that command runs
(:func:`load`): ``aoi-trace --help`` and ``aoi-trace COMMAND --help`` import none. Every
:class:`~aoi_trace.errors.AoiTraceError` becomes one sentence on stderr and exit status 2.
"""

from __future__ import annotations

import gc
import importlib
import io
import os
import signal
import sys
import warnings
from collections.abc import Sequence
from types import ModuleType

from aoi_trace.commands import encoding
from aoi_trace.commands.args.common import EXIT_INTERRUPTED, EXIT_USAGE, warn
from aoi_trace.commands.blas import one_blas_thread
from aoi_trace.commands.memory import keep_freed_memory
from aoi_trace.commands.parser import COMMANDS, build_parser
from aoi_trace.errors import AoiTraceError

EXIT_PIPE = 128 + int(getattr(signal, "SIGPIPE", 13))  # 141, as a shell reports a tool that SIGPIPE killed


def load(name: str) -> ModuleType:
    """The run module ``aoi_trace.commands.<name>``: the one place a command's heavy module is imported.

    From then on the process keeps its Riccati solutions between runs
    (:mod:`aoi_trace.commands.solved_riccati`), so that a later run with the same default controller
    imports no scipy.
    """
    module = importlib.import_module(f"aoi_trace.commands.{name}")
    importlib.import_module("aoi_trace.commands.solved_riccati").install()
    return module


def _load_for_good(name: str) -> ModuleType:
    """:func:`load` in a process that runs this one command: what it imported lives until the process
    ends, so the garbage collector is told not to look at it again (``gc.freeze``; analyze of a
    4·10⁶-slot log, 0.1–0.3 s less CPU: its collections no longer walk every imported object)."""
    module = load(name)
    gc.freeze()
    return module


def _show_warning(message: Warning | str, category: type[Warning], *_args: object, **_kwargs: object) -> None:
    warn(str(message))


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
    one_blas_thread()
    args = build_parser().parse_args(argv)
    try:
        try:
            # argv None: the process is the command (the console script, python -m aoi_trace)
            code: int = COMMANDS[args.command].invoke(args, load if argv is not None else _load_for_good)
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


__all__ = ["build_parser", "load", "main"]

if __name__ == "__main__":
    sys.exit(main())
