"""Sampling policies (aoi_trace/policies.py): MEAS's floor and the threshold's ceiling of the same β."""

from __future__ import annotations

import numpy as np
import pytest
from geometric_closed_forms import meas_beta, meas_e_delta

from aoi_trace.config import RunConfig
from aoi_trace.theory import ef_delta


# --------------------------------------------------------------------------- 4. MEAS's rounding and the paper's Table 1
def test_meas_floors_and_threshold_ceils_the_same_beta() -> None:
    """`meas` floors β - y (the paper's rounding); `threshold:beta=β` takes the ceiling of the same β."""
    p = 0.1
    beta = meas_beta(p)
    meas = RunConfig.build({"A": 1.0, "channel": f"geometric:p={p}", "policy": "meas"})
    ceil = RunConfig.build({"A": 1.0, "channel": f"geometric:p={p}", "policy": f"threshold:beta={beta!r}"})
    ys = np.arange(0, 12)
    np.testing.assert_array_equal(meas.policy(ys), np.floor(np.maximum(beta - ys, 0)))
    np.testing.assert_array_equal(ceil.policy(ys), np.ceil(np.maximum(beta - ys, 0)))
    assert ef_delta(meas.terms, meas.policy.waits) == pytest.approx(meas_e_delta(p, "floor"), abs=1e-9)
    assert ef_delta(ceil.terms, ceil.policy.waits) == pytest.approx(meas_e_delta(p, "ceil"), abs=1e-9)
