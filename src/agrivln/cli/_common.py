"""Checks shared by the commands that call models."""

from __future__ import annotations

from pathlib import Path

import typer


def refuse_contradicting_cache_flags(no_cache: bool, cache: Path | None) -> None:
    """Exit with status 2 when both ``--no-cache`` and ``--cache PATH`` are given."""
    if no_cache and cache is not None:
        typer.echo("error: --no-cache and --cache PATH contradict each other: drop one", err=True)
        raise typer.Exit(2)
