"""Model: the configuration keys and their default values, as plain Python (no numerical import).

The CLI's flags and help texts read them (``aoi-trace --help`` imports no numerical library);
:mod:`aoi_trace.config` builds a run from them.
"""

from __future__ import annotations

from typing import Any, Literal, get_args

DEFAULT_MAX_WAIT = 200  # the optimum of the paper's hardest case (p = 0.01) waits 90 slots
#: Every model key (of ``--config`` files, the sweep's [base] and [grid], the model flags) and its default.
DEFAULTS: dict[str, Any] = {
    "A": 1.0,
    "B": None,
    "sigma": 1.0,
    "K": None,
    "Q": None,
    "R": None,
    "channel": "geometric:p=0.1",
    "policy": "zero-wait",
    "max_wait": DEFAULT_MAX_WAIT,
    "objective": "error",
}
MATRIX_KEYS = ("A", "B", "sigma", "K", "Q", "R")
DEFAULT_SLOT_NS = 1_000_000  # 1 ms slots, unless the configuration says otherwise

Objective = Literal["error", "control"]
OBJECTIVES: tuple[Objective, ...] = get_args(Objective)

#: The ROS 2 distributions whose standard message types a rosbag2 ``.db3`` bag is read with (``--ros-distro``).
ROS_DISTROS = ("foxy", "galactic", "humble", "iron", "jazzy", "kilted")
DEFAULT_ROS_DISTRO = "humble"  # the long-term release whose bags are SQLite3 by default
