"""A chat model wrapped with the response cache."""

from __future__ import annotations

import dataclasses
from typing import Any

from agrivln.models._cache import ResponseCache, cache_key
from agrivln.models._types import ChatReply, GenerationConfig, Message


class CachedModel:
    """Answers from a [`ResponseCache`][] when it can, from ``inner`` otherwise.

    A hit costs nothing (``usage.cost_usd == 0``, ``usage.cache_hits == 1``) and keeps the
    token counts of the original call; only complete, non-empty replies are stored.

    Args:
        inner: A backend with ``name``, ``chat`` and ``cache_identity()``.
        cache: The cache file to use.
    """

    def __init__(self, inner: Any, cache: ResponseCache) -> None:
        self.inner = inner
        self.cache = cache
        self.name: str = inner.name

    def __repr__(self) -> str:
        return f"CachedModel({self.inner!r}, cache={str(self.cache.path)!r})"

    def cache_identity(self) -> dict[str, Any]:
        """The wrapped backend's identity."""
        return self.inner.cache_identity()

    async def aclose(self) -> None:
        """Close the wrapped backend's connections, if it has any."""
        close = getattr(self.inner, "aclose", None)
        if close is not None:
            await close()

    def key(self, messages: list[Message], config: GenerationConfig | None = None) -> str:
        """The cache key of a call."""
        return cache_key(
            messages=messages, config=config or GenerationConfig(), **self.inner.cache_identity()
        )

    async def chat(
        self, messages: list[Message], *, config: GenerationConfig | None = None
    ) -> ChatReply:
        """The cached reply of ``messages`` under ``config``, or a fresh one (then stored)."""
        config = config or GenerationConfig()
        key = self.key(messages, config)
        hit = await self.cache.get(key)
        if hit is not None:
            return dataclasses.replace(hit, attempts=0)
        reply = await self.inner.chat(messages, config=config)
        await self.cache.put(key, reply)
        return reply


__all__ = ["CachedModel"]
