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


def refuse_empty_paths(app: typer.Typer, args: list[str]) -> None:
    """Exit 2 with a sentence when a flag that takes a path is given an empty one.

    ``--out ''`` reaches a command as ``Path('.')``, the working folder (``--out ''`` made
    it a run folder): an empty path is refused here, from the raw words, before the command
    parses them; ``--out .`` still names the working folder on purpose.
    """
    if "" not in args and not any(a.startswith("--") and a.endswith("=") for a in args):
        return  # the common case: nothing empty, nothing to look up
    import typing

    from typer.core import TyperGroup, TyperOption

    command = typer.main.get_command(app)
    for word in args:  # the sub-command the words name (``data stats``, ``eval`` ...)
        if word.startswith("-"):
            break
        if isinstance(command, TyperGroup) and word in command.commands:
            command = command.commands[word]
    paths = set()
    for param in command.params:
        if not isinstance(param, TyperOption):
            continue
        annotation = param.type_descriptor.annotation  # the declared type (Path | None ...)
        if Path in (annotation, *typing.get_args(annotation)):
            paths.update(param.opts)
    for i, word in enumerate(args):
        flag, eq, value = word.partition("=")
        empty = (eq and not value) or (not eq and i + 1 < len(args) and args[i + 1] == "")
        if flag in paths and empty:
            typer.echo(
                f"error: {flag} '' names no path: give a file or folder (for the working "
                f"folder, say so: {flag} .)",
                err=True,
            )
            raise typer.Exit(2)
