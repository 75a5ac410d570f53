"""``load_model(spec)``: a spec string such as ``openai:gpt-4.1-mini`` to a chat model."""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import TYPE_CHECKING
from urllib.parse import urlparse

from agrivln._limits import MIN_REPLY_BYTES
from agrivln.models._errors import ModelConfigError
from agrivln.models._prices import PriceTable, load_price_table
from agrivln.models._settings import ModelSettings
from agrivln.models._types import ChatModel

if TYPE_CHECKING:
    from agrivln.models._openai import OpenAICompatModel

OPENAI_URL = "https://api.openai.com/v1"
OPENROUTER_URL = "https://openrouter.ai/api/v1"
GEMINI_URL = "https://generativelanguage.googleapis.com/v1beta/openai"
OLLAMA_DEFAULT_HOST = "http://localhost:11434"


@dataclass(frozen=True, slots=True)
class BackendInfo:
    """How one spec prefix finds its server and key."""

    prefix: str
    url_env: str | None
    default_url: str | None
    key_envs: tuple[str, ...]
    key_required: bool
    help: str


BACKENDS: dict[str, BackendInfo] = {
    "openai": BackendInfo(
        "openai",
        "OPENAI_BASE_URL",
        OPENAI_URL,
        ("OPENAI_API_KEY",),
        True,
        "OpenAI, or any compatible server when OPENAI_BASE_URL / --base-url points elsewhere",
    ),
    "ollama": BackendInfo(
        "ollama",
        "OLLAMA_HOST",
        OLLAMA_DEFAULT_HOST,
        (),
        False,
        "Ollama's OpenAI-compatible endpoint at OLLAMA_HOST (default http://localhost:11434)",
    ),
    "vllm": BackendInfo(
        "vllm",
        "VLLM_BASE_URL",
        None,
        ("VLLM_API_KEY",),
        False,
        "a vLLM or SGLang server at --base-url or VLLM_BASE_URL",
    ),
    "openrouter": BackendInfo(
        "openrouter",
        "OPENROUTER_BASE_URL",
        OPENROUTER_URL,
        ("OPENROUTER_API_KEY",),
        True,
        "OpenRouter (key OPENROUTER_API_KEY)",
    ),
    "gemini": BackendInfo(
        "gemini",
        "GEMINI_BASE_URL",
        GEMINI_URL,
        ("GEMINI_API_KEY", "GOOGLE_API_KEY"),
        True,
        "Google Gemini's OpenAI-compatible endpoint (key GEMINI_API_KEY or GOOGLE_API_KEY)",
    ),
    "hf": BackendInfo(
        "hf",
        None,
        None,
        (),
        False,
        "an in-process transformers model: a Hub repo id or a local folder (extra agrivln[hf])",
    ),
}
"""Every spec prefix ``load_model`` knows."""


def _with_scheme(url: str) -> str:
    return url if "://" in url else f"http://{url}"


def _api_root(url: str) -> str:
    """Add ``/v1`` to a bare host URL (``http://host:8000``); keep any explicit path."""
    url = _with_scheme(url.strip()).rstrip("/")
    return url + "/v1" if urlparse(url).path in ("", "/") else url


def parse_spec(spec: str) -> tuple[str, str]:
    """Split ``prefix:model``, raising a [`ModelConfigError`][] that lists the prefixes."""
    prefix, sep, model = spec.partition(":")
    valid = ", ".join(f"{p}:" for p in BACKENDS)
    if not sep or prefix not in BACKENDS:
        raise ModelConfigError(
            f"unknown model spec {spec!r}: it must start with one of {valid} "
            "(for example openai:gpt-4.1-mini, ollama:qwen2.5vl:7b, hf:./my-model)"
        )
    if not model.strip():
        raise ModelConfigError(f"model spec {spec!r} names no model after {prefix}:")
    return prefix, model.strip()


