"""Model/theory: sampling policies as wait tables g(y), y = 0, 1, ... (docs/theory.md §MEAS, §The exact optimum).

The wait G_k = g(Y_{k-1}) is chosen when packet k-1 departs; ``g(0)`` is the first wait G_1.
A policy is a table ``waits[y]`` for y = 0 .. max(support), with 0 <= g <= M; for a y beyond the
table (a draw past the truncated support) the last entry applies.

One policy is not a table: ``error-threshold:delta=δ`` (event-triggered sampling) sends a sample as
soon as the estimation error ``||x - x̂||²`` exceeds δ at a free channel, and at the latest M slots
after the last delivery. Its wait depends on the state, not on Y alone, so Theorem 1 does not hold
for it; :attr:`Policy.state_aware` says so, and the simulator runs it through
:mod:`aoi_trace.triggered`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from aoi_trace.arrays import IntArray
from aoi_trace.channels import MAX_SUPPORT, Pmf
from aoi_trace.errors import ConfigError
from aoi_trace.theory import Renewal, ef_delta

POLICY_FORMS = (
    "zero-wait",
    "constant:g=…",
    "threshold:beta=…",
    "meas",
    "optimal",
    "table:0=g,y=g,…",
    "error-threshold:delta=…",
)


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
    delta : float or None
        ``error-threshold``: the level δ of ``||x - x̂||²`` that triggers a sample. Its ``waits`` are
        then the earliest it can send (0) and ``max_wait`` the latest (M); the wait itself is
        decided on the state.
    max_wait : int or None
        ``error-threshold``: M, the latest wait after a delivery (slots).
    """

    spec: str
    waits: IntArray
    beta: float | None = None
    delta: float | None = None
    max_wait: int | None = None

    @property
    def state_aware(self) -> bool:
        """Whether the wait depends on the state (``error-threshold``): then Theorem 1 does not hold."""
        return self.delta is not None

    def __call__(self, y: IntArray) -> IntArray:
        """g(y) for an array of transmission times (the last entry beyond the table)."""
        return self.waits[np.minimum(y, self.waits.size - 1)]

    def table(self, pmf: Pmf, count: int = 50) -> list[tuple[int, int]]:
        """``[y, g(y)]`` pairs for y = 0 and the first ``count - 1`` points of the support."""
        ys = np.concatenate(([0], pmf.support[: count - 1]))
        return [(int(y), int(g)) for y, g in zip(ys, self(ys), strict=True)]


STATE_AWARE_POLICIES = ("error-threshold",)


def is_state_aware_spec(spec: object) -> bool:
    """Whether a policy string (a logged ``policy``, say) names a state-aware policy, without building it."""
    return isinstance(spec, str) and spec.strip().partition(":")[0].strip().lower() in STATE_AWARE_POLICIES


def state_aware_reason(spec: str, *, error_converges: bool = True) -> str:
    """Why Theorem 1 does not hold for a state-aware policy or schedule (``error-threshold``, ``max-error-state``).

    ``error_converges`` is False where E[f(Δ)] is infinite for the run (past docs/theory.md
    §Finiteness's boundary): the error's average then has no interval either, and the sentence says so.
    """
    measured = (
        "the error's interval is the measurement"
        if error_converges
        else "the error is known only from the measurement, whose average does not converge here (E[f(Δ)] is "
        "infinite), so it has no interval"
    )
    return (
        f"{spec} decides when to sample from the estimation error, which the sensor knows, so the error given "
        f"the AoI is not f(Δ) and Theorem 1 (error = E[f(Δ)]) does not hold; there is no closed form, and {measured}"
    )


def require_closed_form(policy: Policy) -> None:
    """Refuse, in a sentence, the theory or wait table of a state-aware policy (``error-threshold``)."""
    if policy.state_aware:
        raise ConfigError(
            f"{policy.spec} has no closed form: it decides when to sample from the estimation error, so Theorem 1 "
            "does not hold and it has no wait table g(y); record a run and analyze it "
            "(docs/simulate-and-analyze.md §Event-triggered sampling)"
        )


