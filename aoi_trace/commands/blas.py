"""The command line's BLAS: one thread, unless the user's environment says how many.

numpy's and scipy's wheels each load an OpenBLAS that starts a thread per further core when it is
loaded. Those threads spin, waiting for work, for a while after they start and after each call
that woke them: on a 2-core machine they take CPU time from the command's own threads (record's
compression, analyze's reading child) and from every other process. The toolkit's matrices are
d × d with d of a plant (a few to a few tens), below the sizes at which OpenBLAS splits a call
between threads, so the threads never do any work of ours; one BLAS thread computes the same bits.
Measured: ``aoi-trace theory`` used 0.1–0.3 s less CPU, and ``analyze`` of a 4·10⁶-slot log
0.2 s less (docs/performance.md §Start-up). Sweep's Dask workers inherit the setting.

Set ``OPENBLAS_NUM_THREADS`` (or ``MKL_NUM_THREADS``, or ``OMP_NUM_THREADS``) to choose otherwise.
The Python API changes nothing: a program that imports aoi_trace keeps its own BLAS.
"""

from __future__ import annotations

import os
import sys

#: Any of these set by the user: their choice stands.
THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS")


def one_blas_thread() -> bool:
    """Ask for one BLAS thread (before numpy is imported); whether it did."""
    if "numpy" in sys.modules or any(v in os.environ for v in THREAD_VARIABLES):
        return False
    os.environ["OPENBLAS_NUM_THREADS"] = os.environ["MKL_NUM_THREADS"] = "1"
    return True


__all__ = ["THREAD_VARIABLES", "one_blas_thread"]
