"""OpenAI-compatible backend (OpenAI, Ollama, vLLM, SGLang, OpenRouter, Gemini).

Requests go through `agrivln.models._http`, a lean HTTP/1.1 client that sends one
prepared body and reads one bounded reply (the openai SDK's request stack alone cost more
CPU per decision call than the client's whole budget: see ``benchmarks/README.md``, "Client
cost"). It never re-sends anything: `agrivln.models._retry` is the only retry layer.
A call's body is encoded once: the messages' JSON once per call, each image's part once per
frame (`image_part`), the generation settings per attempt.
Empty replies: a response with no ``choices``, or with an empty text that did
not stop for length, is retried ``ModelSettings.empty_reply_retries`` times (servers under
load do send those) and then raises [`ModelEmptyReplyError`][]. A reply cut by
``max_tokens`` (``finish_reason="length"``) is returned to the caller, never cached.
"""

from __future__ import annotations

import asyncio
import functools
import json
import logging
import random
import re
import threading
import time
import weakref
from dataclasses import dataclass
from typing import Any

from agrivln._limits import MAX_JSON_DEPTH
from agrivln._secrets import redact_url, scrub, url_secrets
from agrivln.models._errors import (
    ModelConfigError,
    ModelEmptyReplyError,
    ModelError,
    ModelQuotaError,
    ModelRequestError,
    ModelUnavailableError,
)
from agrivln.models._http import (
    HTTPClient,
    HTTPConnectionError,
    HTTPStatusError,
    HTTPTimeout,
)
from agrivln.models._images import image_part, needs_image_work
from agrivln.models._prices import PriceTable
from agrivln.models._reply_cap import partial_content
from agrivln.models._retry import (
    InFlightLimiter,
    backoff_delay_s,
    is_retryable_status,
    parse_retry_after,
)
from agrivln.models._settings import ModelSettings
from agrivln.models._types import ChatReply, GenerationConfig, Message, Usage
from agrivln.models._usage_read import read_usage

log = logging.getLogger(__name__)

_REJECT_WORDS = re.compile(
    r"unsupported|not supported|does not support|isn't supported|unrecognized|unknown (?:parameter|field|argument)|not allowed|extra inputs are not permitted|not permitted",
    re.IGNORECASE,
)
_OPENAI_API_URL = "https://api.openai.com/v1"
_ADAPTABLE = ("max_tokens", "max_completion_tokens", "temperature", "top_p", "seed", "stop")


@dataclass
class _ParamFixes:
    """What a model was found to reject, remembered for every later call to it."""

    dropped: set[str]
    max_completion_tokens: bool = False


_fixes: dict[tuple[str, str], _ParamFixes] = {}
_fixes_lock = threading.Lock()


def _fixes_for(base_url: str, model: str) -> _ParamFixes:
    with _fixes_lock:
        return _fixes.setdefault((base_url.rstrip("/"), model), _ParamFixes(set()))


def _attempts(n: int) -> str:
    return f"{n} attempt" if n == 1 else f"{n} attempts"


class _TransientFault(Exception):
    """A retryable fault seen by this layer (bad body, empty reply, timeout, ...)."""

    def __init__(self, what: str, retry_after_s: float | None = None, empty: bool = False) -> None:
        super().__init__(what)
        self.retry_after_s = retry_after_s
        self.empty = empty


class _CutReply(Exception):
    """A 2xx body cut at ``max_reply_bytes`` while it streamed in (``body``: what was kept)."""

    def __init__(self, body: bytes) -> None:
        super().__init__(f"reply body cut at {len(body)} bytes")
        self.body = body


def _error_body(raw: bytes) -> Any:
    """An error answer's body: its JSON when it is JSON, else its text."""
    try:
        return json.loads(raw)
    except (ValueError, UnicodeDecodeError):
        return raw[:2000].decode("utf-8", "replace")


