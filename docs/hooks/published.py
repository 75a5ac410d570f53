"""MkDocs hook: published figures in the manual come from ``agrivln/data/published.json``.

A page writes ``<!--pub TABLE/ROW/METRIC-->`` where a published figure goes (the ``all``
column); the hook puts the figure there as the source gives it (SR with two decimals, NE with
two and its unit, a relative change as a percentage). ``<!--pub-sources TABLE-->`` is replaced
by the list of sources of a table's figures. A figure that the file does not hold fails the
build (the site never shows a figure typed by hand).
"""

from __future__ import annotations

import re
from typing import Any

TOKEN = re.compile(r"<!--pub ([^/>]+)/([^/>]+)/([a-z_]+)-->")
SOURCES = re.compile(r"<!--pub-sources ([^>]+?)-->")


def _text(value: float, unit: str | None) -> str:
    if unit == "relative":
        return f"{value * 100:+.0f}%"
    if unit == "m":
        return f"{value:.2f} m"
    return f"{value:.2f}"


def render(markdown: str) -> str:
    """``markdown`` with every token replaced.

    Raises:
        KeyError: a token names a figure the file does not hold.
    """
    from agrivln.data import published_figures

    figures = published_figures()

    def figure(match: re.Match[str]) -> str:
        table, row, metric = (part.strip() for part in match.groups())
        found = figures.get(table, row, "all", metric)
        if found is None:
            raise KeyError(f"published.json has no figure {table}/{row}/all/{metric}")
        return _text(found.value, found.unit)

    def sources(match: re.Match[str]) -> str:
        table = match.group(1).strip()
        keys = dict.fromkeys(f.source for f in figures.select(table=table))
        if not keys:
            raise KeyError(f"published.json has no figure in table {table!r}")
        return "; ".join(
            f"[{figures.sources[k].title}]({figures.sources[k].url})" for k in keys
        )

    return SOURCES.sub(sources, TOKEN.sub(figure, markdown))


def on_page_markdown(markdown: str, page: Any, config: Any, files: Any) -> str:
    """Put the published figures where a page asks for them."""
    if "<!--pub" not in markdown:
        return markdown
    return render(markdown)
