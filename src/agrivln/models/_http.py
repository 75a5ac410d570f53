"""A lean HTTP/1.1 client for the chat-completions POST: keep-alive, bounded replies.

Why not the openai SDK's stack (httpx and httpcore): measured on the decision call
(``benchmarks/client_cost.py``, ``benchmarks/README.md``, "Client cost"), the SDK alone spends
more CPU per call than the client's whole budget of 1 ms (its request transform, option
models, headers and the httpx request and response objects); a bare httpx post alone is
most of it. This client sends one prepared body and reads one reply, nothing else:

- one pool of keep-alive connections per [`HTTPClient`][] (a server, on one event loop);
  an idle connection the server has closed, or one idle for longer than
  [`KEEPALIVE_S`][], is never reused; nothing is re-sent here (the one retry layer is
  `agrivln.models._retry`, in the caller);
- the request goes out in one write with ``TCP_NODELAY`` (no Nagle wait);
- the reply body is read up to ``max_reply_bytes`` while it streams in (``Content-Length``,
  chunked, or until the server closes); past the bound the connection is dropped and the
  reply is marked ``truncated``; ``gzip`` and ``deflate`` bodies are inflated within the
  same bound (``Accept-Encoding: identity`` is asked for);
- ``https`` with the system's or ``certifi``'s CA certificates (``SSL_CERT_FILE`` and
  ``SSL_CERT_DIR`` are honoured); ``HTTP_PROXY``, ``HTTPS_PROXY``, ``ALL_PROXY`` and
  ``NO_PROXY`` as Python's ``urllib`` reads them (``CONNECT`` tunnels for ``https``).

Faults are [`HTTPConnectionError`][] (refused, reset, closed without an answer, TLS),
[`HTTPTimeout`][] (no whole answer within the attempt's timeout) and
[`HTTPStatusError`][] (an answer with status 400 or more, its body read within the bound).
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import os
import socket
import ssl
import time
import urllib.parse
import urllib.request
import zlib
from dataclasses import dataclass, field

from agrivln._secrets import redact_url

KEEPALIVE_S = 4.0
"""An idle connection older than this is closed rather than reused (servers commonly drop
idle connections after 5 s: uvicorn, which vLLM and SGLang use, does)."""
MAX_HEAD_BYTES = 64 * 1024
"""Most bytes of a reply's status line and headers."""


class HTTPConnectionError(Exception):
    """The connection failed, or closed before a whole answer arrived."""


class HTTPTimeout(Exception):
    """No whole answer within the attempt's timeout."""


@dataclass
class HTTPReply:
    """One answer: status, headers (lower-case names), body (within the bound)."""

    status: int
    headers: dict[str, str]
    body: bytes
    truncated: bool = False
    """The body passed ``max_reply_bytes`` and was cut; the rest was never read."""


class HTTPStatusError(Exception):
    """An answer with status 400 or more (``reply`` holds its headers and body)."""

    def __init__(self, url: str, reply: HTTPReply) -> None:
        super().__init__(f"HTTP {reply.status} from {url}")
        self.url = url
        self.reply = reply

    @property
    def status(self) -> int:
        """The HTTP status."""
        return self.reply.status


_ssl_context: ssl.SSLContext | None = None


def _tls() -> ssl.SSLContext:
    """The TLS context of every ``https`` connection (made once per process)."""
    global _ssl_context
    if _ssl_context is None:
        cafile = os.environ.get("SSL_CERT_FILE") or None
        capath = os.environ.get("SSL_CERT_DIR") or None
        if cafile is None and capath is None:
            with contextlib.suppress(ImportError):
                import certifi

                cafile = certifi.where()
        _ssl_context = ssl.create_default_context(cafile=cafile, capath=capath)
    return _ssl_context


