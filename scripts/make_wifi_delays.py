"""Regenerate sample_logs/wifi_delays.txt byte for byte: `python scripts/make_wifi_delays.py [FILE]`.

`python scripts/make_wifi_delays.py --markov [FILE.toml]` writes the same channel as a ``markov:``
channel instead (sample_logs/wifi_markov.toml): the transition matrix of the good and bad states
and each state's exact pmf, so that the theory of the process the trace was drawn from can be set
beside that of the trace itself.

A synthetic but realistic-looking delay trace of a loaded Wi-Fi link, in 1 ms slots: a
packet-level Gilbert-Elliott channel. In the good state a packet takes one slot plus one per
failed MAC attempt (each fails with probability 0.15), plus a short contention backoff now and
then; in the bad state (interference, rate fall-back) its delay is Pareto distributed (shape 1.3,
scale 3 slots: heavy-tailed, with an infinite variance before the cap) and capped at 400 slots,
a retransmission timeout. Bad spells start with probability 0.03 per packet and end with
probability 0.25, so they come in bursts of about four packets.

Only ``random.Random(SEED).random()`` is used, whose sequence Python guarantees across versions,
and the delays are integers, so the file is the same on every platform.
"""

from __future__ import annotations

import math
import random
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SEED = 2019
COUNT = 2000
GOOD_TO_BAD, BAD_TO_GOOD = 0.03, 0.25
ATTEMPT_FAILS = 0.15
BACKOFF_PROB, BACKOFF_MAX = 0.1, 3
PARETO_SHAPE, PARETO_SCALE, CAP = 1.3, 3.0, 400


def delays(count: int = COUNT, seed: int = SEED) -> list[int]:
    """The trace: ``count`` delays in slots, all >= 1."""
    rng = random.Random(seed)
    bad = False
    out = []
    for _ in range(count):
        bad = rng.random() >= BAD_TO_GOOD if bad else rng.random() < GOOD_TO_BAD
        if bad:
            u = 1.0 - rng.random()  # in (0, 1]
            out.append(min(CAP, math.ceil(PARETO_SCALE * u ** (-1.0 / PARETO_SHAPE))))
            continue
        y = 1
        while rng.random() < ATTEMPT_FAILS:
            y += 1
        if rng.random() < BACKOFF_PROB:
            y += 1 + int(rng.random() * BACKOFF_MAX)
        out.append(y)
    return out


def text(values: list[int]) -> str:
    mean = sum(values) / len(values)
    header = [
        "# Delays of a loaded Wi-Fi link, in 1 ms slots, one packet per line (synthetic: a Gilbert-Elliott",
        "# channel with MAC retries in the good state and Pareto(1.3) delays capped at 400 slots in the bad one).",
        f"# Made by scripts/make_wifi_delays.py, seed {SEED}: {len(values)} delays, "
        f"mean {mean:.3f}, max {max(values)}.",
    ]
    return "\n".join(header + [str(v) for v in values]) + "\n"


GOOD_MAX_RETRIES = 20  # 0.15^21 = 5e-18: the good state's pmf is cut where its tail is below 1e-17


def good_pmf() -> dict[int, float]:
    """The good state's pmf: 1 + K + B, K ~ failed attempts (P(K = k) = 0.15^k 0.85), B the backoff.

    B = 0 with probability 0.9, else 1 + floor(3u), each of 1, 2, 3 with probability 0.1 / 3. The
    tail past 20 retries (below 1e-17) is left out.
    """
    backoff = {0: 1.0 - BACKOFF_PROB, **{1 + b: BACKOFF_PROB / BACKOFF_MAX for b in range(BACKOFF_MAX)}}
    out: dict[int, float] = {}
    for k in range(GOOD_MAX_RETRIES + 1):
        retries = ATTEMPT_FAILS**k * (1.0 - ATTEMPT_FAILS)
        for b, pb in backoff.items():
            out[1 + k + b] = out.get(1 + k + b, 0.0) + retries * pb
    return dict(sorted(out.items()))


def bad_pmf() -> dict[int, float]:
    """The bad state's pmf: Y = min(400, ceil(X)), X = 3 u^(-1/1.3) Pareto with P(X > x) = (3/x)^1.3, x >= 3.

    P(Y = y) = (3/(y-1))^1.3 - (3/y)^1.3 for 4 <= y < 400 and P(Y = 400) = (3/399)^1.3 (X = 3,
    which gives Y = 3, has probability 0).
    """
    tail = lambda x: (PARETO_SCALE / x) ** PARETO_SHAPE  # noqa: E731  P(X > x)
    low = math.floor(PARETO_SCALE) + 1
    out = {y: tail(y - 1) - tail(y) for y in range(low, CAP)}
    out[CAP] = tail(CAP - 1)
    return out


def pmf_spec(pmf: dict[int, float], per_line: int = 6) -> str:
    """A ``pmf:`` spec as a TOML multi-line string, its lines joined by a trailing backslash."""
    items = [f"{y}={p!r}" for y, p in pmf.items()]
    lines = [",".join(items[i : i + per_line]) for i in range(0, len(items), per_line)]
    return '"""pmf:' + ",\\\n    ".join(lines) + '"""'


def markov_text() -> str:
    """The generator's channel as a ``markov:`` channel file (TOML)."""
    return "\n".join(
        [
            "# The channel of sample_logs/wifi_delays.txt as a markov: channel (made by scripts/make_wifi_delays.py",
            "# --markov): a Gilbert-Elliott chain over packets, state 0 good (MAC retries, each attempt failing",
            "# with probability 0.15, and a short backoff now and then), state 1 bad (Pareto(1.3) delays of",
            "# scale 3 slots, capped at 400). Bad spells start with probability 0.03 and end with 0.25.",
            f"transition = [[{1 - GOOD_TO_BAD!r}, {GOOD_TO_BAD!r}], [{BAD_TO_GOOD!r}, {1 - BAD_TO_GOOD!r}]]",
            "states = [",
            f"    {pmf_spec(good_pmf())},",
            f"    {pmf_spec(bad_pmf())},",
            "]",
            "",
        ]
    )


if __name__ == "__main__":
    args = sys.argv[1:]
    if args[:1] == ["--markov"]:
        out = Path(args[1]) if len(args) > 1 else ROOT / "sample_logs" / "wifi_markov.toml"
        out.write_text(markov_text())
    else:
        out = Path(args[0]) if args else ROOT / "sample_logs" / "wifi_delays.txt"
        out.write_text(text(delays()))
    print(f"{out}  {out.stat().st_size:,} bytes")
