"""The ``agrivln`` command line: a thin layer that parses flags and calls one library function.

Each command group lives in its own module with a ``register(app)`` function; library
imports happen inside the commands so that ``agrivln --help`` stays fast.
"""

from __future__ import annotations

import typer

from agrivln.cli import (
    _agents,
    _data,
    _demo,
    _eval,
    _live,
    _models,
    _reproduce,
    _schema,
    _train,
    _view,
    _world,
)

app = typer.Typer(
    name="agrivln",
    help="Vision-and-language navigation for agricultural robots: A2A benchmark, agents, world.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _print_version(value: bool) -> None:
    # Eager: runs while the flags are parsed, before the group asks for a command.
    if value:
        from agrivln import __version__

        typer.echo(__version__)
        raise typer.Exit(0)


@app.callback()
def _root(
    version: bool = typer.Option(
        False,
        "--version",
        help="Print the version and exit.",
        is_eager=True,
        callback=_print_version,
    ),
) -> None:
    pass


for _module in (
    _data,
    _models,
    _agents,
    _eval,
    _reproduce,
    _schema,
    _world,
    _demo,
    _view,
    _live,
    _train,
):
    _module.register(app)

__all__ = ["app", "main"]


def main() -> None:
    """Entry point of the ``agrivln`` console script."""
    import sys

    from agrivln.cli._common import refuse_empty_paths

    try:
        refuse_empty_paths(app, sys.argv[1:])
    except typer.Exit as stop:
        sys.exit(stop.exit_code)
    app()
