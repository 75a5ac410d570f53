"""MkDocs hook: the CLI reference page, generated from the typer app at build time.

``agrivln.cli:app`` is turned into its click command (``typer.main.get_command``) and every
command, argument and option is written out with its help text and default, so the page can
never list a flag the command line does not have, or miss one it has. The page is added to
the site as ``reference/cli.md``; ``tests/test_docs.py`` checks it against the app too.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from mkdocs.config.defaults import MkDocsConfig
    from mkdocs.structure.files import Files

from collections.abc import Iterator

PAGE = "reference/cli.md"
"""Where the generated page lives in the site (the nav names this path)."""


def root_command() -> Any:
    """The click command behind ``agrivln`` (imported here so a build sees the current code).

    Typer ships its own copy of click, so the objects are handled by what they have
    (``commands``, ``params``, ``param_type_name``), not by ``isinstance`` against ``click``.
    """
    import typer.main

    from agrivln.cli import app

    return typer.main.get_command(app)


def is_group(command: Any) -> bool:
    """Whether a click command has subcommands."""
    return isinstance(getattr(command, "commands", None), dict)


def options(command: Any) -> list[Any]:
    """The visible options of a click command, in declaration order."""
    return [p for p in command.params if p.param_type_name == "option" and not p.hidden]


def arguments(command: Any) -> list[Any]:
    """The positional arguments of a click command."""
    return [p for p in command.params if p.param_type_name == "argument"]


def walk(
    command: Any, path: tuple[str, ...] = ("agrivln",)
) -> Iterator[tuple[tuple[str, ...], Any]]:
    """Every command under ``command`` (itself first), each with its words from ``agrivln`` on."""
    yield path, command
    if is_group(command):
        for name in sorted(command.commands):
            sub = command.commands[name]
            if sub.hidden:
                continue
            yield from walk(sub, (*path, name))


def anchor(path: tuple[str, ...]) -> str:
    """The HTML id of a command's heading: ``agrivln data check`` -> ``agrivln-data-check``."""
    return "-".join(path)


def _context(path: tuple[str, ...], command: Any) -> Any:
    context_class = command.context_class
    parent = None
    for word in path[:-1]:
        parent = context_class(command, info_name=word, parent=parent)
    return context_class(command, info_name=path[-1], parent=parent)


def _cell(text: str) -> str:
    return " ".join(text.split()).replace("|", "\\|")


def help_record(param: Any, ctx: Any) -> tuple[str, str]:
    """What ``--help`` prints for one parameter: its flags with metavar, and its help.

    The help ends with what the command line adds in brackets: the default, the range,
    ``required``.
    """
    record = param.get_help_record(ctx)
    if record is None:  # an argument without help text
        return (param.name or "", "")
    return record


def _row(param: Any, ctx: Any) -> str:
    names, meaning = help_record(param, ctx)
    return f"| `{_cell(names)}` | {_cell(meaning)} |"


def command_markdown(path: tuple[str, ...], command: Any) -> str:
    """The section of one command: heading, usage, help, arguments, options, subcommands."""
    ctx = _context(path, command)
    lines = [f"## `{' '.join(path)}` {{ #{anchor(path)} }}", ""]
    pieces = " ".join(command.collect_usage_pieces(ctx))
    lines += ["```", f"{' '.join(path)} {pieces}".rstrip(), "```", ""]
    if command.help:
        lines += [command.help.strip(), ""]
    args = arguments(command)
    opts = options(command)
    if args:
        lines += ["| argument | meaning |", "| --- | --- |"]
        lines += [_row(arg, ctx) for arg in args]
        lines.append("")
    if opts:
        lines += ["| option | meaning |", "| --- | --- |"]
        lines += [_row(opt, ctx) for opt in opts]
        help_option = command.get_help_option(ctx)
        if help_option is not None:
            lines.append(_row(help_option, ctx))
        lines.append("")
    if is_group(command):
        lines += ["| command | what it does |", "| --- | --- |"]
        for name in sorted(command.commands):
            sub = command.commands[name]
            if sub.hidden:
                continue
            sub_path = (*path, name)
            summary = _cell(sub.get_short_help_str(limit=200))
            lines.append(f"| [`{' '.join(sub_path)}`](#{anchor(sub_path)}) | {summary} |")
        lines.append("")
    return "\n".join(lines)


def cli_reference_markdown(root: Any = None) -> str:
    """The whole CLI reference page as Markdown."""
    root = root if root is not None else root_command()
    parts = [
        "# Command-line reference",
        "",
        "Generated from the command line itself (`agrivln.cli:app`) each time the site is "
        "built, so it lists exactly the commands and flags that exist. `agrivln COMMAND "
        "--help` prints the same in a terminal. What the commands do, with examples, is on "
        "the guide pages.",
        "",
    ]
    parts += [command_markdown(path, command) for path, command in walk(root)]
    return "\n".join(parts)


def on_files(files: Files, config: MkDocsConfig) -> Files:
    """Add the generated page to the site's files."""
    from mkdocs.structure.files import File

    files.append(File.generated(config, PAGE, content=cli_reference_markdown()))
    return files
