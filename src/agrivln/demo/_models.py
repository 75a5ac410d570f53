"""Which model the demo's model agents use: flags, ``OPENAI_API_KEY``, a local Ollama; a probe."""

from __future__ import annotations

import json
import os
import urllib.error
import urllib.request
from collections.abc import Mapping, Sequence
from typing import Any
from urllib.parse import urlparse

from agrivln._text import error_sentence
from agrivln.demo._options import (
    _PROBE_TIMEOUT_S,
    _SUGGESTED_OLLAMA_MODEL,
    _VISION_FAMILIES,
    _VISION_NAMES,
    DEMO_OLLAMA_ENV,
    MODEL_METHODS,
    OFFLINE_METHODS,
    OLLAMA_URL,
    OPENAI_DEFAULT_SPEC,
    DemoError,
    DemoOptions,
    ModelChoice,
    SkippedAgent,
)
from agrivln.options import servers_for


def _loopback(url: str) -> bool:
    host = (urlparse(url if "://" in url else f"http://{url}").hostname or "").lower()
    return host in ("localhost", "::1") or host.startswith("127.")


def probe_ollama(url: str = OLLAMA_URL, timeout_s: float = _PROBE_TIMEOUT_S) -> list[dict] | None:
    """The models of an Ollama server (its ``/api/tags``), or ``None`` when none answers.

    Only loopback addresses are probed (anything else gives ``None`` without a request).
    """
    if not _loopback(url):
        return None
    root = (url if "://" in url else f"http://{url}").rstrip("/")
    try:
        with urllib.request.urlopen(f"{root}/api/tags", timeout=timeout_s) as response:
            data = json.loads(response.read(1_000_000).decode("utf-8", "replace"))
    except (OSError, ValueError, urllib.error.URLError):
        return None
    models = data.get("models") if isinstance(data, dict) else None
    if not isinstance(models, list):
        return None
    return [m for m in models if isinstance(m, dict) and isinstance(m.get("name"), str)]


def pick_vision_model(models: Sequence[Mapping[str, Any]]) -> str | None:
    """The best vision model among Ollama's ``/api/tags`` entries, or ``None``.

    A model counts as a vision model when its family list names a vision encoder (``clip``,
    ``mllama``, ...) or its name contains a known vision model's name; names earlier in the
    list of known names win, then the order the server listed them.
    """

    def rank(model: Mapping[str, Any]) -> int | None:
        name = str(model.get("name", "")).lower()
        if name.startswith("gemma3:") and ("1b" in name or "270m" in name):
            return None  # the smallest Gemma 3 models read text only
        for index, pattern in enumerate(_VISION_NAMES):
            if pattern in name:
                return index
        details = model.get("details") or {}
        families = [str(f).lower() for f in (details.get("families") or [])]
        if any(f in _VISION_FAMILIES for f in families):
            return len(_VISION_NAMES)
        return None

    ranked = [(r, i, m) for i, m in enumerate(models) if (r := rank(m)) is not None]
    if not ranked:
        return None
    return str(min(ranked, key=lambda item: (item[0], item[1]))[2]["name"])


def _ollama_url(options: DemoOptions) -> str | None:
    if not options.probe_ollama:
        return None
    env = os.environ.get(DEMO_OLLAMA_ENV)
    if env is not None:
        return None if env.strip().lower() in ("", "0", "off", "no", "false") else env.strip()
    return OLLAMA_URL


def choose_model(options: DemoOptions) -> tuple[ModelChoice | None, str]:
    """The model of the model agents, and a sentence saying how it was found (or not)."""
    if options.vlm or options.llm:
        vlm = options.vlm or options.llm
        llm = options.llm or options.vlm
        assert vlm is not None and llm is not None
        choice = ModelChoice(llm, vlm, "flags", base_url=options.base_url)
        return choice, f"models from the flags: llm {llm}, vlm {vlm}"
    if os.environ.get("OPENAI_API_KEY"):
        spec = OPENAI_DEFAULT_SPEC
        choice = ModelChoice(spec, spec, "OPENAI_API_KEY", base_url=options.base_url)
        return choice, f"OPENAI_API_KEY is set: using {spec}"
    url = _ollama_url(options)
    if url is None:
        return None, "no --vlm/--llm, OPENAI_API_KEY is not set, Ollama probe off"
    models = probe_ollama(url)
    if models is None:
        return None, f"no --vlm/--llm, OPENAI_API_KEY is not set, no Ollama server at {url}"
    name = pick_vision_model(models)
    if name is None:
        return None, f"Ollama at {url} has no vision model (ollama pull {_SUGGESTED_OLLAMA_MODEL})"
    spec = f"ollama:{name}"
    choice = ModelChoice(spec, spec, "ollama", base_url=options.base_url or (url,))
    return choice, f"Ollama at {url}: using {spec}"


