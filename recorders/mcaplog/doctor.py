"""MCAP → check / recover: ``aoi-trace info``, ``info --check`` and ``recover``, one import away.

The three stand on the one record layer (:mod:`.walk`, :mod:`.chunks`, :mod:`.summary`), so a
damaged file is walked the same way whichever command reads it: :func:`describe` is in
:mod:`.describe`, :func:`check` in :mod:`.check`, :func:`recover` in :mod:`.recover`.
"""

from __future__ import annotations

from .check import CheckResult, check
from .chunks import messages_of
from .describe import describe
from .recover import RecoverResult, recover
from .schema import RECOVERY_METADATA_NAME

__all__ = ["RECOVERY_METADATA_NAME", "CheckResult", "RecoverResult", "check", "describe", "messages_of", "recover"]
