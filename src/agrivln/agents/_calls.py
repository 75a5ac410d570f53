"""One model call as agents make it: an empty reply is a bad answer, not a failure."""

from __future__ import annotations

from agrivln.models import (
    ChatModel,
    ChatReply,
    GenerationConfig,
    Message,
    ModelEmptyReplyError,
    Usage,
)

__all__ = ["ask", "cut_note"]


async def ask(model: ChatModel, messages: list[Message], config: GenerationConfig) -> ChatReply:
    """``model.chat``, with an empty-reply error turned into an empty reply.

    The backends raise [`ModelEmptyReplyError`][agrivln.models.ModelEmptyReplyError] when a server
    keeps sending nothing; for an agent that is one more unreadable reply (the step is judged
    wrong), while outages and auth errors still propagate.
    """
    try:
        return await model.chat(messages, config=config)
    except ModelEmptyReplyError:
        # The server was asked (and may have billed the prompt) but said nothing about tokens:
        # the cost of this call is unknown, not zero.
        usage = Usage(calls=1, cost_usd=None)
        return ChatReply(text="", finish_reason="empty", usage=usage, model=model.name)


def cut_note(reply: ChatReply) -> list[str]:
    """The step note of a reply that did not arrive whole (none for a whole reply).

    A body cut at ``max_reply_bytes`` while it streamed in and a reply cut at the token limit
    are told apart, so a record says which bound cut it.
    """
    if reply.truncated:
        return [
            f"the reply body passed the reply size bound and was cut after "
            f"{len(reply.text):,} characters of text (ModelSettings.max_reply_bytes, "
            "--max-reply-bytes)"
        ]
    if reply.finish_reason == "length":
        return ["the reply was cut at the token limit"]
    return []
