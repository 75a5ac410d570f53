"""SPL with a trajectory shorter than the expert's path (a shortcut).

SPL = success x l / max(p, l): a robot that cuts the expert's detour walks less than l and
must score exactly 1, never more. Without the max the score exceeds 1; the suite had no
trajectory shorter than the expert's, so that mutant lived.
"""

from __future__ import annotations

import pytest

from agrivln.world import closed_loop_metrics, path_length_m

EXPERT_DETOUR = [[0.0, 0.0], [0.0, 3.0], [4.0, 3.0], [4.0, 0.0], [8.0, 0.0]]  # 3 + 4 + 3 + 4
GOAL = [8.0, 0.0]


def test_a_shortcut_scores_spl_one_not_more():
    """Straight to the goal (8 m) against a 14 m expert path: SPL 1.0."""
    shortcut = [[0.0, 0.0, 0.0], [4.0, 0.0, 0.0], [8.0, 0.0, 0.0]]
    assert path_length_m(shortcut) < path_length_m(EXPERT_DETOUR)
    score = closed_loop_metrics(shortcut, EXPERT_DETOUR, GOAL, stopped=True)
    assert score.success == 1
    assert score.spl == pytest.approx(1.0)


def test_a_shortcut_that_fails_scores_zero():
    """A short path that stops far from the goal: success 0, SPL 0."""
    score = closed_loop_metrics([[0.0, 0.0], [3.0, 0.0]], EXPERT_DETOUR, GOAL, stopped=True)
    assert score.success == 0 and score.spl == 0.0
