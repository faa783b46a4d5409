"""Network simulator speed and memory: loop-slots per second against one loop's slots per second, in the same run.

usage: python benchmarks/bench_network.py [--loop-slots N] [--repeat R] [--big-slots N] [--memory]
       [--no-cli] [--cli-lengths N1 N2] [--cli-repeat R] [--cli-schedules S ...]

Prints, on this machine:

- the single-loop simulator's slots/s (``aoi_trace.simulator.simulate``, zero-wait, A = 0.9,
  geometric:p=0.5, d = 1: the baseline), measured before each network case (interleaved, the best
  of ``--repeat`` runs each), and the best of all its runs;
- ``simulate_network``'s simulated loop-slots per second (slots × N) for N = 1, 10, 100 identical
  loops of the same model under round-robin, random (uniform), max-age, max-error and index, about
  ``--loop-slots`` loop-slots per case (slots = loop-slots / N), the ratio to the baseline
  (target: >= 0.5 for N = 10, i.e. within 2× of one loop's slots/s), and, for the schedules that
  decide one packet at a time (max-error, index), the time per decision; index includes building
  its tables (:func:`aoi_trace.network.index.network_index`), timed alone beside it;
- with ``--big-slots 10000``: ``record`` of a network of 1000 loops under index, that many slots,
  to a log (the recorder in process, as ``aoi-trace record --loops`` runs it), without /plant/noise.
  Off by default: on the project's machine it took about half an hour (2026-12-21), the index
  tables and the network writer both growing as N² (docs/performance.md §Many loops);
- with ``--memory``: the simulator's peak of traced allocations (tracemalloc, numpy's included)
  at two lengths and two N, which must be flat in slots and linear in N, and the peak resident
  memory of ``aoi-trace record --loops`` at the same points (``/usr/bin/time -v``);
- then, unless ``--no-cli``, ``aoi-trace record --loops`` of a cell of 10 such loops (a TOML file of
  ``[[loop]]`` tables) as a user runs it, cold (fresh processes, bytecode cached,
  ``timing.cold_command``), under round-robin and max-age (``--cli-schedules``), at two lengths
  (``--cli-lengths``, 2·10⁴ and 8·10⁴ slots of the network by default), ``--cli-repeat`` runs each:
  per length the median wall time, its spread, the CPU time and the load average; then the
  marginal rate (t(N2) − t(N1)) / (N2 − N1) in slots/s, the fixed cost (start-up, imports, the
  loops' DAREs, the schedule's set-up, loading the compiled loop: the line's intercept), the host's
  steal share over the runs, and the marginal rate in loop-slots/s against the simulator's rate
  above for N = 10 under that schedule (the command also writes the log, /plant/noise included).

The machine is shared: figures vary from run to run; the ratios, against a baseline measured
beside each case, vary less. Theory times of networks are in bench_theory.py.

Run: make bench (or python benchmarks/bench_network.py).
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
import tracemalloc
from collections.abc import Iterator
from pathlib import Path

from timing import add_cli_flags, best_of, cold_command, environment, peak_memory

from aoi_trace.commands.record import record_network
from aoi_trace.config import RunConfig
from aoi_trace.network.index import network_index
from aoi_trace.network.model import Network, build_loop
from aoi_trace.network.simulator import simulate_network
from aoi_trace.simulator import simulate

LOOP = {"A": 0.9, "channel": "geometric:p=0.5"}
SINGLE = {**LOOP, "policy": "zero-wait"}
NS = (1, 10, 100)
TARGET_RATIO = 0.5  # N = 10: loop-slots/s >= 0.5 × one loop's slots/s


def network(n: int, schedule: str) -> Network:
    """N identical loops of :data:`LOOP` under ``schedule`` (``random``: every loop with probability 1/N)."""
    if schedule == "random":
        schedule = "random:" + ",".join(f"{i}=1" for i in range(1, n + 1))
    return Network.build([build_loop(LOOP, i) for i in range(1, n + 1)], schedule)


def drain(blocks: Iterator[object]) -> None:
    for _ in blocks:
        pass


def single_rate(cfg: RunConfig, slots: int, repeat: int) -> float:
    """The single-loop simulator's slots/s, best of ``repeat``."""
    return slots / best_of(lambda: drain(simulate(cfg, slots=slots, seed=1, record_noise=False)), repeat)


