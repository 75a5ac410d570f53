"""Published figures, each with its source: the one reader of the package's ``published.json``.

The file holds figures read from the authors' papers and READMEs (A2A's statistics, the
leaderboard; later the paper's tables), never typed from memory. Each figure names its
``source`` (a key of ``sources``: what was read, where, at which revision), ``where`` in it
it stands (section, table, row), and the ``setting`` it was measured in (models, preset).
A figure is addressed by ``(table, row, column, metric)``, as a cell of a paper's table:

- ``table``: ``a2a-statistics``, ``leaderboard``, ``stl-readme`` (more may be added, e.g. the
  paper's ``comparison``, ``ablation-stl``, ``ablation-vlm``, ``scenes``);
- ``row``: a method or a dataset (``AgriVLN``, ``A2A``);
- ``column``: a group of episodes (``all``; a paper's ``subtask=2``, ``subtask>=3``, a scene);
- ``metric``: ``sr``, ``ne_m``, ``isr``, ``instruction_words_mean``, ``length_m_mean``, ...
"""

from __future__ import annotations

import functools
import math
from importlib import resources
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

__all__ = [
    "PUBLISHED_FILE",
    "PublishedError",
    "PublishedFigure",
    "PublishedFigures",
    "PublishedSource",
    "published_figures",
    "read_published",
]

PUBLISHED_FILE = "published.json"
"""The package data file of published figures (in ``agrivln/data``)."""
_FORMAT = "agrivln.published-figures"


class PublishedError(ValueError):
    """The file of published figures cannot be read or breaks its schema (says where)."""


class PublishedSource(BaseModel):
    """Where figures were read: a paper, a README, an issue of this project."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    kind: Literal["paper", "readme", "issue"]
    title: str = Field(min_length=1)
    url: str | None = None
    revision: str | None = Field(None, description="commit, arXiv version, or None")
    note: str = ""


class PublishedFigure(BaseModel):
    """One published figure, addressed as a cell ``(table, row, column, metric)``."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    table: str = Field(min_length=1)
    row: str = Field(min_length=1)
    column: str = Field(min_length=1)
    metric: str = Field(min_length=1)
    value: float
    unit: str | None = None
    source: str = Field(min_length=1, description="a key of the file's sources")
    where: str = Field(min_length=1, description="where in the source: section, table, row")
    setting: dict[str, Any] = Field(default_factory=dict, description="models, preset, venue")

    @field_validator("value")
    @classmethod
    def _finite(cls, value: float) -> float:
        if not math.isfinite(value):
            raise ValueError("must be a finite number")
        return value

    @property
    def key(self) -> tuple[str, str, str, str]:
        """``(table, row, column, metric)``."""
        return (self.table, self.row, self.column, self.metric)


class PublishedFigures(BaseModel):
    """The whole file: its sources and its figures."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    format: Literal["agrivln.published-figures"]
    version: Literal[1]
    sources: dict[str, PublishedSource]
    figures: tuple[PublishedFigure, ...]

    @model_validator(mode="after")
    def _consistent(self) -> PublishedFigures:
        seen: set[tuple[str, str, str, str]] = set()
        for i, figure in enumerate(self.figures):
            if figure.source not in self.sources:
                raise ValueError(
                    f"figures[{i}] ({'/'.join(figure.key)}): source {figure.source!r} is not one "
                    f"of the sources ({', '.join(sorted(self.sources))})"
                )
            if figure.key in seen:
                raise ValueError(f"figures[{i}]: {'/'.join(figure.key)} is given twice")
            seen.add(figure.key)
        return self

    def select(
        self,
        table: str | None = None,
        row: str | None = None,
        column: str | None = None,
        metric: str | None = None,
    ) -> tuple[PublishedFigure, ...]:
        """The figures matching every argument given, in file order."""
        wanted = (table, row, column, metric)
        return tuple(
            f
            for f in self.figures
            if all(w is None or w == k for w, k in zip(wanted, f.key, strict=True))
        )

    def get(self, table: str, row: str, column: str, metric: str) -> PublishedFigure | None:
        """The figure of one cell, or ``None``."""
        found = self.select(table, row, column, metric)
        return found[0] if found else None

    def source_of(self, figure: PublishedFigure) -> PublishedSource:
        """The source a figure was read from."""
        return self.sources[figure.source]


def read_published(path: str | Path) -> PublishedFigures:
    """Read and check a file of published figures.

    Raises:
        PublishedError: unreadable, not JSON, or not the schema (the message names the file,
            the field and what is wrong).
    """
    import json

    try:
        text = Path(path).read_text(encoding="utf-8")
        data = json.loads(text)
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise PublishedError(f"{path}: cannot read the published figures ({exc})") from None
    if not isinstance(data, dict) or data.get("format") != _FORMAT:
        raise PublishedError(f"{path}: not a file of published figures (format {_FORMAT!r})")
    try:
        return PublishedFigures.model_validate(data)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(part) for part in first["loc"]) or "(top level)"
        raise PublishedError(f"{path}: {where}: {first['msg']}") from None


@functools.cache
def published_figures() -> PublishedFigures:
    """The figures shipped with agrivln (``agrivln/data/published.json``), read once."""
    with resources.as_file(resources.files("agrivln.data") / PUBLISHED_FILE) as path:
        return read_published(path)
