"""Start-up: what ``aoi-trace theory`` and ``aoi-trace record --slots 1000`` spend before their work.

usage: python benchmarks/bench_startup.py [--repeat R]

Every run is a fresh process, as a user's is. Bytecode is cached (in a temporary
``PYTHONPYCACHEPREFIX``, warmed by one run first) even where the environment says not to write it,
so that the figures are those of an installed package. Prints, on this machine, best of
``--repeat``:

- the wall and CPU time of ``python -c pass`` (the interpreter alone), of ``aoi-trace theory`` and
  of ``aoi-trace record --slots 1000``, the latter also with the slot loop compiled from the first
  block (``INTERPRET_WORK = 0``: what every record paid before short runs were interpreted);
- where the imports go (``python -X importtime``, self times summed per top-level package, so they
  add up): the package's own modules, numpy, scipy (the DARE of the default LQR gain), protobuf,
  mcap, numba and the rest;
- in one process, the steps of a record: importing the commands, building the configuration,
  the first 1,000-slot block interpreted, and, what a long run still pays once, importing numba
  and loading its cached loop.
"""

from __future__ import annotations

import argparse
import os
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

PY = sys.executable
RECORD_FLAGS = ["record", "--slots", "1000", "--force", "--quiet"]
COMPILED = "import aoi_trace.kernel as k, aoi_trace.commands.cli as c; k.INTERPRET_WORK = 0; exit(c.main())"
GROUPS = ("aoi_trace", "numpy", "scipy", "google", "mcap", "numba", "llvmlite", "zstandard", "lz4", "tqdm")

STEPS = """
import time
t0 = time.perf_counter()
import aoi_trace.commands.cli
import aoi_trace.kernel as kernel
from aoi_trace.config import RunConfig
from aoi_trace.simulator import simulate
t1 = time.perf_counter()
cfg = RunConfig.build({})
t2 = time.perf_counter()
for _ in simulate(cfg, slots=1_000, seed=1):
    pass
t3 = time.perf_counter()
kernel.load()  # numba's import; its first call below loads the cached loop
for _ in simulate(cfg, slots=1_000, seed=1):
    pass
t4 = time.perf_counter()
print(t1 - t0, t2 - t1, t3 - t2, t4 - t3)
"""


def environment(pycache: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env["PYTHONPYCACHEPREFIX"] = str(pycache)
    return env


def timed(cmd: list[str], env: dict[str, str], repeat: int) -> tuple[float, float]:
    """Best wall and best CPU (user + system) seconds of ``cmd`` over ``repeat`` fresh processes."""
    best_wall = best_cpu = float("inf")
    for _ in range(repeat):
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t = time.perf_counter()
        subprocess.run(cmd, env=env, check=True, stdout=subprocess.DEVNULL)
        wall = time.perf_counter() - t
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
        best_wall, best_cpu = min(best_wall, wall), min(best_cpu, cpu)
    return best_wall, best_cpu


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


def steps(env: dict[str, str], repeat: int) -> list[float]:
    """Best of each step of :data:`STEPS` over ``repeat`` fresh processes."""
    best = [float("inf")] * 4
    for _ in range(repeat):
        out = subprocess.run([PY, "-c", STEPS], env=env, check=True, capture_output=True, text=True).stdout
        best = [min(b, float(v)) for b, v in zip(best, out.split(), strict=True)]
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--repeat", type=int, default=5, help="fresh processes per figure, best kept (default 5)")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="aoi-bench-startup-"))
    try:
        env = environment(tmp / "pycache")
        cli = [PY, "-m", "aoi_trace"]
        out = ["-o", str(tmp / "startup.mcap")]
        runs = {
            "python -c pass": [PY, "-c", "pass"],
            "aoi-trace theory": [*cli, "theory"],
            "aoi-trace record --slots 1000": [*cli, *RECORD_FLAGS, *out],
            "  the same, loop compiled from block 1": [PY, "-c", COMPILED, *RECORD_FLAGS, *out],
        }
        for cmd in runs.values():  # write the bytecode cache and numba's, outside the timing
            subprocess.run(cmd, env=env, check=True, stdout=subprocess.DEVNULL)
        print(f"fresh processes, bytecode cached, best of {args.repeat}")
        for name, cmd in runs.items():
            wall, cpu = timed(cmd, env, args.repeat)
            print(f"{name:40s} {wall:6.3f} s wall  {cpu:6.3f} s CPU")
        print(f"aoi-trace theory:               {breakdown(import_times(['-m', 'aoi_trace', 'theory'], env, 3))}")
        record_imports = import_times(["-m", "aoi_trace", *RECORD_FLAGS, *out], env, 3)
        print(f"aoi-trace record --slots 1000:  {breakdown(record_imports)}")
        t_import, t_config, t_first, t_numba = steps(env, args.repeat)
        print(
            f"record's steps in one process: import the commands {t_import:.3f} s, build the configuration "
            f"(scipy's DARE) {t_config:.3f} s, first 1,000-slot block interpreted {t_first:.3f} s; "
            f"what a long run pays once more: numba and its cached loop {t_numba:.3f} s"
        )
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
