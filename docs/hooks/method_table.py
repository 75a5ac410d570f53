"""MkDocs hook: the manual's list of methods, generated from ``agrivln.agents.METHOD_TABLE``.

A page that holds the line ``<!-- methods -->`` gets, in its place, one row per method of the
table: its name, the models it needs, its one-line description, the modules its agent options
may switch on, the options it sets itself (a compact method's default checkpoint among them)
and its prompt templates. A method added to the table is listed without anyone editing a page.
"""

from __future__ import annotations

from typing import Any

MARKER = "<!-- methods -->"
"""The line a page holds where the table goes."""


def methods_markdown() -> str:
    """The table of every method, as Markdown."""
    from agrivln.agents import METHOD_TABLE

    lines = [
        "| `--method` | needs | what it is | modules | sets itself | prompts |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for m in METHOD_TABLE:
        needs = [flag for flag, on in (("`--llm`", m.needs_llm), ("`--vlm`", m.needs_vlm)) if on]
        summary = m.summary + (f" (published under `--protocol {m.protocol}`)" if m.protocol else "")
        modules = ", ".join(f"`{x}`" for x in sorted(m.modules)) or "–"
        sets = [f"`{k}={str(v).lower()}`" for k, v in m.forced.items()]
        if m.checkpoint is not None:  # the shipped policy it runs unless checkpoint= is given
            sets.append(f"`checkpoint={m.checkpoint}`")
        forced = ", ".join(sets) or "–"
        prompts = ", ".join(f"`{p}`" for p in m.prompts) or "–"
        row = [f"`{m.name}`", ", ".join(needs) or "nothing", summary, modules, forced, prompts]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def on_page_markdown(markdown: str, page: Any, config: Any, files: Any) -> str:
    """Put the table where a page asks for it."""
    if MARKER not in markdown:
        return markdown
    return markdown.replace(MARKER, methods_markdown())