def load_model(spec: str, settings: ModelSettings | None = None) -> ChatModel:
    """Build the chat model that ``spec`` names.

    Args:
        spec: ``openai:<model>``, ``ollama:<model>``, ``vllm:<model>``, ``openrouter:<model>``,
            ``gemini:<model>`` or ``hf:<repo-or-local-path>``.
        settings: Connection, retry, cache and price settings (defaults otherwise).

    Returns:
        A [`ChatModel`][]; wrapped in the response cache unless ``settings.use_cache`` is off.

    Raises:
        ModelConfigError: Unknown prefix, missing base URL or key (the variable is named),
            or the ``hf`` extra is not installed.
    """
    settings = settings or ModelSettings()
    _check_settings(settings)
    prefix, model_id = parse_spec(spec)
    prices = load_price_table(settings.price_file)
    if prefix == "hf":
        from agrivln.models._hf import HFModel

        model: object = HFModel(model_id, settings=settings, prices=prices)
    else:
        model = _openai_model(prefix, model_id, settings, prices)
    if settings.use_cache:
        from agrivln.models._cache import shared_cache
        from agrivln.models._cached import CachedModel

        model = CachedModel(model, shared_cache(settings.resolved_cache_path()))
    return model  # type: ignore[return-value]


def _check_settings(s: ModelSettings) -> None:
    problems = []
    if not s.request_timeout_s > 0:
        problems.append(f"request_timeout_s must be > 0 (got {s.request_timeout_s})")
    if not s.total_timeout_s > 0:
        problems.append(f"total_timeout_s must be > 0 (got {s.total_timeout_s})")
    if s.max_retries < 0:
        problems.append(f"max_retries must be >= 0 (got {s.max_retries})")
    if s.max_in_flight < 1:
        problems.append(f"max_in_flight must be >= 1 (got {s.max_in_flight})")
    if s.max_reply_bytes < MIN_REPLY_BYTES:
        problems.append(f"max_reply_bytes must be >= {MIN_REPLY_BYTES} (got {s.max_reply_bytes})")
    if s.more_base_urls and s.base_url is None:
        problems.append("more_base_urls needs base_url (the first server)")
    if s.image_max_side_px is not None and s.image_max_side_px < 0:
        problems.append(f"image_max_side_px must be >= 0 (got {s.image_max_side_px})")
    if problems:
        raise ModelConfigError("invalid model settings: " + "; ".join(problems))


def _ollama_root(url: str) -> str:
    """``OLLAMA_HOST`` as Ollama reads it: ``host``, ``host:port`` or a URL; port 11434 by default."""
    bare = "://" not in url
    parsed = urlparse(_with_scheme(url.strip()))
    if bare and parsed.port is None and parsed.hostname:
        url = f"http://{parsed.hostname}:11434{parsed.path}"
    return _api_root(url)


def _openai_model(
    prefix: str, model_id: str, settings: ModelSettings, prices: PriceTable
) -> OpenAICompatModel:
    from agrivln.models._openai import OpenAICompatModel

    info = BACKENDS[prefix]
    url = (
        settings.base_url
        or (os.environ.get(info.url_env) if info.url_env else None)
        or info.default_url
    )
    if not url:
        raise ModelConfigError(
            f"{prefix}:{model_id} needs a server URL: pass --base-url URL or set {info.url_env} "
            "(for example http://localhost:8000/v1)"
        )
    url = _server_root(prefix, url)
    more = tuple(_server_root(prefix, u) for u in settings.more_base_urls)
    official = url.rstrip("/") == (info.default_url or "").rstrip("/")
    key = settings.api_key
    key_env = info.key_envs[0] if info.key_envs else "the API key"
    if key is None:
        for env in info.key_envs:
            if os.environ.get(env):
                key, key_env = os.environ[env], env
                break
    if key is None:
        # A self-hosted compatible server rarely checks keys; the hosted APIs always do.
        if info.key_required and official:
            names = " or ".join(info.key_envs)
            raise ModelConfigError(
                f"{prefix}:{model_id} needs an API key: set {names} (or pass api_key)"
            )
        key = "EMPTY" if prefix != "ollama" else "ollama"
    return OpenAICompatModel(
        prefix,
        model_id,
        base_url=url,
        api_key=key,
        key_env=key_env,
        settings=settings,
        prices=prices,
        base_urls=more,
    )


def _server_root(prefix: str, url: str) -> str:
    """A server URL as the prefix's server expects it (``/v1`` added where it is implied)."""
    if prefix == "ollama":
        return _ollama_root(url)
    if prefix == "vllm":
        return _api_root(url)
    return _with_scheme(url).rstrip("/")


__all__ = ["BACKENDS", "BackendInfo", "load_model", "parse_spec"]
