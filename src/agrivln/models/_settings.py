"""How a model backend connects, retries, caches and prices (one frozen config)."""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

from agrivln._limits import MAX_REPLY_BYTES

DEFAULT_IN_FLIGHT = 8
"""Requests in flight per backend by default (``ModelSettings.max_in_flight``); a run's
default too: episodes in flight (``--concurrency``), whose number bounds the requests unless
``--max-in-flight`` says otherwise."""

CACHE_ENV = "AGRIVLN_CACHE"
"""Environment variable naming the default response-cache file."""


def default_cache_path() -> Path:
    """The default response-cache file: ``$AGRIVLN_CACHE`` or ``<user cache dir>/responses.sqlite``."""
    env = os.environ.get(CACHE_ENV)
    if env:
        return Path(env).expanduser()
    import platformdirs

    return Path(platformdirs.user_cache_dir("agrivln")) / "responses.sqlite"


@dataclass(frozen=True, slots=True)
class ModelSettings:
    """Connection, retry, cache and price settings of one model backend."""

    base_url: str | None = None
    """Server URL (``--base-url``); ``None`` takes the prefix's environment variable or default."""
    more_base_urls: tuple[str, ...] = ()
    """Further servers of the same model (``--base-url`` given more than once): the calls are
    spread over ``base_url`` and these by requests in flight, each with its own bound."""
    api_key: str | None = None
    """API key; ``None`` takes the prefix's environment variable."""
    request_timeout_s: float = 60.0
    """Per-attempt timeout (``--request-timeout``), well under the SDK's ten minutes."""
    total_timeout_s: float = 600.0
    """Budget for one call including every retry and wait."""
    max_retries: int = 6
    """Retries after the first attempt for transient faults (429, 5xx, timeouts, ...)."""
    max_in_flight: int = DEFAULT_IN_FLIGHT
    """Most requests in flight through one model instance (``--max-in-flight``); the episodes
    of a run share their model instances, and so this bound."""
    cache_path: Path | None = None
    """Response-cache file (``--cache``); ``None`` is [`default_cache_path`][]."""
    use_cache: bool = True
    """Read and write the response cache (``--no-cache`` turns it off)."""
    price_file: Path | None = None
    """JSON price table merged over the built-in one."""
    image_max_side_px: int = 1024
    """Images with a longer side are downscaled to it before sending; smaller ones are kept."""
    backoff_base_s: float = 0.5
    """First retry delay; it doubles per retry (with jitter) up to ``backoff_max_s``."""
    backoff_max_s: float = 20.0
    """Longest delay between retries without a ``Retry-After``."""
    retry_after_max_s: float = 60.0
    """Cap on a server's ``Retry-After``."""
    empty_reply_retries: int = 2
    """Extra tries when a server answers with no choices or an empty text."""
    max_reply_bytes: int = MAX_REPLY_BYTES
    """Most bytes of one reply body read (4 MiB); a longer body is cut while it streams in,
    and the reply is marked ``truncated`` (``agrivln._limits.MAX_REPLY_BYTES``)."""

    def with_servers(self, urls: Sequence[str]) -> ModelSettings:
        """These settings for the servers ``urls`` (``--base-url`` given once or more): the
        first is ``base_url``, the others ``more_base_urls``; none leaves the prefix's own."""
        return replace(self, base_url=urls[0] if urls else None, more_base_urls=tuple(urls[1:]))

    def resolved_cache_path(self) -> Path:
        """The cache file these settings use."""
        return Path(self.cache_path) if self.cache_path is not None else default_cache_path()


__all__ = ["CACHE_ENV", "ModelSettings", "default_cache_path"]
