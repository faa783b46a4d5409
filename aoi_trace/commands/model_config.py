"""The RunConfig of the model flags: ``--config FILE.toml`` and ``--A`` ... ``--objective`` (flags win)."""

from __future__ import annotations

import argparse
from typing import Any

from aoi_trace.commands.args.common import MODEL_KEYS
from aoi_trace.config import RunConfig, load_toml
from aoi_trace.recorders.log_delays import run_config


def model_config(args: argparse.Namespace) -> RunConfig:
    """The RunConfig from ``--config`` and the model flags (flags win); a ``trace:`` log's delays are read
    by :func:`aoi_trace.recorders.log_delays.run_config`."""
    values: dict[str, Any] = load_toml(args.config) if args.config else {}
    for key in MODEL_KEYS:
        flag = vars(args)[key]
        if flag is not None:
            values[key] = flag
    return run_config(values)
