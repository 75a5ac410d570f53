"""The closed-loop metrics to the last digit: resampling, nDTW against an independent DTW,
and each field of the score with its rounding (gaps found by mutation testing)."""

from __future__ import annotations

import math
from functools import cache

import numpy as np
import pytest

from agrivln.world import closed_loop_metrics, ndtw
from agrivln.world._metrics import resample

EXPERT = [[0.0, 0.0], [6.0, 0.0], [6.0, 4.0]]  # 10 m
GOAL = [6.0, 4.0]


def _same(points, expected):
    got = np.asarray(points)
    assert got.shape == (len(expected), 2), got
    assert np.allclose(got, expected, atol=1e-12), got


def test_resample_puts_a_point_every_quarter_metre_by_default():
    """0.25 m apart, first and last kept, the last not twice when it falls on a sample."""
    _same(resample([(0, 0), (1, 0)]), [(0, 0), (0.25, 0), (0.5, 0), (0.75, 0), (1, 0)])
    _same(resample([(0, 0), (1, 0), (1, 0.5)], 0.5), [(0, 0), (0.5, 0), (1, 0), (1, 0.5)])


def test_resample_carries_the_rest_of_a_segment_into_the_next():
    """The spacing is measured along the whole path, across corners."""
    _same(
        resample([(0, 0), (0.3, 0), (0.3, 0.7)]),
        [(0, 0), (0.25, 0), (0.3, 0.2), (0.3, 0.45), (0.3, 0.7)],
    )


def test_resample_keeps_the_end_of_a_path_between_samples():
    """A path that ends between two samples ends at its own last point."""
    _same(resample([(0, 0), (1.1, 0)], 0.5), [(0, 0), (0.5, 0), (1.0, 0), (1.1, 0)])
    _same(resample([(0, 0), (0, 1), (0.2, 1)], 0.5), [(0, 0), (0, 0.5), (0, 1), (0.2, 1)])


def test_resample_skips_repeated_points_and_keeps_going():
    """A zero-length segment (the robot stood still) neither stops nor shifts the samples."""
    _same(resample([(0, 0), (0, 0), (1, 0)], 0.5), [(0, 0), (0.5, 0), (1, 0)])
    _same(resample([(0, 0), (0.5, 0), (0.5, 0), (1, 0)], 0.5), [(0, 0), (0.5, 0), (1, 0)])


def test_resample_of_one_point_and_of_none():
    """One point is a path of one sample (poses' yaw dropped); no point at all is an error."""
    _same(resample([(2.0, 3.0, 1.57)]), [(2.0, 3.0)])
    with pytest.raises(ValueError, match=r"^a path needs at least one point$"):
        resample([])


def _dtw(q: np.ndarray, r: np.ndarray) -> float:
    """DTW written from its recurrence, with no padding (an independent reference)."""

    @cache
    def cost(i: int, j: int) -> float:
        here = float(np.linalg.norm(q[i] - r[j]))
        if i == 0 and j == 0:
            return here
        steps = []
        if i > 0:
            steps.append(cost(i - 1, j))
        if j > 0:
            steps.append(cost(i, j - 1))
        if i > 0 and j > 0:
            steps.append(cost(i - 1, j - 1))
        return here + min(steps)

    return cost(len(q) - 1, len(r) - 1)


PAIRS = [
    ([(0, 0), (2, 0)], [(0, 0), (0, 2)]),  # perpendicular from one start
    ([(1, 1), (3, 1), (3, 2)], [(0, 0), (3, 0)]),  # other start, more query points
    ([(0, 0), (1, 0)], [(0, 1), (0, 3), (4, 3)]),  # more reference points
    ([(0, 0), (0, 0), (2, 0)], [(2, 0), (0, 0)]),  # a standstill; walking the other way
]


@pytest.mark.parametrize(("query", "reference"), PAIRS)
@pytest.mark.parametrize(("threshold", "spacing"), [(2.0, 1.0), (3.0, 0.5)])
def test_ndtw_is_the_published_formula(query, reference, threshold, spacing):
    """nDTW = exp(-DTW / (|R| d_th)) over the resampled paths (Ilharco et al. 2019)."""
    q, r = resample(query, spacing), resample(reference, spacing)
    expected = math.exp(-_dtw(q, r) / (len(r) * threshold))
    assert ndtw(query, reference, threshold, spacing) == pytest.approx(expected, rel=1e-12)


