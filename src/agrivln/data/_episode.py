"""The in-memory records of an A2A episode (``specs/a2a-protocol.md`` section 1)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

from agrivln.actions import Action

SCENES: tuple[str, ...] = ("farm", "greenhouse", "forest", "mountain", "garden", "village")
"""The six A2A scene kinds, in the paper's order."""


@dataclass(frozen=True, slots=True)
class LabelInterval:
    """One interval of the expert's actions: ``action`` on ``start_ms <= t < end_ms``."""

    action: Action
    start_ms: int
    end_ms: int

    @property
    def duration_ms(self) -> int:
        """Length of the interval in milliseconds."""
        return self.end_ms - self.start_ms

    def covers(self, time_ms: int) -> bool:
        """Whether ``start <= time < end`` (section 3 of the spec)."""
        return self.start_ms <= time_ms < self.end_ms


def t_stop_ms(labels: Sequence[LabelInterval]) -> int:
    """T_stop: the start of the first ``[STOP]`` interval (``specs/a2a-protocol.md`` §1).

    The one place T_stop is computed: the protocol's loop, scan and NE, the dataset checks and
    statistics, and the world's export all call it.

    Raises:
        ValueError: when no interval is ``[STOP]`` (such a label file is invalid, §1).
    """
    for interval in labels:
        if interval.action is Action.STOP:
            return interval.start_ms
    raise ValueError("the labels have no [STOP] interval, so T_stop is undefined")


class DecisionLoop(Protocol):
    """What loading needs of a protocol preset to check frames: its name and its loop's times.

    [`agrivln.protocol.ProtocolConfig`][] is one; ``agrivln.data`` does not import the
    protocol, the caller passes the preset in.
    """

    @property
    def name(self) -> str:
        """The preset's name, for messages (``a2a``)."""
        ...

    def decision_times_ms(self, t_stop_ms: int) -> Sequence[int]:
        """Every time the full decision loop asks the agent, for an episode with this T_stop."""
        ...


@runtime_checkable
class EpisodeFrames(Protocol):
    """Where the camera images of one episode come from; nothing is decoded until asked."""

    def jpeg(self, time_ms: int) -> bytes:
        """The JPEG bytes of the frame at ``time_ms`` (a multiple of 200)."""
        ...

    def jpeg_cached(self, time_ms: int) -> bytes | None:
        """The same bytes when they can be had at once, without waiting for a disk or a
        decoder (an event loop may call it); ``None`` when they cannot, and for a frame
        [`jpeg`][] would refuse: then [`jpeg`][] is called where a wait does no harm."""
        ...

    def has(self, time_ms: int) -> bool:
        """Whether a frame exists for ``time_ms``."""
        ...


@dataclass(frozen=True, slots=True)
class Observation:
    """What an agent sees at one step: the frame at ``time_ms`` of episode ``episode_id``."""

    episode_id: str
    time_ms: int
    step: int
    image_jpeg: bytes
    extra: Mapping[str, Any] = field(default_factory=dict)

    @property
    def time_s(self) -> float:
        """The step's time in seconds."""
        return self.time_ms / 1000


@dataclass(frozen=True)
class Episode:
    """One episode: instruction, expert labels, length and (lazy) frames.

    Attributes:
        id: the folder name, ``<scene>_<number>`` (``farm_12``).
        scene: one of [`SCENES`][] (or another name in a non-A2A dataset).
        instruction: the spoken-style instruction.
        labels: the expert's intervals, in time order, touching.
        length_m: metres walked by the expert; ``None`` when info.json has no ``length``.
        subtask_quantity: the number of subtasks when the dataset gives it.
        extra: every other info.json key, kept as read.
        path: the episode folder, when loaded from disk.
        frames: the frame source; ``None`` when frames are not available.
    """

    id: str
    scene: str
    instruction: str
    labels: tuple[LabelInterval, ...]
    length_m: float | None = None
    subtask_quantity: int | None = None
    extra: Mapping[str, Any] = field(default_factory=dict)
    path: Path | None = None
    frames: EpisodeFrames | None = field(default=None, compare=False, repr=False)

    @property
    def t_stop_ms(self) -> int:
        """T_stop: the start of the first ``[STOP]`` interval (section 1, [`t_stop_ms`][])."""
        try:
            return t_stop_ms(self.labels)
        except ValueError:
            raise ValueError(f"episode {self.id} has no [STOP] interval") from None

    @property
    def instruction_words(self) -> int:
        """Number of words of the instruction."""
        return len(self.instruction.split())
