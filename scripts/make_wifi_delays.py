"""Regenerate sample_logs/wifi_delays.txt byte for byte: `python scripts/make_wifi_delays.py [FILE]`.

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


if __name__ == "__main__":
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "sample_logs" / "wifi_delays.txt"
    out.write_text(text(delays()))
    print(f"{out}  {out.stat().st_size:,} bytes")
