"""MCAP → read: the logged configuration (the ``aoi_trace.config`` Metadata record), decoded and checked.

Each value of the record is JSON text (:func:`decode_values`). A log is input like any other, so
:func:`checked_config` drops, with a note, the values a consumer would misread.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
from numpy.typing import NDArray

_CONFIG_INTEGERS = {"slot_ns": 1, "seed": 0, "slots": 0, "max_wait": 0}  # key: the smallest valid value


def decode_values(raw: dict[str, str], notes: list[str] | None = None) -> dict[str, Any]:
    """A Metadata map whose values are JSON texts, decoded; a value that is not JSON is kept as text.

    With ``notes``, each value kept as text is said there.
    """
    out: dict[str, Any] = {}
    for key, text in raw.items():
        try:
            out[key] = json.loads(text)
        except ValueError:
            out[key] = text
            if notes is not None:
                notes.append(f"the configuration value {key!r} is not JSON text; it is kept as a string")
    return out


def slot_ns_of(raw: dict[str, str] | None) -> int | None:
    """The ``slot_ns`` of an undecoded configuration, when it is a valid one."""
    if not raw or "slot_ns" not in raw:
        return None
    try:
        value = json.loads(raw["slot_ns"])
    except ValueError:
        return None
    return value if isinstance(value, int) and not isinstance(value, bool) and 1 <= value < 1 << 63 else None


def checked_config(config: dict[str, Any] | None, d: int, q: int, notes: list[str]) -> dict[str, Any] | None:
    """The configuration without the values a consumer would misread, each dropped with a note.

    A, B, Σ, K and the LQR weights Q, R must be finite matrices of the shapes the messages give
    (Σ, Q, R symmetric positive semi-definite), slot_ns, seed, slots and max_wait integers in
    range, channel, policy and objective strings. What is dropped counts as absent, which every
    consumer already handles (f(Δ) taken as Δ, theory null, replay refusing with a reason).
    """
    if config is None:
        return None
    out = dict(config)

    def drop(key: str, why: str) -> None:
        del out[key]
        notes.append(f"the configuration value {key!r} {why}; it is ignored")

    for key, shape in (("A", (d, d)), ("B", (d, q)), ("Sigma", (d, d)), ("K", (q, d)), ("Q", (d, d)), ("R", (q, q))):
        if key not in out:
            continue
        try:
            m = np.atleast_2d(np.asarray(out[key], dtype=float))
        except (TypeError, ValueError, OverflowError):
            drop(key, "is not a matrix of numbers")
            continue
        if m.shape != shape:
            drop(key, f"is {'x'.join(map(str, m.shape))}, not {shape[0]}x{shape[1]} as the messages have it")
        elif not np.all(np.isfinite(m)):
            drop(key, "holds a value that is not a finite number")
        elif key in ("Sigma", "Q", "R") and not _is_covariance(m):
            drop(key, "is not a symmetric positive semi-definite matrix")
        else:
            out[key] = m.tolist()  # a scalar becomes [[a]]: consumers see a d x d (or d x q) matrix
    for key, low in _CONFIG_INTEGERS.items():
        v = out.get(key)
        if key in out and (isinstance(v, bool) or not isinstance(v, int) or not low <= v < 1 << 63):
            drop(key, f"is not an integer >= {low}")
    for key in ("channel", "policy", "objective"):
        if key in out and not isinstance(out[key], str):
            drop(key, "is not a string")
    return out


def _is_covariance(m: NDArray[np.float64]) -> bool:
    scale = max(1.0, float(np.abs(m).max()))
    symmetric = bool(np.allclose(m, m.T, rtol=0, atol=1e-9 * scale))
    return symmetric and float(np.linalg.eigvalsh((m + m.T) / 2).min()) >= -1e-9 * scale


def config_dimensions(config: dict[str, Any] | None) -> tuple[int | None, int | None]:
    """(d, q) from the configuration's A and B, where they say."""
    if not config:
        return None, None
    d = q = None
    try:
        A = np.asarray(config.get("A"), dtype=float)
        d = 1 if A.ndim == 0 else (A.shape[0] if A.ndim == 2 and A.shape[0] == A.shape[1] else None)
        B = np.asarray(config.get("B"), dtype=float)
        q = 1 if B.ndim == 0 else (B.shape[1] if B.ndim == 2 else None)
    except (TypeError, ValueError):
        pass
    return d, q


__all__ = ["checked_config", "config_dimensions", "decode_values", "slot_ns_of"]
