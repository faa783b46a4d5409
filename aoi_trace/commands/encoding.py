"""Every command: text for a stdout or stderr that cannot encode the paper's symbols (``PYTHONIOENCODING=latin-1``,
an ASCII terminal), with ASCII names for them (Δ as ``Delta``, Σ as ``Sigma``, ρ as ``rho``, ² as ``^2``)
instead of a UnicodeEncodeError.

:func:`ascii_names_where_needed` registers a codecs error handler and sets it on both streams; on a
UTF-8 stream it is never called. A stream whose error handler the user chose (``PYTHONIOENCODING=
latin-1:replace``) keeps it.
"""

from __future__ import annotations

import codecs
import io
import sys

#: The name of the codecs error handler (``codecs.lookup_error``).
ERRORS = "aoi-trace-ascii-names"

ASCII_NAMES = {
    "Δ": "Delta", "Σ": "Sigma", "ρ": "rho", "σ": "sigma", "β": "beta", "ζ": "zeta", "λ": "lambda",
    "π": "pi", "θ": "theta", "µ": "u", "μ": "u",
    "·": "*", "×": "x", "−": "-", "±": "+/-", "≤": "<=", "≥": ">=", "≈": "~", "∞": "inf", "√": "sqrt",
    "∈": "in", "∝": "~", "∘": "o", "…": "...", "—": "--", "–": "-", "→": "->", "←": "<-", "⇄": "<->",
    "§": "section ", "ᵀ": "^T", "\u0302": "^", "●": "o", "◇": "<>",
}  # fmt: skip
SUPERSCRIPTS = dict(zip("⁰¹²³⁴⁵⁶⁷⁸⁹⁻⁺", "0123456789-+", strict=True))
_DEFAULT_ERRORS = ("strict", "backslashreplace")  # Python's own choices for stdout and stderr


def ascii_text(text: str) -> str:
    """``text`` with the symbols of :data:`ASCII_NAMES` named; a run of superscripts becomes ``^`` and its
    digits (10⁻⁶ as 10^-6); any other character as a backslash escape."""
    out: list[str] = []
    run = ""
    for c in text:
        if c in SUPERSCRIPTS:
            run += SUPERSCRIPTS[c]
            continue
        if run:
            out.append("^" + run)
            run = ""
        out.append(ASCII_NAMES.get(c) or c.encode("ascii", "backslashreplace").decode("ascii"))
    if run:
        out.append("^" + run)
    return "".join(out)


def _ascii_names(exc: UnicodeError) -> tuple[str, int]:
    """The codecs error handler: the characters a stream could not encode, by their ASCII names."""
    if not isinstance(exc, UnicodeEncodeError):
        raise exc
    return ascii_text(exc.object[exc.start : exc.end]), exc.end


codecs.register_error(ERRORS, _ascii_names)


def ascii_names_where_needed() -> None:
    """Set the ASCII-names error handler on stdout and stderr (those with Python's default handler)."""
    for stream in (sys.stdout, sys.stderr):
        if isinstance(stream, io.TextIOWrapper) and stream.errors in _DEFAULT_ERRORS:
            stream.reconfigure(errors=ERRORS)


__all__ = ["ASCII_NAMES", "ERRORS", "ascii_names_where_needed", "ascii_text"]
