"""What the commands that run agents share: the model flags (declared once) and their checks."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import typer

if TYPE_CHECKING:
    from agrivln.evaluation import ModelFlags


def refuse_contradicting_cache_flags(no_cache: bool, cache: Path | None) -> None:
    """Exit with status 2 when both ``--no-cache`` and ``--cache PATH`` are given."""
    if no_cache and cache is not None:
        typer.echo("error: --no-cache and --cache PATH contradict each other: drop one", err=True)
        raise typer.Exit(2)


METHOD_OPTION = typer.Option(..., "--method", help="agrivln, vlm, sia, dillm or random.")
LLM_OPTION = typer.Option(None, "--llm", help="Decomposition model, e.g. openai:gpt-4.1-mini.")
VLM_OPTION = typer.Option(None, "--vlm", help="Decision model, e.g. openai:gpt-4.1-mini.")
NO_CACHE_OPTION = typer.Option(False, "--no-cache", help="Do not read or write the response cache.")
CACHE_OPTION = typer.Option(None, "--cache", help="Response-cache file.")
REQUEST_TIMEOUT_OPTION = typer.Option(
    None, "--request-timeout", help="Per-attempt model timeout in SECONDS."
)
BASE_URL_OPTION = typer.Option(
    None, "--base-url", help="Server URL of the models (else OPENAI_BASE_URL etc.)."
)
AGENT_OPTION_OPTION = typer.Option(
    [],
    "--agent-option",
    help="KEY=VALUE agent setting, repeatable (e.g. stop_guard=true, temperature=0.2).",
)


def model_flags(
    llm: str | None,
    vlm: str | None,
    base_url: str | None,
    no_cache: bool,
    cache: Path | None,
    request_timeout: float | None,
) -> ModelFlags:
    """The model flags as one value (exits with status 2 on contradicting cache flags)."""
    from agrivln.evaluation import ModelFlags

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
    options: dict[str, str] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            typer.echo(
                f"error: --agent-option {item!r} is not KEY=VALUE (e.g. --agent-option "
                "stop_guard=true)",
                err=True,
            )
            raise typer.Exit(2)
        options[key.strip()] = value.strip()
    return options