@dataclass
class _Origin:
    scheme: str
    host: str
    port: int
    prefix: str
    """The path of the base URL (``/v1``), without a final slash."""
    query: str = ""
    """The base URL's query (``api-version=...``), sent with every request."""

    @classmethod
    def parse(cls, url: str) -> _Origin:
        try:
            parts = urllib.parse.urlsplit(url)
            port = parts.port or (443 if parts.scheme == "https" else 80)
        except ValueError:
            parts, port = None, 0
        if parts is None or parts.scheme not in ("http", "https") or not parts.hostname:
            raise ValueError(f"{redact_url(url)!r} is not an http:// or https:// URL")
        return cls(parts.scheme, parts.hostname, port, parts.path.rstrip("/"), parts.query)

    @property
    def authority(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        default = 443 if self.scheme == "https" else 80
        return host if self.port == default else f"{host}:{self.port}"


def _proxy_for(origin: _Origin) -> str | None:
    """The proxy URL the environment names for ``origin`` (``None``: connect directly)."""
    proxies = urllib.request.getproxies()
    proxy = proxies.get(origin.scheme) or proxies.get("all")
    if not proxy:
        return None
    if urllib.request.proxy_bypass(origin.host):
        return None
    return proxy


@dataclass
class _Connection:
    reader: asyncio.StreamReader
    writer: asyncio.StreamWriter
    idle_since: float = field(default_factory=time.monotonic)

    def reusable(self, now: float) -> bool:
        """Open, nothing unasked-for waiting in it, not idle too long."""
        return (
            not self.writer.is_closing()
            and not self.reader.at_eof()
            and not self.reader._buffer  # type: ignore[attr-defined]  # bytes nobody asked for
            and now - self.idle_since < KEEPALIVE_S
        )

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.writer.close()


class HTTPClient:
    """POSTs to one server from one event loop, over a pool of keep-alive connections.

    Args:
        base_url: the server's API root (``http://host:port/v1``).
        headers: headers sent with every request (the bearer key).
        max_reply_bytes: most bytes of a reply body read.
    """

    def __init__(self, base_url: str, headers: dict[str, str], max_reply_bytes: int) -> None:
        self.origin = _Origin.parse(base_url)
        self.max_reply_bytes = max_reply_bytes
        self.proxy = _proxy_for(self.origin)
        if self.proxy is not None and not self.proxy.startswith(("http://", "https://")):
            raise ValueError(
                f"proxy {redact_url(self.proxy)!r} (from the environment) for "
                f"{redact_url(base_url)}: only http:// "
                "proxies are supported; set NO_PROXY for this host or use an HTTP proxy"
            )
        fixed = {
            "Host": self.origin.authority,
            "Accept": "application/json",
            "Accept-Encoding": "identity",
            "Content-Type": "application/json",
            "User-Agent": "agrivln",
            **headers,
        }

        self._fixed = "".join(f"{k}: {v}\r\n" for k, v in fixed.items())
        if self.proxy is not None and self.origin.scheme == "http":
            proxy = urllib.parse.urlsplit(self.proxy)
            if proxy.username:  # plain http through the proxy: the proxy reads every request
                self._fixed += _proxy_auth(proxy)
        self._idle: list[_Connection] = []

    def url(self, path: str) -> str:
        """The full URL of ``path`` (``/chat/completions``) as it may be shown: without user
        information, key-like query parameters redacted."""
        return redact_url(self._url(path))

    def _url(self, path: str) -> str:
        o = self.origin
        query = f"?{o.query}" if o.query else ""
        return f"{o.scheme}://{o.authority}{o.prefix}{path}{query}"

    async def post(self, path: str, body: bytes | tuple[bytes, ...], timeout_s: float) -> HTTPReply:
        """POST ``body`` (JSON; or its pieces, in order) to ``path`` under the base URL; the
        answer within the bound. The request goes out as one piece of bytes, the head and
        the body's pieces joined once.

        Raises:
            HTTPStatusError: status 400 or more.
            HTTPConnectionError: no connection, or it closed before a whole answer.
            HTTPTimeout: no whole answer within ``timeout_s``.
        """
        query = f"?{self.origin.query}" if self.origin.query else ""
        target = (
            self._url(path)
            if self.proxy and self.origin.scheme == "http"
            else (self.origin.prefix + path + query)
        )
        pieces = body if isinstance(body, tuple) else (body,)
        length = sum(map(len, pieces))
        head = (
            f"POST {target} HTTP/1.1\r\n{self._fixed}Content-Length: {length}\r\n\r\n"
        ).encode("latin-1")
        conn: _Connection | None = None
        try:
            async with asyncio.timeout(timeout_s):
                conn = await self._connection()
                conn.writer.write(b"".join((head, *pieces)))
                reply, keep = await self._read_reply(conn.reader)
        except TimeoutError:
            if conn is not None:
                conn.close()
            raise HTTPTimeout(f"no whole answer within {timeout_s:.3g} s") from None
        except (OSError, EOFError, ssl.SSLError, asyncio.IncompleteReadError, ValueError) as exc:
            if conn is not None:
                conn.close()
            raise HTTPConnectionError(_describe(exc)) from None
        except BaseException:
            if conn is not None:
                conn.close()
            raise
        if keep:
            conn.idle_since = time.monotonic()
            self._idle.append(conn)
        else:
            conn.close()
        if reply.status >= 400:
            raise HTTPStatusError(self.url(path), reply)
        return reply

    async def _connection(self) -> _Connection:
        now = time.monotonic()
        while self._idle:
            conn = self._idle.pop()
            if conn.reusable(now):
                return conn
            conn.close()
        return await self._open()

    async def _open(self) -> _Connection:
        o = self.origin
        tls = _tls() if o.scheme == "https" else None
        if self.proxy is None:
            reader, writer = await asyncio.open_connection(
                o.host, o.port, ssl=tls, server_hostname=o.host if tls else None,
                limit=MAX_HEAD_BYTES,
            )  # fmt: skip
        else:
            reader, writer = await self._via_proxy(tls)
        sock = writer.get_extra_info("socket")
        if sock is not None:
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        return _Connection(reader, writer)

    async def _via_proxy(
        self, tls: ssl.SSLContext | None
    ) -> tuple[asyncio.StreamReader, asyncio.StreamWriter]:
        assert self.proxy is not None
        proxy = urllib.parse.urlsplit(self.proxy)
        port = proxy.port or (443 if proxy.scheme == "https" else 80)
        reader, writer = await asyncio.open_connection(
            proxy.hostname, port, limit=MAX_HEAD_BYTES,
            ssl=_tls() if proxy.scheme == "https" else None,
        )  # fmt: skip
        if tls is None:  # plain http through the proxy: absolute-form targets on it
            return reader, writer
        o = self.origin
        auth = _proxy_auth(proxy) if proxy.username else ""
        writer.write(
            f"CONNECT {o.host}:{o.port} HTTP/1.1\r\nHost: {o.host}:{o.port}\r\n{auth}\r\n".encode()
        )
        status, _, _ = await _read_head(reader)
        if status != 200:
            writer.close()
            raise HTTPConnectionError(
                f"the proxy {redact_url(self.proxy)} refused the tunnel (HTTP {status})"
            )
        await writer.start_tls(tls, server_hostname=o.host)
        return reader, writer

    async def _read_reply(self, reader: asyncio.StreamReader) -> tuple[HTTPReply, bool]:
        """The answer; and whether the connection may carry the next request."""
        status, headers, http11 = await _read_head(reader)
        while 100 <= status < 200:  # 100 Continue and the like: the answer follows
            status, headers, http11 = await _read_head(reader)
        limit = self.max_reply_bytes
        keep = http11 and "close" not in headers.get("connection", "").lower()
        encoding = headers.get("content-encoding", "identity").lower()
        inflate = None
        if encoding in ("gzip", "x-gzip", "deflate"):
            inflate = zlib.decompressobj(wbits=31 if "gzip" in encoding else 15)
        elif encoding != "identity":
            raise ValueError(f"a reply in content-encoding {encoding!r}, which is not supported")
        # With inflation, the wire bytes are bounded too (a body of endless zeros inflates
        # past any bound; what is kept is bounded below).
        body, cut = await _read_body(reader, headers, limit)
        if inflate is not None:
            data = inflate.decompress(body, limit + 1)
            cut = cut or len(data) > limit or bool(inflate.unconsumed_tail)
            body = data[:limit]
        if cut:
            keep = False
        return HTTPReply(status, headers, body, truncated=cut), keep

    async def aclose(self) -> None:
        """Close every idle connection."""
        idle, self._idle = self._idle, []
        for conn in idle:
            conn.close()
        for conn in idle:
            with contextlib.suppress(Exception):
                await conn.writer.wait_closed()


def _proxy_auth(proxy: urllib.parse.SplitResult) -> str:
    user = urllib.parse.unquote(proxy.username or "")
    password = urllib.parse.unquote(proxy.password or "")
    token = base64.b64encode(f"{user}:{password}".encode()).decode("ascii")
    return f"Proxy-Authorization: Basic {token}\r\n"


async def _read_head(reader: asyncio.StreamReader) -> tuple[int, dict[str, str], bool]:
    """Status, headers (lower-case names; repeated ones joined by ``, ``), and HTTP/1.1."""
    try:
        raw = await reader.readuntil(b"\r\n\r\n")
    except asyncio.IncompleteReadError as exc:
        if not exc.partial:
            raise HTTPConnectionError(
                "the server closed the connection without an answer"
            ) from None
        raise HTTPConnectionError(
            "the server closed the connection in the middle of its answer headers"
        ) from None
    except asyncio.LimitOverrunError:
        raise HTTPConnectionError(f"answer headers longer than {MAX_HEAD_BYTES} bytes") from None
    lines = raw.decode("latin-1").split("\r\n")
    parts = lines[0].split(" ", 2)
    if len(parts) < 2 or not parts[0].startswith("HTTP/") or not parts[1].isdigit():
        raise HTTPConnectionError(f"not an HTTP answer: {lines[0][:80]!r}")
    headers: dict[str, str] = {}
    for line in lines[1:]:
        if not line:
            continue
        name, sep, value = line.partition(":")
        if not sep:
            continue
        key = name.strip().lower()
        value = value.strip()
        headers[key] = f"{headers[key]}, {value}" if key in headers else value
    return int(parts[1]), headers, parts[0] != "HTTP/1.0"


async def _read_body(
    reader: asyncio.StreamReader, headers: dict[str, str], limit: int
) -> tuple[bytes, bool]:
    """The body, at most ``limit`` bytes; and whether more was sent (then cut)."""
    if "chunked" in headers.get("transfer-encoding", "").lower():
        return await _read_chunked(reader, limit)
    length = headers.get("content-length")
    if length is not None:
        if not length.strip().isdigit():
            raise ValueError(f"a bad Content-Length: {length!r}")
        n = int(length)
        if n <= limit:
            return await reader.readexactly(n), False
        return await reader.readexactly(limit), True
    # Neither: the body ends when the server closes the connection.
    parts: list[bytes] = []
    size = 0
    while size <= limit:
        chunk = await reader.read(min(65536, limit + 1 - size))
        if not chunk:
            return b"".join(parts), False
        parts.append(chunk)
        size += len(chunk)
    return b"".join(parts)[:limit], True


async def _read_chunked(reader: asyncio.StreamReader, limit: int) -> tuple[bytes, bool]:
    parts: list[bytes] = []
    size = 0
    while True:
        line = await reader.readuntil(b"\r\n")
        text = line.split(b";", 1)[0].strip()
        try:
            n = int(text, 16)
        except ValueError:
            raise ValueError(f"a bad chunk size {text[:20]!r}") from None
        if n == 0:
            while (await reader.readuntil(b"\r\n")) != b"\r\n":  # trailers
                pass
            return b"".join(parts), False
        if size + n > limit:
            parts.append(await reader.readexactly(limit - size))
            return b"".join(parts), True
        parts.append(await reader.readexactly(n))
        size += n
        await reader.readexactly(2)


def _describe(exc: BaseException) -> str:
    if isinstance(exc, asyncio.IncompleteReadError):
        return "the server closed the connection in the middle of its answer"
    if isinstance(exc, HTTPConnectionError):
        return str(exc)
    text = str(exc) or type(exc).__name__
    return f"{type(exc).__name__}: {text}" if not isinstance(exc, OSError) else text


__all__ = [
    "KEEPALIVE_S",
    "HTTPClient",
    "HTTPConnectionError",
    "HTTPReply",
    "HTTPStatusError",
    "HTTPTimeout",
]
