"""The flags several commands share, their types, and the printing every command does.

Model flags (``--config``, ``--A`` ... ``--objective``), the output format (``--json``, with
``--csv`` exclusive where a command has CSV), ``--force``, ``--quiet``, ``--no-crc``, and the
count, port and seed types: each declared once, here. Nothing here imports a numerical library.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Callable
from types import ModuleType
from typing import Any, NoReturn, TypeAlias

from aoi_trace.defaults import DEFAULT_MAX_WAIT, DEFAULT_ROS_DISTRO, DEFAULTS, OBJECTIVES, ROS_DISTROS

EXIT_OK, EXIT_USAGE, EXIT_INTERRUPTED = 0, 2, 130  # success; bad input or a refused request; Ctrl-C or SIGTERM
#: The model flags' keys: every key of a ``--config`` file, in the order of :data:`aoi_trace.defaults.DEFAULTS`.
MODEL_KEYS: tuple[str, ...] = tuple(DEFAULTS)
#: The registry's import of a run module by name (``load("record")`` is :mod:`aoi_trace.commands.record`).
Load: TypeAlias = Callable[[str], ModuleType]


class Parser(argparse.ArgumentParser):
    """argparse whose errors are one sentence (no usage block), as every other error of aoi-trace;
    its sub-parsers are of this class too (``add_subparsers`` makes them with ``type(self)``)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"aoi-trace: error: {message}\n")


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
    "| error-threshold:delta=D (a sample as soon as ||x - x̂||² > D, at the latest --max-wait slots after a "
    "delivery; state-aware, no closed form) (default zero-wait)"
)
OBJECTIVE_HELP = (
    "what optimal minimizes and theory reports: error (the squared estimation error E[f(Δ)]) | control (the LQ "
    "cost E[x'Qx + u'Ru] = tr(PΣ) + E[f_W(Δ)], which needs the LQR weights Q, R, not --K) (default error)"
)


def add_model_flags(p: argparse.ArgumentParser) -> None:
    """``--config`` and one flag per model key (:data:`MODEL_KEYS`); none has a default here (the file's or
    :data:`aoi_trace.defaults.DEFAULTS` apply)."""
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


SCHEDULE_HELP = (
    "a network's schedule, which loop the channel serves each time it frees (overrides the file's schedule): "
    "round-robin | cyclic:2,1,3,1 (one period of loop numbers) | random:1=0.5,2=0.3,3=0.2 (loop = probability) | "
    "max-age | max-error | max-error-state (the largest actual error weight·||x - x̂||²) | best-cyclic:period=P "
    "(the best cyclic schedule of period <= P) | best-random (the best probabilities) | optimal[:idle=false] (the "
    "optimal age-based schedule, an SMDP on a bracketed age grid) | index[:idle=false] (the largest Whittle-type "
    "index) (default the file's, else round-robin)"
)


def add_network_flags(p: argparse.ArgumentParser) -> None:
    """``--loops FILE.toml`` (a network's ``[[loop]]`` tables, beside the other flags) and ``--schedule SPEC``."""
    g = p.add_argument_group("network (many loops on one channel: docs/many-loops.md)")
    g.add_argument(
        "--loops",
        metavar="FILE.toml",
        help="TOML file of [[loop]] tables (each with A, and B, sigma, K or Q/R, channel, name, weight) and a "
        "schedule; a --config file with [[loop]] tables is read the same way",
    )
    g.add_argument("--schedule", metavar="SPEC", help=SCHEDULE_HELP)


def add_output_format(p: argparse.ArgumentParser, json_help: str, csv_help: str | None = None) -> None:
    """``--json`` (one JSON object on stdout); with ``csv_help``, also ``--csv``, and the two exclusive."""
    if csv_help is None:
        p.add_argument("--json", action="store_true", help=json_help)
        return
    fmt = p.add_mutually_exclusive_group()
    fmt.add_argument("--json", action="store_true", help=json_help)
    fmt.add_argument("--csv", action="store_true", help=csv_help)


def add_force(p: argparse.ArgumentParser, help: str = "overwrite an existing output") -> None:
    p.add_argument("--force", action="store_true", help=help)


def add_quiet(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quiet", action="store_true", help="no progress bar and no summary line")


def add_no_crc(p: argparse.ArgumentParser, help: str = "skip the chunk CRC checks") -> None:
    p.add_argument("--no-crc", action="store_true", help=help)


def add_bag_types(p: argparse.ArgumentParser, prefix: str = "") -> None:
    """``--ros-distro`` and ``--msg-dir``: the message types of a rosbag2 .db3 bag that does not define them."""
    p.add_argument(
        "--ros-distro",
        choices=ROS_DISTROS,
        default=DEFAULT_ROS_DISTRO,
        metavar="NAME",
        help=f"{prefix}a rosbag2 .db3 bag without message definitions (before Iron): the ROS 2 distribution whose "
        f"standard types it holds, one of {', '.join(ROS_DISTROS)} (default {DEFAULT_ROS_DISTRO})",
    )
    p.add_argument(
        "--msg-dir",
        metavar="DIR",
        help=f"{prefix}the .msg files of custom types a .db3 bag does not define (DIR/<package>/msg/<Type>.msg)",
    )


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


def seed(text: str) -> int:
    """The ``--seed`` flags' type: an integer >= 0 (numpy's SeedSequence takes no negative seed)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {value}")
    return value



def port(text: str) -> int:
    """The type of a port flag: 0..65535, 0 picking a free port."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"a port number 0..65535 (0 picks a free one), got {text!r}")
    return value



def warn(message: str) -> None:
    """One warning line on stderr."""
    print(f"aoi-trace: warning: {message}", file=sys.stderr)


def print_json(value: object) -> None:
    """One JSON object on stdout, flushed (a script may wait for it while the command goes on)."""
    print(json.dumps(value), flush=True)


def show(result: Any, as_json: bool) -> None:
    """A command's result on stdout: its ``to_json()`` as one JSON object, or its ``text()``."""
    if as_json:
        print_json(result.to_json())
    else:
        print(result.text())
