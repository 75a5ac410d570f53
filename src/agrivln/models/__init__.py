"""Chat models behind one async interface (OpenAI-compatible servers, transformers models)."""

from agrivln.models._types import NO_USAGE, ChatModel, ChatReply, GenerationConfig, Message, Usage

__all__ = ["NO_USAGE", "ChatModel", "ChatReply", "GenerationConfig", "Message", "Usage"]
