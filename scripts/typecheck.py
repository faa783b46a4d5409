#!/usr/bin/env python3
"""``mypy --strict`` over the installed package layout: aoi_trace, aoi_trace.recorders, aoi_trace.analysis.

usage: python scripts/typecheck.py      (from the project's root; make lint and make test run it)

The package maps ``recorders/`` to ``aoi_trace.recorders`` and ``analysis/`` to ``aoi_trace.analysis``
(pyproject's package-dir), which mypy cannot follow: it names modules by their directories, and the
editable install is an import hook it does not run. So this builds the installed layout as a tree
of symbolic links in ``.mypy_tree/`` (rebuilt every run, so new modules are seen), runs mypy on it
with the ``[tool.mypy]`` settings of pyproject.toml, and prints the errors with the repository's
own paths. Exit status: mypy's.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TREE = ROOT / ".mypy_tree"
LAYOUT = {"aoi_trace/recorders": "recorders", "aoi_trace/analysis": "analysis"}  # as pyproject's package-dir


def build_tree() -> Path:
    if TREE.exists():
        shutil.rmtree(TREE)
    pkg = TREE / "aoi_trace"
    pkg.mkdir(parents=True)
    for entry in (ROOT / "aoi_trace").iterdir():
        if entry.name != "__pycache__":
            (pkg / entry.name).symlink_to(os.path.relpath(entry, pkg))
    for inside, real in LAYOUT.items():
        (TREE / inside).symlink_to(os.path.relpath(ROOT / real, (TREE / inside).parent))
    return pkg


def real_path(line: str) -> str:
    prefix = f"{TREE.name}/"
    if not line.startswith(prefix):
        return line
    line = line[len(prefix) :]
    for inside, real in LAYOUT.items():
        if line.startswith(inside + "/"):
            return real + line[len(inside) :]
    return line


def main() -> int:
    pkg = build_tree()
    mypy = Path(sys.executable).with_name("mypy")
    proc = subprocess.run(
        [str(mypy), str(pkg.relative_to(ROOT))], cwd=ROOT, capture_output=True, text=True, check=False
    )
    for line in (proc.stdout + proc.stderr).splitlines():
        print(real_path(line))
    return proc.returncode


if __name__ == "__main__":
    sys.exit(main())
