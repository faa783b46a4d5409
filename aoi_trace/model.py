"""Model: the plant and its controller, a validated system description and the function f(Δ).

docs/theory.md §Slot conventions (the model), §The function f and §Finiteness. Pure functions, no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from aoi_trace.errors import ConfigError

Matrix = NDArray[np.float64]


def as_matrix(value: ArrayLike, name: str, *, square: bool = False) -> Matrix:
    """Convert a scalar, a list or an array into a 2-D float matrix, naming it in errors.

    A scalar becomes a 1×1 matrix, a flat list a column vector.
    """
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{name} must be a number or a matrix of numbers, not {value!r}") from exc
    if arr.ndim == 0:
        arr = arr.reshape(1, 1)
    elif arr.ndim == 1:
        arr = arr.reshape(-1, 1)
    elif arr.ndim != 2:
        raise ConfigError(f"{name} must be a matrix (2-D), got {arr.ndim} dimensions")
    if arr.size == 0:
        raise ConfigError(f"{name} must not be empty")
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f"{name} must contain finite numbers only")
    if square and arr.shape[0] != arr.shape[1]:
        raise ConfigError(f"{name} must be a square matrix, got shape {arr.shape[0]}×{arr.shape[1]}")
    return arr


class SolvedRiccati(Protocol):
    """A store of DARE solutions solved before, on this installation (the command line's:
    ``aoi_trace/commands/solved_riccati.py``, installed with :func:`remember_riccati`).

    ``get`` returns the P that :func:`riccati` solved for these exact matrices, or None; ``put`` keeps
    one. A store must return only what this installation's solver returned, bit for bit, for a log
    depends on every bit of P; :func:`riccati` still takes a stored P only when it solves the
    equation and stabilises the loop.
    """

    def get(self, A: Matrix, B: Matrix, Q: Matrix, R: Matrix) -> Matrix | None: ...

    def put(self, A: Matrix, B: Matrix, Q: Matrix, R: Matrix, P: Matrix) -> None: ...


_solved: SolvedRiccati | None = None


def remember_riccati(store: SolvedRiccati | None) -> None:
    """Let :func:`riccati` take its solutions from ``store`` and keep new ones there (None: solve every time)."""
    global _solved
    _solved = store


def riccati(A: Matrix, B: Matrix, Q: Matrix, R: Matrix) -> Matrix:
    """The stabilising solution P of the discrete algebraic Riccati equation (DARE).

    ``P = Q + AᵀPA - AᵀPB (R + BᵀPB)⁻¹ BᵀPA``, the cost-to-go matrix of the infinite-horizon LQR
    problem of (A, B, Q, R) (docs/theory.md §The control cost). Solved by scipy's
    ``solve_discrete_are``, or taken from the store of :func:`remember_riccati` when it has these
    matrices.

    Parameters
    ----------
    A : (d, d) array
    B : (d, q) array
    Q : (d, d) array, symmetric PSD
    R : (q, q) array, symmetric PD

    Returns
    -------
    P : (d, d) array, symmetric PSD
    """
    store = _solved
    if store is not None:
        P = store.get(A, B, Q, R)
        if P is not None and solves_riccati(A, B, Q, R, P):
            return P
    import scipy.linalg  # imported here: a quarter of a second at start-up

    try:
        P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise ConfigError(f"the LQR problem has no stabilising solution for these A, B, Q, R ({exc})") from exc
    P = np.asarray(P, dtype=np.float64)  # as solved, so that K is the same to the last bit as before
    if store is not None:
        store.put(A, B, Q, R, P)
    return P


def solves_riccati(A: Matrix, B: Matrix, Q: Matrix, R: Matrix, P: Matrix) -> bool:
    """Whether P is a finite symmetric solution of the DARE of (A, B, Q, R), to rounding, whose LQR
    gain stabilises A (the spectral radius of A - BK below 1): the stabilising solution, which is unique."""
    d = A.shape[0]
    if P.shape != (d, d) or P.dtype != np.float64 or not np.all(np.isfinite(P)):
        return False
    scale = max(1.0, float(np.max(np.abs(P))))
    if not np.allclose(P, P.T, rtol=0.0, atol=1e-12 * scale):
        return False
    try:
        K = gain_of(A, B, R, P)
    except np.linalg.LinAlgError:
        return False
    APA = A.T @ P @ A
    residual = Q + APA - A.T @ P @ B @ K - P
    if not float(np.max(np.abs(residual))) <= 1e-8 * max(scale, float(np.max(np.abs(Q))), float(np.max(np.abs(APA)))):
        return False
    return bool(np.max(np.abs(np.linalg.eigvals(A - B @ K))) < 1.0)


def gain_of(A: Matrix, B: Matrix, R: Matrix, P: Matrix) -> Matrix:
    """The LQR gain ``K = (R + BᵀPB)⁻¹ BᵀPA`` of a Riccati solution P (U = -K X)."""
    return np.asarray(np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A), dtype=np.float64)


def same_gain(K: Matrix, other: Matrix) -> bool:
    """Whether two gains agree to rounding (a logged K against the LQR gain of the logged Q, R)."""
    if K.shape != other.shape:
        return False
    scale = max(1.0, float(np.max(np.abs(other))) if other.size else 1.0)
    return bool(np.allclose(K, other, rtol=1e-9, atol=1e-12 * scale))


@dataclass(frozen=True, kw_only=True)
class LqCost:
    """The terms of the control cost ``E[XᵀQX + UᵀRU] = tr(PΣ) + E[f_W(Δ)]`` (docs/theory.md §The control cost).

    Valid when K is the LQR gain of (A, B, Q, R) and the noise is independent of the sampling.

    Attributes
    ----------
    P : (d, d) array
        The DARE solution.
    W : (d, d) array
        ``Kᵀ(R + BᵀPB)K``, the weight of the estimation error in the cost: f_W(Δ) = E[eᵀWe | Δ].
    offset : float
        ``tr(PΣ)``, the cost of the same loop with a perfect estimate.
    """

    P: Matrix
    W: Matrix
    offset: float


@dataclass(frozen=True, kw_only=True)
class System:
    """A validated LTI plant with certainty-equivalence control (docs/theory.md §Slot conventions).

    ``X[n] = A X[n-1] + B U[n-1] + W[n-1]``, ``W ~ N(0, Σ)``, ``U[n] = -K X̂[n]``.

    Attributes
    ----------
    A : (d, d) array
    B : (d, q) array
    Sigma : (d, d) array, symmetric positive semi-definite (Σ)
    K : (q, d) array, the control gain
    Q, R : (d, d) and (q, q) arrays, or None
        The LQR weights when K is their LQR gain (the default); None when K was given.
    P : (d, d) array or None
        The DARE solution of (A, B, Q, R), with Q and R.
    """

    A: Matrix
    B: Matrix
    Sigma: Matrix
    K: Matrix
    Q: Matrix | None = None
    R: Matrix | None = None
    P: Matrix | None = None

    @property
    def d(self) -> int:
        return int(self.A.shape[0])

    @property
    def q(self) -> int:
        return int(self.B.shape[1])

    @classmethod
    def build(
        cls,
        *,
        A: ArrayLike,
        B: ArrayLike | None = None,
        sigma: ArrayLike = 1.0,
        K: ArrayLike | None = None,
        Q: ArrayLike | None = None,
        R: ArrayLike | None = None,
    ) -> System:
        """Validate and normalise a system description.

        Parameters
        ----------
        A : (d, d) array_like or scalar
        B : (d, q) array_like, optional
            Defaults to the d×d identity.
        sigma : scalar or (d, d) array_like
            A scalar s means Σ = s·I (s is the variance σ², not the standard deviation).
        K : (q, d) array_like, optional
            The control gain; when omitted, the LQR gain for Q and R (identities by default).
        Q : (d, d) array_like, optional
        R : (q, q) array_like, optional
        """
        A_m = as_matrix(A, "A", square=True)
        d = A_m.shape[0]
        B_m = np.eye(d) if B is None else as_matrix(B, "B")
        if B_m.shape[0] != d:
            raise ConfigError(f"B must have {d} rows to match A, got {B_m.shape[0]}")
        q = B_m.shape[1]
        Sigma_m = as_matrix(sigma, "sigma", square=True)
        if Sigma_m.shape == (1, 1) and d > 1:
            Sigma_m = Sigma_m[0, 0] * np.eye(d)
        if Sigma_m.shape != (d, d):
            raise ConfigError(f"sigma must be a scalar or a {d}×{d} matrix to match A, got {Sigma_m.shape}")
        check_psd(Sigma_m, "sigma")
        if K is not None:
            if Q is not None or R is not None:
                raise ConfigError("give either K or Q/R, not both")
            K_m = as_matrix(K, "K")
            if K_m.shape == (1, 1) and K_m[0, 0] == 0.0:
                K_m = np.zeros((q, d))  # "--K 0": no control, whatever the dimensions
            if K_m.shape != (q, d):
                raise ConfigError(f"K must be a {q}×{d} matrix to match B and A, got {K_m.shape}")
        else:
            Q_m = np.eye(d) if Q is None else as_matrix(Q, "Q", square=True)
            R_m = np.eye(q) if R is None else as_matrix(R, "R", square=True)
            if Q_m.shape != (d, d):
                raise ConfigError(f"Q must be {d}×{d} to match A, got {Q_m.shape}")
            if R_m.shape != (q, q):
                raise ConfigError(f"R must be {q}×{q} to match B, got {R_m.shape}")
            check_psd(Q_m, "Q")
            check_psd(R_m, "R")
            P_m = riccati(A_m, B_m, Q_m, R_m)
            return cls(A=A_m, B=B_m, Sigma=Sigma_m, K=gain_of(A_m, B_m, R_m, P_m), Q=Q_m, R=R_m, P=P_m)
        return cls(A=A_m, B=B_m, Sigma=Sigma_m, K=K_m)

    @property
    def is_lqr(self) -> bool:
        """Whether K is the LQR gain of the system's (Q, R), so that the control cost has its closed form."""
        return self.P is not None

    def lq_cost(self) -> LqCost:
        """P, W = Kᵀ(R + BᵀPB)K and tr(PΣ) (docs/theory.md §The control cost).

        Raises
        ------
        ConfigError
            When K was given rather than computed from Q and R: the cost it minimises is unknown.
        """
        if self.P is None or self.R is None:
            raise ConfigError(
                "the control cost needs the LQR weights: K was given (--K), so no Q and R say which cost it "
                "minimizes; give --Q and --R instead"
            )
        S = self.R + self.B.T @ self.P @ self.B
        W = self.K.T @ S @ self.K
        return LqCost(P=self.P, W=(W + W.T) / 2.0, offset=float(np.sum(self.P * self.Sigma)))

    def to_json(self) -> dict[str, Any]:
        """The matrices as nested lists, as the MCAP configuration record stores them.

        Q and R are there when K is their LQR gain, so that a log says which cost its controller
        minimizes.
        """
        out: dict[str, Any] = {
            "A": self.A.tolist(),
            "B": self.B.tolist(),
            "Sigma": self.Sigma.tolist(),
            "K": self.K.tolist(),
        }
        if self.Q is not None and self.R is not None:
            out["Q"], out["R"] = self.Q.tolist(), self.R.tolist()
        return out


