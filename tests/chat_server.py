"""A real OpenAI-compatible chat server on 127.0.0.1 for tests and benchmarks.

Use the ``chat_server`` pytest fixture (exposed in ``tests/conftest.py``), or
``with ChatServer() as server:`` anywhere else. The server is a ``ThreadingHTTPServer`` in a
daemon thread, speaking HTTP/1.1 (keep-alive) on a free port.

API::

    server.url                 # "http://127.0.0.1:PORT/v1"  -> ModelSettings(base_url=...)
    server.push(*items)        # queue answers, consumed one per request, in order
    server.responder = fn      # fn(request: Request) -> item, used when the queue is empty
    server.default_text        # text of the default reply ("[FORWARD]")
    server.delay_s = 0.05      # fixed delay before every answer (slow server)
    server.requests            # list[Request]: every request received, in arrival order
    server.in_flight, server.max_in_flight   # gauge of concurrent requests (max since reset)
    server.reset()             # clear queue, log, gauge, responder and delay

An item is a ``str`` (reply text), a :class:`Reply`, or a :class:`Fault`; constructors::

    Reply("text", finish_reason="stop", prompt_tokens=12, completion_tokens=3,
          cached_tokens=0, reasoning_tokens=0, model=None, delay_s=0.0)
    Fault.status(500)                       # any status, OpenAI-style error body
    Fault.status(400, "Unsupported parameter: 'temperature' ...", param="temperature")
    Fault.rate_limit(retry_after="1")       # 429 with Retry-After (seconds or HTTP date)
    Fault.quota()                           # 429 insufficient_quota
    Fault.hang()                            # never answers (until the client hangs up)
    Fault.truncated_json()                  # 200, body cut in the middle of the JSON
    Fault.html_200()                        # 200 with an HTML page (a proxy's error page)
    Fault.empty_choices()                   # 200 with "choices": []
    Fault.drop()                            # closes the connection without an answer
    Fault.endless()                         # 200, a body that never ends (any status)
    Fault.length("partial")                 # shorthand for Reply(..., finish_reason="length")
    Fault.raw(b'{...}')                     # 200 with exactly these body bytes (a lying server)

``Request`` has ``path``, ``headers`` (lower-case keys), ``body`` (parsed JSON),
``messages``, ``text`` (all message text joined) and ``image_urls`` (data URLs sent).
"""

from __future__ import annotations

import contextlib
import json
import select
import socket
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

import pytest


@dataclass
class Reply:
    """A chat completion the server sends."""

    text: str = "[FORWARD]"
    finish_reason: str = "stop"
    prompt_tokens: int = 12
    completion_tokens: int = 3
    cached_tokens: int = 0
    reasoning_tokens: int = 0
    model: str | None = None
    delay_s: float = 0.0


@dataclass
class Fault:
    """A broken answer; build one with the class methods."""

    kind: str
    status_code: int = 500
    message: str = "injected fault"
    code: str | None = None
    param: str | None = None
    headers: dict[str, str] = field(default_factory=dict)

    @classmethod
    def status(
        cls,
        status_code: int,
        message: str = "injected fault",
        *,
        code: str | None = None,
        param: str | None = None,
        headers: dict[str, str] | None = None,
    ) -> Fault:
        """An HTTP error with an OpenAI-style ``{"error": {...}}`` body."""
        return cls("status", status_code, message, code, param, dict(headers or {}))

    @classmethod
    def rate_limit(cls, retry_after: str | float | None = "0") -> Fault:
        """429 rate limit, with a ``Retry-After`` header unless ``None``."""
        headers = {} if retry_after is None else {"Retry-After": str(retry_after)}
        return cls("status", 429, "Rate limit reached", "rate_limit_exceeded", None, headers)

    @classmethod
    def quota(cls) -> Fault:
        """429 ``insufficient_quota`` (not to be retried)."""
        return cls("status", 429, "You exceeded your current quota", "insufficient_quota")

    @classmethod
    def hang(cls) -> Fault:
        """Read the request and never answer (until the server stops)."""
        return cls("hang")

    @classmethod
    def truncated_json(cls) -> Fault:
        """Status 200 with a complete HTTP body that is half a JSON document."""
        return cls("truncated")

    @classmethod
    def html_200(cls) -> Fault:
        """Status 200 with an HTML error page, as some proxies send."""
        return cls("html")

    @classmethod
    def empty_choices(cls) -> Fault:
        """Status 200 with ``"choices": []``."""
        return cls("empty_choices")

    @classmethod
    def drop(cls) -> Fault:
        """Close the connection without any answer."""
        return cls("drop")

    @classmethod
    def endless(cls, status_code: int = 200) -> Fault:
        """A body that never ends: the start of a completion, then text until the client
        hangs up (no Content-Length; the connection closes after it)."""
        return cls("endless", status_code)

    @classmethod
    def raw(cls, body: bytes, status_code: int = 200) -> Fault:
        """Exactly ``body`` as a JSON answer (absurd usage, deep nesting: a server that lies)."""
        return cls("raw", status_code, body.decode("latin-1"))

    @staticmethod
    def length(text: str = "[FORW") -> Reply:
        """A reply cut by ``max_tokens`` (``finish_reason="length"``)."""
        return Reply(text, finish_reason="length")


