"""Checks shared by the commands that call models."""

from __future__ import annotations

from pathlib import Path

import typer


def refuse_contradicting_cache_flags(no_cache: bool, cache: Path | None) -> None:
    """Exit with status 2 when both ``--no-cache`` and ``--cache PATH`` are given."""
    if no_cache and cache is not None:
        typer.echo("error: --no-cache and --cache PATH contradict each other: drop one", err=True)
        raise typer.Exit(2)


def os_error_sentence(exc: OSError, folder: Path | None = None) -> str:
    """A sentence for an ``OSError`` of a command: what failed, on which file, what to do."""
    import errno

    where = f" ({exc.filename})" if exc.filename else ""
    what = exc.strerror or str(exc)
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        hint = "free some space, then run the same command again"
    elif exc.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
        hint = "check the permissions of the folder, or pass another one"
    else:
        hint = "check the path, or pass another one"
    place = f" in {folder}" if folder is not None else ""
    return f"cannot write{place}: {what}{where}; {hint}"
