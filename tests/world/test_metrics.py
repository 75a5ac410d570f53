"""Closed-loop metrics on hand-made trajectories."""

from __future__ import annotations

import math

import pytest

from agrivln.world import closed_loop_metrics, ndtw, path_length_m

EXPERT = [[0.0, 0.0], [6.0, 0.0], [6.0, 4.0]]
GOAL = [6.0, 4.0]


def test_perfect_trajectory():
    traj = [[0, 0, 0], [3, 0, 0], [6, 0, 0], [6, 2, 1.57], [6, 4, 1.57]]
    score = closed_loop_metrics(traj, EXPERT, GOAL, stopped=True)
    assert score.success == 1 and score.ne_m == 0.0
    assert score.path_length_m == pytest.approx(10.0)
    assert score.spl == pytest.approx(1.0) and score.ndtw == pytest.approx(1.0, abs=1e-3)
    assert score.steps == 4 and score.collisions == 0


def test_near_goal_counts_only_with_stop():
    traj = [[0, 0], [6, 0], [6, 2.5]]
    stopped = closed_loop_metrics(traj, EXPERT, GOAL, stopped=True, collisions=2, steps=30)
    assert stopped.success == 1 and stopped.ne_m == pytest.approx(1.5)
    assert stopped.collisions == 2 and stopped.steps == 30
    assert closed_loop_metrics(traj, EXPERT, GOAL, stopped=False).success == 0
    far = closed_loop_metrics([[0, 0], [6, 0], [6, 1.9]], EXPERT, GOAL, stopped=True)
    assert far.success == 0 and far.ne_m == pytest.approx(2.1) and far.spl == 0.0


def test_detour_lowers_spl_and_ndtw():
    detour = [[0, 0], [0, 4], [6, 4]]  # the other two sides of the rectangle
    wander = [[0, 0], [0, 4], [-3, 4], [-3, 0], [6, 0], [6, 4]]
    a = closed_loop_metrics(detour, EXPERT, GOAL, stopped=True)
    b = closed_loop_metrics(wander, EXPERT, GOAL, stopped=True)
    assert a.success == b.success == 1
    assert a.spl == pytest.approx(1.0)  # same length as the expert
    assert b.spl == pytest.approx(10.0 / path_length_m(wander), abs=1e-3)
    assert a.ndtw < 0.7 and b.ndtw < a.ndtw


def test_ndtw_properties():
    assert ndtw(EXPERT, EXPERT) == pytest.approx(1.0)
    near = [[0, 0.5], [6, 0.5], [6, 4]]
    away = [[0, 3], [6, 3], [6, 4]]
    assert 1.0 > ndtw(near, EXPERT) > ndtw(away, EXPERT) > 0.0
    # sampling density does not matter
    dense = [[x / 4, 0] for x in range(25)] + [[6, y / 4] for y in range(1, 17)]
    assert ndtw(dense, EXPERT) == pytest.approx(1.0, abs=1e-3)
    assert math.isclose(path_length_m(dense), 10.0)


def test_empty_trajectory_is_an_error():
    with pytest.raises(ValueError, match="at least the start pose"):
        closed_loop_metrics([], EXPERT, GOAL, stopped=False)
