"""Model → channels: the transmission-time distributions Y ∈ {1, 2, ...} (slots), parsed from their CLI strings.

:func:`parse_channel` turns ``--channel`` strings into channels, and every channel is importable
from here. The channels live by kind, each module one step of the same model:

- :mod:`aoi_trace.laws`: what every channel gives the theory, its pmf (truncated for a growth rate
  ``r``, TAIL_TOL) and its pair law (:class:`PairLaw`), and the :class:`Channel` base;
- :mod:`aoi_trace.iid`: the i.i.d. parametric channels (geometric, deterministic, uniform, poisson,
  negbin, ``pmf:``) and ``iid:SPEC``;
- :mod:`aoi_trace.traces`: measured delays, from a delay file or an MCAP log (read by the
  :data:`LogDelays` that only :mod:`aoi_trace.recorders.log_delays` hands in), replayed in order
  (``trace:``) or as their distribution (``empirical:``);
- :mod:`aoi_trace.markov`: the Markov channel (``markov:``), delays with memory.
"""

from __future__ import annotations

from pathlib import Path

from aoi_trace.errors import ConfigError
from aoi_trace.iid import Deterministic, Explicit, Geometric, Iid, NegBin, Poisson, Uniform
from aoi_trace.laws import (
    IID,
    MAX_SUPPORT,
    PAIR_TRACE,
    TAIL_TOL,
    Channel,
    PairLaw,
    Pmf,
    point_pmf,
)
from aoi_trace.markov import MARKOV_KEYS, Markov, read_markov, stationary_law
from aoi_trace.traces import (
    LOG_KEYS,
    LOG_READER,
    MCAP_MAGIC,
    ChannelWarning,
    Empirical,
    LogDelays,
    Trace,
    channel_sha256,
    cyclic_pair_law,
    delays_sha256,
    empirical,
    read_delays,
    trace,
)

__all__ = [
    "IID",
    "LOG_READER",
    "MARKOV_KEYS",
    "MAX_SUPPORT",
    "MCAP_MAGIC",
    "PAIR_TRACE",
    "TAIL_TOL",
    "Channel",
    "ChannelWarning",
    "Deterministic",
    "Empirical",
    "Explicit",
    "Geometric",
    "Iid",
    "LogDelays",
    "Markov",
    "NegBin",
    "PairLaw",
    "Pmf",
    "Poisson",
    "Trace",
    "Uniform",
    "channel_sha256",
    "cyclic_pair_law",
    "delays_sha256",
    "empirical",
    "markov",
    "parse_channel",
    "point_pmf",
    "read_delays",
    "stationary_law",
    "trace",
]


def markov(path: str) -> Markov:
    """``markov:path=FILE.toml``: the Markov channel of a TOML file, its states parsed like ``--channel``.

    See :func:`aoi_trace.markov.read_markov`; a state cannot itself be a ``trace:`` or a ``markov:``.
    """
    return read_markov(path, parse_channel)


def _parse_kv(body: str, name: str) -> dict[str, str]:
    out: dict[str, str] = {}
    for part in body.split(","):
        if not part.strip():
            continue
        key, sep, value = part.partition("=")
        if not sep:
            raise ConfigError(f"{name}: expected key=value, got {part!r}")
        if key.strip() in out:  # the second would silently win
            raise ConfigError(f"{name}: {key.strip()} is given twice, in {body!r}")
        out[key.strip()] = value.strip()
    return out


def _num(kv: dict[str, str], key: str, name: str, kind: type = float) -> float:
    if key not in kv:
        raise ConfigError(f"{name}: missing {key}=…")
    try:
        if kind is int:
            value = float(kv[key])
            if not value.is_integer():
                raise ValueError
            return int(value)
        return float(kv[key])
    except ValueError as exc:
        raise ConfigError(
            f"{name}: {key} must be {'an integer' if kind is int else 'a number'}, got {kv[key]!r}"
        ) from exc


_KEYS = {
    "geometric": {"p"},
    "deterministic": {"y"},
    "uniform": {"low", "high"},
    "poisson": {"mean"},
    "negbin": {"r", "p"},
    "empirical": {"path", "slot_ns", "start", "end", *LOG_KEYS},
    "trace": {"path", "slot_ns", "start", "end", *LOG_KEYS},
    "markov": {"path"},
}


def parse_channel(text: str, *, log_delays: LogDelays | None = None, root: Path | None = None) -> Channel:
    """Parse a CLI channel string such as ``geometric:p=0.1``, ``pmf:1=0.2,3=0.8`` or ``markov:path=F.toml``.

    A ``trace:`` or ``empirical:`` over an MCAP log is refused here: it is built by
    :func:`aoi_trace.recorders.log_delays.channel_of`, the one caller that passes ``log_delays``
    (the log reader). ``root``: the directory a relative delay path is read from (see :func:`trace`).
    """
    name, _, body = text.strip().partition(":")
    name = name.strip().lower()
    if name == "iid":
        if not body.strip():
            raise ConfigError("iid: expected iid:SPEC, the i.i.d. channel of another channel's marginal, got nothing")
        return Iid(base=parse_channel(body, log_delays=log_delays, root=root))
    if name == "pmf":
        kv = _parse_kv(body, "pmf")
        try:
            values = tuple(int(k) for k in kv)
            weights = tuple(float(v) for v in kv.values())
        except ValueError as exc:
            raise ConfigError(f"pmf: expected integer=probability pairs, got {body!r}") from exc
        if len(set(values)) < len(values):  # 1=… and 01=…: one value twice
            twice = next(v for v in values if values.count(v) > 1)
            raise ConfigError(f"pmf: the value {twice} is given twice, in {body!r}")
        return Explicit(values=values, weights=weights)
    if name not in _KEYS:
        known = ", ".join(sorted([*_KEYS, "pmf", "iid"]))
        raise ConfigError(f"unknown channel {name!r} in {text!r} (known: {known})")
    kv = _parse_kv(body, name)
    unknown = set(kv) - _KEYS[name]
    if unknown:
        raise ConfigError(
            f"{name}: unknown parameter {sorted(unknown)[0]!r} (expected {', '.join(sorted(_KEYS[name]))})"
        )
    if name == "geometric":
        return Geometric(p=_num(kv, "p", name))
    if name == "deterministic":
        return Deterministic(y=int(_num(kv, "y", name, int)))
    if name == "uniform":
        return Uniform(low=int(_num(kv, "low", name, int)), high=int(_num(kv, "high", name, int)))
    if name == "poisson":
        return Poisson(mean_slots=_num(kv, "mean", name))
    if name == "negbin":
        return NegBin(r=_num(kv, "r", name), p=_num(kv, "p", name))
    if "path" not in kv:
        raise ConfigError(f"{name}: missing path=FILE")
    if name == "markov":
        return markov(kv["path"])
    slot_ns = int(_num(kv, "slot_ns", name, int)) if "slot_ns" in kv else None
    if slot_ns is not None and slot_ns <= 0:
        raise ConfigError(f"{name}: slot_ns must be > 0, got {slot_ns}")
    start = int(_num(kv, "start", name, int)) if "start" in kv else 0
    end = int(_num(kv, "end", name, int)) if "end" in kv else None
    params = {k: kv[k] for k in LOG_KEYS if k in kv}
    if name == "trace":
        return trace(kv["path"], slot_ns, start=start, end=end, log_delays=log_delays, params=params, root=root)
    return empirical(kv["path"], slot_ns, start, end, log_delays=log_delays, params=params, root=root)
