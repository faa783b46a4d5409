"""The speed a user sees: the commands run cold, as fresh processes, their fixed costs and marginal rates.

usage: python benchmarks/bench_startup.py [--repeat R] [--lengths N1 N2] [--no-marginal] [--table-only]
       [--marginal-only]

Every run is a fresh process, as a user's is. Bytecode is cached (in a temporary
``PYTHONPYCACHEPREFIX``, warmed by one run first) even where the environment says not to write it,
so that the figures are those of an installed package. Every figure is the median of ``--repeat``
runs with their spread (smallest–largest), and the load average beside it (the machine is shared).
Prints, on this machine, with the host's steal time over each section (``/proc/stat``: the share of
the CPUs' time the hypervisor gave to other guests, which no run here controls):

- **the commands a user runs** (issue 24's table): ``aoi-trace --help``, ``aoi-trace theory``,
  ``aoi-trace record --slots 1000000`` (the default loop), ``aoi-trace analyze`` of that log and
  ``aoi-trace age`` of a 10⁶-message ROS 2 bag (``bench_age.py``'s), cold, median and spread;
- **fixed costs**: the wall and CPU time of ``python -c pass`` (the interpreter alone), of
  ``python -c "import numpy"`` and ``python -c "import numpy, scipy.linalg"`` (the floors of
  start-up), of ``aoi-trace --help``, ``aoi-trace theory`` (its ratio to numpy and scipy.linalg's
  import), ``aoi-trace record --slots 1000`` and ``aoi-trace replay`` of its log (their excess over
  numpy's import: start-up, imports and loading the compiled loop); the record also as a first run,
  which solves its DARE with scipy (``AOI_TRACE_CACHE=off``: the solutions kept nowhere; later runs
  read P back from ``aoi_trace/commands/solved_riccati.py``'s store), with K given (no DARE), and
  with the loop of numba's compilation (the fallback where the C loop was not built), its first
  blocks interpreted or not;
- where the imports go (``python -X importtime``, self times summed per top-level package, so they
  add up);
- in one process, the steps of a record: importing the commands, building the configuration, the
  first 1,000-slot block, and loading the compiled loop (nothing more with the C loop);
- **marginal rates** (unless ``--no-marginal``), as the difference of two lengths N1 < N2
  (4·10⁶ and 8·10⁶ slots by default; d = 1, A = 1, geometric:p=0.1, MEAS):
  ``aoi-trace record`` against the one-core zstd-3 compression of the same chunk bytes (the difference
  of the two logs' floors), and ``aoi-trace analyze`` against the one-core decompression of the
  chunks, each ratio floor time ÷ command time (targets: record >= 1.5, analyze >= 0.6). The floor
  is measured after each command run, on that run's log (``floors.py``), and the median kept; the
  two lengths alternate, and the fixed cost is the intercept of the line through the two medians
  (``timing.cold_command``, which every benchmark's command-line section uses).
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import statistics
import subprocess
import tempfile
import time
from collections import defaultdict
from pathlib import Path

from bench_age import make_bag
from floors import compression_floor, decompression_floor
from timing import AOI_TRACE, PY, cold_command, cold_runs, environment, load_average

CLI = AOI_TRACE
RECORD_FLAGS = ["record", "--slots", "1000", "--force", "--quiet"]
CASE = ["--A", "1.0", "--channel", "geometric:p=0.1", "--policy", "meas", "--seed", "1"]
# aoi-trace with the loop of numba's compilation (the C loop's fallback), interpreted or not for a short run
NUMBA = "import aoi_trace.kernel as k, aoi_trace.commands.cli as c; k.compiled_c = None; exit(c.main())"
NUMBA_COMPILED = (
    "import aoi_trace.kernel as k, aoi_trace.commands.cli as c; k.compiled_c = None; k.INTERPRET_WORK = 0; "
    "exit(c.main())"
)
NUMBA_NAME = "  the same, numba's loop from block 1"
RECORD_NAME = "aoi-trace record --slots 1000"
SOLVED_NAME = "  the same, its DARE solved (as a first run: none kept)"
GIVEN_K_NAME = "  the same, K given (--K 0.5: no DARE, no scipy)"
REPLAY_NAME = "aoi-trace replay (that log, --policy zero-wait)"
GROUPS = ("aoi_trace", "numpy", "scipy", "google", "mcap", "numba", "llvmlite", "zstandard", "lz4", "tqdm")

STEPS = """
import time
t0 = time.perf_counter()
import aoi_trace.commands.cli
import aoi_trace.kernel as kernel
from aoi_trace.commands import solved_riccati
from aoi_trace.config import RunConfig
from aoi_trace.simulator import simulate
solved_riccati.install()  # as the command line does
t1 = time.perf_counter()
cfg = RunConfig.build({})
t2 = time.perf_counter()
for _ in simulate(cfg, slots=1_000, seed=1):
    pass