def check_psd(M: Matrix, name: str) -> None:
    """Raise ConfigError unless M is symmetric positive semi-definite (to rounding)."""
    scale = max(1.0, float(np.max(np.abs(M))))
    if not np.allclose(M, M.T, rtol=0.0, atol=1e-12 * scale):
        raise ConfigError(f"{name} must be symmetric")
    eig_min = float(np.min(np.linalg.eigvalsh(M)))
    if eig_min < -1e-10 * scale:
        raise ConfigError(f"{name} must be positive semi-definite (smallest eigenvalue {eig_min:.3g})")


def spectral_radius(A: Matrix) -> float:
    """ρ(A), the largest eigenvalue modulus."""
    return float(np.max(np.abs(np.linalg.eigvals(A))))


def noise_factor(Sigma: Matrix) -> Matrix:
    """A (d, d) matrix L with L Lᵀ = Σ, valid for singular Σ (from the symmetric eigendecomposition)."""
    eigval, eigvec = np.linalg.eigh(Sigma)
    return np.asarray(eigvec * np.sqrt(np.clip(eigval, 0.0, None)), dtype=np.float64)


def excited_spectral_radius(A: Matrix, Sigma: Matrix) -> float:
    """Spectral radius of A on the subspace the noise reaches (the controllable subspace of (A, Σ^½)).

    This, not ρ(A), is the growth rate of f: a mode the noise never excites adds nothing to the
    error. It is 0 when Σ = 0.
    """
    d = A.shape[0]
    L = noise_factor(Sigma)
    blocks = [L]
    for _ in range(d - 1):
        blocks.append(A @ blocks[-1])
    ctrb = np.hstack(blocks)
    U, s, _ = np.linalg.svd(ctrb)
    rank = int(np.sum(s > 1e-10 * max(1.0, float(s[0]) if s.size else 1.0)))
    if rank == 0:
        return 0.0
    basis = U[:, :rank]
    return spectral_radius(basis.T @ A @ basis)


