"""The simulator's per-slot loop, the network's decisions and the MCAP writer's record fill and reader's
gather, in C (aoi_trace/_kernel.c).

aoi_trace.kernel.c_slot_loop, aoi_trace.kernel.c_decide, aoi_trace.recorders.mcaplog.encode.write_records and
aoi_trace.recorders.mcaplog.records.MessageLayout.gather call them.
"""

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
def decide(
    values: Any,
    clip: bool,
    idle: bool,
    first: Any,
    generated: Any,
    last: Any,
    delays: Any,
    delay_at: Any,
    delay_end: Any,
    loop: Any,
    transmission: Any,
    slot: Any,
    count: int,
    free: int,
    decided: int,
    until: int,
    /,
) -> tuple[int, int, int, int]: ...
def fill_records(buf: Any, offsets: Any, template: Any, columns: tuple[tuple[int, int, Any], ...], /) -> None: ...
def gather_records(
    buf: Any, offsets: Any, head: bytes, size: int, columns: tuple[tuple[int, int, Any], ...], /
) -> bool: ...
