"""Network theory: each loop's exact E[f(Δ_i)], E[Δ_i] and LQ cost under a fixed schedule (DESIGN §10).

Loop i's AoI renews at its own deliveries. After a delivery of delay Y, the channel carries S slots
of the other loops' packets, then loop i's next packet of delay Y' (docs/theory.md §Many loops on
one channel)::

    J_i = E[F_i(Y + S + Y') - F_i(Y)] / E[S + Y'],    F_i(n) = Σ_{m<n} f_i(m),

summed over loop i's appearances in one period for a cyclic schedule (S_a the delays of the loops
between appearance a and the next), and with S a geometric number of draws from the other loops'
mixture for a randomized one.

E[F(Z)] is evaluated exactly through the linear recursion F obeys. On the subspace the noise
excites (basis U, A_r = UᵀAU, Σ_r = UᵀΣU, W_r = UᵀWU), the state ``v_n = (vec P_n, F(n), 1)``
follows ``v_{n+1} = M v_n`` with::

    M = [[A_r ⊗ A_r, 0, vec Σ_r], [vec W_rᵀ, 1, 0], [0, 0, 1]],   v_0 = (0, 0, 1),

so ``F(n) = e_Fᵀ M^n v_0`` and, for independent delays, ``E[F(Y + S + Y')] = e_Fᵀ E[M^Y] E[M^S]
E[M^Y'] v_0``. ``E[M^Y]`` is ``p M (I - (1-p) M)⁻¹`` for geometric(p) delays (exact, however close
to the finiteness boundary), and ``Σ_y p_y M^y`` over the support for the other laws, truncated as
:mod:`aoi_trace.laws` says (the weighted tail below ``TAIL_TOL · E[r^Y]``); a randomized schedule's
``E[M^S] = π_i (I - Σ_{j≠i} π_j E[M^{Y_j}])⁻¹``. E[Δ] is the same formula with f(j) = j (A = Σ = 1).

``optimal`` has no closed form but an exact value to a stated tolerance: its SMDP's bracket
(:mod:`aoi_trace.network.optimal`), each loop's figures its decision table's own costs on the grid
the bracket ends on (:func:`optimal_theory`). ``max-error`` and ``index`` have none.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from aoi_trace.arrays import FloatArray
from aoi_trace.channels import Channel, Geometric
from aoi_trace.control import Objective, parse_objective
from aoi_trace.model import System, excited_spectral_radius, f_table, noise_factor
from aoi_trace.network.model import Network
from aoi_trace.network.optimal import (
    STATE_LIMIT,
    CappedModel,
    DecisionTable,
    OptimalResult,
    evaluate_capped,
    optimal_schedule,
)

Matrix = FloatArray


@dataclass(frozen=True, kw_only=True)
class LoopTheory:
    """One loop's exact figures under a schedule.

    Attributes
    ----------
    loop : int
        The loop's number, from 1.
    name : str
    weight : float
    finite : bool
        Whether E[f(Δ_i)] is finite.
    ef_delta : float
        J_i = E[f_i(Δ_i)], the time-average squared estimation error (inf when infinite).
    e_delta : float
        E[Δ_i] in slots (inf for a loop the schedule never serves).
    lq_cost : float or None
        ``tr(P_iΣ_i) + E[f_{W_i}(Δ_i)]``, the time-average LQ cost; None when K was given.
    rho_excited : float
        ρ_exc(A_i), the spectral radius on the subspace the noise excites.
    note : str
        A sentence on a loop that is never served or whose error is infinite; empty otherwise.
    """

    loop: int
    name: str
    weight: float
    finite: bool
    ef_delta: float
    e_delta: float
    lq_cost: float | None
    rho_excited: float
    note: str = ""


@dataclass(frozen=True, kw_only=True)
class NetworkTheory:
    """Every loop's figures and the weighted totals, or the reason there is no closed form.

    Attributes
    ----------
    loops : tuple of LoopTheory
        One per loop, in order; empty when ``reason`` is set.
    ef_delta : float or None
        ``Σ_i weight_i J_i`` (inf when a weighted loop is infinite).
    lq_cost : float or None
        ``Σ_i weight_i · cost_i`` when every loop has its LQR weights; None otherwise.
    reason : str
        Why there is no exact theory (``max-error``, ``index``: their pattern of service is not fixed).
    optimal : OptimalResult or None
        ``optimal``: the SMDP's bracketed value of the objective, its cap, states and decision table.
    """

    loops: tuple[LoopTheory, ...]
    ef_delta: float | None
    lq_cost: float | None
    reason: str = ""
    optimal: OptimalResult | None = None


def excited_basis(A: Matrix, Sigma: Matrix) -> Matrix:
    """An orthonormal basis U (d, k) of the subspace the noise excites (the controllable subspace of (A, Σ^½)).

    The subspace is A-invariant, so ``A U = U (UᵀAU)``; k = 0 when Σ = 0, U = I when it is all of R^d.
    """
    d = A.shape[0]
    L = noise_factor(Sigma)
    blocks = [L]
    for _ in range(d - 1):
        blocks.append(A @ blocks[-1])
    U, s, _ = np.linalg.svd(np.hstack(blocks))
    rank = int(np.sum(s > 1e-10 * max(1.0, float(s[0]) if s.size else 1.0)))
    if rank == d:
        return np.eye(d)
    return np.asarray(U[:, :rank], dtype=np.float64)


@dataclass(frozen=True)
class Lift:
    """The linear recursion of F for one (A, Σ, W): ``F(n) = e_Fᵀ M^n v_0`` (the module docstring).

    Attributes
    ----------
    M : (k² + 2, k² + 2) array
    growth : float
        r = max(1, ρ_exc(A)²), the growth rate of f; pmfs are truncated for it.
    """

    M: Matrix
    growth: float
    known: dict[Channel, Matrix] = field(default_factory=dict, compare=False, repr=False)  # moments computed

    @classmethod
    def of(cls, A: Matrix, Sigma: Matrix, W: Matrix | None = None) -> Lift:
        """The lift of f(Δ) = tr(W P_Δ) (W = I by default) on the subspace the noise excites."""
        rho = excited_spectral_radius(A, Sigma)
        U = excited_basis(A, Sigma)
        k = U.shape[1]
        A_r, S_r = U.T @ A @ U, U.T @ Sigma @ U
        W_r = np.eye(k) if W is None else U.T @ W @ U
        D = k * k + 2
        M = np.zeros((D, D))
        M[: k * k, : k * k] = np.kron(A_r, A_r)  # vec(A P Aᵀ) = (A ⊗ A) vec P, row-major vec
        M[: k * k, D - 1] = S_r.ravel()
        M[D - 2, : k * k] = W_r.ravel()  # F(n+1) = F(n) + tr(W P_n)
        M[D - 2, D - 2] = 1.0
        M[D - 1, D - 1] = 1.0
        return cls(M=M, growth=max(1.0, rho * rho))

    @property
    def size(self) -> int:
        return int(self.M.shape[0])

    def moment(self, channel: Channel) -> Matrix:
        """``E[M^Y]`` for Y from ``channel`` (call only where ``E[r^Y]`` is finite); kept for the next call."""
        if channel not in self.known:
            value = self._moment(channel)
            value.setflags(write=False)
            self.known[channel] = value
        return self.known[channel]

    def _moment(self, channel: Channel) -> Matrix:
        if isinstance(channel, Geometric):
            p = channel.p
            return np.asarray(p * np.linalg.solve(np.eye(self.size) - (1.0 - p) * self.M, self.M), dtype=np.float64)
        r = self.growth
        pmf = channel.pmf(r)
        weights = pmf.weighted(r)  # p_y r^y: the powers are of M / r, which stay in range
        X = self.M / r
        power, at = np.eye(self.size), 0
        out = np.zeros_like(self.M)
        for y, c in zip(pmf.support.tolist(), weights.tolist(), strict=True):
            power = power @ (X if y - at == 1 else np.linalg.matrix_power(X, y - at))
            at = y
            out += c * power
        return out

    def F_of(self, G: Matrix) -> float:
        """``e_Fᵀ G v_0``: E[F(Z)] when G = E[M^Z]."""
        return float(G[self.size - 2, self.size - 1])


def growth_moment(channel: Channel, r: float) -> float:
    """``E[r^Y]`` (inf when it diverges); exact for geometric delays."""
    if not channel.moment_finite(r):
        return math.inf
    if isinstance(channel, Geometric):
        return channel.p * r / (1.0 - (1.0 - channel.p) * r)
    return float(np.sum(channel.pmf(r).weighted(r)))


def mean_delay(channel: Channel, r: float) -> float:
    """E[Y] in slots, exact for geometric delays, else on the support truncated for growth ``r``."""
    if isinstance(channel, Geometric):
        return 1.0 / channel.p
    return channel.pmf(r).mean


def open_loop_error(A: Matrix, Sigma: Matrix, W: Matrix | None = None) -> float:
    """``tr(W P)`` with ``P = A P Aᵀ + Σ``, the error of a loop never updated (inf unless ρ_exc(A) < 1)."""
    U = excited_basis(A, Sigma)
    k = U.shape[1]
    if k == 0:
        return 0.0
    if excited_spectral_radius(A, Sigma) >= 1.0 - 1e-12:  # an eigenvalue 1 comes out as 0.9999999999999997
        return math.inf
    A_r, S_r = U.T @ A @ U, U.T @ Sigma @ U
    W_r = np.eye(k) if W is None else U.T @ W @ U
    P = np.linalg.solve(np.eye(k * k) - np.kron(A_r, A_r), S_r.ravel())
    return float(W_r.ravel() @ P)


def _gaps(period: tuple[int, ...], loop: int) -> list[tuple[int, ...]]:
    """For each appearance of ``loop`` in one cyclic period, the loops served before its next appearance."""
    where = [t for t, j in enumerate(period) if j == loop]
    n = len(period)
    out = []
    for a, t in enumerate(where):
        nxt = where[a + 1] if a + 1 < len(where) else where[0] + n
        out.append(tuple(period[u % n] for u in range(t + 1, nxt)))
    return out


@dataclass(frozen=True)
class _Ratio:
    """A renewal ratio's parts for one f: numerator E[F(Y+S+Y') - F(Y)] and length E[S + Y']."""

    numerator: float
    length: float


def _cyclic(lift: Lift, channels: list[Channel], period: tuple[int, ...], loop: int) -> _Ratio | None:
    """Loop ``loop``'s renewal parts under a cyclic period; None when an E[r^Y] diverges."""
    r = lift.growth
    used = sorted(set(period))
    if any(not channels[j - 1].moment_finite(r) for j in used):
        return None
    G = {j: lift.moment(channels[j - 1]) for j in used}
    mean = {j: mean_delay(channels[j - 1], r) for j in used}
    Gi = G[loop]
    first = Gi[:, -1]  # E[M^Y] v_0
    numerator = length = 0.0
    for others in _gaps(period, loop):
        v = first
        for j in others:
            v = G[j] @ v
        numerator += float((Gi @ v)[-2]) - float(first[-2])
        length += math.fsum(mean[j] for j in others) + mean[loop]
    return _Ratio(numerator, length)


def _randomized(lift: Lift, channels: list[Channel], pi: tuple[float, ...], loop: int) -> _Ratio | None:
    """Loop ``loop``'s renewal parts under random service with probabilities π; None when E[r^S] diverges.

    ``S = Z_1 + … + Z_K``, ``K ~ Geometric(π_i)`` on {0, 1, …}: ``E[M^S] = π_i (I - Σ_{j≠i} π_j E[M^{Y_j}])⁻¹``,
    finite iff ``Σ_{j≠i} π_j E[r^{Y_j}] < 1``.
    """
    r = lift.growth
    served = [j for j in range(1, len(pi) + 1) if pi[j - 1] > 0.0]
    if any(not channels[j - 1].moment_finite(r) for j in served):
        return None
    others = [j for j in served if j != loop]
    if r > 1.0 and math.fsum(pi[j - 1] * growth_moment(channels[j - 1], r) for j in others) >= 1.0:
        return None
    Gi = lift.moment(channels[loop - 1])
    mix = np.zeros_like(lift.M)
    for j in others:
        mix += pi[j - 1] * lift.moment(channels[j - 1])
    p = pi[loop - 1]
    first = Gi[:, -1]
    v = p * np.linalg.solve(np.eye(lift.size) - mix, first)  # E[M^S] E[M^Y] v_0
    numerator = float((Gi @ v)[-2]) - float(first[-2])
    mean_s = math.fsum(pi[j - 1] * mean_delay(channels[j - 1], r) for j in others) / p
    return _Ratio(numerator, mean_s + mean_delay(channels[loop - 1], r))


def _ratio(lift: Lift, network: Network, loop: int) -> float:
    """J for ``lift``'s f of loop ``loop``, inf where infinite (the loop is known to be served)."""
    channels = [lp.channel for lp in network.loops]
    sched = network.schedule
    if sched.kind == "random":
        parts = _randomized(lift, channels, sched.pi(network.size), loop)
    else:
        parts = _cyclic(lift, channels, sched.cyclic_period(network.size), loop)
    return math.inf if parts is None else parts.numerator / parts.length


def is_served(network: Network, loop: int) -> bool:
    """Whether the schedule ever serves loop ``loop`` (a fixed schedule may leave a loop out)."""
    sched = network.schedule
    if sched.kind == "random":
        return sched.pi(network.size)[loop - 1] > 0.0
    if sched.kind == "cyclic":
        return loop in sched.period
    return True


def age_lift() -> Lift:
    """The lift of f(j) = j (A = Σ = 1), whose E[f(Δ)] is E[Δ]."""
    return Lift.of(np.ones((1, 1)), np.ones((1, 1)))


def loop_theory(network: Network, loop: int, *, ages: Lift | None = None) -> LoopTheory:
    """Loop ``loop``'s (from 1) exact J, E[Δ] and LQ cost under the network's fixed schedule (DESIGN §10).

    ``ages``, the :func:`age_lift`, may be shared between the loops of one network (it keeps the
    moments of the channels it has seen).
    """
    lp = network.loops[loop - 1]
    system: System = lp.system
    rho = excited_spectral_radius(system.A, system.Sigma)
    W = system.lq_cost().W if system.is_lqr else None
    offset = system.lq_cost().offset if system.is_lqr else 0.0
    if not is_served(network, loop):
        error = open_loop_error(system.A, system.Sigma)
        cost = None if W is None else offset + open_loop_error(system.A, system.Sigma, W)
        state = (
            f"keeps the open-loop error tr P = {error:.6g} (P = APAᵀ + Σ)"
            if math.isfinite(error)
            else f"has an infinite error (ρ_exc(A) = {rho:.6g} >= 1: the open-loop error grows without bound)"
        )
        note = f"loop {loop} is never served by the schedule {network.schedule.spec}: it {state} and E[Δ] is infinite"
        return LoopTheory(
            loop=loop,
            name=lp.name,
            weight=lp.weight,
            finite=math.isfinite(error),
            ef_delta=error,
            e_delta=math.inf,
            lq_cost=cost,
            rho_excited=rho,
            note=note,
        )
    ef = _ratio(Lift.of(system.A, system.Sigma), network, loop)
    cost = None if W is None else (offset + _ratio(Lift.of(system.A, system.Sigma, W), network, loop))
    if cost is not None and not math.isfinite(ef):
        cost = math.inf  # the same divergence: f_W grows as f does (or is 0, when W = 0)
    note = ""
    if not math.isfinite(ef):
        note = (
            f"loop {loop}'s error is infinite under {network.schedule.spec}: E[r^Y] or E[r^S] diverges for "
            f"r = ρ_exc(A)² = {rho * rho:.6g} (docs/theory.md §Many loops on one channel)"
        )
    return LoopTheory(
        loop=loop,
        name=lp.name,
        weight=lp.weight,
        finite=math.isfinite(ef),
        ef_delta=ef,
        e_delta=_ratio(age_lift() if ages is None else ages, network, loop),
        lq_cost=cost,
        rho_excited=rho,
        note=note,
    )


def _weighted(values: list[tuple[float, float]]) -> float:
    """``Σ w v`` over (weight, value) pairs, a loop of weight 0 counting 0 even when its value is infinite."""
    return math.fsum(w * v for w, v in values if w > 0.0)


#: why ``index`` has no exact theory (``theory`` prints the indexability check beside it)
INDEX_REASON = (
    "the index policy has no closed form: which loop it serves depends on the path of the loops' ages through "
    "their index tables, not on a fixed pattern; the figures come from simulation"
)


def network_theory(
    network: Network,
    *,
    objective: Objective | str = "error",
    state_limit: int = STATE_LIMIT,
    lq_costs: bool = True,
) -> NetworkTheory:
    """Every loop's exact figures and the weighted totals (``max-age`` is round-robin; ``max-error`` and
    ``max-error-state`` have none).

    ``optimal`` is :func:`optimal_theory` for ``objective`` (what its table minimizes; the fixed
    schedules' figures do not depend on it) and ``lq_costs``; ``index`` has none (:data:`INDEX_REASON`).
    """
    kind = network.schedule.kind
    if kind == "max-error":
        return NetworkTheory(
            loops=(),
            ef_delta=None,
            lq_cost=None,
            reason="max-error has no closed form: which loop it serves depends on the errors' path, not on a "
            "fixed pattern; the figures come from simulation",
        )
    if kind == "max-error-state":
        return NetworkTheory(
            loops=(),
            ef_delta=None,
            lq_cost=None,
            reason="max-error-state has no closed form: it serves the loop of largest actual error, so when a loop "
            "samples depends on its state and Theorem 1 does not hold; the figures come from simulation",
        )
    if kind == "index":
        return NetworkTheory(loops=(), ef_delta=None, lq_cost=None, reason=INDEX_REASON)
    if kind == "optimal":
        return optimal_theory(network, objective=objective, state_limit=state_limit, lq_costs=lq_costs)
    ages = age_lift()
    loops = tuple(loop_theory(network, i, ages=ages) for i in range(1, network.size + 1))
    costs = [lt.lq_cost for lt in loops]
    total_cost = (
        None if any(c is None for c in costs) else _weighted([(lt.weight, float(lt.lq_cost or 0.0)) for lt in loops])
    )
    return NetworkTheory(
        loops=loops,
        ef_delta=_weighted([(lt.weight, lt.ef_delta) for lt in loops]),
        lq_cost=total_cost,
    )


def _policy_figure(model: CappedModel, table: DecisionTable, loop: int, rtol: float) -> float:
    """Loop ``loop``'s (from 0) time average of ``model``'s f under ``table``: the top of its Odoni bracket."""
    which = [1.0 if j == loop else 0.0 for j in range(model.N)]
    return evaluate_capped(model, table, which=which, rtol=rtol).high


def optimal_theory(
    network: Network, *, objective: Objective | str = "error", state_limit: int = STATE_LIMIT, lq_costs: bool = True
) -> NetworkTheory:
    """The optimal schedule's figures (:func:`aoi_trace.network.optimal.optimal_schedule`), loop by loop.

    The totals of the objective are the bracket's midpoint (``optimal`` holds the bracket); each
    loop's figure of the objective is its own value under the table on the grid of cap 2C, and its
    other figures (E[Δ_i]; E[f_i(Δ_i)] under the control objective; the LQ cost of a loop with Q and
    R under the error objective, unless ``lq_costs`` is False) are the same table's costs of
    f(j) = j, f_i and f_{W_i} there, to the tolerance / 10, each one evaluation of the table per
    loop. Raises ConfigError past ``state_limit`` states (the sentence gives the count).
    """
    obj = parse_objective(objective)
    sched = network.schedule
    res = optimal_schedule(network, idle=sched.idle, objective=obj, state_limit=state_limit)
    top, inner = 2 * res.cap, res.rtol / 10.0
    laws = [(p.support, p.prob) for p in (lp.channel.pmf() for lp in network.loops)]

    def model(f: list[FloatArray]) -> CappedModel:
        return CappedModel(f, laws, top, sched.idle)

    ages = model([np.arange(top + 1, dtype=np.float64)] * network.size)
    errors = costs = None
    if obj == "control":
        errors = model([f_table(lp.system.A, lp.system.Sigma, top) for lp in network.loops])
    elif lq_costs and any(lp.system.is_lqr for lp in network.loops):  # a loop that gives K has no cost (0 here)
        costs = model([
            f_table(lp.system.A, lp.system.Sigma, top, weight=lp.system.lq_cost().W) if lp.system.is_lqr
            else np.zeros(top + 1) for lp in network.loops
        ])  # fmt: skip
    loops = []
    for i, (lp, ol) in enumerate(zip(network.loops, res.loops, strict=True)):
        value = 0.5 * (ol.lower + ol.upper)
        system = lp.system
        if obj == "control":
            assert errors is not None
            ef, cost = _policy_figure(errors, res.table, i, inner), value
        else:
            ef, cost = value, None
            if costs is not None and system.is_lqr:
                cost = system.lq_cost().offset + _policy_figure(costs, res.table, i, inner)
        loops.append(
            LoopTheory(
                loop=i + 1,
                name=lp.name,
                weight=lp.weight,
                finite=True,
                ef_delta=ef,
                e_delta=_policy_figure(ages, res.table, i, inner),
                lq_cost=cost,
                rho_excited=excited_spectral_radius(system.A, system.Sigma),
            )
        )
    total_cost: float | None
    if obj == "control":
        total_ef, total_cost = _weighted([(lt.weight, lt.ef_delta) for lt in loops]), res.value
    else:
        total_ef = res.value
        lq = [lt.lq_cost for lt in loops]
        total_cost = None if None in lq else _weighted([(lt.weight, float(lt.lq_cost or 0.0)) for lt in loops])
    return NetworkTheory(loops=tuple(loops), ef_delta=total_ef, lq_cost=total_cost, optimal=res)


def logged_table(table: DecisionTable) -> dict[str, Any]:
    """What a network log's configuration records of the decision table a run followed (``table``).

    ``cap``, ``loops`` and ``sha256``, the digest of :meth:`DecisionTable.to_json`: an analysis
    recomputes the optimum and compares (the table itself can hold millions of entries).
    """
    digest = hashlib.sha256(table.to_json().encode()).hexdigest()
    return {"cap": table.cap, "loops": table.loops, "sha256": digest}
