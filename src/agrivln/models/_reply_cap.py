"""The text of a reply body cut at ``ModelSettings.max_reply_bytes``.

The HTTP client (`agrivln.models._http`) reads a body only up to the bound while it
streams in, then drops the connection and marks the reply ``truncated``, whatever the status
code: a body that never ends costs at most the bound. [`partial_content`][] recovers the
reply text from the start of a cut completion body.
"""

from __future__ import annotations

import json
import re

_CONTENT = re.compile(rb'"content"\s*:\s*"')
_STRING_BODY = re.compile(r'[^"\\]*(?:\\.[^"\\]*)*\\?', re.DOTALL)


def partial_content(body: bytes) -> str:
    """The reply text found in the start of a completion body cut at the bound.

    The text of the first ``"content": "..."`` string is decoded up to the cut (an escape
    cut in half is left out); an empty string when the body was cut before any content.
    """
    match = _CONTENT.search(body)
    if match is None:
        return ""
    rest = body[match.end() :].decode("utf-8", "ignore")
    # Up to the closing quote when the string is whole; otherwise up to the cut.
    whole = _STRING_BODY.match(rest)
    piece = whole.group(0) if whole is not None else ""
    # An escape cut in half (``\``, ``\u00``) cannot be decoded: drop it.
    piece = re.sub(r"\\(u[0-9a-fA-F]{0,3})?$", "", piece)
    for cut in range(len(piece), max(-1, len(piece) - 8), -1):
        try:
            return json.loads('"' + piece[:cut] + '"')
        except ValueError:
            continue
    return ""


__all__ = ["partial_content"]
