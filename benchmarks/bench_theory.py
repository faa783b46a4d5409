"""Theory speed: ``theory`` + the exact optimum, i.i.d. and under the pair law of delays with memory.

usage: python benchmarks/bench_theory.py [--network] [--no-cli] [--cli-repeat R]

Cases:

- ``geometric:p=0.01``, A = 1 (a support of thousands of points): the vectorised Dinkelbach optimum
  next to one sweep of a plain Python loop over the (y, G) pairs (the baseline, measured in the
  same run), and the ratio;
- issue 12's targets, each < 0.5 s: the two-state Markov channel of sample_logs/gilbert_elliott.toml
  (geometric(0.8) and geometric(0.1) states, supports cut as everywhere), M = 200, and the
  2,000-delay Wi-Fi trace (its cyclic pair law), A = 0.9. Each is timed from the channel string
  (parse, pair law, renewal tables, optimum, E[f(Δ)] and E[Δ] of the optimum: what ``theory
  --policy optimal`` computes), next to the same work for the i.i.d. channel of its marginal
  (``iid:SPEC``, measured in the same run: the floor, what memory costs on top) and to one
  Dinkelbach step over the pair law as a Python loop over (y, G, y') (the baseline).

Networks of loops (``--network`` runs only these), against a baseline in the same run where one exists:

- ``theory`` of N = 10 heterogeneous loops under round-robin and under cyclic schedules of period
  up to 10 (target < 1 s each), beside one loop's ``theory`` (the baseline);
- ``best-cyclic:period=6`` on the docs' three-loop cell (143 periods) and on 4 loops (period 5),
  the time per period compared; ``best-random`` on 3 and 10 loops;
- the optimal schedule (:func:`aoi_trace.network.optimal.optimal_schedule`, relative value
  iteration on the bracketed age grid) for N = 1, 2, 3, its time and traced peak memory
  (tracemalloc), and one capped solve at caps 16, 32, 64 (N = 2) and 12, 24 (N = 3);
- the lower bound for N = 3, 10, 100 and 300.

The command line, unless ``--no-cli``: ``aoi-trace theory`` as a user runs it, cold (fresh
processes, bytecode cached, ``timing.cold_runs``), ``--cli-repeat`` runs each, beside
``python -c "import numpy, scipy.linalg"`` (the floor of its start-up) measured in the same run:
per command the median wall time, its spread, the CPU time and the load average, then the steal
share of the host over the runs and each command's median as a multiple of the floor's (target for
the default ``aoi-trace theory``: <= 1.5x). The commands: the default ``theory`` (d = 1,
geometric:p=0.1), ``theory --policy optimal`` of the two pair-law cases above (not with
``--network``), and ``theory --loops`` of the N = 10 loops under round-robin. It has no length:
the command's time is its fixed cost.

Run: make bench (or python benchmarks/bench_theory.py).
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
import tracemalloc
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from timing import AOI_TRACE, PY, add_cli_flags, best_of, cold_runs, environment

from aoi_trace.channels import Geometric, parse_channel
from aoi_trace.errors import ConfigError
from aoi_trace.model import System
from aoi_trace.network.bound import lower_bound
from aoi_trace.network.model import Network, build_loop
from aoi_trace.network.optimal import CappedModel, _tables, optimal_schedule, solve_capped
from aoi_trace.network.search import best_cyclic, best_random
from aoi_trace.network.theory import network_theory
from aoi_trace.policies import optimal
from aoi_trace.theory import Renewal, e_delta, ef_delta, renewal

ROOT = Path(__file__).resolve().parent.parent
TARGET_S = 0.5
PAIR_CASES = (
    ("Markov geometric(0.8)/geometric(0.1)", 1.0, f"markov:path={ROOT / 'sample_logs' / 'gilbert_elliott.toml'}"),
    ("Wi-Fi trace, 2,000 delays", 0.9, f"trace:path={ROOT / 'sample_logs' / 'wifi_delays.txt'}"),
)


def theory_and_optimum(system: System, spec: str, max_wait: int) -> tuple[Renewal, np.ndarray, float, float]:
    """What ``theory --policy optimal`` computes, from the channel string (no cache: a new channel each time)."""
    channel = parse_channel(spec)
    terms = renewal(system, channel, max_wait)
    waits = optimal(terms).waits
    return terms, waits, ef_delta(terms, waits), e_delta(channel.pair_law(), waits)


LOOP_ROWS = 24  # the Python baseline runs this many rows of y and is scaled to all of them


def loop_step(terms: Renewal, lam: float) -> float:
    """One Dinkelbach step over the pair law as a Python loop: for each y and G, Σ_y' P(y'|y) F(y+G+y').

    Timed over ``LOOP_ROWS`` rows of y spread evenly over 0 .. N and scaled to all N + 1 (a few
    seconds saved).
    """
    law, F = terms.law, terms.F_scaled.tolist()
    comps = [(pmf.support.tolist(), pmf.prob.tolist()) for pmf in law.components]
    ys = np.unique(np.linspace(0, terms.max_y, LOOP_ROWS).astype(np.int64)).tolist()
    t0 = time.perf_counter()
    for y in ys:
        row = int(law.row_of[y])
        entries = range(int(law.row_start[row]), int(law.row_start[row + 1]))
        best = float("inf")
        for g in range(terms.max_wait + 1):
            h = 0.0
            for e in entries:
                support, prob = comps[int(law.comp[e])]
                h += float(law.weight[e]) * sum(p * F[y + g + v] for v, p in zip(support, prob, strict=True))
            best = min(best, h - lam * g)
    return (time.perf_counter() - t0) * (terms.max_y + 1) / len(ys)


#: the network cases' loops, cycled through (the docs' three-loop cell, then a fourth kind)
NETWORK_LOOPS = (
    {"A": 0.95, "channel": "geometric:p=0.5"},
    {"A": 1.15, "channel": "uniform:low=1,high=3"},
    {"A": [[1.0, 0.1], [0.0, 0.8]], "sigma": [[0.5, 0.0], [0.0, 0.2]], "channel": "poisson:mean=2"},
    {"A": 0.8, "channel": "pmf:1=0.5,4=0.5", "weight": 2.0},
)
NETWORK_TARGET_S = 1.0


def network(n: int, schedule: str = "round-robin", kinds: tuple[int, ...] = (0, 1, 2, 3)) -> Network:
    """N loops cycling through ``NETWORK_LOOPS[k]`` for k in ``kinds``."""
    loops = [build_loop(NETWORK_LOOPS[kinds[i % len(kinds)]], i + 1) for i in range(n)]
    return Network.build(loops, schedule)


def traced(fn: Callable[[], object]) -> tuple[float, float]:
    """``fn``'s time (s) and peak of traced allocations (MB), one run."""
    tracemalloc.start()
    t = time.perf_counter()
    fn()
    dt = time.perf_counter() - t
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return dt, peak / 1e6


def network_main() -> None:
    one = network(1)
    t_one = best_of(lambda: network_theory(one), 5)
    print(f"network theory: one loop (baseline) {t_one * 1e3:.1f} ms")
    ten = network(10)
    for spec in ("round-robin", "cyclic:1,2,3,4,5,6,7,8,9,10", "cyclic:2,1,2,3,2,4,2,5,2,6", "cyclic:1,2,3,4,5"):
        net = ten.with_schedule(spec)
        t = best_of(lambda net=net: network_theory(net), 3)
        verdict = "ok" if t < NETWORK_TARGET_S else "SLOWER THAN THE TARGET"
        print(f"  N = 10, {spec:<28} {t * 1e3:8.1f} ms  ({t / t_one:5.1f}x one loop; target < "
              f"{NETWORK_TARGET_S:g} s: {verdict})")  # fmt: skip
    for n, period in ((3, 6), (4, 5)):
        net = network(n)
        found: dict[str, Any] = {}
        t = best_of(lambda net=net, period=period, found=found: found.update(r=best_cyclic(net, period)), 1)
        r = found["r"]
        print(f"  best-cyclic:period={period}, N = {n}: {t:6.2f} s, {r.candidates} periods "
              f"({t / r.candidates * 1e3:.2f} ms each), found {r.schedule.spec}, total {r.total:.6g}")  # fmt: skip
    for n, kinds in ((3, (0, 1, 2)), (10, (0, 1, 2, 3, 0, 2, 3, 0, 2, 3))):  # one unstable arm: a random one is finite
        net = network(n, kinds=kinds)
        found: dict[str, Any] = {}
        t = best_of(lambda net=net, found=found: found.update(r=best_random(net)), 1)
        r = found["r"]
        print(f"  best-random, N = {n}: {t:6.2f} s, {r.candidates} evaluations of the total, KKT residual "
              f"{r.kkt_residual:.1e}, total {r.total:.6g}")  # fmt: skip
    print("optimal schedule (RVI on the bracketed grid, tolerance 1e-3): time and traced peak memory")
    for n in (1, 2, 3):
        net = network(n)
        found: dict[str, Any] = {}
        t, mb = traced(lambda net=net, found=found: found.update(r=optimal_schedule(net)))
        r = found["r"]
        print(f"  N = {n}: {t:7.2f} s, {mb:7.1f} MB, cap {r.cap} (grid of {r.states:,} states), value "
              f"[{r.lower:.6g}, {r.upper:.6g}]")  # fmt: skip
    for n, caps in ((2, (16, 32, 64)), (3, (12, 24))):
        net = network(n)
        laws = [(p.support, p.prob) for p in (lp.channel.pmf() for lp in net.loops)]
        for cap in caps:
            f, _ = _tables(net, "error", cap)
            fw = [lp.weight * fi for lp, fi in zip(net.loops, f, strict=True)]
            t, mb = traced(lambda fw=fw, cap=cap, laws=laws: solve_capped(CappedModel(fw, laws, cap, True), rtol=1e-4))
            print(f"  one capped solve, N = {n}, cap {cap:>3} ({cap**n:>9,} states): {t:7.2f} s, {mb:7.1f} MB")
    for n in (3, 10, 100, 300):  # its tables cover ages up to 32 × the loops' total mean delay: O(N²) in all
        net = network(n, kinds=(0, 2, 3))  # stable loops: an unstable one's f overflows on the bound's ages at N = 100
        t = best_of(lambda net=net: lower_bound(net), 1)
        print(f"  lower bound, N = {n:>4} (stable loops): {t:7.3f} s")
    try:
        lower_bound(network(100))
    except ConfigError as exc:
        print(f"  lower bound, N = 100 with unstable arms: refused: {exc}")


def cli_section(args: argparse.Namespace) -> None:
    """``aoi-trace theory`` cold, beside the import of numpy and scipy.linalg, in the same run."""
    tmp = Path(tempfile.mkdtemp(prefix="aoi-bench-theory-"))
    try:
        cell = tmp / "cell.toml"
        cell.write_text("".join(f"[[loop]]\n{toml_table(NETWORK_LOOPS[i % len(NETWORK_LOOPS)])}\n" for i in range(10)))
        floor = 'python -c "import numpy, scipy.linalg"'
        commands = {floor: [PY, "-c", "import numpy, scipy.linalg"], "aoi-trace theory": [*AOI_TRACE, "theory"]}
        if not args.network:
            for _, a, spec in PAIR_CASES:
                kind, path = spec.split(":path=")
                commands[f"aoi-trace theory --A {a:g} --channel {kind}:path={Path(path).name} --policy optimal"] = [
                    *AOI_TRACE, "theory", "--A", str(a), "--channel", spec, "--policy", "optimal", "--max-wait", "200"
                ]  # fmt: skip
        commands["aoi-trace theory --loops (N = 10, round-robin)"] = [*AOI_TRACE, "theory", "--loops", str(cell)]
        title = f"the command line, cold: fresh processes, bytecode cached, median (spread) of {args.cli_repeat}"
        runs = cold_runs(title, commands, env=environment(tmp), repeat=args.cli_repeat, width=72)
        base = runs[floor].median
        for name, r in runs.items():
            if name != floor:
                target = " (target <= 1.5)" if name == "aoi-trace theory" else ""
                print(f"  {name}: {r.median / base:.2f}x numpy and scipy.linalg's import{target}")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def toml_table(loop: dict[str, Any]) -> str:
    """A ``[[loop]]`` table's keys in TOML (numbers, nested lists of numbers, strings)."""
    return "".join(f'{k} = "{v}"\n' if isinstance(v, str) else f"{k} = {v}\n" for k, v in loop.items())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--network", action="store_true", help="only the network cases")
    add_cli_flags(ap, None)
    args = ap.parse_args()
    if not args.network:
        single_main()
    network_main()
    if not args.no_cli:
        cli_section(args)


def single_main() -> None:
    system, channel, max_wait = System.build(A=1.0, sigma=1.0), Geometric(p=0.01), 200
    t_full = best_of(lambda: optimal(renewal(system, channel, max_wait)), 5)
    terms = renewal(system, channel, max_wait)
    lam = ef_delta(terms, np.zeros(terms.max_y + 1, dtype=np.int64))
    H = terms.H_scaled.tolist()

    def loop_one_sweep() -> None:  # one Dinkelbach step as a Python loop over (y, G)
        for y in range(terms.max_y + 1):
            best = float("inf")
            for g in range(max_wait + 1):
                best = min(best, H[y + g] - lam * g)

    t_loop = best_of(loop_one_sweep, repeat=1)
    print(f"geometric:p=0.01, A = 1: support points {terms.max_y}, max wait {max_wait}")
    print(f"  optimal (renewal tables + all Dinkelbach steps): {t_full * 1e3:8.1f} ms")
    print(f"  one Dinkelbach step as a Python (y, G) loop:     {t_loop * 1e3:8.1f} ms")
    print(f"  ratio (loop step / whole vectorised optimum):    {t_loop / t_full:8.1f}x")

    for name, a, spec in PAIR_CASES:
        system = System.build(A=a, sigma=1.0)
        t_pair = best_of(lambda spec=spec, system=system: theory_and_optimum(system, spec, max_wait), 5)
        t_iid = best_of(lambda spec=spec, system=system: theory_and_optimum(system, f"iid:{spec}", max_wait), 5)
        terms, waits, ef, ed = theory_and_optimum(system, spec, max_wait)
        iid_terms, iid_waits, iid_ef, _ = theory_and_optimum(system, f"iid:{spec}", max_wait)
        zero = np.zeros(terms.max_y + 1, dtype=np.int64)
        t_step = loop_step(terms, ef_delta(terms, zero))
        verdict = "ok" if t_pair < TARGET_S else "SLOWER THAN THE TARGET"
        print(f"{name}: {spec.split(':', 1)[0]}, A = {a:g}, max wait {max_wait}, support up to {terms.max_y}, "
              f"{terms.law.comp.size} pair-law entries ({terms.law.kind})")  # fmt: skip
        print(f"  theory + optimum, pair law:        {t_pair * 1e3:8.1f} ms   (target < {TARGET_S * 1e3:.0f} ms: "
              f"{verdict})")  # fmt: skip
        print(f"  the same, i.i.d. marginal (floor): {t_iid * 1e3:8.1f} ms   pair / i.i.d. {t_pair / t_iid:5.1f}x")
        print(f"  one step as a Python (y, G, y') loop (baseline, scaled from {LOOP_ROWS} rows): "
              f"{t_step * 1e3:8.1f} ms   "
              f"{t_step / t_pair:5.0f}x the whole vectorised optimum")  # fmt: skip
        print(f"  E[f(Δ)]: zero-wait {ef_delta(terms, zero):.6f} (i.i.d. theory {ef_delta(iid_terms, zero):.6f}), "
              f"optimum {ef:.6f} (E[Δ] {ed:.4f}), the i.i.d.-optimal table {ef_delta(terms, iid_waits):.6f} "
              f"(i.i.d. theory {iid_ef:.6f})")  # fmt: skip


if __name__ == "__main__":
    main()