def meas_beta(pmf: Pmf, tol: float = 1e-12) -> float:
    """β of MEAS (the paper's Algorithm 1): the root of ``o(β) = E[max(Y,β)²] - 2β E[max(Y,β)]``.

    MEAS is defined on the marginal law of one transmission time, ``pmf``: for a channel with
    memory (a trace, a Markov channel) it ignores the pair law, as the paper's i.i.d. model does.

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


def _row_blocks(counts: IntArray, width: int) -> list[tuple[int, int]]:
    """Blocks ``[lo, hi)`` of previous times y whose entries times ``width`` stay near ``_ARGMIN_ELEMENTS``."""
    per = max(1, _ARGMIN_ELEMENTS // width)  # entries of the law (rows of one H window each) per block
    ends = np.cumsum(counts)
    blocks, lo = [], 0
    while lo < counts.size:
        done = int(ends[lo - 1]) if lo else 0
        hi = max(lo + 1, int(np.searchsorted(ends, done + per, side="right")))
        blocks.append((lo, min(hi, counts.size)))
        lo = hi
    return blocks


def optimal(terms: Renewal, max_iter: int = 200) -> Policy:
    """The exact optimum of P̃ over stationary randomized policies g(y), by Dinkelbach iteration.

    For a ratio λ, the best wait for each y minimises ``H(y, y + G) - λ G`` over G ∈ 0..M, with
    ``H(y, m) = E[F(m + Y_k) | Y_{k-1} = y]`` under the pair law (for i.i.d. delays H does not
    depend on y: a sliding window over one table); λ is then set to the ratio of that policy. λ
    decreases strictly until the policy repeats, which is the global optimum (the problem is
    linear-fractional and separable in y, so a deterministic table attains it; docs/theory.md §The
    exact optimum and §Delays with memory). For a first-order Markov delay sequence y is a
    sufficient state and the table is optimal among all causal policies; for a hidden-state
    channel it is the best g(y). When E[f(Δ)] is infinite for every policy, the zero-wait table
    is returned.
    """
    n, m = terms.max_y, terms.max_wait
    if not terms.finite:
        return Policy(spec="optimal", waits=zero_wait(n).waits)
    # H(y, y+G) - λG, divided by r^y: r^G H_s(y, y+G) - λ G r^-y (window[y, G] = H_s(y, y + G))
    powers = terms.growth_powers()
    steps = np.arange(m + 1, dtype=np.float64)
    decay = np.exp(-np.arange(n + 1) * np.log(terms.growth))[:, None]
    blocks = _row_blocks(terms.entry_counts(), m + 1)  # memory stays bounded for any M
    kept = [terms.conditional_window(lo, hi) for lo, hi in blocks] if len(blocks) == 1 else None

    def best_waits(lam: float) -> IntArray:
        out = np.empty(n + 1, dtype=np.int64)
        for i, (lo, hi) in enumerate(blocks):
            window = kept[i] if kept is not None else terms.conditional_window(lo, hi)
            out[lo:hi] = np.argmin(window * powers - lam * decay[lo:hi] * steps, axis=1)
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


def table_spec(waits: IntArray) -> str:
    """A wait table as the policy string ``table:0=g0,y1=g1,…``: the y where g changes, and its new value.

    ``parse_policy`` reads it back to the same table (g of the largest listed y at or below y),
    so a table fitted on one channel can be run on another.
    """
    waits = np.asarray(waits, dtype=np.int64)
    change = np.flatnonzero(np.concatenate(([True], waits[1:] != waits[:-1])))
    return "table:" + ",".join(f"{int(y)}={int(waits[y])}" for y in change)


def parse_policy(text: str, terms: Renewal, pmf: Pmf) -> Policy:
    """Build the policy named by a CLI string for one channel.

    Parameters
    ----------
    text : str
        ``zero-wait``, ``constant:g=…``, ``threshold:beta=…``, ``meas``, ``optimal``,
        ``table:0=g0,y1=g1,…`` (g of the largest listed y at or below y; :func:`table_spec`) or
        ``error-threshold:delta=δ`` (a sample when ``||x - x̂||² > δ``, at the latest M slots after a delivery).
    terms : Renewal
        The renewal tables of the system and channel (``optimal`` minimises E[f(Δ)] under their
        pair law).
    pmf : Pmf
        The channel's marginal pmf (untruncated by the growth of f), which ``meas`` uses.
    """
    name, _, body = text.strip().partition(":")
    name = name.strip().lower()
    m = terms.max_wait
    n = max(terms.max_y, int(pmf.support[-1]))
    y = np.arange(n + 1, dtype=np.float64)
    key, _, value = body.partition("=")
    keys = [part.partition("=")[0].strip() for part in body.split(",")]
    # the second of a key given twice would silently win
    if name in ("constant", "threshold", "error-threshold") and len(keys) > len(set(keys)):
        raise ConfigError(f"policy {text!r}: {next(k for k in keys if keys.count(k) > 1)} is given twice")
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
    if name == "table":
        return _table(body, text, n, m)
    if name == "error-threshold":
        delta = _number(key, value, "delta", text)
        if not (delta > 0 and math.isfinite(delta)):
            raise ConfigError(
                f"error-threshold: delta must be a number > 0 (the level of ||x - x̂||² that triggers a sample), "
                f"got {value.strip()}"
            )
        return Policy(
            spec=f"error-threshold:delta={delta!r}", waits=np.zeros(n + 1, dtype=np.int64), delta=delta, max_wait=m
        )
    if name == "optimal":
        policy = optimal(terms)
        if policy.waits.size < n + 1:  # extend to the E[Δ] support with zero waits
            waits = np.concatenate((policy.waits, np.zeros(n + 1 - policy.waits.size, dtype=np.int64)))
            policy = Policy(spec="optimal", waits=waits)
        return policy
    raise ConfigError(f"unknown policy {text!r} (known: {', '.join(POLICY_FORMS)})")


def _table(body: str, text: str, n: int, max_wait: int) -> Policy:
    """``table:0=g0,y1=g1,…``: g(y) is the g of the largest listed y at or below y (of the first below it)."""
    points: dict[int, int] = {}
    for part in body.split(","):
        key, sep, value = part.partition("=")
        try:
            y, g = int(key), int(value)
        except ValueError:
            raise ConfigError(
                f"policy {text[:60]!r}: a table is y=g pairs of integers, such as table:0=3,2=1,4=0; got {part[:30]!r}"
            ) from None
        if not sep or y < 0 or y in points:
            raise ConfigError(f"policy {text[:60]!r}: each y >= 0 of a table is listed once, as y=g")
        if not 0 <= g <= max_wait:
            raise ConfigError(f"policy {text[:60]!r}: the wait {g} at y = {y} is not in 0 .. max_wait = {max_wait}")
        points[y] = g
    ys = np.array(sorted(points), dtype=np.int64)
    if ys[-1] > MAX_SUPPORT:
        raise ConfigError(f"policy {text[:60]!r}: y = {int(ys[-1]):,} is past the longest transmission time")
    gs = np.array([points[int(y)] for y in ys], dtype=np.int64)
    grid = np.arange(max(n, int(ys[-1])) + 1)
    waits = gs[np.maximum(np.searchsorted(ys, grid, side="right") - 1, 0)]
    return Policy(spec=table_spec(waits), waits=waits)


def _number(key: str, value: str, expected: str, text: str) -> float:
    if key.strip() != expected:
        raise ConfigError(f"policy {text!r}: expected {expected}=…")
    try:
        return float(value)
    except ValueError as exc:
        raise ConfigError(f"policy {text!r}: {expected} must be a number, got {value!r}") from exc
