"""The simulator's per-slot loop in C (aoi_trace/_kernel.c): aoi_trace.kernel.c_slot_loop calls it."""

from typing import Any

def slot_loop(
    A: Any,
    A_cl: Any,
    BK: Any,
    K: Any,
    w_prev: Any,
    restart_z: Any,
    departure: Any,
    departure_age: Any,
    z: Any,
    e: Any,
    x0: Any,
    aoi0: int,
    x: Any,
    x_hat: Any,
    u: Any,
    aoi: Any,
    /,
) -> None: ...
