"""Aggregates over episodes, as the paper reports them (spec §6)."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any, Literal

from agrivln.data import SCENES

GroupBy = Literal["subtasks", "subtasks4", "scene"]


def _get(row: Any, key: str) -> Any:
    if isinstance(row, Mapping):
        return row.get(key)
    return getattr(row, key, None)


@dataclass(frozen=True)
class Aggregate:
    """SR, NE and ISR over a set of episodes (spec §6).

    Attributes:
        n: episodes counted.
        sr: mean SR, in [0, 1]; ``None`` for an empty set.
        ne_m: mean NE in metres; ``None`` for an empty set.
        isr_done_mean: mean number of subtasks done, over episodes with a subtask list.
        isr_total_mean: mean subtask-list length N, over the same episodes.
        isr_n: episodes with a subtask list.
    """

    n: int
    sr: float | None
    ne_m: float | None
    isr_done_mean: float | None
    isr_total_mean: float | None
    isr_n: int = 0

    @property
    def isr_ratio(self) -> float | None:
        """Sum of done over sum of N (equal to the ratio of the two means)."""
        if not self.isr_total_mean:
            return None
        return (self.isr_done_mean or 0.0) / self.isr_total_mean

    def isr_text(self, digits: int = 2) -> str:
        """ISR as the paper shows it, ``"mean done / mean N"`` (``"1.95 / 2.89"``); ``-`` if none."""
        if self.isr_done_mean is None or self.isr_total_mean is None:
            return "-"
        return f"{self.isr_done_mean:.{digits}f} / {self.isr_total_mean:.{digits}f}"

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready values."""
        return {
            "n": self.n,
            "sr": self.sr,
            "ne_m": self.ne_m,
            "isr_done_mean": self.isr_done_mean,
            "isr_total_mean": self.isr_total_mean,
            "isr_n": self.isr_n,
            "isr_ratio": self.isr_ratio,
        }


def aggregate(rows: Iterable[Any]) -> Aggregate:
    """SR mean, NE mean, and ISR as mean done / mean N (spec §6).

    Args:
        rows: per-episode records (mappings or objects) with ``sr``, ``ne_m`` and, for agents
            with a subtask list, ``isr_done`` and ``isr_total``. Rows whose ``sr`` is ``None``
            (errors) are left out.
    """
    scored = [row for row in rows if _get(row, "sr") is not None]
    n = len(scored)
    if n == 0:
        return Aggregate(0, None, None, None, None, 0)
    sr = sum(float(_get(r, "sr")) for r in scored) / n
    ne = sum(float(_get(r, "ne_m")) for r in scored) / n
    with_isr = [r for r in scored if _get(r, "isr_total") is not None]
    done: float | None
    total: float | None
    if with_isr:
        done = sum(float(_get(r, "isr_done") or 0) for r in with_isr) / len(with_isr)
        total = sum(float(_get(r, "isr_total")) for r in with_isr) / len(with_isr)
    else:
        done = total = None
    return Aggregate(n, sr, ne, done, total, len(with_isr))


def subtask_quantity(row: Any) -> tuple[int | None, str]:
    """The subtask quantity of an episode and where it came from.

    The dataset's ``subtask_quantity`` when it gives one (``"dataset"``); else the length of
    the agent's own subtask list (``"agent"``); else ``(None, "none")``. Spec §6 requires a
    report to say what it grouped by.
    """
    quantity = _get(row, "subtask_quantity")
    if quantity is not None:
        return int(quantity), "dataset"
    total = _get(row, "isr_total")
    if total is not None:
        return int(total), "agent"
    return None, "none"


def _subtask_group(quantity: int | None, by: GroupBy) -> str:
    if quantity is None:
        return "unknown"
    if quantity <= 1:
        return "1"
    if quantity == 2:
        return "2"
    if by == "subtasks":
        return "3+"
    return "3" if quantity == 3 else "4+"


_ORDER = {"1": 0, "2": 1, "3": 2, "3+": 3, "4+": 4, "unknown": 9}


def group_rows(rows: Iterable[Any], by: GroupBy = "subtasks") -> dict[str, list[Any]]:
    """Split rows into the paper's groups (spec §6).

    Args:
        rows: per-episode records with ``scene`` and ``subtask_quantity`` (or ``isr_total``,
            see [`subtask_quantity`][]).
        by: ``subtasks`` gives groups ``2`` and ``3+``; ``subtasks4`` gives ``2``, ``3`` and
            ``4+``; ``scene`` gives one group per scene, A2A's scenes first in the paper's
            order. Groups ``1`` and ``unknown`` appear only when such episodes exist.

    Returns:
        Group name to rows, in display order.
    """
    groups: dict[str, list[Any]] = {}
    for row in rows:
        if by == "scene":
            key = str(_get(row, "scene") or "unknown")
        else:
            key = _subtask_group(subtask_quantity(row)[0], by)
        groups.setdefault(key, []).append(row)
    if by == "scene":
        order = {scene: i for i, scene in enumerate(SCENES)}
        keys = sorted(groups, key=lambda k: (order.get(k, len(order)), k))
    else:
        keys = sorted(groups, key=lambda k: _ORDER.get(k, 5))
    return {key: groups[key] for key in keys}
