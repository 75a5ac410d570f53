"""A scripted in-process chat model: answers from a list or a function, records every call.

It is a real [`ChatModel`][agrivln.models.ChatModel] (``name`` and ``async chat``), used by the
tests, by [`check_agent`][agrivln.agents.check_agent] and by the demo to run agents without a
server.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from agrivln.models import ChatReply, GenerationConfig, Message, Usage

__all__ = ["ScriptedCall", "ScriptedModel"]

Reply = str | ChatReply
Script = Sequence[Reply] | Callable[[list[Message]], Reply]


@dataclass(frozen=True)
class ScriptedCall:
    """One call the model received."""

    messages: tuple[Message, ...]
    config: GenerationConfig | None

    @property
    def text(self) -> str:
        """Every message's text, joined (handy in assertions)."""
        return "\n".join(m.text for m in self.messages)

    @property
    def images(self) -> tuple[bytes, ...]:
        """Every image sent in the call."""
        return tuple(img for m in self.messages for img in m.images)


class ScriptedModel:
    """A chat model that answers from a script.

    Args:
        script: a list of replies used in order, or a function from the messages to a reply.
            A reply is a string or a whole [`ChatReply`][agrivln.models.ChatReply].
        name: the model's readable id.
        default: the reply once a list is used up; ``None`` raises ``RuntimeError`` instead
            (a test that makes more calls than it scripted should fail loudly).
        delay_s: seconds to wait in every call (to exercise concurrency).

    Usage is estimated at four characters per token, with zero cost, so that accounting can be
    tested. Concurrent calls are safe: the script advances atomically in the event loop.
    """

    def __init__(
        self,
        script: Script = (),
        *,
        name: str = "scripted",
        default: str | None = None,
        delay_s: float = 0.0,
    ) -> None:
        self.name = name
        self._fn = script if callable(script) else None
        self._replies = [] if callable(script) else list(script)
        self._default = default
        self._delay_s = delay_s
        self.calls: list[ScriptedCall] = []

    @property
    def remaining(self) -> int:
        """How many scripted replies are left in the list."""
        return len(self._replies)

    async def chat(
        self, messages: list[Message], *, config: GenerationConfig | None = None
    ) -> ChatReply:
        """Answer with the next scripted reply and record the call."""
        self.calls.append(ScriptedCall(tuple(messages), config))
        if self._fn is not None:
            reply = self._fn(list(messages))
        elif self._replies:
            reply = self._replies.pop(0)
        elif self._default is not None:
            reply = self._default
        else:
            raise RuntimeError(
                f"ScriptedModel {self.name!r}: call {len(self.calls)} has no scripted reply "
                "(give more replies or a default)"
            )
        if self._delay_s:
            await asyncio.sleep(self._delay_s)
        if isinstance(reply, ChatReply):
            return reply
        text = str(reply)
        usage = Usage(
            input_tokens=sum(len(m.text) for m in messages) // 4
            + 85 * sum(len(m.images) for m in messages),
            output_tokens=len(text) // 4,
            latency_s=self._delay_s,
            cost_usd=0.0,
        )
        return ChatReply(
            text=text, finish_reason="stop", usage=usage, latency_s=self._delay_s, model=self.name
        )
