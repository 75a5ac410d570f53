"""Removing the reasoning block of reasoning models (``<think>...</think>``) before reading."""

from __future__ import annotations

import re

_CLOSED = re.compile(r"<\s*think(?:ing)?\s*>.*?<\s*/\s*think(?:ing)?\s*>", re.S | re.I)
_CLOSE = re.compile(r"<\s*/\s*think(?:ing)?\s*>", re.I)
_OPEN = re.compile(r"<\s*think(?:ing)?\s*>", re.I)


def strip_reasoning(text: str) -> tuple[str, str | None]:
    """``text`` without its reasoning, and a note when the reasoning was not well formed.

    1. Every ``<think>...</think>`` (or ``<thinking>``) block is removed.
    2. A ``</think>`` left without its opening tag (some chat templates put the opening tag
       in the prompt) ends the reasoning: everything before it is removed.
    3. A ``<think>`` left open (the reply was cut inside the reasoning) starts reasoning that
       runs to the end: everything after it is removed, so that words the model was only
       weighing (``should I [STOP]?``) are never read as its answer.
    """
    body = _CLOSED.sub(" ", text)
    note = None
    closes = list(_CLOSE.finditer(body))
    if closes:
        body = body[closes[-1].end() :]
        note = "reasoning without its <think> tag was removed"
    opened = _OPEN.search(body)
    if opened is not None:
        body = body[: opened.start()]
        note = "the reply ends inside an unclosed <think> block; that reasoning was not read"
    return body, note


__all__ = ["strip_reasoning"]