def rates(loop_slots: int, repeat: int) -> dict[tuple[int, str], float]:
    cfg = RunConfig.build(SINGLE)
    drain(simulate(cfg, slots=1000, seed=1))  # load the compiled loop
    baselines = []
    found: dict[tuple[int, str], float] = {}
    print(f"simulated loop-slots per second, about {loop_slots:,} loop-slots per case (best of {repeat}); baseline: "
          f"one loop of {SINGLE}, measured before each case")  # fmt: skip
    print(f"{'N':>5} {'schedule':<12} {'slots':>9} {'loop-slots/s':>13} {'baseline':>10} {'ratio':>6} "
          f"{'per decision':>13}")  # fmt: skip
    for n in NS:
        slots = max(loop_slots // n, 10_000)
        for schedule in ("round-robin", "random", "max-age", "max-error", "index"):
            base = single_rate(cfg, loop_slots, repeat)
            baselines.append(base)
            net = network(n, schedule)
            t = best_of(lambda net=net, slots=slots: drain(simulate_network(net, slots=slots, seed=1,
                                                                             record_noise=False)), repeat)  # fmt: skip
            rate = found[n, schedule] = n * slots / t
            note = ""
            if schedule in ("max-error", "index"):
                decisions = slots / net.loops[0].channel.mean
                note = f"{t / decisions * 1e6:9.2f} µs"
            verdict = ""
            if n == 10:
                verdict = "  ok" if rate >= TARGET_RATIO * base else f"  below the target {TARGET_RATIO}"
            print(f"{n:>5} {schedule:<12} {slots:>9,} {rate / 1e6:>9.2f} M/s {base / 1e6:>6.2f} M/s "
                  f"{rate / base:>6.2f} {note:>13}{verdict}")  # fmt: skip
        t_index = best_of(lambda n=n: network_index(network(n, "index")), repeat)
        print(f"{n:>5} index tables alone (network_index): {t_index * 1e3:.1f} ms")
    print(f"baseline over the run: best {max(baselines) / 1e6:.2f} M slots/s, worst {min(baselines) / 1e6:.2f}")
    return found


CLI_LOOPS = 10


def cli_section(args: argparse.Namespace, tmp: Path, in_process: dict[tuple[int, str], float]) -> None:
    """``aoi-trace record --loops`` of :data:`CLI_LOOPS` loops of :data:`LOOP`, cold, at two lengths."""
    cell = tmp / "cell.toml"
    cell.write_text("".join(f'[[loop]]\nA = {LOOP["A"]}\nchannel = "{LOOP["channel"]}"\n\n' for _ in range(CLI_LOOPS)))
    env, out = environment(tmp), str(tmp / "cli-network.mcap")
    what = ", ".join(f"{k} = {v}" for k, v in LOOP.items())
    for schedule in args.cli_schedules:
        argv = ["record", "--loops", str(cell), "--schedule", schedule, "-o", out, "--seed", "1", "--force", "--quiet"]
        cold = cold_command(f"aoi-trace record --loops (N = {CLI_LOOPS} loops of {what}) --schedule {schedule}",
                            lambda n, argv=argv: [*argv, "--slots", str(n)], tuple(args.cli_lengths),
                            repeat=args.cli_repeat, env=env)  # fmt: skip
        if cold.marginal_s > 0:
            rate = CLI_LOOPS / cold.marginal_s
            simulated = in_process.get((CLI_LOOPS, schedule))
            against = ""
            if simulated:
                against = f": {rate / simulated:.2f}x the simulator's above ({simulated / 1e6:.2f} M loop-slots/s)"
            print(f"  marginal {rate / 1e6:.2f} M loop-slots/s{against}")


def big_index(slots: int, tmp: Path) -> None:
    n = 1000
    net = network(n, "index")
    out = tmp / "index-1000.mcap"
    t0 = time.perf_counter()
    res = record_network(net, out=out, slots=slots, seed=1, with_noise=False, force=True)
    dt = time.perf_counter() - t0
    t_tables = best_of(lambda: network_index(net), 1)
    print(f"record of {n} loops under index, {slots:,} slots ({n * slots:,} loop-slots), without /plant/noise: "
          f"{dt:.2f} s ({n * slots / dt / 1e6:.2f} M loop-slots/s), {res.bytes / 1e6:.0f} MB; its index tables "
          f"alone {t_tables:.2f} s")  # fmt: skip
    out.unlink()


def traced_peak(net: Network, slots: int) -> float:
    """The peak of traced allocations (MB) while simulating ``slots`` slots of ``net``."""
    tracemalloc.start()
    drain(simulate_network(net, slots=slots, seed=1))
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak / 1e6


def memory(tmp: Path) -> None:
    print("memory: the simulator's traced peak (MB) and record's peak resident memory, round-robin, with noise")
    loops_file = tmp / "loops.toml"
    for n in (2, 8):
        loops_file.write_text("".join('[[loop]]\nA = 0.9\nchannel = "geometric:p=0.5"\n\n' for _ in range(n)))
        for slots in (200_000, 800_000):
            peak = traced_peak(network(n, "round-robin"), slots)
            out = tmp / "mem.mcap"
            rss = peak_memory(["record", "--loops", str(loops_file), "--slots", str(slots), "-o", str(out), "--force"])
            out.unlink(missing_ok=True)
            print(f"  N = {n}, {slots:>9,} slots: simulator {peak:7.1f} MB; record: {rss}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--loop-slots", type=int, default=2_000_000, help="loop-slots per case (slots × N)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--big-slots", type=int, default=0, help="slots of the 1000-loop index record (0: skip)")
    ap.add_argument("--memory", action="store_true", help="also measure the peak memory at two lengths and two N")
    add_cli_flags(ap, (20_000, 80_000))
    ap.add_argument("--cli-schedules", nargs="+", default=["round-robin", "max-age"], metavar="SPEC",
                    help="schedules of the cold runs (default round-robin max-age)")  # fmt: skip
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="aoi-bench-network-"))
    try:
        in_process = rates(args.loop_slots, args.repeat)
        if args.big_slots:
            big_index(args.big_slots, tmp)
        if args.memory:
            memory(tmp)
        if not args.no_cli:
            cli_section(args, tmp, in_process)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
