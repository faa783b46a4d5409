"""How every benchmark measures: in one process, the best of a few runs; through the command line, cold.

In one process (:func:`best_of`): the shortest of a few runs, the compiled loop loaded before the
clock starts. Through the command line, as a user runs it: every run a fresh process
(:class:`Runs`), bytecode cached (:func:`environment`), the median of a few runs with their spread
(smallest–largest), the CPU time of the process and the load average beside it, and the host's
steal time over the runs (:class:`Steal`) and the cores the host gave the process before and after
them (:func:`cores_available`: a guest can get less than its two cores with no steal time to show it).
:func:`cold_command` runs a command at two lengths and
splits its fixed cost (start-up, imports, loading the compiled loop: the intercept of the line
through the two medians) from its marginal rate (the slope); :func:`cold_runs` times commands of
no length beside their baselines. :func:`peak_memory` is a command's peak resident memory.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zstandard

PY = sys.executable
CLI = str(Path(PY).parent / "aoi-trace")
#: the command line as the cold runs start it (the console script runs the same ``main``)
AOI_TRACE = [PY, "-m", "aoi_trace"]


def best_of(fn: Callable[[], object], repeat: int = 3) -> float:
    """The shortest of ``repeat`` runs of ``fn``, in seconds (the machine is shared: the best run is the
    one least disturbed)."""
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def peak_memory(argv: list[str]) -> str:
    """``aoi-trace ARGV``'s peak resident memory and wall time, as ``/usr/bin/time -v`` reports them."""
    if not Path("/usr/bin/time").exists():
        return "n/a (/usr/bin/time is not installed)"
    proc = subprocess.run(["/usr/bin/time", "-v", CLI, *argv], capture_output=True, text=True)
    lines = [ln.strip() for ln in proc.stderr.splitlines()]
    return "; ".join(ln for ln in lines if ln.startswith(("Maximum resident", "Elapsed (wall")))


def add_cli_flags(
    ap: argparse.ArgumentParser, lengths: tuple[int, int] | None, unit: str = "slots", repeat: int = 3
) -> None:
    """A benchmark's flags for its command-line section: ``--no-cli``, ``--cli-repeat``, and ``--cli-lengths``
    (unless the command has no length)."""
    group = ap.add_argument_group("the command line, cold (after the in-process figures)")
    group.add_argument("--no-cli", action="store_true", help="skip the cold command-line runs")
    group.add_argument("--cli-repeat", type=int, default=repeat, help=f"cold runs per figure (default {repeat})")
    if lengths is not None:
        group.add_argument("--cli-lengths", type=int, nargs=2, default=lengths, metavar=("N1", "N2"),
                           help=f"the two lengths in {unit} (default {lengths[0]} {lengths[1]})")  # fmt: skip


class Steal:
    """The host's steal time between :meth:`start` and :meth:`share` (``/proc/stat``'s all-CPU line)."""

    def __init__(self) -> None:
        self.start()

    @staticmethod
    def _read() -> tuple[int, int]:
        """(steal, total) jiffies of all CPUs; (0, 0) where /proc/stat has no steal field."""
        try:
            fields = Path("/proc/stat").read_text().splitlines()[0].split()[1:]
        except OSError:
            return 0, 0
        ticks = [int(f) for f in fields[:8]]  # user nice system idle iowait irq softirq steal
        return (ticks[7], sum(ticks)) if len(ticks) == 8 else (0, 0)

    def start(self) -> None:
        self.steal, self.total = self._read()

    def share(self) -> str:
        """The share of the CPUs' time the hypervisor gave to other guests since :meth:`start`."""
        steal, total = self._read()
        if total <= self.total:
            return "steal n/a"
        return f"steal {100 * (steal - self.steal) / (total - self.total):.0f} %"


