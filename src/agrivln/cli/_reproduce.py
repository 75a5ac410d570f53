"""``agrivln reproduce``: the paper's experiments and the follow-ups', priced, resumable."""

from __future__ import annotations

import sys

import typer

from agrivln.cli._common import os_error_sentence, refuse_contradicting_cache_flags
from agrivln.cli._options import options_command
from agrivln.reproduce import ReproduceOptions


def register(app: typer.Typer) -> None:
    """Add ``reproduce`` to ``app``."""
    app.command("reproduce")(reproduce_command)


def _reproduce(options: ReproduceOptions) -> None:
    from agrivln.reproduce import ReproduceError, run_reproduce

    refuse_contradicting_cache_flags(not options.use_cache, options.cache_path)
    try:
        result = run_reproduce(options)
    except ReproduceError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    except KeyboardInterrupt:
        typer.echo(
            "interrupted: every finished episode is kept; run the same command again to go on.",
            err=True,
        )
        raise typer.Exit(130) from None
    except OSError as exc:
        typer.echo(f"error: {os_error_sentence(exc, options.out)}", err=True)
        raise typer.Exit(1) from None
    if result.stopped == "dry run":
        typer.echo("dry run: nothing played past the sample.", err=True)
    if result.table_text:
        typer.echo(result.table_text, nl=False)
    for folder, why in result.skipped.items():
        typer.echo(f"skipped {folder}: {why}", err=True)
    sys.stderr.flush()
    raise typer.Exit(result.exit_code)


reproduce_command = options_command(
    ReproduceOptions,
    _reproduce,
    "Run the AgriVLN paper's experiments and the follow-ups' on DATASET into OUT (resumable), "
    "priced before they run, with the published figures beside ours.",
)
