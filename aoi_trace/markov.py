"""Model → channels: the Markov channel, delays driven by a per-packet hidden Markov chain (``markov:``).

A Gilbert–Elliott channel is its two-state case. The chain's checks, its stationary law π, the
pair law ``Σ π_s p_s(y) T[s,s'] p_{s'}(y')``, the sampler (a vectorised scan of the chain) and the
reader of its TOML file (docs/theory.md §Delays with memory: the pair law).
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from aoi_trace.arrays import FloatArray, IntArray
from aoi_trace.errors import ConfigError
from aoi_trace.laws import (
    TAIL_TOL,
    Channel,
    PairLaw,
    Pmf,
    finite_pmf,
    nearest_rows,
    remember,
    stream_key,
)
from aoi_trace.traces import Trace


def _markov_path(cum: FloatArray, previous: int, u: FloatArray) -> IntArray:
    """The states s_1 .. s_n of a Markov chain from s_0 = ``previous``, with uniforms ``u`` (n,).

    ``cum`` (S, S) holds the rows' cumulative sums (``inf`` from each row's last possible state
    on, so that rounding never picks an impossible state): ``s_k`` is the first j with
    ``u_k < cum[s_{k-1}, j]``. Step k is a map of the states, ``m_k(s)``; the path is the prefix
    compositions ``m_k ∘ … ∘ m_1`` applied to s_0, composed in log2(n) doublings (a scan,
    vectorised over the packets, instead of a Python loop over them).
    """
    n, size = u.size, cum.shape[0]
    maps = np.empty((n, size), dtype=np.int64)
    for s in range(size):
        maps[:, s] = np.searchsorted(cum[s], u, side="right")
    shift = 1
    while shift < n:  # maps[k] := maps[k] ∘ maps[k - shift]: maps[k] then covers steps k - 2·shift + 1 .. k
        maps[shift:] = np.take_along_axis(maps[shift:], maps[:-shift], axis=1)
        shift *= 2
    return maps[:, previous].copy()


def _check_transition(T: FloatArray, count: int, where: str) -> None:
    """A transition matrix of ``count`` states: square, non-negative, row-stochastic and irreducible."""
    if T.ndim != 2 or T.shape[0] != T.shape[1] or T.size == 0:
        raise ConfigError(f"{where}: transition must be a square S×S matrix, got shape {'×'.join(map(str, T.shape))}")
    size = T.shape[0]
    if size != count:
        raise ConfigError(
            f"{where}: transition is {size}×{size} but {count} state(s) are given (one delay spec per state)"
        )
    if not np.all(np.isfinite(T)):
        raise ConfigError(f"{where}: transition must hold finite numbers")
    if np.any(T < 0):
        i, j = (int(v) for v in np.argwhere(T < 0)[0])
        raise ConfigError(f"{where}: transition[{i}][{j}] = {T[i, j]:g} is negative; transition probabilities are >= 0")
    sums = T.sum(axis=1)
    bad = np.flatnonzero(np.abs(sums - 1.0) > 1e-9)
    if bad.size:
        i = int(bad[0])
        raise ConfigError(
            f"{where}: row {i} of transition sums to {sums[i]:.12g}, not 1; the matrix must be row-stochastic "
            f"(row i is the law of the next packet's state after state i)"
        )
    reach = ((T > 0) | np.eye(size, dtype=bool)).astype(np.float64)
    for _ in range(max(1, math.ceil(math.log2(size))) + 1):
        reach = ((reach @ reach) > 0).astype(np.float64)
    if not np.all(reach > 0):
        i, j = (int(v) for v in np.argwhere(reach == 0)[0])
        raise ConfigError(
            f"{where}: the chain is reducible (state {j} cannot be reached from state {i}), so it has no unique "
            f"stationary law that every start reaches; every state must be reachable from every other"
        )


def stationary_law(T: FloatArray) -> FloatArray:
    """π with ``π T = π`` and ``Σ π = 1``, for an irreducible row-stochastic T (a least-squares solve)."""
    size = T.shape[0]
    lhs = np.vstack((T.T - np.eye(size), np.ones((1, size))))
    rhs = np.zeros(size + 1)
    rhs[-1] = 1.0
    pi = np.clip(np.linalg.lstsq(lhs, rhs, rcond=None)[0], 0.0, None)
    return np.asarray(pi / pi.sum(), dtype=np.float64)


@dataclass(frozen=True, kw_only=True, eq=False)
class Markov(Channel):
    """``markov:path=FILE.toml``: transmission times driven by a per-packet hidden Markov chain.

    The state s_k of packet k follows ``P(s_k = j | s_{k-1} = i) = transition[i][j]``, and given
    it Y_k is drawn from the state's i.i.d. channel ``states[s_k]`` (any i.i.d. spec). Two states
    make a Gilbert–Elliott channel. The chain starts in its stationary law π, so the delays are
    stationary from the first packet; the pair law is ``P(y, y') = Σ_{s,s'} π_s p_s(y) T[s,s']
    p_{s'}(y')`` and the marginal ``Σ_s π_s p_s(y)`` (docs/theory.md §Delays with memory: the pair law).

    The sampler draws the state chain, then each packet's time from its state's channel, all from
    the one generator it is given (the run's channel stream). Like a trace's position, the state
    a stream has reached is carried by the generator: it is looked up by the generator's state,
    so a seeded run is reproducible and a new generator starts afresh from π.

    Attributes
    ----------
    path : str
        The TOML file, as given.
    transition : (S, S) float64
        Row-stochastic and irreducible.
    states : tuple of Channel
        One i.i.d. channel per state.
    stationary : (S,) float64
        π.
    """

    path: str
    transition: FloatArray
    states: tuple[Channel, ...]
    stationary: FloatArray = field(init=False)
    _cum: FloatArray = field(init=False, repr=False)
    _laws: dict[tuple[float, float], PairLaw] = field(init=False, repr=False, default_factory=dict)
    _last_state: dict[object, int] = field(init=False, repr=False, default_factory=dict)

    def __post_init__(self) -> None:
        where = f"markov: {self.path}"
        for i, state in enumerate(self.states):
            if isinstance(state, Trace | Markov):
                raise ConfigError(
                    f"{where}: state {i} is {state.spec}; a state's delays must be an i.i.d. spec "
                    f"(geometric, deterministic, uniform, poisson, negbin, pmf or empirical)"
                )
        T = np.array(self.transition, dtype=np.float64)
        _check_transition(T, len(self.states), where)
        T.setflags(write=False)
        object.__setattr__(self, "transition", T)
        object.__setattr__(self, "stationary", stationary_law(T))
        cum = np.cumsum(T, axis=1)
        for s in range(T.shape[0]):
            cum[s, int(np.flatnonzero(T[s] > 0)[-1]) :] = np.inf
        object.__setattr__(self, "_cum", cum)
        object.__setattr__(self, "spec", f"markov:path={self.path}")

    def moment_finite(self, growth: float) -> bool:
        """``E[r^(Y_{k-1} + Y_k)]`` is finite iff every state's ``E_s[r^Y]`` is (the chain is irreducible)."""
        return all(state.moment_finite(growth) for state in self.states)

    def pmf(self, growth: float = 1.0, tol: float = TAIL_TOL) -> Pmf:
        return self.pair_law(growth, tol).marginal

    def pair_law(self, growth: float = 1.0, tol: float = TAIL_TOL) -> PairLaw:
        key = (growth, tol)
        if key not in self._laws:
            self._laws[key] = self._pair_law(growth, tol)
        return self._laws[key]

    def _pair_law(self, growth: float, tol: float) -> PairLaw:
        pmfs = [state.pmf(growth, tol) for state in self.states]
        top = max(int(p.support[-1]) for p in pmfs)
        log_p = np.full((len(pmfs), top + 1), -np.inf)
        for s, p in enumerate(pmfs):
            log_p[s, p.support] = p.log_prob
        with np.errstate(divide="ignore"):
            log_joint = np.log(self.stationary)[:, None] + log_p  # log π_s p_s(y)
        peak = log_joint.max(axis=0)
        support = np.flatnonzero(np.isfinite(peak)).astype(np.int64)
        log_marginal = peak[support] + np.log(np.exp(log_joint[:, support] - peak[support]).sum(axis=0))
        posterior = np.exp(log_joint[:, support] - log_marginal)  # P(s_{k-1} = s | Y_{k-1} = y), (S, n)
        given = np.vstack((self.stationary, posterior.T @ self.transition))  # row 0: the first packet, π
        size = len(pmfs)
        keep = given > 0
        return PairLaw(
            kind=f"pair (Markov, {size} state{'s' * (size != 1)})",
            marginal=finite_pmf(support, log_marginal),
            components=tuple(pmfs),
            row_start=np.concatenate(([0], np.cumsum(keep.sum(axis=1)))).astype(np.int64),
            comp=np.nonzero(keep)[1].astype(np.int64),
            weight=given[keep],
            row_of=nearest_rows(support),
        )

    def sample(self, rng: np.random.Generator, n: int) -> IntArray:
        """The next n transmission times of the stream ``rng``: the state chain, then the times given it."""
        previous = self._last_state.pop(stream_key(rng), None)
        if previous is None:  # a new stream: s_0 from π, so that s_1 = m_1(s_0) is stationary too
            previous = int(np.searchsorted(np.cumsum(self.stationary)[:-1], rng.random(), side="right"))
        path = _markov_path(self._cum, previous, rng.random(n))
        out = np.empty(n, dtype=np.int64)
        for s, state in enumerate(self.states):
            where = np.flatnonzero(path == s)
            if where.size:
                out[where] = state.sample(rng, int(where.size))
        remember(self._last_state, rng, int(path[-1]) if n else previous)
        return out


MARKOV_KEYS = ("transition", "states")


def read_markov(path: str, parse_state: Callable[[str], Channel]) -> Markov:
    """``markov:path=FILE.toml``: read a Markov channel, ``transition`` (S×S) and ``states`` (S delay specs).

    The states' specs are parsed by ``parse_state``, which :func:`aoi_trace.channels.markov` makes
    :func:`~aoi_trace.channels.parse_channel`, like ``--channel`` (a path in one is relative to the
    current directory, as everywhere); a state cannot itself be a ``trace:`` or a ``markov:`` channel.
    """
    where = f"markov: {path}"
    try:
        data = tomllib.loads(Path(path).read_text())
    except OSError as exc:
        raise ConfigError(f"cannot read the Markov channel file {path!r}: {exc.strerror or exc}") from exc
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"the Markov channel file {path!r} is not valid TOML: {exc}") from exc
    unknown = sorted(set(data) - set(MARKOV_KEYS))
    if unknown:
        raise ConfigError(f"{where}: unknown key {unknown[0]!r} (expected {' and '.join(MARKOV_KEYS)})")
    for key in MARKOV_KEYS:
        if key not in data:
            raise ConfigError(f"{where}: missing key {key!r} (a Markov channel needs transition and states)")
    rows, specs = data["transition"], data["states"]
    if (
        not (
            isinstance(rows, list)
            and all(
                isinstance(r, list) and all(isinstance(v, int | float) and not isinstance(v, bool) for v in r)
                for r in rows
            )
        )
        or len({len(r) for r in rows}) > 1
    ):
        raise ConfigError(
            f"{where}: transition must be a list of equally long rows of numbers, such as [[0.9, 0.1], [0.3, 0.7]]"
        )
    if not (isinstance(specs, list) and specs and all(isinstance(v, str) for v in specs)):
        raise ConfigError(f'{where}: states must be a list of delay specs (strings), such as ["geometric:p=0.8"]')
    states: list[Channel] = []
    for i, text in enumerate(specs):
        name = text.strip().partition(":")[0].strip().lower()
        if name in ("trace", "markov"):
            raise ConfigError(
                f"{where}: state {i} is a {name}: channel; a state's delays must be an i.i.d. spec "
                f"(geometric, deterministic, uniform, poisson, negbin, pmf or empirical)"
            )
        try:
            states.append(parse_state(text))
        except ConfigError as exc:
            raise ConfigError(f"{where}: state {i} ({text!r}) is not a delay spec: {exc}") from exc
    return Markov(path=path, transition=np.array(rows, dtype=np.float64).reshape(len(rows), -1), states=tuple(states))
