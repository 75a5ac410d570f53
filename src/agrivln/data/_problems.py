"""What can be wrong with a dataset, said so that a person can fix it."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Literal

from agrivln._text import printable

Severity = Literal["error", "warning"]


@dataclass(frozen=True, slots=True)
class DatasetProblem:
    """One problem of one episode (or of the dataset folder).

    ``str(problem)`` reads like ``label.json of farm_12: interval 3 ends at 4.2 but interval 4
    starts at 4.4 (intervals must touch: make interval 4 start at 4.2)``.

    Attributes:
        episode: the episode id (the folder name), or ``None`` for the dataset as a whole.
        file: the file concerned (``.../farm_12/label.json``), or ``None``.
        location: where in the file: ``"interval 3"``, ``"key 'instruction'"``, ``"frame 3'4"``,
            or ``None`` for the whole file. Interval indices count from 0, as in the JSON list.
        message: what is wrong, as a sentence fragment.
        fix: what to do about it, or ``None``.
        severity: ``"error"`` (the episode is skipped) or ``"warning"`` (it still loads).
    """

    episode: str | None
    file: Path | None
    location: str | None
    message: str
    fix: str | None = None
    severity: Severity = "error"

    @property
    def is_error(self) -> bool:
        """Whether the episode is skipped because of this problem."""
        return self.severity == "error"

    def __str__(self) -> str:
        """One line, whatever the names hold: a newline in a folder name must not forge a
        line of its own (``error: ...``), so control characters are escaped."""
        where = _place(self.file, self.episode)
        text = f"{where}: {self.message}"
        if self.fix:
            text += f" ({self.fix})"
        return printable(text)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-able mapping (the ``file`` as a string), plus ``text``: ``str(self)``."""
        data = asdict(self)
        data["file"] = None if self.file is None else str(self.file)
        data["text"] = str(self)
        return data


def _place(file: Path | None, episode: str | None) -> str:
    """``label.json of farm_12``, ``frames/ of farm_12``, ``folder farm_012``, ``episode farm_9``."""
    if file is None:
        return f"episode {episode}" if episode is not None else "dataset"
    if file.suffix:  # a file
        return f"{file.name} of {episode}" if episode is not None else str(file)
    if file.name == "frames" and episode is not None:
        return f"frames/ of {episode}"
    return f"folder {file.name}"


class DatasetError(Exception):
    """A dataset cannot be used: its root is missing, or loading was asked to be strict.

    Attributes:
        problems: the problems found (empty for a missing root).
    """

    def __init__(self, message: str, problems: tuple[DatasetProblem, ...] = ()) -> None:
        super().__init__(message)
        self.problems = problems
