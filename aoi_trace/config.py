"""Model/theory: one run's configuration, the system, the channel, the policy and M, from flags or TOML.

The keys are the same everywhere: the CLI flags (``--A``, ``--sigma``, ``--max-wait``), the
``--config FILE.toml`` file (``A``, ``sigma``, ``max_wait``), and the sweep description.
"""

from __future__ import annotations

import json
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from aoi_trace.channels import Channel, LogDelays, channel_sha256, parse_channel
from aoi_trace.control import Objective, cost_renewal, parse_objective
from aoi_trace.defaults import DEFAULT_MAX_WAIT as DEFAULT_MAX_WAIT
from aoi_trace.defaults import DEFAULTS as DEFAULTS
from aoi_trace.defaults import MATRIX_KEYS as MATRIX_KEYS
from aoi_trace.errors import ConfigError
from aoi_trace.model import System
from aoi_trace.policies import Policy, parse_policy
from aoi_trace.theory import Renewal, renewal

MAX_WAIT = 100_000  # the largest M: the renewal tables and the optimum's search grow with it


def parse_matrix(text: str | float | int | list[Any], name: str) -> Any:
    """A number or a JSON matrix such as ``[[1,0],[0,0.5]]``, from a flag or a TOML value."""
    if not isinstance(text, str):
        return text
    try:
        return json.loads(text)
    except ValueError as exc:  # not JSON, or a number past Python's 4,300-digit limit
        shown = text if len(text) <= 60 else f"{text[:40]}… ({len(text):,} characters)"
        raise ConfigError(f"--{name} must be a number or a JSON matrix such as [[1,0],[0,1]], got {shown!r}") from exc


def load_toml(path: str) -> dict[str, Any]:
    """Read a ``--config`` TOML file of model keys."""
    try:
        with Path(path).open("rb") as fh:
            data = tomllib.load(fh)
    except OSError as exc:
        raise ConfigError(f"cannot read the config file {path!r}: {exc.strerror or exc}") from exc
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"the config file {path!r} is not valid TOML: {exc}") from exc
    unknown = set(data) - set(DEFAULTS)
    if unknown:
        raise ConfigError(
            f"the config file {path!r} has an unknown key {sorted(unknown)[0]!r} (known: {', '.join(DEFAULTS)})"
        )
    return data


@dataclass(frozen=True, kw_only=True)
class RunConfig:
    """A validated system, channel and policy; the policy's wait table is computed on build.

    ``objective`` is what ``optimal`` minimizes: ``error`` (E[f(Δ)], with ``terms``) or ``control``
    (the LQ cost tr(PΣ) + E[f_W(Δ)], with ``cost_terms``, the renewal tables of f_W).
    """

    system: System
    channel: Channel
    policy: Policy
    max_wait: int
    terms: Renewal
    objective: Objective = "error"
    cost_terms: Renewal | None = None

    @classmethod
    def build(cls, values: dict[str, Any], *, log_delays: LogDelays | None = None) -> RunConfig:
        """Build from a dict of the keys in ``DEFAULTS`` (missing keys take their defaults).

        A channel over an MCAP log is refused here: such a config is built by
        :func:`aoi_trace.recorders.log_delays.run_config`, the one caller that passes ``log_delays``
        (the log reader, see :func:`aoi_trace.channels.trace`).
        """
        v = {**DEFAULTS, **{k: val for k, val in values.items() if val is not None}}
        unknown = set(v) - set(DEFAULTS)
        if unknown:
            raise ConfigError(f"unknown configuration key {sorted(unknown)[0]!r}")
        m: dict[str, Any] = {k: (None if v[k] is None else parse_matrix(v[k], k)) for k in MATRIX_KEYS}
        system = System.build(A=m["A"], B=m["B"], sigma=m["sigma"], K=m["K"], Q=m["Q"], R=m["R"])
        channel = v["channel"]
        if not isinstance(channel, Channel):
            channel = parse_channel(str(channel), log_delays=log_delays)
        try:
            max_wait = int(v["max_wait"])
        except (TypeError, ValueError, OverflowError) as exc:
            raise ConfigError(f"max_wait must be an integer, got {v['max_wait']!r}") from exc
        if isinstance(v["max_wait"], bool) or not 0 <= max_wait <= MAX_WAIT or max_wait != v["max_wait"]:
            raise ConfigError(f"max_wait must be an integer in 0 .. {MAX_WAIT:,} (slots), got {v['max_wait']!r}")
        terms = renewal(system, channel, max_wait)
        objective = parse_objective(v["objective"])
        cost_terms = cost_renewal(system, channel, max_wait) if objective == "control" else None
        policy = parse_policy(str(v["policy"]), terms if cost_terms is None else cost_terms, channel.pmf())
        return cls(
            system=system,
            channel=channel,
            policy=policy,
            max_wait=max_wait,
            terms=terms,
            objective=objective,
            cost_terms=cost_terms,
        )

    def to_json(self) -> dict[str, Any]:
        """The configuration keys of the MCAP ``aoi_trace.config`` record (docs/log-format.md §Configuration).

        A channel of measured delays adds ``delays_sha256``, their digest (:func:`aoi_trace.channels.channel_sha256`).
        """
        digest = channel_sha256(self.channel)
        return {
            **self.system.to_json(),
            "channel": self.channel.spec,
            **({} if digest is None else {"delays_sha256": digest}),
            "policy": self.policy.spec,
            "max_wait": self.max_wait,
            "objective": self.objective,
        }
