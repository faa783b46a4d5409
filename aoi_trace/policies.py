"""Sampling policies as wait tables g(y), y = 0, 1, ... (docs/theory.md §MEAS, §The exact optimum).

The wait G_k = g(Y_{k-1}) is chosen when packet k-1 departs; ``g(0)`` is the first wait G_1.
A policy is a table ``waits[y]`` for y = 0 .. max(support), with 0 <= g <= M; for a y beyond the
table (a draw past the truncated support) the last entry applies.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from numpy.typing import NDArray

from aoi_trace.channels import Pmf
from aoi_trace.errors import ConfigError
from aoi_trace.theory import Renewal, check_waits, ef_delta

IntArray = NDArray[np.int64]

POLICY_FORMS = ("zero-wait", "constant:g=…", "threshold:beta=…", "meas", "optimal")


@dataclass(frozen=True, kw_only=True)
class Policy:
    """A computed wait table.

    Attributes
    ----------
    spec : str
        The CLI string form (``"meas"``, ``"threshold:beta=8.5"``, ...).
    waits : (N + 1,) int64
        g(y) for y = 0 .. N.
    beta : float or None
        The threshold β of ``meas`` and ``threshold`` policies.
    """

    spec: str
    waits: IntArray
    beta: float | None = None

    def __call__(self, y: IntArray) -> IntArray:
        """g(y) for an array of transmission times (the last entry beyond the table)."""
        return self.waits[np.minimum(y, self.waits.size - 1)]

    def table(self, pmf: Pmf, count: int = 50) -> list[tuple[int, int]]:
        """``[y, g(y)]`` pairs for y = 0 and the first ``count - 1`` points of the support."""
        ys = np.concatenate(([0], pmf.support[: count - 1]))
        return [(int(y), int(g)) for y, g in zip(ys, self(ys), strict=True)]


def meas_beta(pmf: Pmf, tol: float = 1e-12) -> float:
    """β of MEAS (the paper's Algorithm 1): the root of ``o(β) = E[max(Y,β)²] - 2β E[max(Y,β)]``.

    ``o`` is decreasing with ``o(0) = E[Y²] > 0`` and ``o(max Y) = -(max Y)² < 0``, so the
    bisection keeps the root bracketed by raising the *lower* end while ``o > 0``. The paper's
    printed update ("if o >= 0, u := β") moves the other end and walks away from the root; this is
    the corrected direction (docs/theory.md §MEAS).
    """
    y = pmf.support.astype(np.float64)
    lo, hi = 0.0, float(y[-1])

    def o(beta: float) -> float:
        s = np.maximum(y, beta)
        return float(pmf.prob @ s**2) - 2.0 * beta * float(pmf.prob @ s)

    while hi - lo > tol * max(1.0, hi):
        mid = 0.5 * (lo + hi)
        if o(mid) > 0.0:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def _clip(waits: NDArray[np.float64] | IntArray, max_wait: int) -> IntArray:
    return np.clip(waits, 0, max_wait).astype(np.int64)


def zero_wait(n: int) -> Policy:
    return Policy(spec="zero-wait", waits=np.zeros(n + 1, dtype=np.int64))


_ARGMIN_ELEMENTS = 1 << 22  # the (y, G) block of one argmin step: 32 MB of float64


def optimal(terms: Renewal, max_iter: int = 200) -> Policy:
    """The exact optimum of P̃ over stationary randomized policies, by Dinkelbach iteration.

    For a ratio λ, the best wait for each y minimises ``H(y + G) - λ G`` over G ∈ 0..M (a sliding
    window over H, ``H(m) = E[F(m + Y')]``); λ is then set to the ratio of that policy. λ decreases strictly until the
    policy repeats, which is the global optimum (the problem is linear-fractional, so a
    deterministic table attains it). When E[f(Δ)] is infinite for every policy, the zero-wait
    table is returned.
    """
    n, m = terms.max_y, terms.max_wait
    if not terms.finite:
        return Policy(spec="optimal", waits=zero_wait(n).waits)
    # H(y+G) - λG, divided by r^y: r^G H_s[y+G] - λ G r^-y (window[y, G] = H_s[y + G], a view)
    window = sliding_window_view(terms.H_scaled, m + 1)
    powers = terms.growth_powers()
    steps = np.arange(m + 1, dtype=np.float64)
    decay = np.exp(-np.arange(n + 1) * np.log(terms.growth))[:, None]
    rows = max(1, _ARGMIN_ELEMENTS // (m + 1))  # rows of y per step: memory stays bounded for any M

    def best_waits(lam: float) -> IntArray:
        out = np.empty(n + 1, dtype=np.int64)
        for lo in range(0, n + 1, rows):
            hi = min(lo + rows, n + 1)
            out[lo:hi] = np.argmin(window[lo:hi] * powers - lam * decay[lo:hi] * steps, axis=1)
        return out

    waits = np.zeros(n + 1, dtype=np.int64)
    lam = ef_delta(terms, waits)
    for _ in range(max_iter):
        new = best_waits(lam)
        new_lam = ef_delta(terms, new)
        if np.array_equal(new, waits) or new_lam >= lam:
            break
        waits, lam = new, new_lam
    return Policy(spec="optimal", waits=waits)


def parse_policy(text: str, terms: Renewal, pmf: Pmf) -> Policy:
    """Build the policy named by a CLI string for one channel.

    Parameters
    ----------
    text : str
        ``zero-wait``, ``constant:g=…``, ``threshold:beta=…``, ``meas`` or ``optimal``.
    terms : Renewal
        The renewal tables of the system and channel (``optimal`` minimises E[f(Δ)] with them).
    pmf : Pmf
        The channel's pmf for E[Δ] (untruncated by the growth of f), which ``meas`` uses.
    """
    name, _, body = text.strip().partition(":")
    name = name.strip().lower()
    m = terms.max_wait
    n = max(terms.max_y, int(pmf.support[-1]))
    y = np.arange(n + 1, dtype=np.float64)
    key, _, value = body.partition("=")
    if name in ("zero-wait", "optimal", "meas") and body:
        raise ConfigError(f"policy {name!r} takes no parameters, got {text!r}")
    if name == "zero-wait":
        return zero_wait(n)
    if name == "constant":
        g = _number(key, value, "g", text)
        if not float(g).is_integer() or not 0 <= g <= m:
            raise ConfigError(f"constant: g must be an integer in 0 .. max_wait = {m}, got {value}")
        return Policy(spec=f"constant:g={int(g)}", waits=np.full(n + 1, int(g), dtype=np.int64))
    if name == "threshold":
        beta = _number(key, value, "beta", text)
        if not (beta >= 0 and math.isfinite(beta)):
            raise ConfigError(f"threshold: beta must be a number >= 0, got {value}")
        waits = _clip(np.ceil(beta - y), m)
        return Policy(spec=f"threshold:beta={beta!r}", waits=waits, beta=beta)
    if name == "meas":
        beta = meas_beta(pmf)
        return Policy(spec="meas", waits=_clip(np.floor(np.maximum(beta - y, 0.0)), m), beta=beta)
    if name == "optimal":
        policy = optimal(terms)
        if policy.waits.size < n + 1:  # extend to the E[Δ] support with zero waits
            waits = np.concatenate((policy.waits, np.zeros(n + 1 - policy.waits.size, dtype=np.int64)))
            policy = Policy(spec="optimal", waits=waits)
        return policy
    raise ConfigError(f"unknown policy {text!r} (known: {', '.join(POLICY_FORMS)})")


def _number(key: str, value: str, expected: str, text: str) -> float:
    if key.strip() != expected:
        raise ConfigError(f"policy {text!r}: expected {expected}=…")
    try:
        return float(value)
    except ValueError as exc:
        raise ConfigError(f"policy {text!r}: {expected} must be a number, got {value!r}") from exc


def table_waits(waits: IntArray, max_wait: int) -> Policy:
    """A policy from an explicit table (used by the brute-force checks and by replay)."""
    return Policy(spec="table", waits=check_waits(waits, max_wait))
