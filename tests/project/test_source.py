"""The package's source: no eval, exec or pickle on any input."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


PACKAGE_DIRS = ("aoi_trace", "recorders", "analysis")


# --------------------------------------------------------------------------- the package
def test_no_eval_exec_or_pickle_on_any_input() -> None:
    pattern = re.compile(
        r"\b(eval|exec|compile)\s*\(|\bpickle\b|\bmarshal\b|\bshelve\b|\bdill\b|yaml\.load\s*\(|"
        r"allow_pickle\s*=\s*True|\b__import__\s*\(|shell\s*=\s*True"
    )
    hits = []
    for directory in PACKAGE_DIRS:
        for path in sorted((ROOT / directory).rglob("*.py")):
            for lineno, line in enumerate(path.read_text().splitlines(), start=1):
                code = line.split("#", 1)[0]
                if pattern.search(code):
                    hits.append(f"{path.relative_to(ROOT)}:{lineno}: {line.strip()}")
    assert hits == []
    assert len(list((ROOT / "aoi_trace").glob("*.py"))) > 10  # the scan saw the package
