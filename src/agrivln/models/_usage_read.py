"""A server's reported usage, checked before it is kept.

A server may report anything in ``usage``: ``completion_tokens: 1e308`` (a 309-digit integer
once made whole, which agrivln's own reader then refuses), ``prompt_tokens: -5``, ``NaN``, a
string, an object. Each count is taken only when it is a whole number from 0 to
``agrivln._limits.MAX_CALL_TOKENS``; any other value is clamped into that range (a
non-number, NaN or an infinity counts 0, a fraction its whole part) with a note saying what the server sent, and the call's cost is then
unknown (a price of an invented count would be invented too).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from agrivln._limits import MAX_CALL_TOKENS

__all__ = ["ReportedUsage", "read_usage"]


@dataclass(frozen=True, slots=True)
class ReportedUsage:
    """The token counts of one reply, each within ``0..MAX_CALL_TOKENS``."""

    input_tokens: int = 0
    output_tokens: int = 0
    cached_tokens: int = 0
    reasoning_tokens: int = 0
    reported: bool = False
    """The reply held a usage object (else the tokens, hence the cost, are unknown)."""
    notes: tuple[str, ...] = ()
    """One sentence per count that was not a token count and was clamped."""


def _shown(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _count(value: Any, name: str, notes: list[str]) -> int:
    if value is None:
        return 0
    if isinstance(value, bool) or not isinstance(value, int | float):
        notes.append(
            f"the server reported usage {name}={_shown(value)}, not a number; recorded as 0 "
            "and the call's cost as unknown"
        )
        return 0
    if isinstance(value, float) and not math.isfinite(value):
        kept = 0  # an infinity counts nothing, as NaN does: it is no count at all
    elif 0 <= value <= MAX_CALL_TOKENS and value == int(value):
        return int(value)
    else:
        kept = min(max(0, int(value)), MAX_CALL_TOKENS)
    notes.append(
        f"the server reported usage {name}={_shown(value)}, not a token count from 0 to "
        f"{MAX_CALL_TOKENS:,}; recorded as {kept:,} and the call's cost as unknown"
    )
    return kept


def read_usage(reported: Any) -> ReportedUsage:
    """The ``usage`` object of a chat completion, each count checked (see the module)."""
    if not isinstance(reported, dict) or not reported:
        return ReportedUsage()
    notes: list[str] = []
    prompt = reported.get("prompt_tokens_details")
    completion = reported.get("completion_tokens_details")
    return ReportedUsage(
        input_tokens=_count(reported.get("prompt_tokens"), "prompt_tokens", notes),
        output_tokens=_count(reported.get("completion_tokens"), "completion_tokens", notes),
        cached_tokens=_count(
            prompt.get("cached_tokens") if isinstance(prompt, dict) else None,
            "cached_tokens",
            notes,
        ),
        reasoning_tokens=_count(
            completion.get("reasoning_tokens") if isinstance(completion, dict) else None,
            "reasoning_tokens",
            notes,
        ),
        reported=True,
        notes=tuple(notes),
    )
