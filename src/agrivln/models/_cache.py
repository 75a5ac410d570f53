"""The response cache: SQLite (WAL), JSON values, safe across tasks and processes.

Only complete, non-empty replies are stored (``finish_reason`` not ``length``, non-empty
text); errors are never stored. A corrupt entry or file is a warning and a miss.
"""

from __future__ import annotations

import asyncio
import hashlib
import json
import logging
import sqlite3
import threading
import time
import warnings
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path

from agrivln._limits import MAX_CALL_TOKENS
from agrivln._sqlite import SqliteFile, retry_locked
from agrivln.models._types import ChatReply, GenerationConfig, Message, Usage

log = logging.getLogger(__name__)

KEY_VERSION = "agrivln.cache/2"
"""Enters every key: 2 since the run seed reaches the generation settings (entries of 1,
made without it, are left unused)."""


def cache_key(
    *,
    kind: str,
    base_url: str,
    model: str,
    config: GenerationConfig,
    messages: Sequence[Message],
    extra: dict | None = None,
) -> str:
    """SHA-256 over backend kind, base URL, model id, every setting, every message and image.

    Args:
        kind: Backend prefix (``openai``, ``hf``, ...).
        base_url: Server URL (or the local model path).
        model: Model id.
        config: Generation settings; every field enters the key.
        messages: Every role, text and image byte enters the key.
        extra: Other settings that change what the model sees (image size cap, ...).
    """
    h = hashlib.sha256()

    def put(part: bytes) -> None:
        # Length-prefixed, so that no two different inputs concatenate to the same stream.
        h.update(len(part).to_bytes(8, "big"))
        h.update(part)

    header = {
        "v": KEY_VERSION,
        "kind": kind,
        "base_url": base_url.rstrip("/"),
        "model": model,
        "config": {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(config).items()},
        "extra": extra or {},
    }
    put(json.dumps(header, sort_keys=True).encode())
    for message in messages:
        put(json.dumps([message.role, message.text, len(message.images)]).encode())
        for image in message.images:
            put(_image_bytes(image))
    return h.hexdigest()


def _image_bytes(image: object) -> bytes:
    """The bytes of an image for the key: encoded bytes as they are; for an array or a PIL
    image (which the encoder also takes) its shape, type and pixels, so that two different
    pictures never share a key."""
    if isinstance(image, (bytes, bytearray, memoryview)):
        return bytes(image)
    import numpy as np
    from PIL import Image

    if isinstance(image, np.ndarray):
        head = json.dumps(["array", list(image.shape), str(image.dtype)]).encode()
        return head + b"\0" + image.tobytes()
    if isinstance(image, Image.Image):
        head = json.dumps(["pil", list(image.size), image.mode]).encode()
        return head + b"\0" + image.tobytes()
    raise TypeError(
        f"an image must be encoded bytes, a PIL image or an array, not {type(image).__name__}"
    )


def _reply_to_json(reply: ChatReply) -> str:
    u = reply.usage
    return json.dumps(
        {
            "text": reply.text,
            "finish_reason": reply.finish_reason,
            "model": reply.model,
            "latency_s": reply.latency_s,
            "usage": {
                "input_tokens": u.input_tokens,
                "output_tokens": u.output_tokens,
                "cached_tokens": u.cached_tokens,
                "reasoning_tokens": u.reasoning_tokens,
                "cost_usd": u.cost_usd,
            },
        }
    )


def _reply_from_json(value: str, latency_s: float) -> ChatReply:
    data = json.loads(value)
    text = data["text"]
    if not isinstance(text, str):
        raise ValueError("text is not a string")
    # Never stored by put(): such an entry was not written by this cache.
    if not text.strip():
        raise ValueError("empty text")
    if data.get("finish_reason") == "length":
        raise ValueError("a truncated reply")
    u = data.get("usage") or {}
    usage = Usage(
        input_tokens=_stored_count(u, "input_tokens"),
        output_tokens=_stored_count(u, "output_tokens"),
        cached_tokens=_stored_count(u, "cached_tokens"),
        reasoning_tokens=_stored_count(u, "reasoning_tokens"),
        calls=1,
        cache_hits=1,
        latency_s=latency_s,
        cost_usd=0.0,
    )
    return ChatReply(
        text=text,
        finish_reason=data.get("finish_reason"),
        usage=usage,
        latency_s=latency_s,
        cached=True,
        model=str(data.get("model", "")),
    )


def _stored_count(usage: dict, name: str) -> int:
    """A token count of a stored entry: ``ResponseCache.put_sync`` stores only counts the
    backends checked (0 to ``MAX_CALL_TOKENS``), so any other value is an entry this cache
    did not write."""
    value = usage.get(name, 0)
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= MAX_CALL_TOKENS:
        raise ValueError(f"usage {name} is {value!r}, not a token count")
    return value


