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


def output_folder(path: Path, flag: str) -> Path:
    """``path`` as a folder to write into, made when missing; exit 2 with a sentence when it
    is something else (a file, a device, a FIFO) or cannot be made (``/proc/x``, no
    permission), before anything is computed for it."""
    import os

    from agrivln._bounded import describe_kind
    from agrivln._text import printable

    try:
        info = os.stat(path)
    except FileNotFoundError:
        info = None
    except OSError as exc:
        typer.echo(f"error: {flag} {printable(path)}: {os_error_sentence(exc)}", err=True)
        raise typer.Exit(2) from None
    if info is not None and not os.path.isdir(path):
        typer.echo(
            f"error: {flag} {printable(path)} is {describe_kind(info.st_mode)}, not a folder: "
            "pass a folder (a missing one is made)",
            err=True,
        )
        raise typer.Exit(2)
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / f".agrivln-write-test-{os.getpid()}"
        probe.touch()
        probe.unlink()
    except OSError as exc:
        typer.echo(f"error: {flag} {printable(path)}: {os_error_sentence(exc)}", err=True)
        raise typer.Exit(2) from None
    return path
