"""A bound on reply bodies, applied while they stream in (``ModelSettings.max_reply_bytes``).

The HTTP client of every OpenAI-compatible backend gets a response hook that wraps the body
stream: once ``max_reply_bytes`` have arrived, the connection is dropped and the response
carries the header :data:`TRUNCATED_HEADER` (the number of bytes kept). A body that never
ends thus costs at most the bound, never the process's memory, whatever the status code.
Requests ask for ``Accept-Encoding: identity``, so the bound counts the bytes that are kept.

:func:`partial_content` recovers the reply text from the start of a cut completion body.
"""

from __future__ import annotations

import importlib
import json
import re
from collections.abc import AsyncIterator, Callable
from typing import Any

TRUNCATED_HEADER = "x-agrivln-truncated-at"
"""Response header set on a body cut at the bound; its value is the number of bytes kept."""

_CONTENT = re.compile(rb'"content"\s*:\s*"')
_STRING_BODY = re.compile(r'[^"\\]*(?:\\.[^"\\]*)*\\?', re.DOTALL)


def _byte_stream_base(response: Any) -> type:
    # The SDK's HTTP library (httpx, or its successor) defines the stream base class; take
    # it from the library that made this response, so either works.
    library = importlib.import_module(type(response).__module__.split(".")[0])
    return library.AsyncByteStream


def reply_cap_hooks(max_bytes: int) -> dict[str, list[Callable[[Any], Any]]]:
    """``event_hooks`` for the SDK's HTTP client that cap every response body at ``max_bytes``."""

    async def on_request(request: Any) -> None:
        request.headers["Accept-Encoding"] = "identity"

    async def on_response(response: Any) -> None:
        base = _byte_stream_base(response)
        inner = response.stream

        class _Capped(base):  # type: ignore[misc, valid-type]
            async def __aiter__(self) -> AsyncIterator[bytes]:
                total = 0
                async for chunk in inner:
                    if total + len(chunk) > max_bytes:
                        keep = max_bytes - total
                        if keep:
                            yield chunk[:keep]
                        response.headers[TRUNCATED_HEADER] = str(max_bytes)
                        await inner.aclose()  # drop the connection: the rest is never read
                        return
                    total += len(chunk)
                    yield chunk

            async def aclose(self) -> None:
                await inner.aclose()

        response.stream = _Capped()

    return {"request": [on_request], "response": [on_response]}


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


__all__ = ["TRUNCATED_HEADER", "partial_content", "reply_cap_hooks"]