def cores_available() -> float:
    """How many cores this process gets now: the work two threads do in the time one thread does it
    alone (zstd compression, which releases the GIL), times 2. About 2 on a free 2-core machine; the
    host can take a core's share from a guest without its steal time showing it (seen here: 1.3)."""
    data = np.random.default_rng(0).integers(0, 64, 1 << 20, dtype=np.uint8).tobytes()

    def work(rounds: int = 60) -> None:
        cctx = zstandard.ZstdCompressor(level=3)
        for _ in range(rounds):
            cctx.compress(data)

    work(1)  # the first compression allocates the context's tables
    t = time.perf_counter()
    work()
    one = time.perf_counter() - t
    threads = [threading.Thread(target=work) for _ in range(2)]
    t = time.perf_counter()
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    two = time.perf_counter() - t
    return 2.0 * one / two


def load_average() -> str:
    """The 1-minute load average now (on a 2-core machine, above 2 means the runs shared their cores)."""
    return f"load {os.getloadavg()[0]:.1f}"


def environment(tmp: Path) -> dict[str, str]:
    """The user's environment with bytecode cached, and the solved Riccati equations kept, in ``tmp``.

    Bytecode is written to ``tmp/pycache`` (``PYTHONPYCACHEPREFIX``) even where the environment sets
    ``PYTHONDONTWRITEBYTECODE``, so that the figures are those of an installed package; the command
    line keeps the DAREs it solves in ``tmp/cache`` (``AOI_TRACE_CACHE``,
    ``aoi_trace/commands/solved_riccati.py``), as a user's later runs read them back.
    """
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env["PYTHONPYCACHEPREFIX"] = str(tmp / "pycache")
    env["AOI_TRACE_CACHE"] = str(tmp / "cache")
    return env


class Runs:
    """Wall and CPU seconds of fresh processes, with the load average at the end of each."""

    def __init__(self) -> None:
        self.wall: list[float] = []
        self.cpu: list[float] = []
        self.loads: list[float] = []

    def run(self, cmd: list[str], env: Mapping[str, str]) -> None:
        """Run ``cmd`` once (its output discarded; a failure raises) and keep its times."""
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t = time.perf_counter()
        run_quietly(cmd, env)
        self.wall.append(time.perf_counter() - t)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        self.cpu.append((after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime))
        self.loads.append(os.getloadavg()[0])

    @property
    def median(self) -> float:
        """The median wall seconds."""
        return statistics.median(self.wall)

    @property
    def cpu_median(self) -> float:
        """The median CPU seconds (user + system, the process and the children it waited for)."""
        return statistics.median(self.cpu)

    def describe(self) -> str:
        return (
            f"{self.median:6.3f} s wall ({min(self.wall):.3f}–{max(self.wall):.3f})  "
            f"{self.cpu_median:6.3f} s CPU  load {statistics.median(self.loads):.1f}"
        )


def timed(cmd: list[str], env: Mapping[str, str], repeat: int) -> Runs:
    """``repeat`` fresh processes of ``cmd``."""
    runs = Runs()
    for _ in range(repeat):
        runs.run(cmd, env)
    return runs


