"""Scoring one episode from its recorded answers and subtask states (spec §4 and §5)."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

from agrivln.data import LabelInterval, t_stop_ms
from agrivln.protocol._config import ProtocolConfig
from agrivln.protocol._rules import (
    Answer,
    Outcome,
    StateRecord,
    judge_answer,
    navigation_error_m,
    scan_at,
    scan_times_ms,
)

SCORE_KEYS: tuple[str, ...] = ("outcome", "sr", "ne_m", "stop_time_s", "isr_done", "isr_total")
"""The keys of [`EpisodeScore.to_record`][], in order (the score part of a results line)."""


@dataclass(frozen=True)
class EpisodeScore:
    """The protocol's verdict on one episode.

    Attributes:
        outcome: ``stop``, ``deviation`` or ``no_stop`` (spec §4).
        sr: 1 when NE < success distance, else 0 (spec §5).
        ne_m: navigation error in metres, rounded to 3 decimals.
        stop_time_ms: s, the time of the stop or deviation (T_stop for ``no_stop``).
        isr_done: subtasks counted done (spec §5); ``None`` without a subtask list.
        isr_total: N, the length of the agent's subtask list; ``None`` without one.
        judgements: whether each answer was correct, answers sorted by time (stable).
        warnings: what is unusual about the record (duplicate times, missing length).
    """

    outcome: Outcome
    sr: int
    ne_m: float
    stop_time_ms: int
    isr_done: int | None
    isr_total: int | None
    judgements: tuple[bool, ...] = ()
    warnings: tuple[str, ...] = ()

    @property
    def stop_time_s(self) -> float:
        """s in seconds."""
        return self.stop_time_ms / 1000

    def to_record(self) -> dict[str, Any]:
        """The keys that ``agrivln rescore`` and ``results.jsonl`` write."""
        return {key: getattr(self, key) for key in SCORE_KEYS}


def _isr_done(
    sr: int,
    outcome: Outcome,
    stop_time_ms: int,
    records: Sequence[StateRecord],
    total: int,
) -> int:
    """ISR numerator of spec §5: N on success, N - 1 on no stop, else done at time <= s."""
    if sr == 1:
        return total
    if outcome == "no_stop":
        return total - 1
    latest: StateRecord | None = None
    for record in records:
        if record.time_ms <= stop_time_ms and (latest is None or record.time_ms >= latest.time_ms):
            latest = record
    return latest.done if latest is not None else 0


def score_episode(
    labels: Sequence[LabelInterval],
    length_m: float | None,
    answers: Iterable[Answer],
    state_records: Iterable[StateRecord] = (),
    subtask_count: int | None = None,
    config: ProtocolConfig | None = None,
) -> EpisodeScore:
    """Score one episode exactly as the official A2A evaluator does (spec §3 to §5, §9).

    Args:
        labels: the expert's intervals (validated: in order, touching, with a ``[STOP]``).
        length_m: metres walked by the expert; ``None`` when info.json has no ``length``
            (scored with the walking-speed rule, and a warning says so).
        answers: the agent's answers; every entry counts, duplicates included (§9).
        state_records: the subtask states recorded after each step.
        subtask_count: N, the length of the agent's subtask list; ``None`` for agents
            without one (no ISR).
        config: the protocol constants; the ``a2a`` preset by default.

    Returns:
        The outcome, SR, NE (rounded to 3 decimals), stop time and ISR.
    """
    config = config or ProtocolConfig()
    answers = sorted(answers, key=lambda a: a.time_ms)  # stable: duplicates keep their order
    records = list(state_records)
    warnings: list[str] = []
    times = [a.time_ms for a in answers]
    if len(set(times)) != len(times):
        warnings.append("duplicate answer times: every entry counts, as in the official evaluator")
    if length_m is None:
        warnings.append("no length in info.json: NE uses the walking-speed rule")
    actions = [a.action for a in answers]
    correct = [judge_answer(labels, a.time_ms, a.action) for a in answers]
    t_stop = t_stop_ms(labels)

    outcome: Outcome = "no_stop"
    stop_time = t_stop
    for scan_ms in scan_times_ms(t_stop, config):
        found = scan_at(scan_ms, times, actions, correct, config)
        if found is not None:
            outcome, stop_time = found.outcome, found.stop_time_ms
            break

    if outcome == "no_stop":
        sr, ne_exact = 0, Fraction(0)
    else:
        ne_exact = navigation_error_m(labels, stop_time, length_m, config)
        sr = int(ne_exact < Fraction(str(config.success_distance_m)))

    isr_done: int | None = None
    if subtask_count is not None:
        isr_done = _isr_done(sr, outcome, stop_time, records, subtask_count)
    return EpisodeScore(
        outcome=outcome,
        sr=sr,
        ne_m=round(float(ne_exact), 3),
        stop_time_ms=stop_time,
        isr_done=isr_done,
        isr_total=subtask_count,
        judgements=tuple(correct),
        warnings=tuple(warnings),
    )
