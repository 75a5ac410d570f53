"""One model call as agents make it: an empty reply is a bad answer, not a failure."""

from __future__ import annotations

from agrivln._text import error_sentence
from agrivln.models import (
    ChatModel,
    ChatReply,
    GenerationConfig,
    Message,
    ModelEmptyReplyError,
    ModelError,
    Usage,
)

__all__ = ["ask", "cut_note"]


async def ask(model: ChatModel, messages: list[Message], config: GenerationConfig) -> ChatReply:
    """``model.chat``, with an empty-reply error turned into an empty reply.

    The backends raise [`ModelEmptyReplyError`][agrivln.models.ModelEmptyReplyError] when a server
    keeps sending nothing; for an agent that is one more unreadable reply (the step is judged
    wrong), while outages and auth errors still propagate.
    Any other exception of the backend becomes a [`ModelError`][agrivln.models.ModelError]
    naming the model, in one line.
    """
    try:
        return await model.chat(messages, config=config)
    except ModelEmptyReplyError:
        # The server was asked (and may have billed the prompt) but said nothing about tokens:
        # the cost of this call is unknown, not zero.
        usage = Usage(calls=1, cost_usd=None)
        return ChatReply(text="", finish_reason="empty", usage=usage, model=model.name)
    except ModelError:
        raise
    except Exception as exc:
        # A backend's own code failing (an in-process model's library, a reply it could not
        # read) is a model error of this call, said in one line, not raw library text.
        raise ModelError(f"{model.name} failed: {error_sentence(exc)}") from exc


def cut_note(reply: ChatReply) -> list[str]:
    """The step notes of a reply that did not arrive whole, and what the backend corrected
    in it (none for a whole, clean reply).

    A body cut at ``max_reply_bytes`` while it streamed in and a reply cut at the token limit
    are told apart, so a record says which bound cut it.
    """
    notes = list(reply.notes)
    if reply.truncated:
        return notes + [
            f"the reply body passed the reply size bound and was cut after "
            f"{len(reply.text):,} characters of text (ModelSettings.max_reply_bytes, "
            "--max-reply-bytes)"
        ]
    if reply.finish_reason == "length":
        return notes + ["the reply was cut at the token limit"]
    return notes
