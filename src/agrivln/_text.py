"""Text from outside shown safely: control characters escaped, spreadsheet formulas
neutralised, errors as one line.

A folder name, an instruction, a manifest's method or a model's error may hold a newline,
an escape sequence or a bidirectional override. Printed as it is, a newline in a folder
name forges a line of ``agrivln data check`` (``error: ...``), one in a table cell breaks the
Markdown table, an ESC sequence rewrites the terminal and U+202E reverses what follows.
Every name or text from outside that agrivln prints or tabulates goes through
``printable`` (or ``md_cell``, ``csv_cell``).
"""

from __future__ import annotations

import unicodedata

__all__ = [
    "FORMULA_STARTS",
    "control_characters",
    "csv_cell",
    "error_sentence",
    "md_cell",
    "printable",
]

_ESCAPES = {"\n": "\\n", "\r": "\\r", "\t": "\\t"}


def _unsafe(ch: str) -> bool:
    """A character that moves the cursor, changes the terminal or reorders text: C0 and C1
    controls, DEL, and Unicode's format characters (bidirectional overrides and isolates,
    zero-width joiners), line and paragraph separators, and lone surrogates."""
    return unicodedata.category(ch) in ("Cc", "Cf", "Zl", "Zp", "Cs")


def _escape_char(ch: str) -> str:
    if ch in _ESCAPES:
        return _ESCAPES[ch]
    code = ord(ch)
    return f"\\x{code:02x}" if code < 0x100 else f"\\u{code:04x}"


def printable(text: object) -> str:
    """``text`` with every control or format character written as an escape (``\\n``,
    ``\\x1b``, ``\\u202e``); ordinary text, accents and scripts unchanged."""
    text = str(text)
    if text.isprintable():  # the common case: no character of those kinds
        return text
    return "".join(_escape_char(ch) if _unsafe(ch) else ch for ch in text)


def control_characters(text: str) -> list[str]:
    """The distinct control and format characters in ``text``, as escapes, in order of
    first appearance (``["\\x00", "\\u202e"]``); a tab or a newline is not counted."""
    if text.isprintable():
        return []
    found = (ch for ch in text if ch not in "\t\n\r" and _unsafe(ch))
    return [_escape_char(ch) for ch in dict.fromkeys(found)]


def md_cell(text: object) -> str:
    """``text`` for one cell of a Markdown table: escaped as ``printable``, and the
    cell separator ``|`` escaped so it cannot open a column."""
    return printable(text).replace("|", "\\|")


FORMULA_STARTS = ("=", "+", "-", "@", "\t", "\r")
"""The first characters with which a spreadsheet reads a cell as a formula (OWASP's list)."""


def csv_cell(value: object) -> object:
    """A CSV cell that a spreadsheet shows as text: a text starting with one of
    ``FORMULA_STARTS`` gets a leading apostrophe (``'=HYPERLINK(...)``); numbers, and
    texts that read as numbers (``-0.5``) or a lone ``-``, are left as they are."""
    if not isinstance(value, str) or not value.startswith(FORMULA_STARTS) or value in "-+":
        return value  # a lone "-" (no value) is no formula
    try:
        float(value)
    except ValueError:
        return "'" + value
    return value


def error_sentence(exc: BaseException, *, limit: int = 2000) -> str:
    """An exception as the one plain line a record or a message keeps.

    agrivln's own errors are sentences already (what, where, what to do): their text is
    kept as it is. Anything else (a library's ``ValueError``, a ``RecursionError``) keeps its
    kind before its first line, so a reader can tell it from agrivln's sentences. Control
    characters are escaped, lines joined, and the text cut at ``limit`` characters.
    """
    text = str(exc).strip()
    if not type(exc).__module__.startswith("agrivln"):
        lines = text.splitlines()
        text = f"{type(exc).__name__}: {lines[0]}" if lines else type(exc).__name__
    text = printable(" ".join(text.splitlines()) or type(exc).__name__)
    return text if len(text) <= limit else text[: limit - 1] + "…"