def test_ndtw_resamples_both_paths_at_a_quarter_metre_by_default():
    """The default spacing is 0.25 m, for the query and the reference alike."""
    query, reference = PAIRS[1]
    assert ndtw(query, reference) == ndtw(query, reference, 2.0, 0.25)
    assert ndtw(query, reference) != pytest.approx(ndtw(query, reference, 2.0, 1.25))


def test_success_at_exactly_the_success_distance():
    """Stopping exactly 2.0 m from the goal is a success (<=, as in R2R and A2A)."""
    score = closed_loop_metrics([[0, 0], [6, 0], [6, 2]], EXPERT, GOAL, stopped=True)
    assert score.ne_m == 2.0 and score.success == 1


def test_a_goal_or_pose_beyond_x_and_y_is_read_in_the_plane():
    """Poses carry yaw and a goal may carry a height: only x and y count."""
    score = closed_loop_metrics([[0, 0, 0.3], [6, 0, 1.2], [6, 3, 1.5]], EXPERT, [6, 4, 0.8], True)
    assert score.ne_m == 1.0 and score.success == 1 and score.path_length_m == 9.0


def test_no_path_at_all_scores_spl_as_success():
    """Start on the goal with no expert path: SPL is the success itself, 1 or 0."""
    here = [[1.0, 1.0]]
    assert closed_loop_metrics(here, here, [1, 1], stopped=True).spl == 1.0
    assert closed_loop_metrics(here, here, [1, 1], stopped=False).spl == 0.0


def test_spl_of_a_path_under_a_metre():
    """A short expert path still scores l / max(p, l): 0.5 m against 0.8 m walked."""
    expert = [[0, 0], [0.5, 0]]
    traj = [[0, 0], [0.4, 0.3], [0.5, 0]]  # 0.5 + sqrt(0.01 + 0.09)
    score = closed_loop_metrics(traj, expert, [0.5, 0], stopped=True)
    walked = 0.5 + math.sqrt(0.1)
    assert score.spl == round(0.5 / walked, 4) and score.spl < 1


def test_each_field_is_rounded_as_documented():
    """NE and path length to 3 decimals (mm), SPL and nDTW to 4; nDTW with the success
    distance given as its threshold."""
    third = 1 / 3
    traj = [[0, 0], [0, third], [6, third], [6, 4 - third]]
    score = closed_loop_metrics(traj, EXPERT, GOAL, stopped=True, success_distance_m=3.0)
    walked = third + 6 + (4 - 2 * third)
    assert score.ne_m == 0.333
    assert score.path_length_m == round(walked, 3) == 9.667
    assert score.spl == 1.0  # shorter than the expert's 10 m: max(p, l) is l
    assert score.ndtw == round(ndtw(traj, EXPERT, 3.0), 4)
    assert score.ndtw != round(ndtw(traj, EXPERT, 2.0), 4)
    odd = closed_loop_metrics([[0, 0], [6, 0], [6, 1.23456]], EXPERT, GOAL, stopped=False)
    assert (odd.ne_m, odd.path_length_m) == (2.765, 7.235)
    long = closed_loop_metrics([[0, 0], [0, 1], [6, 1], [6, 0], [6, 4]], EXPERT, GOAL, True)
    assert long.spl == round(10 / 12, 4) == 0.8333  # 12 m walked


def test_the_score_as_json():
    """``to_dict`` gives every field under its name, as a run record's ``closed_loop``."""
    score = closed_loop_metrics([[0, 0], [6, 0], [6, 4]], EXPERT, GOAL, stopped=True, steps=7)
    assert score.to_dict() == {
        "success": 1, "ne_m": 0.0, "path_length_m": 10.0, "spl": 1.0, "ndtw": score.ndtw,
        "collisions": 0, "steps": 7,
    }  # fmt: skip


def test_an_empty_trajectory_is_refused_in_words():
    """The error names the function and what it needs."""
    with pytest.raises(
        ValueError, match=r"^closed_loop_metrics needs a trajectory with at least the start pose$"
    ):
        closed_loop_metrics([], EXPERT, GOAL, stopped=False)
