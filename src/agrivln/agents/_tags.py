"""Reading tagged replies (``<thought>...</thought><name>...</name>``) the way every module does.

A tag's closing part is optional: an unclosed tag ends at the next tag of any name, or at the
end of the reply. Text is cleaned the same way everywhere: tags left inside removed, whitespace
collapsed, wrapping quotes dropped.
"""

from __future__ import annotations

import re

from agrivln.agents._reasoning import strip_reasoning

__all__ = ["ANY_TAG", "clean_text", "prepare_reply", "split_thought", "tag_text"]

ANY_TAG = re.compile(r"<\s*/?\s*[A-Za-z][\w \-]{0,40}>")
"""Any opening or closing tag."""
_UNTIL_NEXT_TAG = r"(.*?)(?=<\s*/?\s*[A-Za-z][\w \-]{0,40}>|$)"
_THOUGHT = re.compile(r"<\s*thought\s*>" + _UNTIL_NEXT_TAG, re.S | re.I)
_QUOTES = ('"', "'", "\u201c", "\u201d", "`")


def clean_text(text: str) -> str:
    """``text`` without tags, with whitespace collapsed and wrapping quotes removed."""
    text = " ".join(ANY_TAG.sub(" ", text).split())
    while len(text) >= 2 and text[0] in _QUOTES and text[-1] in _QUOTES:
        text = text[1:-1].strip()
    return text


def prepare_reply(text: str, max_chars: int) -> tuple[str, list[str]]:
    """The reply cut to ``max_chars`` and without reasoning blocks, and the notes that made."""
    notes: list[str] = []
    if len(text) > max_chars:
        text = text[:max_chars]
        notes.append(f"the reply was cut to {max_chars} characters before reading")
    body, note = strip_reasoning(text)
    if note:
        notes.append(note)
    return body, notes


def split_thought(body: str) -> tuple[str, str]:
    """The first ``<thought>``'s cleaned text, and the reply without it."""
    m = _THOUGHT.search(body)
    if m is None:
        return "", body
    return clean_text(m.group(1)), body[: m.start()] + " " + body[m.end() :]


def tag_text(body: str, names: str) -> str | None:
    """The cleaned text of the first non-empty tag whose name matches the regex ``names``."""
    pattern = re.compile(rf"<\s*(?:{names})\s*>" + _UNTIL_NEXT_TAG, re.S | re.I)
    for m in pattern.finditer(body):
        text = clean_text(m.group(1))
        if text:
            return text
    return None
