"""Analyze: the slots of a run as a pandas DataFrame, for a notebook (docs/python-api.md).

:func:`slots_frame` takes blocks from anywhere — :func:`aoi_trace.simulator.simulate` or a log's
:meth:`~aoi_trace.recorders.mcaplog.reader.LogReader.blocks` — and gives one row per slot: the columns
of ``LogReader.to_pandas()["slots"]`` and the squared estimation error. It holds the whole run in
memory.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from aoi_trace.block import Block
from aoi_trace.errors import ConfigError

if TYPE_CHECKING:
    import pandas


def slots_frame(blocks: Iterable[Block]) -> pandas.DataFrame:
    """One row per slot of consecutive blocks.

    Parameters
    ----------
    blocks : iterable of Block
        A run's blocks, in slot order (all of the same dimensions).

    Returns
    -------
    pandas.DataFrame
        ``slot``; ``x_0`` .. ``x_{d-1}`` (the state X), ``u_0`` .. (the control U), ``x_hat_0`` ..
        (the estimate X̂); ``aoi`` (Δ, slots); ``w_0`` .. (the noise W) when every block holds it;
        and ``sq_error``, ``||x - x̂||²``, whose time average is the estimation error J.
    """
    import pandas as pd  # heavy to import, and only this function of the module needs it

    items = list(blocks)
    if not items:
        raise ConfigError("no blocks: a run has at least one slot")
    noise = all(b.w is not None for b in items)
    columns: dict[str, NDArray[Any]] = {"slot": np.concatenate([b.slot for b in items])}
    for name in ("x", "u", "x_hat", "aoi", "w"):
        if name == "w" and not noise:
            continue
        values = np.concatenate([getattr(b, name) for b in items])
        if values.ndim == 1:
            columns[name] = values
        else:
            columns.update({f"{name}_{j}": values[:, j] for j in range(values.shape[1])})
    err = np.concatenate([b.x - b.x_hat for b in items])
    columns["sq_error"] = np.einsum("ij,ij->i", err, err)
    return pd.DataFrame(columns)
