"""Exact time on the benchmark's 0.2 s grid, in whole milliseconds.

The official evaluator compares times exactly (``specs/a2a-protocol.md`` section 9), so every
time inside agrivln is an ``int`` of milliseconds; seconds appear only at the edges (files,
reports). A frame name ``S'D`` is S whole seconds and D tenths.
"""

from __future__ import annotations

import re
from decimal import ROUND_HALF_EVEN, Decimal

STEP_MS = 200

_FRAME_TIME = re.compile(r"^(\d+)'(\d)$")


def seconds_to_ms(value: float | int | str | Decimal) -> int:
    """Seconds (as written in a JSON file) to whole milliseconds, rounding to 3 decimals."""
    return int((Decimal(str(value)) * 1000).quantize(Decimal(1), rounding=ROUND_HALF_EVEN))


def time_label(time_ms: int) -> str:
    """The ``S'D`` spelling of a time on the 0.1 s grid (``3400`` gives ``"3'4"``)."""
    if time_ms < 0 or time_ms % 100:
        raise ValueError(f"time {time_ms} ms is not on the 0.1 s grid")
    return f"{time_ms // 1000}'{(time_ms % 1000) // 100}"


def parse_time_label(text: str) -> int:
    """Read ``S'D`` (as in ``frame_3'4.jpg`` or ``predict.json``) as milliseconds.

    Raises:
        ValueError: when ``text`` is not of the form ``<seconds>'<one digit>``.
    """
    match = _FRAME_TIME.match(text.strip())
    if not match:
        raise ValueError(f"time {text!r} is not of the form S'D (for example 3'4 for 3.4 s)")
    return int(match.group(1)) * 1000 + int(match.group(2)) * 100


def frame_name(time_ms: int) -> str:
    """The A2A file name of the frame at ``time_ms`` (``frame_3'4.jpg``)."""
    return f"frame_{time_label(time_ms)}.jpg"
