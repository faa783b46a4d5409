"""The command line's memory policy (aoi_trace/commands/memory.py): freed buffers are reused, not faulted in again."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

from aoi_trace.commands.memory import keep_freed_memory

CHURN = textwrap.dedent(
    """
    import resource, sys, threading
    import numpy as np
    from aoi_trace.commands.memory import keep_freed_memory

    if sys.argv[1] == "keep":
        assert keep_freed_memory()

    def faults():
        return resource.getrusage(resource.RUSAGE_SELF).ru_minflt

    def churn():
        # what record and analyze do per chunk: buffers of about a mebibyte, a few alive at a time
        alive = []
        for i in range(300):
            alive.append(np.ones((1 << 20) + (i % 7) * 4096, dtype=np.uint8))
            if len(alive) > 3:
                alive.pop(0)

    for _ in range(2):  # warm up both heaps (a worker thread's and the main one)
        worker = threading.Thread(target=churn)
        worker.start()
        worker.join()
    before = faults()
    worker = threading.Thread(target=churn)
    worker.start()
    worker.join()
    churn()
    print(faults() - before)
    """
)
PAGES_TOUCHED = 2 * 300 * (1 << 20) // 4096  # two churns of 300 buffers of at least 1 MiB


def faults_of_churn(policy: str) -> int:
    cmd = [sys.executable, "-c", CHURN, policy]
    proc = subprocess.run(cmd, capture_output=True, text=True, check=True, timeout=120)
    return int(proc.stdout)


@pytest.mark.skipif(not keep_freed_memory(), reason="not glibc: the policy does not apply")
def test_freed_buffers_are_reused_not_faulted_in_again() -> None:
    kept = faults_of_churn("keep")
    # nearly every buffer lands on pages touched before (glibc's own thresholds, which hand the
    # memory back, gave 33,000 faults here: a fifth of the pages)
    assert kept < PAGES_TOUCHED / 20