t3 = time.perf_counter()
kernel.load()  # nothing with the C loop; numba's import and its cached loop without it
for _ in simulate(cfg, slots=1_000, seed=1):
    pass
t4 = time.perf_counter()
print(t1 - t0, t2 - t1, t3 - t2, t4 - t3, kernel.compiled_c is not None)
"""


TABLE_SLOTS = 1_000_000
TABLE_MESSAGES = 1_000_000


def import_times(cmd: list[str], env: dict[str, str], repeat: int) -> dict[str, float]:
    """Import self time in seconds per top-level package (the smallest of ``repeat`` runs each)."""
    best: dict[str, float] = {}
    for i in range(repeat):
        proc = subprocess.run([PY, "-X", "importtime", *cmd], env=env, check=True, capture_output=True, text=True)
        run: dict[str, float] = defaultdict(float)
        for line in proc.stderr.splitlines():
            m = re.match(r"import time:\s+(\d+) \|\s+\d+ \|\s*(\S+)", line)
            if m:
                top = m[2].split(".")[0]
                run[top if top in GROUPS else "other"] += int(m[1]) / 1e6
        for k, v in run.items():
            best[k] = v if i == 0 else min(best.get(k, v), v)
    return best


def breakdown(times: dict[str, float]) -> str:
    parts = [f"{k} {times[k] * 1e3:.0f}" for k in (*GROUPS, "other") if times.get(k, 0.0) >= 0.0005]
    return f"imports {sum(times.values()) * 1e3:.0f} ms = " + " + ".join(parts) + " ms"


def steps(env: dict[str, str], repeat: int) -> tuple[list[float], bool]:
    """Median of each step of :data:`STEPS` over ``repeat`` fresh processes, and whether the C loop ran."""
    runs: list[list[float]] = [[], [], [], []]
    c_loop = False
    for _ in range(repeat):
        out = subprocess.run([PY, "-c", STEPS], env=env, check=True, capture_output=True, text=True).stdout.split()
        for r, v in zip(runs, out[:4], strict=True):
            r.append(float(v))
        c_loop = out[4] == "True"
    return [statistics.median(r) for r in runs], c_loop


def commands(env: dict[str, str], tmp: Path, repeat: int) -> None:
    """Issue 24's table: the cold commands a user runs, on a 10⁶-slot log and a 10⁶-message bag."""
    log, bag = tmp / "table.mcap", tmp / "table-bag.mcap"
    make_bag(bag, TABLE_MESSAGES)
    runs = {
        "aoi-trace --help": [*CLI, "--help"],
        "aoi-trace theory": [*CLI, "theory"],
        f"aoi-trace record --slots {TABLE_SLOTS}": [*CLI, "record", "--slots", str(TABLE_SLOTS), "-o", str(log),
                                                    "--force", "--quiet"],
        f"aoi-trace analyze (a {TABLE_SLOTS:,}-slot log)": [*CLI, "analyze", str(log)],
        f"aoi-trace age (a {TABLE_MESSAGES:,}-message bag)": [*CLI, "age", str(bag), "--topic", "/reading"],
    }  # fmt: skip
    cold_runs(f"the commands a user runs: fresh processes, bytecode cached, median (spread) of {repeat}", runs,
              env=env, repeat=repeat)  # fmt: skip


