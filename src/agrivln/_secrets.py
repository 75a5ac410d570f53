"""Credentials never written or printed: URLs redacted, texts scrubbed of keys.

A server URL may carry credentials (``http://user:KEY@host/v1?api-key=KEY``): the user
information and every query parameter named like a key are replaced by ``REDACTED`` in
whatever agrivln writes or prints (the manifest, messages, errors, logs), and the redacted
form is what a resume compares. A text that came from a server (a reply, an error body) is
scrubbed of the key and of those credentials before it is stored or printed, in case the
server echoes them.
"""

from __future__ import annotations

import re
import urllib.parse
from collections.abc import Iterable

__all__ = ["REDACTED", "redact_url", "scrub", "url_secrets"]

REDACTED = "***"
"""What stands in the place of a credential."""

_SECRET_NAME = re.compile(
    r"(key|token|secret|passw|pwd|auth|credential|signature|^sig$|^code$|session)", re.I
)
"""Query parameter names taken for credentials (``api-key``, ``access_token``, ``sig`` ...)."""

_MIN_SECRET_CHARS = 4
"""A shorter value is not scrubbed from texts (it would blank ordinary words)."""


def _split(url: str) -> urllib.parse.SplitResult | None:
    try:
        return urllib.parse.urlsplit(url)
    except ValueError:  # an invalid IPv6 host and the like
        return None


def _secret_params(query: str) -> list[tuple[str, str]]:
    return [
        (name, value)
        for name, value in urllib.parse.parse_qsl(query, keep_blank_values=True)
        if _SECRET_NAME.search(name)
    ]


def redact_url(url: str) -> str:
    """``url`` with its user information and key-like query parameters replaced by ``***``.

    ``http://user:KEY@host:8000/v1?api-key=KEY&api-version=2024`` becomes
    ``http://***@host:8000/v1?api-key=***&api-version=2024``; a URL without credentials
    is returned unchanged (so a resume of a run made before redaction compares equal).
    """
    parts = _split(url)
    if parts is None:
        return url
    netloc = parts.netloc
    if "@" in netloc:
        netloc = REDACTED + "@" + netloc.rpartition("@")[2]
    query = parts.query
    if query and _secret_params(query):
        pieces = []
        for piece in query.split("&"):
            name, eq, _value = piece.partition("=")
            decoded = urllib.parse.unquote_plus(name)
            pieces.append(f"{name}={REDACTED}" if eq and _SECRET_NAME.search(decoded) else piece)
        query = "&".join(pieces)
    if netloc == parts.netloc and query == parts.query:
        return url
    return urllib.parse.urlunsplit((parts.scheme, netloc, parts.path, query, parts.fragment))


def url_secrets(url: str) -> list[str]:
    """The credentials ``url`` carries (password, user name, key-like query values), each as
    written and decoded, for ``scrub``."""
    parts = _split(url)
    if parts is None:
        return []
    found: list[str] = []
    if "@" in parts.netloc:
        info = parts.netloc.rpartition("@")[0]
        user, _, password = info.partition(":")
        found += [user, password, urllib.parse.unquote(user), urllib.parse.unquote(password)]
    for _name, value in _secret_params(parts.query):
        found += [value, urllib.parse.quote_plus(value), urllib.parse.quote(value, safe="")]
    return [s for s in dict.fromkeys(found) if len(s) >= _MIN_SECRET_CHARS]


def scrub(text: str, secrets: Iterable[str]) -> str:
    """``text`` with every occurrence of each secret (of at least four characters) replaced
    by ``***``; the longest first, so a key that holds another is wholly hidden."""
    for secret in sorted(
        {s for s in secrets if len(s) >= _MIN_SECRET_CHARS}, key=len, reverse=True
    ):
        if secret in text:
            text = text.replace(secret, REDACTED)
    return text
