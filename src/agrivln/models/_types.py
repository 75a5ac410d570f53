"""The one interface every chat model sits behind."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Annotated, Any, Literal, Protocol, runtime_checkable

from pydantic import BeforeValidator, PlainSerializer, TypeAdapter, WithJsonSchema

Role = Literal["system", "user", "assistant"]


@dataclass(frozen=True, slots=True)
class Message:
    """One chat message: text and, optionally, images as encoded bytes (JPEG or PNG)."""

    role: Role
    text: str
    images: tuple[bytes, ...] = ()


@dataclass(frozen=True, slots=True)
class GenerationConfig:
    """Generation settings sent with a call; ``None`` leaves the server's default."""

    temperature: float | None = 0.0
    """Sampling temperature; 0 for the paper's deterministic runs."""
    max_tokens: int | None = 1024
    """Most tokens the reply may have."""
    top_p: float | None = None
    """Nucleus sampling mass."""
    seed: int | None = None
    """Sampling seed, where the server supports one."""
    stop: tuple[str, ...] = ()
    """Strings that end the reply."""


@dataclass(frozen=True, slots=True)
class Usage:
    """Tokens, latency and cost of one call (or a sum of calls)."""

    input_tokens: int = 0
    output_tokens: int = 0
    cached_tokens: int = 0
    reasoning_tokens: int = 0
    calls: int = 1
    cache_hits: int = 0
    latency_s: float = 0.0
    cost_usd: float | None = 0.0
    """``None`` when no price is known for the model (never guessed)."""

    @property
    def all_cached(self) -> bool:
        """Whether every call was answered from the response cache (and there was one)."""
        return self.cache_hits > 0 and self.cache_hits >= self.calls

    def __add__(self, other: Usage) -> Usage:
        cost = (
            None
            if self.cost_usd is None or other.cost_usd is None
            else self.cost_usd + other.cost_usd
        )
        return Usage(
            input_tokens=self.input_tokens + other.input_tokens,
            output_tokens=self.output_tokens + other.output_tokens,
            cached_tokens=self.cached_tokens + other.cached_tokens,
            reasoning_tokens=self.reasoning_tokens + other.reasoning_tokens,
            calls=self.calls + other.calls,
            cache_hits=self.cache_hits + other.cache_hits,
            latency_s=self.latency_s + other.latency_s,
            cost_usd=cost,
        )


NO_USAGE = Usage(calls=0)
"""The usage of no call at all (the start of a sum)."""


def _usage_in(value: Any) -> Any:
    """A recorded usage object as [`Usage`][agrivln.models.Usage]'s fields: ``cached`` is
    derived from them, so it is dropped (a field it lacks takes Usage's default: release
    0.1.0's live steps wrote no ``calls``, one call each, as their totals counted)."""
    if isinstance(value, dict) and "cached" in value:
        return {k: v for k, v in value.items() if k != "cached"}
    return value


def _usage_out(usage: Usage) -> dict[str, Any]:
    record = {f.name: getattr(usage, f.name) for f in dataclasses.fields(usage)}
    record["latency_s"] = round(usage.latency_s, 4)
    record["cached"] = usage.all_cached
    return record


def _usage_schema() -> dict[str, Any]:
    schema: dict[str, Any] = TypeAdapter(Usage).json_schema()
    schema["properties"]["cached"] = {
        "type": "boolean",
        "title": "Cached",
        "description": "Every call was answered from the response cache (derived; ignored "
        "when read).",
    }
    schema["additionalProperties"] = False
    return schema


RecordedUsage = Annotated[
    Usage,
    BeforeValidator(_usage_in),
    PlainSerializer(_usage_out, return_type=dict),
    WithJsonSchema(_usage_schema()),
]
"""[`agrivln.models.Usage`][] as the run folder writes it: its fields, the latency
rounded to 0.1 ms, and ``cached`` (every call a cache hit)."""


@dataclass(frozen=True, slots=True)
class ChatReply:
    """What a model answered."""

    text: str
    finish_reason: str | None = "stop"
    usage: Usage = field(default_factory=Usage)
    latency_s: float = 0.0
    cached: bool = False
    model: str = ""
    """The model id that answered, as the backend names it."""
    attempts: int = 1
    """Requests sent for this reply (1 without retries; 0 for a cache hit)."""
    truncated: bool = False
    """The reply body passed ``ModelSettings.max_reply_bytes`` and was cut while it streamed
    in; ``text`` holds what arrived before the cut (``finish_reason`` is ``"length"``)."""
    notes: tuple[str, ...] = ()
    """What the backend corrected in the reply before keeping it (a usage count that was
    not a token count, clamped), one sentence each; the agents put them in the step's notes."""


@runtime_checkable
class ChatModel(Protocol):
    """Anything that answers a list of messages."""

    name: str
    """A readable id, such as ``openai:gpt-4.1-mini``; goes into run manifests."""

    async def chat(
        self, messages: list[Message], *, config: GenerationConfig | None = None
    ) -> ChatReply:
        """Answer ``messages``; raises a ``ModelError`` subclass after retries are spent."""
        ...