def f_table(
    A: Matrix, Sigma: Matrix, max_aoi: int, scale: float = 1.0, weight: Matrix | None = None
) -> NDArray[np.float64]:
    """f(Δ) = tr(P_Δ) for Δ = 0 .. max_aoi, divided by ``scale**Δ`` (docs/theory.md §The function f).

    ``P_0 = 0``, ``P_{Δ+1} = A P_Δ Aᵀ + Σ``: the covariance of the estimation error e given Δ,
    computed by this Lyapunov recursion (never by matrix powers). With ``scale = r > 1`` the
    recursion runs on ``P_Δ / r^Δ`` so that f of an unstable A stays in range: the theory divides
    the growth out and multiplies it back only where it is weighted by a small probability.

    With ``weight = W`` (d×d, symmetric PSD), the table is ``f_W(Δ) = tr(W P_Δ) = E[eᵀWe | Δ]
    = Σ_{i<Δ} tr(A^iᵀ W A^i Σ)``, the estimation error's share of the control cost (docs/theory.md
    §The control cost); ``weight = None`` is W = I.

    Returns
    -------
    f : (max_aoi + 1,) float64
    """
    if max_aoi < 0:
        raise ConfigError(f"max_aoi must be >= 0, got {max_aoi}")
    d = A.shape[0]
    out = np.empty(max_aoi + 1)
    out[0] = 0.0
    inv = 1.0 / scale
    if weight is not None and not np.any(weight):
        out[1:] = 0.0  # W = 0 (no control): no term, even where P_Δ leaves double range
        return out
    if d == 1:
        # scalar case: the same recursion, p ← (a² p + s) / r, without matrix overhead
        a, s = float(A[0, 0]), float(Sigma[0, 0])
        w = 1.0 if weight is None else float(weight[0, 0])
        a2 = a * a  # inf past 1e154, not an OverflowError as a ** 2 would be
        p = 0.0
        for i in range(1, max_aoi + 1):
            p = ((a2 * p if p else 0.0) + s) * inv  # p = 0: no inf · 0
            s *= inv
            out[i] = w * p
        return out
    P = np.zeros((d, d))
    S = Sigma.copy()
    with np.errstate(over="ignore", invalid="ignore"):
        for i in range(1, max_aoi + 1):
            P = (A @ P @ A.T + S) * inv
            S *= inv
            out[i] = np.trace(P) if weight is None else np.sum(weight * P)  # tr(WP), W and P symmetric
    out[np.isnan(out)] = np.inf
    return out


class FTable:
    """f(Δ) from A and Σ (or f_W(Δ) with a ``weight`` W), extended on demand as larger AoI values appear."""

    def __init__(self, A: Matrix, Sigma: Matrix, weight: Matrix | None = None) -> None:
        self.A, self.Sigma, self.weight = A, Sigma, weight
        self.values = f_table(A, Sigma, 256, weight=weight)

    def __call__(self, aoi: NDArray[np.int64]) -> Matrix:
        top = int(aoi.max()) if aoi.size else 0
        if top >= self.values.size:
            self.values = f_table(self.A, self.Sigma, max(top, 2 * self.values.size), weight=self.weight)
        return self.values[aoi]

    def F(self, m: NDArray[np.int64]) -> Matrix:
        """F(m) = Σ_{j<m} f(j)."""
        top = int(m.max()) if m.size else 0
        if top >= self.values.size:
            self.values = f_table(self.A, self.Sigma, max(top, 2 * self.values.size), weight=self.weight)
        cum = np.concatenate(([0.0], np.cumsum(self.values)))
        return cum[m]