def _error_info(body: Any) -> tuple[str, str | None, str | None, str]:
    """(message, code, param, type) from an error answer's body, any server flavour."""
    err: Any = body
    if isinstance(body, dict):
        err = body.get("error", body)
    if isinstance(err, list) and err and isinstance(err[0], dict):  # Gemini wraps errors in a list
        err = err[0].get("error", err[0])
    if isinstance(err, dict):
        message = err.get("message") or err.get("detail") or json.dumps(err)[:300]
        code = err.get("code")
        return (
            str(message),
            None if code is None else str(code),
            None if err.get("param") is None else str(err.get("param")),
            str(err.get("type") or err.get("status") or ""),
        )
    return str(body)[:300], None, None, ""


SERVER_DOWN_FIRST_S = 2.0
"""How long a server that failed is left out before a call tries it again; it doubles on
each further failure (up to [`SERVER_DOWN_MAX_S`][]) and resets on a success."""
SERVER_DOWN_MAX_S = 60.0
"""The longest a failing server is left out."""


class _Server:
    """One server of a model: its URL, its own in-flight bound, its health."""

    def __init__(self, url: str, max_in_flight: int) -> None:
        self.url = url
        self.shown = redact_url(url)
        """The URL as it may be written or printed (credentials redacted)."""
        self.limiter = InFlightLimiter(max_in_flight)
        self.clients: weakref.WeakKeyDictionary[asyncio.AbstractEventLoop, HTTPClient] = (
            weakref.WeakKeyDictionary()
        )
        self.down_until = 0.0
        self.down_s = 0.0
        self.waiting = 0
        """Attempts sent here or queued for this server's bound right now."""
        self.calls = 0
        self.failures = 0

    def failed(self, now: float) -> None:
        self.failures += 1
        self.down_s = min(SERVER_DOWN_MAX_S, self.down_s * 2 or SERVER_DOWN_FIRST_S)
        self.down_until = now + self.down_s

    def answered(self) -> None:
        self.calls += 1
        self.down_s = 0.0
        self.down_until = 0.0


def _pick(servers: list[_Server], now: float, turn: int) -> _Server:
    """The server with the fewest requests in flight among those not left out; when every
    one is left out, the one due back first (so a call never waits on health alone).

    A tie goes to the next server in turn (``turn``: the model's count of picks, begun at a
    random number), never always to the first: a process that has one call in flight at a
    time (a Ray worker playing one episode) sees every server idle at every call, and would
    otherwise send everything to the first one; in turn, the processes of a cluster share
    the servers evenly, with no coordinator."""
    up = [s for s in servers if s.down_until <= now]
    if not up:
        return min(servers, key=lambda s: s.down_until)
    fewest = min(s.waiting for s in up)
    tied = [s for s in up if s.waiting == fewest]
    return tied[turn % len(tied)]


