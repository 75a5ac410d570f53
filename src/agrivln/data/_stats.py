"""Dataset statistics: the figures the AgriVLN paper gives for A2A."""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterable, Sequence
from typing import TYPE_CHECKING

from pydantic import BaseModel, Field

from agrivln.actions import Action
from agrivln.data._episode import SCENES, Episode

if TYPE_CHECKING:
    from agrivln.data._dataset import Dataset


class Summary(BaseModel):
    """min, mean, max of some numbers (``None`` each when there are none)."""

    n: int = Field(description="how many numbers")
    min: float | None = None
    mean: float | None = None
    max: float | None = None

    @classmethod
    def of(cls, values: Sequence[float]) -> Summary:
        """The summary of ``values``."""
        if not values:
            return cls(n=0)
        return cls(n=len(values), min=min(values), mean=sum(values) / len(values), max=max(values))


class HistogramBin(BaseModel):
    """Instructions with ``low <= words <= high``."""

    low: int
    high: int
    count: int


class Beside(BaseModel):
    """One figure of the dataset beside A2A's published one (``agrivln data stats``)."""

    figure: str = Field(description="what is compared, e.g. 'instruction words (mean)'")
    metric: str = Field(description="the metric's key in the published figures")
    dataset: float | None = Field(description="this dataset's value (None: it gives none)")
    published: float = Field(description="A2A's published value")
    unit: str | None = None
    source: str = Field(description="the key of its source in the published figures")
    source_title: str = Field(description="what the source is")
    where: str = Field(description="where in the source the value stands")


_BESIDE: tuple[tuple[str, str], ...] = (
    ("episodes", "episodes"),
    ("instruction words (mean)", "instruction_words_mean"),
    ("subtasks (mean)", "subtask_quantity_mean"),
    ("trajectory length (mean)", "length_m_mean"),
)


def _beside_a2a(values: dict[str, float | None]) -> list[Beside]:
    """This dataset's figures beside A2A's published ones (`agrivln.data._published`)."""
    from agrivln.data._published import published_figures

    figures = published_figures()
    out = []
    for name, metric in _BESIDE:
        published = figures.get("a2a-statistics", "A2A", "all", metric)
        if published is None:
            continue
        source = figures.source_of(published)
        out.append(
            Beside(
                figure=name,
                metric=metric,
                dataset=values.get(metric),
                published=published.value,
                unit=published.unit,
                source=published.source,
                source_title=source.title,
                where=published.where,
            )
        )
    return out


class DatasetStats(BaseModel):
    """The statistics of a dataset (``agrivln data stats``); JSON-able with ``model_dump``.

    Durations are T_stop (the start of the first ``[STOP]``). The action share is each
    action's part of the total labelled time (every interval of label.json, ``[STOP]``
    intervals included).
    """

    episodes: int
    episodes_per_scene: dict[str, int]
    instruction_words: Summary
    instruction_histogram: list[HistogramBin]
    subtask_quantity: dict[str, int] | None = Field(
        None, description="episodes per subtask quantity; None when the dataset gives none"
    )
    subtask_quantity_missing: int = 0
    length_m: Summary
    length_missing: int = 0
    duration_s: Summary
    action_share: dict[str, float]
    action_time_s: dict[str, float]
    beside_a2a: list[Beside] = Field(
        default_factory=list, description="this dataset's figures beside A2A's published ones"
    )


def _bin_width(low: int, high: int, bins: int) -> int:
    raw = max(1, math.ceil((high - low + 1) / bins))
    for nice in (1, 2, 5, 10, 20, 25, 50, 100):
        if nice >= raw:
            return nice
    return raw


def word_histogram(
    words: Sequence[int], bin_words: int | None = None, bins: int = 10
) -> list[HistogramBin]:
    """Counts of instruction lengths in bins of ``bin_words`` words, aligned on multiples of it.

    ``bin_words`` defaults to a round width giving about ``bins`` bins.
    """
    if not words:
        return []
    low, high = min(words), max(words)
    width = bin_words or _bin_width(low, high, bins)
    start = (low // width) * width
    counts = Counter((w - start) // width for w in words)
    return [
        HistogramBin(
            low=start + k * width, high=start + (k + 1) * width - 1, count=counts.get(k, 0)
        )
        for k in range((high - start) // width + 1)
    ]


def dataset_stats(
    dataset: Dataset | Iterable[Episode], *, bin_words: int | None = None
) -> DatasetStats:
    """Statistics of a dataset (a [`Dataset`][] or a list of episodes).

    Args:
        dataset: the episodes.
        bin_words: width of the instruction-length histogram bins (default: about 10 bins).
    """
    episodes: list[Episode] = list(getattr(dataset, "episodes", dataset))
    scenes = Counter(e.scene for e in episodes)
    ordered = [s for s in SCENES if s in scenes] + sorted(s for s in scenes if s not in SCENES)
    words = [e.instruction_words for e in episodes]
    quantities = [e.subtask_quantity for e in episodes if e.subtask_quantity is not None]
    q_counts = Counter(quantities)
    lengths = [e.length_m for e in episodes if e.length_m is not None]
    durations = [e.t_stop_ms / 1000 for e in episodes]
    time_ms: Counter[str] = Counter()
    for e in episodes:
        for interval in e.labels:
            time_ms[interval.action.value] += interval.duration_ms
    total_ms = sum(time_ms.values())
    actions = [a.value for a in Action]
    return DatasetStats(
        episodes=len(episodes),
        episodes_per_scene={s: scenes[s] for s in ordered},
        instruction_words=Summary.of(words),
        instruction_histogram=word_histogram(words, bin_words),
        subtask_quantity={str(q): q_counts[q] for q in sorted(q_counts)} if quantities else None,
        subtask_quantity_missing=len(episodes) - len(quantities),
        length_m=Summary.of(lengths),
        length_missing=len(episodes) - len(lengths),
        duration_s=Summary.of(durations),
        action_share={a: (time_ms[a] / total_ms if total_ms else 0.0) for a in actions},
        action_time_s={a: time_ms[a] / 1000 for a in actions},
        beside_a2a=_beside_a2a(
            {
                "episodes": float(len(episodes)),
                "instruction_words_mean": Summary.of(words).mean,
                "subtask_quantity_mean": sum(quantities) / len(quantities) if quantities else None,
                "length_m_mean": Summary.of(lengths).mean,
            }
        ),
    )
