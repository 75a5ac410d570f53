"""``agrivln models``: test a backend with one tiny request; print the price table."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import typer

from agrivln.cli._common import refuse_contradicting_cache_flags
from agrivln.cli._options import options_command, refuse_problems
from agrivln.options import (
    at_least_one,
    base_url_option,
    cache_path_option,
    non_negative,
    option,
    options_model,
    request_timeout_option,
    server_urls,
    servers_for,
    use_cache_option,
)

if TYPE_CHECKING:
    from agrivln.models import ModelSettings

models_app = typer.Typer(
    help="Model backends: connectivity checks and prices.", no_args_is_help=True
)

CHECK_PROMPT = "This is a connectivity test. Answer with the single word: ready"
IMAGE_PROMPT = (
    "This is a connectivity test with a picture. In one word, which colour fills most of it?"
)


def _test_image() -> bytes:
    """A small picture that is mostly green (a field), encoded as JPEG."""
    import numpy as np

    from agrivln.models import encode_image_jpeg

    img = np.zeros((96, 128, 3), dtype=np.uint8)
    img[:, :] = (40, 160, 60)
    img[:24, :] = (130, 180, 235)
    return encode_image_jpeg(img, 128)


def _price_file_option() -> Any:
    """``--price-file``: a JSON price table over the built-in one."""
    return option(default=None, flag="--price-file", help="JSON price table over the built-in one.")


CHECK_CACHE_WHY = "a connectivity check must reach the server, not a stored reply"
"""Why ``agrivln models check`` is the one command whose response cache is off unless
``--cache PATH`` is given (the rule: ``agrivln.options.CACHE_RULE``)."""


@options_model
class CheckOptions:
    """One ``agrivln models check``. Its response cache is off unless ``--cache PATH`` is
    given (`CHECK_CACHE_WHY`); each ``--base-url`` server is asked in turn."""

    spec: str = option(
        flag="SPEC",
        help="Model spec, e.g. openai:gpt-4.1-mini, ollama:qwen2.5vl:7b, hf:./model.",
        positional=True,
    )
    base_url: tuple[str, ...] = base_url_option(roles=(), each=True)
    image: bool = option(
        default=False, flag="--image", help="Send a small picture too (checks vision support)."
    )
    request_timeout_s: float | None = request_timeout_option()
    max_retries: int = option(
        default=2, flag="--max-retries", help="Retries of transient faults.", check=non_negative
    )
    max_tokens: int = option(
        default=16, flag="--max-tokens", help="Most tokens in the reply.", check=at_least_one
    )
    use_cache: bool = use_cache_option()
    cache_path: Path | None = cache_path_option(off_unless_given=CHECK_CACHE_WHY)
    price_file: Path | None = _price_file_option()

    def __post_init__(self) -> None:
        object.__setattr__(self, "base_url", server_urls(self.base_url))

    @property
    def cached(self) -> bool:
        """Whether the check reads and writes the response cache: only with ``--cache PATH``
        (and never with ``--no-cache``)."""
        return self.use_cache and self.cache_path is not None


def _check(options: CheckOptions) -> None:
    """Send one tiny request to SPEC and print the reply, latency and usage (one block per
    --base-url server when several are given; exit 1 when any fails)."""
    from agrivln._secrets import redact_url
    from agrivln.models import ModelSettings

    refuse_problems(options)
    refuse_contradicting_cache_flags(not options.use_cache, options.cache_path)
    max_retries = options.max_retries
    request_timeout = options.request_timeout_s or ModelSettings().request_timeout_s
    settings = ModelSettings(
        request_timeout_s=request_timeout,
        total_timeout_s=max(request_timeout * (max_retries + 2), request_timeout),
        max_retries=max_retries,
        use_cache=options.cached,
        cache_path=options.cache_path,
        price_file=options.price_file,
    )
    servers = servers_for(options.base_url, None)
    failed = 0
    for server in servers or (None,):
        if len(servers) > 1:
            typer.echo(f"server:    {redact_url(server or '')}")
        failed += not _check_one(options, settings.with_servers((server,) if server else ()))
    if failed:
        if len(servers) > 1:
            typer.echo(f"error: {failed} of {len(servers)} servers did not answer", err=True)
        raise typer.Exit(1)


def _check_one(options: CheckOptions, settings: ModelSettings) -> bool:
    """One request to one server; whether it answered (its error printed when not)."""
    import asyncio

    from agrivln.models import GenerationConfig, Message, ModelError, load_model

    images = (_test_image(),) if options.image else ()
    messages = [Message("user", IMAGE_PROMPT if options.image else CHECK_PROMPT, images)]
    try:
        model = load_model(options.spec, settings)
        reply = asyncio.run(
            model.chat(
                messages, config=GenerationConfig(temperature=0.0, max_tokens=options.max_tokens)
            )
        )
    except ModelError as exc:
        typer.echo(f"error: {exc}", err=True)
        return False
    u = reply.usage
    cost = "unknown (no price for this model)" if u.cost_usd is None else f"${u.cost_usd:.6f}"
    typer.echo(f"model:     {model.name} ({reply.model})")
    typer.echo(f"reply:     {reply.text.strip()!r}")
    typer.echo(f"finish:    {reply.finish_reason}")
    typer.echo(
        f"latency:   {reply.latency_s:.3f} s  (attempts: {reply.attempts}, cached: {reply.cached})"
    )
    typer.echo(
        f"tokens:    input {u.input_tokens} (cached {u.cached_tokens}), output {u.output_tokens} "
        f"(reasoning {u.reasoning_tokens})"
    )
    typer.echo(f"cost:      {cost}")
    return True


models_app.command("check")(options_command(CheckOptions, _check))


@options_model
class PricesOptions:
    """One ``agrivln models prices``."""

    price_file: Path | None = _price_file_option()


def _prices(options: PricesOptions) -> None:
    """Print the price table (USD per million tokens) and the date it was taken."""
    from rich.console import Console
    from rich.table import Table

    from agrivln.models import ModelError, load_price_table

    try:
        table = load_price_table(options.price_file)
    except ModelError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(1) from None
    out = Table(title=f"Prices in USD per 1M tokens, as of {table.as_of}")
    out.add_column("model")
    out.add_column("input", justify="right")
    out.add_column("cached input", justify="right")
    out.add_column("output", justify="right")
    for name, p in sorted(table.prices.items()):
        cached = "-" if p.cached_input_per_mtok is None else f"{p.cached_input_per_mtok:g}"
        out.add_row(name, f"{p.input_per_mtok:g}", cached, f"{p.output_per_mtok:g}")
    console = Console(width=100)
    console.print(out)
    console.print(f"source: {table.source}")
    console.print(
        "Models not listed get an unknown cost (never guessed); add them with --price-file."
    )


models_app.command("prices")(options_command(PricesOptions, _prices))


def register(app: typer.Typer) -> None:
    """Add this module's commands to ``app``."""
    app.add_typer(models_app, name="models")