class OpenAICompatModel:
    """A chat model behind an OpenAI-compatible ``/chat/completions`` endpoint.

    Several servers of the same model (``base_urls``; ``--base-url`` given more than once)
    share the calls: each attempt goes to the server with the fewest requests in flight, each
    server has its own in-flight bound (``settings.max_in_flight``), and a server whose
    attempt fails with a transient fault is left out for a while (2 s, doubling to 60 s) while
    the retry goes to another one -- the one retry loop of [`chat`][], so an episode on a
    server that went down carries on elsewhere.

    Args:
        kind: The spec prefix (``openai``, ``ollama``, ``vllm``, ``openrouter``, ``gemini``).
        model: The model id the server knows.
        base_url: The server's API root (ending in ``/v1`` or the provider's equivalent).
        base_urls: Further servers of the same model, balanced with ``base_url``.
        api_key: The key sent as a bearer token.
        key_env: The environment variable the key comes from (named in error messages).
        settings: Timeouts, retries, in-flight bound, image size.
        prices: The price table for ``usage.cost_usd``.
    """

    def __init__(
        self,
        kind: str,
        model: str,
        *,
        base_url: str,
        api_key: str,
        key_env: str,
        settings: ModelSettings,
        prices: PriceTable,
        base_urls: tuple[str, ...] = (),
    ) -> None:
        self.kind = kind
        self.model = model
        self.name = f"{kind}:{model}"
        real_url = base_url.rstrip("/")
        self.base_url = redact_url(real_url)
        """The first server's URL as it may be written or printed (credentials redacted)."""
        self.key_env = key_env
        self.settings = settings
        self.prices = prices
        self._api_key = api_key
        urls = [real_url] + [u.rstrip("/") for u in base_urls if u.rstrip("/") != real_url]
        # What a server might echo back and must never be stored or printed.
        self._usage_warned = False
        self._secrets = [api_key, *(s for u in urls for s in url_secrets(u))]
        # Held by this model instance: every episode of a run shares the instance (and so the
        # bounds); another instance, or another run in the process, has its own.
        self.servers = [_Server(url, settings.max_in_flight) for url in dict.fromkeys(urls)]
        self.limiter = self.servers[0].limiter
        self._turn = random.randrange(len(self.servers))
        self._fixes = _fixes_for(self.base_url, model)
        # OpenAI's prices apply only to OpenAI's own API, not to a compatible server elsewhere.
        self._official = kind != "openai" or self.base_url == _OPENAI_API_URL

    def __repr__(self) -> str:
        return f"OpenAICompatModel({self.name!r}, base_url={self.base_url!r})"

    @property
    def base_urls(self) -> tuple[str, ...]:
        """Every server of this model, the first one first (credentials redacted)."""
        return tuple(s.shown for s in self.servers)

    def cache_identity(self) -> dict[str, Any]:
        """What, besides messages and settings, decides the reply (enters the cache key);
        several servers of one model answer alike, so their sorted URLs are one identity."""
        return {
            "kind": self.kind,
            "base_url": ",".join(sorted(self.base_urls))
            if len(self.servers) > 1
            else self.base_url,
            "model": self.model,
            "extra": {"image_max_side_px": self.settings.image_max_side_px},
        }

    # -- request building -----------------------------------------------------------------
    def _client(self, server: _Server) -> HTTPClient:
        # Connections belong to one event loop: one client per loop and server.
        loop = asyncio.get_running_loop()
        client = server.clients.get(loop)
        if client is None:
            headers = {"Authorization": f"Bearer {self._api_key}"} if self._api_key else {}
            try:
                client = HTTPClient(server.url, headers, self.settings.max_reply_bytes)
            except ValueError as exc:
                raise ModelConfigError(f"{self.name}: {self._clean(str(exc))}") from None
            server.clients[loop] = client
        return client

    async def aclose(self) -> None:
        """Close the HTTP connections of the current event loop (optional; tidy shutdown)."""
        loop = asyncio.get_running_loop()
        for server in self.servers:
            client = server.clients.pop(loop, None)
            if client is not None:
                await client.aclose()

    def encode_messages(self, messages: list[Message]) -> bytes:
        """The JSON of a request's ``messages`` field: text, and images as JPEG data URLs
        (each image's part made once per frame and size bound), built as bytes."""
        # The pieces are joined once: each ``+`` of the frame's part copied its 30 to 60 kB.
        out: list[bytes] = [b"["]
        for index, m in enumerate(messages):
            if index:
                out.append(b",")
            if not m.images:
                out.append(_text_json(m.role, m.text))
                continue
            out += (b'{"role":', _json(m.role).encode(), b',"content":[')
            if m.text:
                out.append(_text_json(None, m.text))
            for j, image in enumerate(m.images):
                try:
                    part = image_part(image, self.settings.image_max_side_px)
                except ValueError as exc:
                    raise ModelRequestError(
                        f"message {index} ({m.role}), image {j}: {exc}"
                    ) from None
                out += (b"," if m.text or j else b"", part)
            out.append(b"]}")
        out.append(b"]")
        return b"".join(out)

    def params(self, config: GenerationConfig) -> dict[str, Any]:
        """The request's fields besides ``messages``, the parameters this model rejects left
        out."""
        body: dict[str, Any] = {"model": self.model}
        fixes = self._fixes
        if config.max_tokens is not None:
            name = "max_completion_tokens" if fixes.max_completion_tokens else "max_tokens"
            if name not in fixes.dropped:
                body[name] = config.max_tokens
        for name in ("temperature", "top_p", "seed"):
            value = getattr(config, name)
            if value is not None and name not in fixes.dropped:
                body[name] = value
        if config.stop and "stop" not in fixes.dropped:
            body["stop"] = list(config.stop)
        return body

    def build_body(self, messages: list[Message], config: GenerationConfig) -> dict[str, Any]:
        """The JSON body of one request, as data (what [`chat`][] sends, encoded)."""
        return {**self.params(config), "messages": json.loads(self.encode_messages(messages))}

    def _adapt(self, message: str, param: str | None, body: dict[str, Any]) -> bool:
        # ``body``: the request's parameters ([`params`][]).
        """Learn from a 400 that rejects a parameter; returns whether a retry makes sense."""
        if not _REJECT_WORDS.search(message) and not (param and param in body):
            return False
        fixes = self._fixes
        named = [
            p for p in _ADAPTABLE if p in body and (p == param or re.search(rf"\b{p}\b", message))
        ]
        if not named:
            return False
        changed = False
        for p in named:
            if p == "max_tokens" and not fixes.max_completion_tokens:
                fixes.max_completion_tokens = True
                changed = True
            elif p not in fixes.dropped:
                fixes.dropped.add(p)
                changed = True
            if changed:
                log.info("%s rejects %r; retrying without it (remembered)", self.name, p)
        return changed

    # -- one attempt ------------------------------------------------------------------------
    async def _attempt(
        self, body: tuple[bytes, ...], timeout_s: float, server: _Server
    ) -> dict[str, Any]:
        reply = await self._client(server).post("/chat/completions", body, timeout_s)
        content = reply.body
        if reply.truncated:
            raise _CutReply(content)
        try:
            data = json.loads(content)
        except RecursionError:
            raise _TransientFault(
                f"status {reply.status} with a JSON body that nests deeper than Python can "
                f"read (no completion nests more than {MAX_JSON_DEPTH} levels)"
            ) from None
        except (ValueError, UnicodeDecodeError):
            ctype = reply.headers.get("content-type", "")
            snippet = self._clean(content[:80].decode("utf-8", "replace").strip())
            raise _TransientFault(
                f"status {reply.status} with a body that is not JSON ({ctype or 'no content-type'}: {snippet!r})",
                parse_retry_after(reply.headers),
            ) from None
        if not isinstance(data, dict):
            raise _TransientFault("the body is JSON but not an object")
        if "error" in data and "choices" not in data:
            raise _TransientFault(
                f"status {reply.status} with an error body: {self._clean(str(data['error']))[:200]}"
            )
        return data

    def _reply(self, data: dict[str, Any], latency_s: float, attempts: int) -> ChatReply:
        choices = data.get("choices")
        if not isinstance(choices, list) or not choices or not isinstance(choices[0], dict):
            raise _TransientFault("the reply has no choices", empty=True)
        choice = choices[0]
        message = choice.get("message") or {}
        content = message.get("content") if isinstance(message, dict) else None
        if isinstance(content, list):  # some servers send content parts
            content = "".join(p.get("text", "") for p in content if isinstance(p, dict))
        text = content if isinstance(content, str) else ""
        finish = choice.get("finish_reason")
        if not text.strip() and finish != "length":
            raise _TransientFault("the reply text is empty", empty=True)
        u = read_usage(data.get("usage"))
        if u.notes:
            # Once per model at warning level (a lying server lies at every call); each
            # step's notes keep what was clamped there.
            level = logging.INFO if self._usage_warned else logging.WARNING
            self._usage_warned = True
            log.log(level, "%s: %s", self.name, "; ".join(u.notes))
        usage = Usage(
            input_tokens=u.input_tokens,
            output_tokens=u.output_tokens,
            cached_tokens=u.cached_tokens,
            reasoning_tokens=u.reasoning_tokens,
            calls=1,
            cache_hits=0,
            latency_s=latency_s,
            # No usage in the reply, or counts that were not counts: the tokens, hence the
            # cost, are unknown (not zero).
            cost_usd=self.prices.cost_usd(
                self.kind,
                self.model,
                u.input_tokens,
                u.output_tokens,
                u.cached_tokens,
                official=self._official,
            )
            if u.reported and not u.notes
            else None,
        )
        return ChatReply(
            text=self._clean(text),
            notes=u.notes,
            finish_reason=finish,
            usage=usage,
            latency_s=latency_s,
            cached=False,
            model=str(data.get("model") or self.model),
            attempts=attempts,
        )

    def _cut_reply(self, body: bytes, latency_s: float, attempts: int) -> ChatReply:
        """The reply of a body cut at ``max_reply_bytes``: the text up to the cut, marked.

        ``finish_reason`` is ``"length"`` (an incomplete reply: never cached, noted by the
        agents) and ``truncated`` is set; the tokens, hence the cost, are unknown.
        """
        limit = self.settings.max_reply_bytes
        log.info(
            "%s: the reply body passed max_reply_bytes (%d bytes) and was cut", self.name, limit
        )
        return ChatReply(
            text=self._clean(partial_content(body)),
            finish_reason="length",
            usage=Usage(calls=1, latency_s=latency_s, cost_usd=None),
            latency_s=latency_s,
            cached=False,
            model=self.model,
            attempts=attempts,
            truncated=True,
        )

    # -- the retry loop ---------------------------------------------------------------------
    async def chat(
        self, messages: list[Message], *, config: GenerationConfig | None = None
    ) -> ChatReply:
        """Answer ``messages``, retrying transient faults (see `agrivln.models._retry`).

        Raises:
            ModelRequestError: 400/401/403/404/422 (not retried), with what to fix.
            ModelQuotaError: The account's quota is spent.
            ModelUnavailableError: Retries or the call's time budget ran out.
            ModelEmptyReplyError: The server kept sending empty replies.

        The reply's text and every error's message are scrubbed of the key and of the
        credentials of the server URLs (a server may echo them).
        """
        try:
            return await self._chat(messages, config or GenerationConfig())
        except ModelError as exc:
            exc.args = (self._clean(str(exc)),)
            raise

    def _clean(self, text: str) -> str:
        """``text`` without the key or the URLs' credentials."""
        return scrub(text, self._secrets)

    async def _chat(self, messages: list[Message], config: GenerationConfig) -> ChatReply:
        s = self.settings
        start = time.monotonic()
        deadline = start + s.total_timeout_s
        retries = 0
        empties = 0
        adaptations = 0
        attempts = 0
        # Encoded once, not per retry; in a thread only when an image must be decoded (a
        # JPEG within the size bound goes out as its bytes, read here at once).
        limit = s.image_max_side_px
        if any(needs_image_work(image, limit) for m in messages for image in m.images):
            encoded = await asyncio.to_thread(self.encode_messages, messages)
        else:
            encoded = self.encode_messages(messages)
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise ModelUnavailableError(
                    f"{self.name} at {self.base_url}: no answer within the call budget of "
                    f"{s.total_timeout_s:g} s after {_attempts(attempts)} (raise total_timeout_s)"
                )
            body = self.params(config)
            timeout_s = min(s.request_timeout_s, remaining)
            retry_after: float | None = None
            empty_fault = False
            attempts += 1
            self._turn += 1
            server = _pick(self.servers, time.monotonic(), self._turn)
            server.waiting += 1
            try:
                try:
                    async with server.limiter:
                        # The body's pieces go to the HTTP client, which joins them once
                        # with the request's head (the frame is not copied here).
                        data = await self._attempt(
                            (_json(body)[:-1].encode("utf-8"), b',"messages":', encoded, b"}"),
                            timeout_s,
                            server,
                        )
                finally:
                    server.waiting -= 1
                reply = self._reply(data, time.monotonic() - start, attempts)
                server.answered()
                return reply
            except _CutReply as cut:
                # Not retried: the same request would send the same endless body again.
                return self._cut_reply(cut.body, time.monotonic() - start, attempts)
            except HTTPStatusError as exc:
                status, url = exc.status, exc.url
                message, code, param, etype = _error_info(_error_body(exc.reply.body))
                message = self._clean(message)
                if (
                    status == 400
                    and adaptations < len(_ADAPTABLE)
                    and self._adapt(message, param, body)
                ):
                    adaptations += 1
                    attempts -= 1
                    continue
                if status == 402 or (status == 429 and "insufficient_quota" in (code or "", etype)):
                    raise ModelQuotaError(
                        f"{status} from {url}: quota or credit exhausted ({message}); add credit to "
                        f"the account behind {self.key_env} or use another key",
                        status_code=status,
                        url=url,
                    ) from None
                if not is_retryable_status(status):
                    raise ModelRequestError(
                        self._explain(status, url, message), status_code=status, url=url
                    ) from None
                retry_after = parse_retry_after(exc.reply.headers)
                last = f"HTTP {status} ({message[:120]})"
            except HTTPTimeout:
                last = f"no answer within the per-attempt timeout of {timeout_s:.3g} s"
            except HTTPConnectionError as exc:
                last = f"connection failed ({self._clean(str(exc))})"
            except _TransientFault as exc:
                if exc.empty:
                    empty_fault = True
                    empties += 1
                    if empties > s.empty_reply_retries:
                        raise ModelEmptyReplyError(
                            f"{self.name} at {self.base_url}: {exc} on {empties} tries; the server "
                            "may be overloaded or the model may refuse this input"
                        ) from None
                last = str(exc)
                retry_after = exc.retry_after_s
            if not empty_fault:
                retries += 1
            elsewhere = False
            if len(self.servers) > 1:
                now = time.monotonic()
                server.failed(now)
                elsewhere = any(s.down_until <= now for s in self.servers)
                last = f"{server.shown}: {last}"
            if retries > s.max_retries:
                raise ModelUnavailableError(
                    f"{self.name} at {self.base_url}: gave up after {_attempts(attempts)}; last fault: "
                    f"{last} (raise max_retries, or check the server)"
                )
            if elsewhere:
                delay = 0.0  # another server is up: no reason to wait for this one
            elif retry_after is not None:
                delay = min(retry_after, s.retry_after_max_s)
            else:
                delay = backoff_delay_s(retries + empties - 1, s.backoff_base_s, s.backoff_max_s)
            if time.monotonic() + delay >= deadline:
                raise ModelUnavailableError(
                    f"{self.name} at {self.base_url}: the call budget of {s.total_timeout_s:g} s "
                    f"would be spent waiting {delay:.3g} s to retry; last fault: {last}"
                )
            log.info("%s: %s; retry in %.2f s", self.name, last, delay)
            await asyncio.sleep(delay)

    def _explain(self, status: int, url: str, message: str) -> str:
        base = f"{status} from {url}: "
        if status == 401:
            return base + f"check {self.key_env} (the server rejected the key: {message})"
        if status == 403:
            return base + f"the key in {self.key_env} may not use model {self.model!r} ({message})"
        if status == 404:
            return base + (
                f"model {self.model!r} or the endpoint was not found; check the model id and the "
                f"base URL ({message})"
            )
        return base + f"{message} (check the model id, the generation settings and the messages)"


_COMPACT = json.JSONEncoder(separators=(",", ":"))


def _json(value: Any) -> str:
    """Compact JSON (what goes on the wire); one encoder made once (``json.dumps`` with
    ``separators`` makes a new one at every call)."""
    return _COMPACT.encode(value)


@functools.lru_cache(maxsize=256)
def _text_json(role: str | None, text: str) -> bytes:
    """The JSON of a text message (``role`` given) or of a message's text part (``None``),
    by value: a prompt's system message is the same text at every step, and escaping its
    2 kB again cost more than the rest of the body's encoding but the frame's."""
    if role is None:
        return _json({"type": "text", "text": text}).encode()
    return _json({"role": role, "content": text}).encode()


__all__ = ["OpenAICompatModel"]
