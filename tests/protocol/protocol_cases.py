"""Small builders for protocol tests: labels and answers from compact specs."""

from __future__ import annotations

from collections.abc import Sequence

from agrivln.actions import Action
from agrivln.data import Episode, LabelInterval
from agrivln.protocol import Answer

F, L, R, S, W = (
    Action.FORWARD,
    Action.LEFT_ROTATE,
    Action.RIGHT_ROTATE,
    Action.STOP,
    Action.WAIT,
)


def labels(*spec: tuple[Action, float, float]) -> tuple[LabelInterval, ...]:
    """``labels((F, 0, 3), (S, 3, 4))`` -> intervals in milliseconds."""
    return tuple(LabelInterval(a, round(s * 1000), round(e * 1000)) for a, s, e in spec)


def answers(*spec: tuple[float, Action | None]) -> list[Answer]:
    """``answers((0.0, F), (0.2, None))``."""
    return [Answer(round(t * 1000), a) for t, a in spec]


def run_of(actions: Sequence[Action | None], start_s: float = 0.0) -> list[Answer]:
    """Answers at 0.2 s steps from ``start_s``."""
    start = round(start_s * 1000)
    return [Answer(start + 200 * i, a) for i, a in enumerate(actions)]


def expert(label_intervals: Sequence[LabelInterval], until_s: float) -> list[Answer]:
    """The expert's own action at every step up to ``until_s`` (WAIT answered as the next)."""
    out = []
    for t in range(0, round(until_s * 1000) + 1, 200):
        act = None
        for i, iv in enumerate(label_intervals):
            if iv.covers(t):
                later = [x.action for x in label_intervals[i:] if x.action is not Action.WAIT]
                act = later[0] if later else None
        out.append(Answer(t, act))
    return out


def episode(label_intervals: Sequence[LabelInterval], length_m: float | None = 7.0) -> Episode:
    """An in-memory episode without frames."""
    return Episode(
        id="farm_1",
        scene="farm",
        instruction="go",
        labels=tuple(label_intervals),
        length_m=length_m,
    )


DEFAULT = labels((F, 0, 3), (L, 3, 4), (F, 4, 6), (S, 6, 7))
"""FORWARD 0-3, LEFT 3-4, FORWARD 4-6, STOP 6-7: T_stop = 6.0, F_all = 5 s."""
