"""MkDocs hook: one Python API page per public part of ``agrivln``, from the docstrings.

Every package folder and module of ``src/agrivln`` whose name does not start with ``_``
(``agrivln.data``, ``agrivln.protocol``, ..., ``agrivln.actions``) gets a page
``reference/api/<name>.md`` holding ``::: agrivln.<name>``, which mkdocstrings renders from
the code: the names in the package's ``__all__``, with signatures and docstrings. A package
added later gets its page and its nav entry without anyone editing this site. The command
line is documented by the CLI reference instead (``cli_reference.py``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from mkdocs.config.defaults import MkDocsConfig
    from mkdocs.structure.files import Files

import logging
import re
from pathlib import Path

INDEX = "reference/api/index.md"
"""The overview page of the Python API (the nav entry the per-part pages are put under)."""

RAW_ROLE = re.compile(
    r":(?:func|class|meth|data|attr|mod|exc|obj|ref|any):(?:`|<code>)|</code>\]\[[\w.]*\]"
    r"|\S::$|\S::</p>"
)
"""A reStructuredText role, in a docstring (``:func:`x```) or as a page renders it
(``:func:<code>x</code>``), or a cross-reference left unrendered
(``[<code>x</code>][]``), or a reST literal block's ``::``: mkdocstrings reads docstrings as Google style and
Markdown, so such a role would print as literal text. Docstrings cross-reference with
mkdocstrings' ``[`name`][]`` (resolved in the docstring's scope) or
``[`name`][agrivln.part.name]`` instead."""

_log = logging.getLogger("mkdocs.hooks.api_reference")

SKIP = frozenset({"cli"})
"""Parts with no API page: the command line has its own, generated reference."""

_SRC = Path(__file__).resolve().parents[2] / "src" / "agrivln"


def public_parts(src: Path = _SRC) -> list[str]:
    """Names of the public packages and modules of ``agrivln``, sorted."""
    names = []
    for entry in src.iterdir():
        if entry.name.startswith("_") or entry.name in SKIP:
            continue
        if entry.is_dir() and (entry / "__init__.py").is_file():
            names.append(entry.name)
        elif entry.is_file() and entry.suffix == ".py":
            names.append(entry.stem)
    return sorted(names)


def page_path(name: str) -> str:
    """The site path of the API page of ``agrivln.<name>``."""
    return f"reference/api/{name}.md"


def _summary(name: str, src: Path = _SRC) -> str:
    import ast

    path = src / name / "__init__.py" if (src / name).is_dir() else src / f"{name}.py"
    doc = ast.get_docstring(ast.parse(path.read_text(encoding="utf-8"))) or ""
    first = doc.strip().split("\n\n")[0]
    return " ".join(first.split())


def index_markdown(names: list[str]) -> str:
    """The overview page: one line per part, linking to its page."""
    lines = [
        "# Python API",
        "",
        "Generated from the docstrings of the code (mkdocstrings) each time the site is built.",
        "Each page shows what its package exports (its `__all__`): the names a user or another",
        "package calls. Everything else is private to its package.",
        "",
        "| package | what it holds |",
        "| --- | --- |",
    ]
    for name in names:
        lines.append(f"| [`agrivln.{name}`]({name}.md) | {_summary(name)} |")
    return "\n".join(lines) + "\n"


def part_markdown(name: str) -> str:
    """The API page of one part."""
    return f"# `agrivln.{name}`\n\n::: agrivln.{name}\n"


def on_config(config: MkDocsConfig) -> MkDocsConfig:
    """Put one nav entry per part under the nav entry of the overview page."""

    def expand(items: list[Any]) -> list[Any]:
        out = []
        for item in items:
            if isinstance(item, dict):
                ((title, value),) = item.items()
                if value == INDEX:
                    entries = [{"Overview": INDEX}]
                    entries += [{f"agrivln.{n}": page_path(n)} for n in public_parts()]
                    out.append({title: entries})
                    continue
                if isinstance(value, list):
                    out.append({title: expand(value)})
                    continue
            out.append(item)
        return out

    config["nav"] = expand(config["nav"])
    return config


def on_files(files: Files, config: MkDocsConfig) -> Files:
    """Add the overview page and one page per part to the site's files."""
    from mkdocs.structure.files import File

    names = public_parts()
    files.append(File.generated(config, INDEX, content=index_markdown(names)))
    for name in names:
        files.append(File.generated(config, page_path(name), content=part_markdown(name)))
    return files


def raw_markup(text: str) -> list[str]:
    """The reST roles left in ``text`` (a rendered page), each with a little of its context."""
    return [text[max(0, m.start() - 40) : m.end() + 40] for m in RAW_ROLE.finditer(text)]


def on_page_content(html: str, page: Any, config: MkDocsConfig, files: Files) -> str:
    """Warn (a failure under ``--strict``) for every raw reST role a built page would show."""
    for context in raw_markup(html):
        _log.warning(
            "%s shows a raw reST role (%r): write it as a mkdocstrings cross-reference "
            "[`name`][] in the docstring it comes from (docs/schemas/ are regenerated from "
            "them with agrivln schema)",
            page.file.src_uri,
            context,
        )
    return html
