"""What the commands that run agents share: the model flags (declared once) and their checks."""

from __future__ import annotations

from pathlib import Path

import typer

from agrivln.cli._options import declared_flag, field_value
from agrivln.evaluation import EvalOptions, ModelFlags


def refuse_contradicting_cache_flags(no_cache: bool, cache: Path | None) -> None:
    """Exit with status 2 when both ``--no-cache`` and ``--cache PATH`` are given."""
    if no_cache and cache is not None:
        typer.echo("error: --no-cache and --cache PATH contradict each other: drop one", err=True)
        raise typer.Exit(2)


# The flags `agrivln live` shares with `agrivln eval`, from their one declaration.
METHOD_OPTION = declared_flag(EvalOptions, "method")
LLM_OPTION = declared_flag(ModelFlags, "llm")
VLM_OPTION = declared_flag(ModelFlags, "vlm")
NO_CACHE_OPTION = declared_flag(ModelFlags, "use_cache")
CACHE_OPTION = declared_flag(ModelFlags, "cache_path")
REQUEST_TIMEOUT_OPTION = declared_flag(ModelFlags, "request_timeout_s")
BASE_URL_OPTION = declared_flag(ModelFlags, "base_url")
AGENT_OPTION_OPTION = declared_flag(EvalOptions, "agent_options")


def model_flags(
    llm: str | None,
    vlm: str | None,
    base_url: str | None,
    no_cache: bool,
    cache: Path | None,
    request_timeout: float | None,
) -> ModelFlags:
    """The model flags as one value (exits with status 2 on contradicting cache flags)."""
    refuse_contradicting_cache_flags(no_cache, cache)
    return ModelFlags(
        llm=llm,
        vlm=vlm,
        base_url=base_url,
        use_cache=not no_cache,
        cache_path=cache,
        request_timeout_s=request_timeout,
    )


def parse_agent_options(items: list[str]) -> dict[str, str]:
    """``--agent-option KEY=VALUE`` items as a dict (exits with status 2 on a malformed one)."""
    return dict(field_value(EvalOptions, "agent_options", items))