def run_quietly(cmd: list[str], env: Mapping[str, str]) -> None:
    """Run ``cmd``, its output discarded (a command's notes on stderr would repeat at every run); if it fails,
    its stderr is printed and :class:`subprocess.CalledProcessError` raised."""
    proc = subprocess.run(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    if proc.returncode:
        sys.stderr.write(proc.stderr)
        raise subprocess.CalledProcessError(proc.returncode, cmd)


def warm(cmd: list[str], env: Mapping[str, str]) -> None:
    """One run of ``cmd`` outside the timing: it writes the bytecode cache (and the solved DAREs)."""
    run_quietly(cmd, env)


def cold_runs(
    title: str,
    commands: Mapping[str, list[str]],
    *,
    env: Mapping[str, str],
    repeat: int = 3,
    envs: Mapping[str, Mapping[str, str]] | None = None,
    width: int = 52,
) -> dict[str, Runs]:
    """Each of ``commands`` (a name and its whole argv) warmed once, then ``repeat`` fresh processes each.

    Prints ``title``, one line per command (median wall, spread, CPU, load) and the steal share over
    the runs. ``envs`` gives some commands an environment of their own.
    """
    envs = envs or {}
    for name, cmd in commands.items():
        warm(cmd, envs.get(name, env))
    print(title)
    steal = Steal()
    results = {}
    for name, cmd in commands.items():
        results[name] = timed(cmd, envs.get(name, env), repeat)
        print(f"  {name:{width}s} {results[name].describe()}")
    print(f"  ({steal.share()} over these runs)")
    return results


@dataclass(frozen=True, kw_only=True)
class Floor:
    """What a command's marginal rate is set against: work measured in this process after each cold run.

    ``measure(n)`` times the floor on what the run of length ``n`` read or wrote (its log) and
    returns (seconds, bytes it went through; 0 if not counted). The ratio printed is the floor's
    marginal time over the command's, so above 1 the command is faster than the floor.
    """

    name: str
    measure: Callable[[int], tuple[float, int]]
    target: float | None = None
    bytes_name: str = "bytes"


@dataclass(frozen=True, kw_only=True)
class Cold:
    """A command's cold runs at two lengths: its fixed cost and marginal rate, and its floor's."""

    name: str
    unit: str
    lengths: tuple[int, int]
    runs: dict[int, Runs]
    floor_s: dict[int, list[float]]
    floor_bytes: dict[int, int]
    steal: str

    @property
    def marginal_s(self) -> float:
        """Seconds per unit: (t(n2) − t(n1)) / (n2 − n1) of the median wall times."""
        n1, n2 = self.lengths
        return (self.runs[n2].median - self.runs[n1].median) / (n2 - n1)

    @property
    def fixed_s(self) -> float:
        """The intercept of the line through the two medians: t(n1) − n1 · marginal."""
        n1 = self.lengths[0]
        return self.runs[n1].median - n1 * self.marginal_s

    @property
    def cpu_marginal_s(self) -> float:
        """CPU seconds per unit (every thread and child of the command): the medians' difference, as the wall's."""
        n1, n2 = self.lengths
        return (self.runs[n2].cpu_median - self.runs[n1].cpu_median) / (n2 - n1)

    @property
    def floor_marginal_s(self) -> float:
        """The floor's seconds per unit, from the medians of its measurements at each length."""
        n1, n2 = self.lengths
        return (statistics.median(self.floor_s[n2]) - statistics.median(self.floor_s[n1])) / (n2 - n1)


def per_unit(seconds: float, unit: str) -> str:
    """A time per unit and its rate, e.g. ``0.45 µs per slot = 2.2 M slots/s``."""
    one = unit[:-1] if unit.endswith("s") else unit
    for scale, prefix in ((1.0, "s"), (1e-3, "ms"), (1e-6, "µs"), (1e-9, "ns")):
        if seconds >= scale or prefix == "ns":
            break
    rate = 1 / seconds
    for size, name in ((1e6, "M "), (1e3, "k "), (1.0, "")):
        if rate >= size or not name:
            break
    return f"{seconds / scale:.3g} {prefix} per {one} = {rate / size:.3g} {name}{unit}/s"


def cold_command(
    name: str,
    argv_of_length: Callable[[int], list[str]],
    lengths: tuple[int, int],
    *,
    repeat: int = 3,
    env: Mapping[str, str] | None = None,
    unit: str = "slots",
    floor: Floor | None = None,
) -> Cold:
    """``aoi-trace ARGV`` cold at two lengths: its fixed cost and marginal rate.

    ``argv_of_length(n)`` is the command's arguments (after ``aoi-trace``) at length ``n`` in
    ``unit``. One run at the shorter length comes first, outside the timing (the bytecode cache);
    then ``repeat`` runs at each length, the lengths alternating so that a change of the machine's
    load weighs on both alike, each followed by ``floor`` if given. Prints a line naming the command,
    one per length (median wall, spread, CPU, load, the floor's median) and a summary: the marginal
    time per unit, (t(n2) − t(n1)) / (n2 − n1), as a rate; the fixed cost, the line's intercept
    t(n1) − n1 · marginal; the floor's marginal and the ratio floor ÷ command, and floor ÷ the
    command's marginal CPU time (what it would reach on one core); the steal share over the runs.
    ``env`` is :func:`environment`'s (by default one of a temporary directory).
    """
    n1, n2 = sorted(lengths)
    if n1 == n2:
        raise ValueError(f"two different lengths are needed, got {lengths}")
    if env is None:
        with tempfile.TemporaryDirectory(prefix="aoi-bench-cold-") as tmp:
            return cold_command(name, argv_of_length, (n1, n2), repeat=repeat, env=environment(Path(tmp)),
                                unit=unit, floor=floor)  # fmt: skip
    warm([*AOI_TRACE, *argv_of_length(n1)], env)
    print(f"{name}: cold, fresh processes, bytecode cached, median (spread) of {repeat}")
    runs = {n1: Runs(), n2: Runs()}
    floor_s: dict[int, list[float]] = {n1: [], n2: []}
    floor_bytes = {n1: 0, n2: 0}
    steal = Steal()
    cores = [cores_available()]
    for _ in range(repeat):
        for n in (n1, n2):
            runs[n].run([*AOI_TRACE, *argv_of_length(n)], env)
            if floor is not None:
                seconds, size = floor.measure(n)
                floor_s[n].append(seconds)
                floor_bytes[n] = size
    cores.append(cores_available())
    cold = Cold(name=name, unit=unit, lengths=(n1, n2), runs=runs, floor_s=floor_s, floor_bytes=floor_bytes,
                steal=f"{steal.share()}, cores available {cores[0]:.2f} before and {cores[1]:.2f} after")  # fmt: skip
    for n in (n1, n2):
        beside = f"  {floor.name} {statistics.median(floor_s[n]):.3f} s" if floor is not None else ""
        print(f"  {n:>13,} {unit:<10} {runs[n].describe()}{beside}")
    print("  " + summary(cold, floor))
    return cold


def summary(cold: Cold, floor: Floor | None) -> str:
    """The summary line of :func:`cold_command`."""
    n1, n2 = cold.lengths
    if cold.marginal_s <= 0:
        return (
            f"no marginal cost measured: t({n2:,}) <= t({n1:,}) (the command does not grow with the length, or the "
            f"lengths are too close for the machine's noise); fixed cost about {cold.runs[n1].median:.2f} s; "
            f"{cold.steal} over these runs"
        )
    t_cmd = cold.marginal_s * (n2 - n1)
    rate = per_unit(cold.marginal_s, cold.unit)
    moved = cold.floor_bytes[n2] - cold.floor_bytes[n1]
    if floor is not None and moved > 0:
        rate += f", {moved / t_cmd / 1e6:.0f} MB/s of {floor.bytes_name}"
    line = f"marginal {t_cmd:.3f} s per {n2 - n1:,} {cold.unit} ({rate})"
    cpu = cold.cpu_marginal_s * (n2 - n1)
    if floor is not None:
        t_floor = cold.floor_marginal_s * (n2 - n1)
        target = f" (target >= {floor.target:g})" if floor.target is not None else ""
        line += f", {floor.name} {t_floor:.3f} s: ratio {t_floor / t_cmd:.2f}x{target}"
        if cpu > 0:  # what the command would reach on one core: its CPU time against the one-core floor
            line += f"; its CPU {cpu:.3f} s ({cpu / t_cmd:.2f} cores busy), floor ÷ CPU {t_floor / cpu:.2f}x"
    return f"{line}; fixed cost (the line's intercept) {cold.fixed_s:.2f} s; {cold.steal} over these runs"
