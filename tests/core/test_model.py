"""The model (aoi_trace/model.py, aoi_trace/control.py): the LQR gain against closed forms and value iteration."""

from __future__ import annotations

import math

import numpy as np
import pytest

from aoi_trace.model import System


def _scalar_riccati(a: float, b: float, q: float, r: float) -> float:
    """The positive root of b²P² + (r(1-a²) - q b²) P - q r = 0 (the scalar DARE, solved by hand)."""
    c1 = r * (1.0 - a * a) - q * b * b
    return (-c1 + math.sqrt(c1 * c1 + 4.0 * b * b * q * r)) / (2.0 * b * b)


@pytest.mark.parametrize(("a", "b", "q", "r"), [(1.2, 0.5, 2.0, 3.0), (0.9, 1.0, 1.0, 1.0), (1.0, 2.0, 0.5, 7.0)])
def test_scalar_lqr_gain_is_the_closed_form(a: float, b: float, q: float, r: float) -> None:
    """K = a b P / (r + b² P) with P the positive root of the scalar Riccati equation."""
    system = System.build(A=a, B=b, Q=q, R=r)
    P = _scalar_riccati(a, b, q, r)
    assert system.P is not None and system.P[0, 0] == pytest.approx(P, rel=1e-10)
    assert system.K[0, 0] == pytest.approx(a * b * P / (r + b * b * P), rel=1e-10)
    assert abs(a - b * system.K[0, 0]) < 1.0  # the closed loop is stable


def test_matrix_lqr_gain_solves_the_riccati_equation_and_matches_value_iteration() -> None:
    """d = 2, q = 1 with R ≠ I: P satisfies the DARE to rounding, and K equals the limit of the finite-horizon
    Riccati recursion (a second method: value iteration from P = Q)."""
    A = np.array([[1.1, 0.3], [0.0, 0.95]])
    B = np.array([[0.0], [1.0]])
    Q = np.array([[2.0, 0.5], [0.5, 1.0]])
    R = np.array([[4.0]])
    system = System.build(A=A, B=B, Q=Q, R=R)
    P, K = system.P, system.K
    assert P is not None
    residual = Q + A.T @ P @ A - A.T @ P @ B @ np.linalg.inv(R + B.T @ P @ B) @ B.T @ P @ A - P
    assert np.max(np.abs(residual)) < 1e-9 * np.max(np.abs(P))
    Pk = Q.copy()
    for _ in range(2000):
        Pk = Q + A.T @ Pk @ A - A.T @ Pk @ B @ np.linalg.solve(R + B.T @ Pk @ B, B.T @ Pk @ A)
    Kk = np.linalg.solve(R + B.T @ Pk @ B, B.T @ Pk @ A)
    np.testing.assert_allclose(K, Kk, rtol=1e-9)
    assert max(abs(np.linalg.eigvals(A - B @ K))) < 1.0