def fixed_costs(env: dict[str, str], tmp: Path, repeat: int) -> None:
    out = ["-o", str(tmp / "startup.mcap")]
    replayed = ["-o", str(tmp / "replayed.mcap"), "--force", "--quiet"]
    runs = {
        "python -c pass": [PY, "-c", "pass"],
        'python -c "import numpy"': [PY, "-c", "import numpy"],
        'python -c "import numpy, scipy.linalg"': [PY, "-c", "import numpy, scipy.linalg"],
        "aoi-trace --help": [*CLI, "--help"],
        "aoi-trace theory": [*CLI, "theory"],
        RECORD_NAME: [*CLI, *RECORD_FLAGS, *out],
        SOLVED_NAME: [*CLI, *RECORD_FLAGS, *out],
        GIVEN_K_NAME: [*CLI, *RECORD_FLAGS, *out, "--K", "0.5"],
        "  the same, numba's loop (first blocks interpreted)": [PY, "-c", NUMBA, *RECORD_FLAGS, *out],
        NUMBA_NAME: [PY, "-c", NUMBA_COMPILED, *RECORD_FLAGS, *out],
        REPLAY_NAME: [*CLI, "replay", out[1], "--policy", "zero-wait", *replayed],
    }
    # a first run's, solving the DARE: the solutions kept nowhere
    envs = {name: {**env, "AOI_TRACE_CACHE": "off"} if name == SOLVED_NAME else env for name in runs}
    subprocess.run(runs[RECORD_NAME], env=env, check=True)  # the log replay reads, before its warm-up run
    # each run once first (outside the timing): the bytecode cache, numba's cache and the solved DARE
    title = f"fixed costs: fresh processes, bytecode cached, median (spread) of {repeat}"
    results = cold_runs(title, runs, env=env, repeat=repeat, envs=envs)
    numpy_s = results['python -c "import numpy"'].median
    scipy_s = results['python -c "import numpy, scipy.linalg"'].median
    print(
        f"  theory: {results['aoi-trace theory'].median / scipy_s:.2f}x numpy and scipy.linalg's import (target "
        f"<= 1.5); fixed cost beyond numpy's import (target < 0.4): record {results[RECORD_NAME].median - numpy_s:.3f}"
        f" s, replay {results[REPLAY_NAME].median - numpy_s:.3f} s; record solving its DARE (a first run) "
        f"{results[SOLVED_NAME].median - numpy_s:.3f} s, with K given {results[GIVEN_K_NAME].median - numpy_s:.3f} s,"
        f" with numba's loop from block 1 {results[NUMBA_NAME].median - numpy_s:.3f} s"
    )
    print(f"  aoi-trace theory:               {breakdown(import_times(['-m', 'aoi_trace', 'theory'], env, 3))}")
    record_imports = import_times(["-m", "aoi_trace", *RECORD_FLAGS, *out], env, 3)
    print(f"  aoi-trace record --slots 1000:  {breakdown(record_imports)}")
    (t_import, t_config, t_first, t_load), c_loop = steps(env, repeat)
    loop = "the C loop" if c_loop else "numba's loop (the C loop was not built)"
    print(
        f"  record's steps in one process ({loop}): import the commands {t_import:.3f} s, build the configuration "
        f"(its DARE kept by an earlier run) {t_config:.3f} s, first 1,000-slot block {t_first:.3f} s; loading the "
        f"compiled loop and a second block {t_load:.3f} s"
    )


def marginal(env: dict[str, str], tmp: Path, lengths: tuple[int, int], repeat: int) -> None:
    """record and analyze at two lengths, cold, against their floors on the same logs."""

    def log(n: int) -> Path:
        return tmp / f"marginal-{n}.mcap"

    print(f"marginal rates: t(N2) - t(N1), cold, median of {repeat}; floors on the same logs, after each run")
    cold_command(
        "aoi-trace record (d = 1, A = 1, geometric:p=0.1, MEAS)",
        lambda n: ["record", *CASE, "--slots", str(n), "-o", str(log(n)), "--force", "--quiet"],
        lengths, repeat=repeat, env=env, floor=compression_floor(log),
    )  # fmt: skip
    cold_command(
        "aoi-trace analyze (the logs that record wrote)",
        lambda n: ["analyze", str(log(n))],
        lengths, repeat=repeat, env=env, floor=decompression_floor(log),
    )  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--repeat", type=int, default=5, help="fresh processes per start-up figure (default 5)")
    ap.add_argument("--marginal-repeat", type=int, default=3, help="runs per length of the marginal rates (default 3)")
    ap.add_argument("--lengths", type=int, nargs=2, default=(4_000_000, 8_000_000), metavar=("N1", "N2"))
    ap.add_argument("--no-marginal", action="store_true", help="no marginal rates")
    ap.add_argument("--table-only", action="store_true", help="the commands a user runs only (issue 24's table)")
    ap.add_argument("--marginal-only", action="store_true", help="the marginal rates only")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="aoi-bench-startup-"))
    try:
        env = environment(tmp)
        print(f"{time.strftime('%Y-%m-%d %H:%M')}, {os.cpu_count()} cores, {load_average()} at the start")
        if not args.marginal_only:
            commands(env, tmp, args.repeat)
            if args.table_only:
                return
            fixed_costs(env, tmp, args.repeat)
        if args.marginal_only or not args.no_marginal:
            short, long = sorted(args.lengths)
            marginal(env, tmp, (short, long), args.marginal_repeat)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
