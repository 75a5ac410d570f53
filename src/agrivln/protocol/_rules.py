"""The rules of the A2A protocol as pure functions of recorded data.

Every time is an ``int`` of milliseconds, so all comparisons are exact (spec §9, last item).
"""

from __future__ import annotations

import bisect
import functools
from collections.abc import Sequence
from dataclasses import dataclass
from fractions import Fraction
from typing import TYPE_CHECKING, Literal

from agrivln.actions import Action
from agrivln.data import LabelInterval, t_stop_ms

if TYPE_CHECKING:
    from agrivln.protocol._config import ProtocolConfig

Outcome = Literal["stop", "deviation", "no_stop"]
"""How an episode ended (spec §4)."""

OUTCOMES: tuple[Outcome, ...] = ("stop", "deviation", "no_stop")
"""Every [`Outcome`][], in the spec's order."""

SubtaskState = Literal["pending", "doing", "done"]
"""The state of one subtask of a Subtask List (spec §5; the authors' ``log.json``)."""

SUBTASK_STATES: tuple[SubtaskState, ...] = ("pending", "doing", "done")
"""Every [`SubtaskState`][], in the order a subtask goes through them."""


@dataclass(frozen=True, slots=True)
class Answer:
    """The agent's answer at ``time_ms``; ``action`` is ``None`` when it could not be read."""

    time_ms: int
    action: Action | None


@dataclass(frozen=True, slots=True)
class StateRecord:
    """The subtask states recorded at ``time_ms`` (after the step at ``time_ms - step``)."""

    time_ms: int
    states: tuple[str, ...]

    @property
    def done(self) -> int:
        """Number of subtasks in state ``done``."""
        return sum(1 for state in self.states if state == "done")


def _interval_index(labels: Sequence[LabelInterval], time_ms: int) -> int | None:
    for index, interval in enumerate(labels):
        if interval.covers(time_ms):
            return index
    return None


def judge_answer(labels: Sequence[LabelInterval], time_ms: int, action: Action | None) -> bool:
    """Whether the answer ``action`` at ``time_ms`` is correct (spec §3 and §9).

    Correct when it equals the action of the interval with start <= t < end. Inside a
    ``[WAIT]`` interval it must equal the action of the interval just before or just after.
    A time no interval covers, and a missing answer, are wrong; except (§9) a missing answer
    inside a ``[WAIT]`` that is the first interval, which the official evaluator counts as
    correct (it compares the missing answer with the missing interval before it).
    """
    index = _interval_index(labels, time_ms)
    if index is None:
        return False
    interval = labels[index]
    if interval.action is not Action.WAIT:
        return action is not None and action is interval.action
    if action is None:
        return index == 0
    before = labels[index - 1].action if index > 0 else None
    after = labels[index + 1].action if index + 1 < len(labels) else None
    return action is before or action is after


def expected_action(labels: Sequence[LabelInterval], time_ms: int) -> Action:
    """The expert's answer at ``time_ms``: the action of the interval holding it, the one after
    a ``[WAIT]`` (which `judge_answer` accepts), ``[STOP]`` after the last interval."""
    index = _interval_index(labels, time_ms)
    if index is None:
        return Action.STOP
    while labels[index].action is Action.WAIT and index + 1 < len(labels):
        index += 1
    action = labels[index].action
    return Action.STOP if action is Action.WAIT else action


@dataclass(frozen=True, slots=True)
class ScanResult:
    """The outcome found at one scan time, or ``None`` for "keep scanning"."""

    outcome: Outcome
    stop_time_ms: int


def scan_at(
    scan_ms: int,
    times: Sequence[int],
    actions: Sequence[Action | None],
    correct: Sequence[bool],
    config: ProtocolConfig,
) -> ScanResult | None:
    """The rule of spec §4 at one scan time ``c``, over answers sorted by time.

    1. A ``[STOP]`` answered at exactly c is the stop, at s = c.
    2. Otherwise, of the answers with max(0, c - window) <= time <= c, if there is at least one
       and fewer than ``min_correct_fraction`` of them are correct, a deviation at
       s = c - back-off.

    ``times`` must be sorted; duplicate times all count (spec §9).
    """
    lo = bisect.bisect_left(times, scan_ms)
    hi = bisect.bisect_right(times, scan_ms)
    if any(actions[i] is Action.STOP for i in range(lo, hi)):
        return ScanResult("stop", scan_ms)
    start = bisect.bisect_left(times, max(0, scan_ms - config.window_ms))
    total = hi - start
    if total:
        n_correct = sum(1 for i in range(start, hi) if correct[i])
        # n_correct < fraction x total, exactly: with fraction = num / den, in integers.
        num, den = _exact_ratio(config.min_correct_fraction)
        if n_correct * den < num * total:
            return ScanResult("deviation", scan_ms - config.deviation_backoff_ms)
    return None


@functools.lru_cache(maxsize=16)
def _exact_ratio(value: float) -> tuple[int, int]:
    """``value`` as the fraction its decimal text says (``0.5`` is 1/2, ``0.7`` is 7/10,
    not the binary float's ratio), as (numerator, denominator); made once per value (the
    scan asks at every step)."""
    exact = Fraction(str(value))
    return exact.numerator, exact.denominator


def scan_times_ms(t_stop: int, config: ProtocolConfig) -> range:
    """The scan times c = first, first + step, ... while c <= T_stop (spec §4)."""
    return range(config.first_scan_ms, t_stop + 1, config.step_ms)


def forward_overlap_ms(labels: Sequence[LabelInterval], start_ms: int, end_ms: int) -> int:
    """Total time of ``[FORWARD]`` intervals that overlaps [start, end] (spec §5)."""
    total = 0
    for interval in labels:
        if interval.action is Action.FORWARD:
            total += max(0, min(interval.end_ms, end_ms) - max(interval.start_ms, start_ms))
    return total


def navigation_error_m(
    labels: Sequence[LabelInterval],
    stop_time_ms: int,
    length_m: float | None,
    config: ProtocolConfig,
) -> Fraction:
    """NE of spec §5 for a stop or deviation at s, exact (not yet rounded).

    NE = F_left / F_all x length when length > 0 (0 when F_all = 0); otherwise (length 0,
    negative or absent, §9) NE = F_left x walking speed.
    """
    t_stop = t_stop_ms(labels)
    f_left_ms = forward_overlap_ms(labels, stop_time_ms, t_stop)
    if length_m is not None and length_m > 0:
        f_all_ms = forward_overlap_ms(labels, 0, t_stop)
        if f_all_ms == 0:
            return Fraction(0)
        return Fraction(f_left_ms, f_all_ms) * Fraction(str(length_m))
    return Fraction(f_left_ms, 1000) * Fraction(str(config.walking_speed_mps))
