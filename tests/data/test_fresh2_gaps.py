"""Gaps the second fresh set of hand-made bugs found (benchmarks/README.md, "Hand-made bugs"):
what a user reads of an episode at an interval's end and of an instruction's words."""

from __future__ import annotations

from agrivln.actions import Action
from agrivln.data import Episode, LabelInterval
from agrivln.protocol import Answer, score_episode

LABELS = (
    LabelInterval(Action.FORWARD, 0, 3000),
    LabelInterval(Action.LEFT_ROTATE, 3000, 4000),
    LabelInterval(Action.STOP, 4000, 5000),
)


def test_an_answer_at_an_intervals_end_is_judged_by_the_next_interval():
    """An interval covers start <= t < end: at 3.0 s the expert turns, so [LEFT ROTATE] is
    right there and [FORWARD] is wrong."""
    score = score_episode(LABELS, 5.0, [Answer(3000, Action.LEFT_ROTATE), Answer(3000, Action.FORWARD)])
    assert score.judgements == (True, False)


def test_words_are_counted_across_a_line_break():
    episode = Episode("farm_1", "farm", "walk ahead\nthen stop", LABELS)
    assert episode.instruction_words == 4
