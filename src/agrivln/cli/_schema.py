"""``agrivln schema``: the JSON Schema of a run folder's record, as docs/records.md publishes it."""

from __future__ import annotations

import json

import typer

from agrivln.evaluation import RECORDS


def register(app: typer.Typer) -> None:
    """Add ``schema`` to ``app``."""
    app.command("schema")(schema_command)


def schema_command(
    record: str = typer.Argument(
        ...,
        help=f"Which record: {', '.join(RECORDS)} (manifest.json, a line of results.jsonl, "
        "episodes/<id>.json, one of its steps).",
    ),
) -> None:
    """Print the JSON Schema of a run folder's record (what agrivln writes and reads back)."""
    from agrivln.evaluation import json_schema

    try:
        schema = json_schema(record)
    except KeyError as exc:
        typer.echo(f"error: {exc.args[0]}", err=True)
        raise typer.Exit(2) from None
    typer.echo(json.dumps(schema, indent=2, ensure_ascii=False))
