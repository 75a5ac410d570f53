"""Chat models behind one async interface (OpenAI-compatible servers, transformers models).

``load_model("openai:gpt-4.1-mini")`` (or ``ollama:``, ``vllm:``, ``openrouter:``, ``gemini:``,
``hf:``) gives a :class:`ChatModel`; :class:`ModelSettings` sets timeouts, retries, the
in-flight bound, the response cache and prices. See docs/models.md.
"""

from agrivln.models._cache import ResponseCache, cache_key, is_cacheable
from agrivln.models._cached import CachedModel
from agrivln.models._errors import (
    ModelConfigError,
    ModelEmptyReplyError,
    ModelError,
    ModelQuotaError,
    ModelRequestError,
    ModelUnavailableError,
)
from agrivln.models._images import encode_image_jpeg, to_data_url
from agrivln.models._load import BACKENDS, load_model, parse_spec
from agrivln.models._prices import Price, PriceTable, builtin_price_table, load_price_table
from agrivln.models._retry import InFlightLimiter, parse_retry_after
from agrivln.models._settings import CACHE_ENV, ModelSettings, default_cache_path
from agrivln.models._types import NO_USAGE, ChatModel, ChatReply, GenerationConfig, Message, Usage

__all__ = [
    "BACKENDS",
    "CACHE_ENV",
    "NO_USAGE",
    "CachedModel",
    "ChatModel",
    "ChatReply",
    "GenerationConfig",
    "InFlightLimiter",
    "Message",
    "ModelConfigError",
    "ModelEmptyReplyError",
    "ModelError",
    "ModelQuotaError",
    "ModelRequestError",
    "ModelSettings",
    "ModelUnavailableError",
    "Price",
    "PriceTable",
    "ResponseCache",
    "Usage",
    "builtin_price_table",
    "cache_key",
    "default_cache_path",
    "encode_image_jpeg",
    "is_cacheable",
    "load_model",
    "load_price_table",
    "parse_retry_after",
    "parse_spec",
    "to_data_url",
]