def is_cacheable(reply: ChatReply) -> bool:
    """Whether a reply may be stored: complete (not ``length``) and with non-empty text."""
    return reply.finish_reason != "length" and bool(reply.text.strip())


class ResponseCache:
    """A SQLite file of replies keyed by `cache_key`.

    One connection per instance, used from worker threads under a lock (the async methods
    never block the event loop); WAL mode and a busy timeout let several processes share
    the file. Every failure of the file (locked too long, corrupt, unwritable) is a warning
    and a miss: the cache never breaks a run.

    Args:
        path: The SQLite file; its folder is created.
    """

    def __init__(self, path: Path | str) -> None:
        self.path = Path(path)
        self._file = SqliteFile(
            self.path,
            schema="CREATE TABLE IF NOT EXISTS responses ("
            "key TEXT PRIMARY KEY, value TEXT NOT NULL, created_at REAL NOT NULL)",
            what="response cache",
            fix="move or delete the file, or pass --cache PATH / --no-cache",
        )
        self.hits = 0
        self.misses = 0
        self.writes = 0

    # -- synchronous API --------------------------------------------------------------------
    def get_sync(self, key: str) -> ChatReply | None:
        """The stored reply for ``key`` (marked cached, cost 0), or ``None``."""
        start = time.perf_counter()
        with self._file.lock:
            conn = self._file.connect()
            if conn is None:
                self.misses += 1
                return None
            try:
                row = retry_locked(
                    lambda: conn.execute(
                        "SELECT value FROM responses WHERE key = ?", (key,)
                    ).fetchone()
                )
            except sqlite3.DatabaseError as exc:
                if isinstance(exc, sqlite3.OperationalError) and "locked" in str(exc):
                    warnings.warn(
                        f"response cache {self.path}: busy, treated as a miss",
                        RuntimeWarning,
                        stacklevel=2,
                    )
                else:
                    self._file.disable(f"unreadable ({exc})")
                self.misses += 1
                return None
        if row is None:
            self.misses += 1
            return None
        try:
            reply = _reply_from_json(row[0], time.perf_counter() - start)
        except (ValueError, KeyError, TypeError, AttributeError, RecursionError) as exc:
            warnings.warn(
                f"response cache {self.path}: entry {key[:12]} is corrupt ({exc}); treated as a miss",
                RuntimeWarning,
                stacklevel=2,
            )
            self.misses += 1
            return None
        self.hits += 1
        return reply

    def put_sync(self, key: str, reply: ChatReply) -> bool:
        """Store ``reply`` under ``key`` if `is_cacheable`; returns whether it was stored."""
        if not is_cacheable(reply) or reply.cached:
            return False
        value = _reply_to_json(reply)
        with self._file.lock:
            conn = self._file.connect()
            if conn is None:
                return False
            try:
                retry_locked(
                    lambda: conn.execute(
                        "INSERT OR REPLACE INTO responses (key, value, created_at) VALUES (?, ?, ?)",
                        (key, value, time.time()),
                    )
                )
            except sqlite3.DatabaseError as exc:
                warnings.warn(
                    f"response cache {self.path}: write failed ({exc})",
                    RuntimeWarning,
                    stacklevel=2,
                )
                return False
        self.writes += 1
        return True

    def __len__(self) -> int:
        with self._file.lock:
            conn = self._file.connect()
            if conn is None:
                return 0
            try:
                return int(conn.execute("SELECT COUNT(*) FROM responses").fetchone()[0])
            except sqlite3.DatabaseError:
                return 0

    def close(self) -> None:
        """Close the connection (it reopens on the next use)."""
        self._file.close()

    # -- async API ----------------------------------------------------------------------------
    async def get(self, key: str) -> ChatReply | None:
        """[`get_sync`][] in a worker thread."""
        return await asyncio.to_thread(self.get_sync, key)

    async def put(self, key: str, reply: ChatReply) -> bool:
        """[`put_sync`][] in a worker thread."""
        return await asyncio.to_thread(self.put_sync, key, reply)


_shared: dict[Path, ResponseCache] = {}
_shared_lock = threading.Lock()


def shared_cache(path: Path | str) -> ResponseCache:
    """One [`ResponseCache`][] per file in this process."""
    key = Path(path).expanduser().resolve()
    with _shared_lock:
        cache = _shared.get(key)
        if cache is None:
            cache = _shared[key] = ResponseCache(key)
        return cache


__all__ = ["ResponseCache", "cache_key", "is_cacheable", "shared_cache"]