def check_model(model: ModelChoice, timeout_s: float = 120.0) -> str | None:
    """Ask each model of ``model`` one tiny question; the error text, or ``None`` when it answers.

    A model that cannot answer would make every episode of every model agent fail after its
    retries; the demo skips those agents instead. In-process ``hf:`` models are not asked
    (loading one twice costs more than it tells).

    Raises:
        agrivln.models.ModelConfigError: a spec that cannot be used (unknown prefix, no key).
    """
    import asyncio

    from agrivln.models import (
        ChatModel,
        GenerationConfig,
        Message,
        ModelError,
        ModelSettings,
        load_model,
    )

    settings = ModelSettings(
        use_cache=False,
        max_retries=1,
        request_timeout_s=timeout_s,
        total_timeout_s=2 * timeout_s + 5,
    )
    asked = {
        (spec, servers_for(model.base_url, role)): None
        for role, spec in (("llm", model.llm), ("vlm", model.vlm))
    }
    for spec, servers in asked:
        if spec.startswith("hf:"):
            continue
        chat_model = load_model(spec, settings.with_servers(servers))

        async def ask(chat_model: ChatModel = chat_model) -> None:
            try:
                await chat_model.chat(
                    [Message("user", "Reply with the single word OK.")],
                    config=GenerationConfig(temperature=0.0, max_tokens=8),
                )
            finally:
                close = getattr(chat_model, "aclose", None)
                if close is not None:
                    await close()

        try:
            asyncio.run(ask())
        except ModelError as exc:
            return f"{spec} did not answer: {error_sentence(exc)}"
    return None


def _enable_lines(reason: str) -> tuple[str, ...]:
    if " did not answer: " in reason:
        spec = reason.split(" ", 1)[0]
        return (f"agrivln models check {spec} --image", "OPENAI_API_KEY=sk-... agrivln demo")
    if "has no vision model" in reason:
        return (
            f"ollama pull {_SUGGESTED_OLLAMA_MODEL} && agrivln demo",
            "OPENAI_API_KEY=sk-... agrivln demo",
        )
    return (
        "OPENAI_API_KEY=sk-... agrivln demo",
        f"agrivln demo --vlm ollama:{_SUGGESTED_OLLAMA_MODEL} --llm ollama:{_SUGGESTED_OLLAMA_MODEL}",
        "agrivln demo --base-url http://localhost:8000/v1 --vlm openai:<model>",
    )


def _split_agents(values: Sequence[str]) -> list[str]:
    return [a.strip().lower() for value in values for a in value.split(",") if a.strip()]


def _plan_agents(
    options: DemoOptions, model: ModelChoice | None, reason: str
) -> tuple[list[str], list[SkippedAgent]]:
    # The demo runs these; other methods (tara, imac ...) are refused by name rather than
    # dropped without a word.
    known = (*OFFLINE_METHODS, *MODEL_METHODS)
    wanted = _split_agents(options.agents)
    unknown = [a for a in wanted if a not in known]
    if unknown:
        raise DemoError(
            f"--agents {', '.join(unknown)}: not in the demo; choose among {', '.join(known)} "
            "(other methods: agrivln eval --method)"
        )
    chosen = wanted or [*OFFLINE_METHODS, *MODEL_METHODS]
    run, skipped = [], []
    for method in (*OFFLINE_METHODS, *MODEL_METHODS):
        if method not in chosen:
            continue
        if method not in OFFLINE_METHODS and model is None:
            skipped.append(SkippedAgent(method, f"needs a model: {reason}", _enable_lines(reason)))
        else:
            run.append(method)
    return run, skipped
