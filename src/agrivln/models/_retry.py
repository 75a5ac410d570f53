"""The one retry layer: which faults are retried, how long to wait, the in-flight bound.

Rules (the SDK's own retries are off, ``max_retries=0``):

- retried with jittered exponential backoff: HTTP 408, 409, 429 (except quota), every 5xx,
  timeouts, dropped connections, and bodies that are not a chat completion (truncated or
  invalid JSON, an HTML page with status 200, no ``choices``) -- those are server faults;
- never retried: 400, 401, 403, 404, 422 and quota errors (429 ``insufficient_quota``, 402),
  which raise a typed error saying what to fix;
- a server's ``Retry-After`` (seconds or an HTTP date, or ``retry-after-ms``) replaces the
  backoff delay, capped by ``ModelSettings.retry_after_max_s`` and by the call's budget.
"""

from __future__ import annotations

import asyncio
import email.utils
import random
import threading
import time
from collections.abc import Mapping

RETRYABLE_STATUS = frozenset({408, 409, 425, 429})


def is_retryable_status(status: int) -> bool:
    """Whether an HTTP status is a transient fault (408, 409, 425, 429 and every 5xx)."""
    return status in RETRYABLE_STATUS or 500 <= status <= 599


def parse_retry_after(
    headers: Mapping[str, str] | None, now_s: float | None = None
) -> float | None:
    """Seconds to wait from ``retry-after-ms`` or ``Retry-After`` (seconds or HTTP date).

    Returns:
        The delay in seconds (never negative), or ``None`` when no usable header is present.
    """
    if not headers:
        return None
    lower = {str(k).lower(): str(v) for k, v in headers.items()}
    ms = lower.get("retry-after-ms")
    if ms is not None:
        try:
            return max(0.0, float(ms) / 1000.0)
        except ValueError:
            pass
    value = lower.get("retry-after")
    if value is None:
        return None
    value = value.strip()
    try:
        return max(0.0, float(value))
    except ValueError:
        pass
    try:
        when = email.utils.parsedate_to_datetime(value)
    except (TypeError, ValueError, IndexError):
        return None
    if when is None:
        return None
    now = time.time() if now_s is None else now_s
    return max(0.0, when.timestamp() - now)


def backoff_delay_s(
    retry_index: int, base_s: float, max_s: float, rng: random.Random | None = None
) -> float:
    """Jittered exponential backoff: uniform in [0.5, 1] times ``min(max_s, base_s * 2**i)``."""
    r = rng or random
    return min(max_s, base_s * (2**retry_index)) * (0.5 + 0.5 * r.random())


class InFlightLimiter:
    """At most ``limit`` concurrent holders, shared by every task (and event loop) that uses it.

    An ``asyncio.Semaphore`` belongs to one event loop; this one keeps a counter under a
    thread lock and parks waiters on futures of their own loop, so one limiter can serve a
    whole run even when tests or runners start several loops.
    """

    def __init__(self, limit: int) -> None:
        if limit < 1:
            raise ValueError(f"max_in_flight must be at least 1, got {limit}")
        self.limit = limit
        self._lock = threading.Lock()
        self._active = 0
        self._waiters: list[tuple[asyncio.AbstractEventLoop, asyncio.Future]] = []
        self.max_seen = 0

    @property
    def active(self) -> int:
        """Holders right now."""
        return self._active

    async def acquire(self) -> None:
        """Wait for a free slot."""
        loop = asyncio.get_running_loop()
        while True:
            with self._lock:
                if self._active < self.limit:
                    self._active += 1
                    self.max_seen = max(self.max_seen, self._active)
                    return
                fut = loop.create_future()
                self._waiters.append((loop, fut))
            try:
                await fut
            except asyncio.CancelledError:
                with self._lock:
                    if (loop, fut) in self._waiters:
                        self._waiters.remove((loop, fut))
                    else:  # woken but cancelled: pass the wake-up on
                        self._wake_one()
                raise

    def release(self) -> None:
        """Free a slot and wake one waiter."""
        with self._lock:
            self._active -= 1
            self._wake_one()

    def _wake_one(self) -> None:
        while self._waiters:
            loop, fut = self._waiters.pop(0)
            if fut.done() or loop.is_closed():
                continue
            loop.call_soon_threadsafe(_wake, fut)
            break

    async def __aenter__(self) -> InFlightLimiter:
        await self.acquire()
        return self

    async def __aexit__(self, *exc: object) -> None:
        self.release()


def _wake(fut: asyncio.Future) -> None:
    if not fut.done():
        fut.set_result(None)


__all__ = [
    "InFlightLimiter",
    "backoff_delay_s",
    "is_retryable_status",
    "parse_retry_after",
]