@dataclass
class Request:
    """One request as the server saw it."""

    path: str
    headers: dict[str, str]
    body: Any
    time_s: float

    @property
    def messages(self) -> list[dict[str, Any]]:
        return self.body.get("messages", []) if isinstance(self.body, dict) else []

    @property
    def text(self) -> str:
        parts = []
        for m in self.messages:
            c = m.get("content")
            if isinstance(c, str):
                parts.append(c)
            elif isinstance(c, list):
                parts.extend(p.get("text", "") for p in c if p.get("type") == "text")
        return "\n".join(parts)

    @property
    def image_urls(self) -> list[str]:
        urls = []
        for m in self.messages:
            c = m.get("content")
            if isinstance(c, list):
                urls.extend(p["image_url"]["url"] for p in c if p.get("type") == "image_url")
        return urls


Item = str | Reply | Fault


class ChatServer:
    """The server; see the module docstring. ``start()``/``stop()`` or use it as a context."""

    def __init__(self, *, hang_s: float = 30.0) -> None:
        self.hang_s = hang_s
        self.default_text = "[FORWARD]"
        self.delay_s = 0.0
        self.responder: Callable[[Request], Item] | None = None
        self.requests: list[Request] = []
        self.in_flight = 0
        self.max_in_flight = 0
        self._queue: deque[Item] = deque()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._httpd: ThreadingHTTPServer | None = None
        self._thread: threading.Thread | None = None
        self.port = 0

    # -- control ----------------------------------------------------------------------------
    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}/v1"

    def push(self, *items: Item) -> None:
        with self._lock:
            self._queue.extend(items)

    def reset(self) -> None:
        with self._lock:
            self._queue.clear()
            self.requests.clear()
            self.in_flight = 0
            self.max_in_flight = 0
            self.responder = None
            self.delay_s = 0.0

    @property
    def request_count(self) -> int:
        return len(self.requests)

    def start(self) -> ChatServer:
        server = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"
            # http.server writes headers and body apart: with Nagle on, every keep-alive call
            # waits ~40 ms for the client's delayed ACK.
            disable_nagle_algorithm = True

            def log_message(self, *args: Any) -> None:  # keep test output clean
                pass

            def do_GET(self) -> None:
                if self.path.rstrip("/").endswith("/models"):
                    self._send(
                        200, {"object": "list", "data": [{"id": "test-model", "object": "model"}]}
                    )
                else:
                    self._send(404, {"error": {"message": f"no route {self.path}"}})

            def do_POST(self) -> None:
                length = int(self.headers.get("Content-Length") or 0)
                raw = self.rfile.read(length)
                try:
                    body = json.loads(raw)
                except ValueError:
                    body = raw.decode("utf-8", "replace")
                req = Request(
                    self.path, {k.lower(): v for k, v in self.headers.items()}, body, time.time()
                )
                with server._lock:
                    server.requests.append(req)
                    server.in_flight += 1
                    server.max_in_flight = max(server.max_in_flight, server.in_flight)
                    item = server._queue.popleft() if server._queue else None
                self._counted = True
                try:
                    route = self.path.partition("?")[0]  # a base URL may carry a query
                    if not route.rstrip("/").endswith("/chat/completions"):
                        self._send(404, {"error": {"message": f"no route {self.path}"}})
                        return
                    if item is None:
                        item = server.responder(req) if server.responder else server.default_text
                    if server.delay_s:
                        server._stop.wait(server.delay_s)
                    self._answer(item, req)
                finally:
                    self._leave()

            def _leave(self) -> None:
                # A request stops counting as in flight just before its answer goes out (or the
                # connection is dropped): once the client holds the answer it may send the next
                # request at once, and this thread may not run again before that one arrives.
                if getattr(self, "_counted", False):
                    self._counted = False
                    with server._lock:
                        server.in_flight -= 1

            def _answer(self, item: Item, req: Request) -> None:
                if isinstance(item, str):
                    item = Reply(item)
                if isinstance(item, Reply):
                    if item.delay_s:
                        server._stop.wait(item.delay_s)
                    self._send(200, _completion(item, req))
                    return
                kind = item.kind
                if kind == "status":
                    err = {
                        "message": item.message,
                        "type": item.code or "error",
                        "code": item.code,
                        "param": item.param,
                    }
                    self._send(item.status_code, {"error": err}, item.headers)
                elif kind == "hang":
                    self._hang()
                    self.close_connection = True
                elif kind == "truncated":
                    text = json.dumps(_completion(Reply(), req))
                    self._send_raw(200, text[: len(text) // 2].encode(), "application/json")
                elif kind == "html":
                    page = b"<html><head><title>502 Bad Gateway</title></head><body>nginx</body></html>"
                    self._send_raw(200, page, "text/html")
                elif kind == "endless":
                    self._endless(item.status_code)
                elif kind == "raw":
                    payload = item.message.encode("latin-1")
                    self._send_raw(item.status_code, payload, "application/json")
                elif kind == "empty_choices":
                    data = _completion(Reply(), req)
                    data["choices"] = []
                    self._send(200, data)
                elif kind == "drop":
                    self.close_connection = True
                    self._leave()
                    with contextlib.suppress(OSError):
                        self.connection.shutdown(socket.SHUT_RDWR)
                else:
                    raise ValueError(f"unknown fault {kind!r}")

            def _endless(self, status: int) -> None:
                self._leave()
                self.close_connection = True
                head = b'{"id": "x", "choices": [{"index": 0, "message": {"role": "assistant", "content": "'
                chunk = b"[FORWARD] and on " * 4096
                deadline = time.monotonic() + server.hang_s
                try:
                    self.send_response(status)
                    self.send_header("Content-Type", "application/json")
                    self.send_header("Connection", "close")
                    self.end_headers()
                    self.wfile.write(head)
                    while not server._stop.is_set() and time.monotonic() < deadline:
                        self.wfile.write(chunk)
                except (BrokenPipeError, ConnectionResetError):
                    pass

            def _hang(self) -> None:
                # Until the server stops, hang_s passes, or the client hangs up (so that the
                # in-flight gauge counts only requests a client still waits for).
                deadline = time.monotonic() + server.hang_s
                while not server._stop.is_set() and time.monotonic() < deadline:
                    readable, _, _ = select.select([self.connection], [], [], 0.02)
                    if readable:
                        try:
                            if not self.connection.recv(1, socket.MSG_PEEK):
                                return
                        except OSError:
                            return

            def _send(self, status: int, data: Any, headers: dict[str, str] | None = None) -> None:
                self._send_raw(status, json.dumps(data).encode(), "application/json", headers)

            def _send_raw(
                self, status: int, payload: bytes, ctype: str, headers: dict[str, str] | None = None
            ) -> None:
                self._leave()
                try:
                    self.send_response(status)
                    self.send_header("Content-Type", ctype)
                    self.send_header("Content-Length", str(len(payload)))
                    for k, v in (headers or {}).items():
                        self.send_header(k, v)
                    self.end_headers()
                    self.wfile.write(payload)
                except (BrokenPipeError, ConnectionResetError):
                    self.close_connection = True

        class Server(ThreadingHTTPServer):
            def handle_error(self, request: Any, client_address: Any) -> None:
                # A client that hangs up mid-answer (a body cut at the reply bound) is normal.
                import sys

                if not isinstance(sys.exc_info()[1], ConnectionError):
                    super().handle_error(request, client_address)

        httpd = Server(("127.0.0.1", 0), Handler)
        httpd.daemon_threads = True
        self._httpd = httpd
        self.port = httpd.server_address[1]
        self._thread = threading.Thread(
            target=httpd.serve_forever, args=(0.02,), name="chat-server", daemon=True
        )
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._httpd is not None:
            self._httpd.shutdown()
            self._httpd.server_close()
            self._httpd = None

    def __enter__(self) -> ChatServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def _completion(reply: Reply, req: Request) -> dict[str, Any]:
    model = (
        reply.model
        or (req.body.get("model") if isinstance(req.body, dict) else None)
        or "test-model"
    )
    usage: dict[str, Any] = {
        "prompt_tokens": reply.prompt_tokens,
        "completion_tokens": reply.completion_tokens,
        "total_tokens": reply.prompt_tokens + reply.completion_tokens,
        "prompt_tokens_details": {"cached_tokens": reply.cached_tokens},
        "completion_tokens_details": {"reasoning_tokens": reply.reasoning_tokens},
    }
    return {
        "id": "chatcmpl-test",
        "object": "chat.completion",
        "created": int(time.time()),
        "model": model,
        "choices": [
            {
                "index": 0,
                "message": {"role": "assistant", "content": reply.text},
                "finish_reason": reply.finish_reason,
            }
        ],
        "usage": usage,
    }


@pytest.fixture
def chat_server():
    """A started :class:`ChatServer`; stopped (hanging requests released) after the test."""
    server = ChatServer()
    server.start()
    try:
        yield server
    finally:
        server.stop()


__all__ = ["ChatServer", "Fault", "Reply", "Request", "chat_server"]
