"""Figures (analysis/figures.py): the error-vs-p points pair the policies on common random numbers."""

from __future__ import annotations

import math

import pytest

from aoi_trace.analysis.figures import error_vs_p_point


# --------------------------------------------------------------------------- 3. figures
def test_error_vs_p_pairs_the_policies_on_common_random_numbers() -> None:
    """The relative panels of `figure error-vs-p`: the three policies run on the same draws, so a policy
    whose table equals zero-wait's in stationarity has a ratio of exactly 1, and MEAS's paired interval is
    far narrower than the unpaired one (A = 0.5, p = 0.2: the optimum is zero-wait there)."""
    pt = error_vs_p_point(0.5, 0.2, slots=60_000, seed=4)
    assert pt.theory["optimal"] == pytest.approx(pt.theory["zero-wait"], rel=1e-12)
    assert pt.ratio["optimal"] == 1.0 and pt.ratio_half["optimal"] == 0.0
    assert pt.ratio["zero-wait"] == 1.0
    unpaired = math.hypot(pt.half["meas"], pt.half["zero-wait"]) / pt.mean["zero-wait"]
    assert 0 < pt.ratio_half["meas"] < unpaired / 3
    # the interval is the batch means' t interval of ||e_meas||² - R ||e_zw||², scaled by the zero-wait mean
    assert abs(pt.ratio["meas"] - pt.theory["meas"] / pt.theory["zero-wait"]) < 3 * pt.ratio_half["meas"]
